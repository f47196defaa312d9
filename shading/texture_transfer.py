"""A scan's texture maps carried into another mesh's UV layout (a fitted ICT head).

For each texel of the target's UV layout (:class:`shading.uv_layout.UVLayout`) the
texel's point and normal on the target surface are projected onto the source
surface (the scan) by Mitsuba ray casting along ± the target normal; the hit's
interpolated source UV looks up each source map (bilinear). Then, per map:

1. **De-lighting** (``albedo``): the scan's colour map carries the light it was
   captured under. The low-frequency luminance of the transferred texels is
   fitted, by robust least squares, to ``a + b · n + c · ao`` (n: the scan's
   smooth normal at the hit, world space; ao: the scan's ambient occlusion
   there, from cosine-weighted rays): a directional term (first-order spherical
   harmonics, a key light) and an occlusion term. The fitted shading, normalised
   to mean 1 over the covered texels, is divided out. The figures (before and
   after) go into ``report["delight"]``. Where albedo varies with the normal on
   its own (brows face up and forward, stubble down) the fit can take some of it
   for light; the robust weights drop the darkest and brightest texels to limit that.
2. **Normal maps** (``normal``: unit tangent-space vectors, x along +u, y along +v,
   z out): the source detail is put into world space with the source's tangent
   frame at the hit (Mitsuba's ``dp_du``, ``dp_dv`` and smooth normal), turned by
   the smallest rotation that takes the source's smooth normal onto the
   target's (so only the detail travels, not the difference between the two
   surfaces) and re-expressed in the target's tangent frame (per UV triangle).
3. **Other maps** (``height``, ``specular``, …): sampled as they are.

Coverage: a texel has scan data when a ray hits the scan within
``max_distance`` (cm) and the surfaces there face within ``max_angle_deg`` of
each other. Where it has none (the back of the head, inside the mouth, beyond
the scan's extent) the ``fallback_maps`` (procedural maps in the same layout,
:mod:`shading.skin_textures`) fill in. The blend weight is the coverage feathered
inward (normalised convolution over the layout's own texels, so a UV chart's
border is not an edge; then a smoothstep ramp over ``feather_texels``), and the
fallback's mean is matched to the scan's along the blend band (``albedo``), so
there is no visible edge. Finally the maps are padded ``pad_texels`` into the
gutter (nearest covered texel, :func:`shading.uv_layout.nearest_source`).

Spaces and conventions

* points: world space, cm, target and source in the **same** space (the caller
  has fitted one onto the other). Faces: (F, K) int arrays of polygons (K ≥ 3,
  fan-triangulated), or a (counts, flat indices) pair for mixed polygons. UVs:
  face-varying, a (M, 2) array plus per-face uv indices shaped like the faces;
  USD ``st`` convention (origin bottom-left, v up).
* maps: (H, W, C) float32 images, row 0 at the top (v = 1), as
  :mod:`shading.uv_layout` and OpenImageIO have them; colour maps linear Rec.709.
  Output maps are (R, R, C) in the target's UV tile (the one its faces lie in).

What the Lee Perry-Smith scan's maps follow (measured; see ``facerender`` README):
all four follow the OBJ's UVs with v up (row 0 = v 1): overlaying the UV wire
on each file puts eyes, mouth and ears on the map's; the ``NoSmoothUV``
displacement's gradients correlate with the ``SmoothUV`` normal map's x / y at
0.72 / 0.63 with n ∝ (−∂h/∂u, −∂h/∂v, 1), i.e. y along +v, with no flip; 64²
patches register at offset 0 in most places and 1–2 texels (of 1024) in about a
quarter of them, which is the SmoothUV / NoSmoothUV difference.
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from rig.backend import MITSUBA_VARIANT, dr
from rig.character import MeshTopology
from shading.uv_layout import EMPTY, UVLayout, fan_triangles, nearest_source

# Mitsuba 3.9.1's parameter names of a mesh (the renderer's copy is pipeline/scene/handle.py,
# which the shading layer may not import).
_KEY_POSITIONS, _KEY_NORMALS, _KEY_FACES, _KEY_TEXCOORDS = (
    "vertex_positions", "vertex_normals", "faces", "vertex_texcoords")

NORMAL_MAPS = ("normal",)  # source maps holding tangent-space normals
DELIGHT_MAPS = ("albedo",)  # source maps whose baked lighting is measured and removed
MATCHED_MAPS = ("albedo",)  # maps whose fallback is scaled to the scan's mean along the blend band
LUMINANCE = np.array([0.2126, 0.7152, 0.0722], np.float32)  # Rec.709 Y of the working space
_RAY_CHUNK = 1 << 21  # rays traced at once (bounds the device arrays at 4096²)
_FIT_SAMPLES = 1 << 20  # texels the de-lighting fit uses at most (a fixed stride through them)


class TransferError(ValueError):
    """Input that cannot be transferred; the message names the array (or file) and the value."""


# --------------------------------------------------------------------------
# Input checks
# --------------------------------------------------------------------------

def _polygons(faces, num_points: int, name: str) -> tuple[np.ndarray, np.ndarray]:
    """(F, K) array or (counts, flat) pair → (counts (F,), flat (sum,)) int64, checked."""
    if isinstance(faces, tuple) and len(faces) == 2:
        counts, flat = (np.asarray(a) for a in faces)
    else:
        arr = np.asarray(faces)
        if arr.ndim != 2 or arr.shape[1] < 3:
            raise TransferError(f"{name}: faces must be (F, K >= 3) or (counts, indices), got shape {arr.shape}")
        counts, flat = np.full(len(arr), arr.shape[1]), arr.ravel()
    if not (np.issubdtype(counts.dtype, np.integer) and np.issubdtype(flat.dtype, np.integer)):
        raise TransferError(f"{name}: face indices must be integers, got {flat.dtype}")
    counts, flat = counts.astype(np.int64), flat.astype(np.int64)
    if len(counts) == 0 or counts.min() < 3 or counts.sum() != len(flat):
        raise TransferError(f"{name}: {len(counts)} faces with counts {counts.min() if len(counts) else '-'}.. "
                            f"do not describe {len(flat)} indices (each face needs >= 3 corners)")
    if flat.min() < 0 or flat.max() >= num_points:
        bad = int(flat[(flat < 0) | (flat >= num_points)][0])
        raise TransferError(f"{name}: index {bad} outside 0..{num_points - 1}")
    return counts, flat


def _array(values, shape_tail: tuple, name: str) -> np.ndarray:
    """float64 array (M, *shape_tail), finite, or a TransferError naming ``name``."""
    a = np.asarray(values, np.float64)
    if a.ndim != 1 + len(shape_tail) or a.shape[1:] != shape_tail or len(a) == 0:
        raise TransferError(f"{name}: expected shape (M, {', '.join(map(str, shape_tail))}), got {a.shape}")
    if not np.isfinite(a).all():
        bad = np.argwhere(~np.isfinite(a))[0].tolist()
        raise TransferError(f"{name}: non-finite value at {bad}")
    return a


def _image(img, name: str, square: int | None = None) -> np.ndarray:
    """(H, W, C) float32, finite; (H, W) becomes (H, W, 1)."""
    a = np.asarray(img)
    if a.ndim == 2:
        a = a[..., None]
    if a.ndim != 3 or a.shape[0] < 2 or a.shape[1] < 2 or not 1 <= a.shape[2] <= 4:
        raise TransferError(f"map {name!r}: expected an (H, W, C) image with C in 1..4, got shape {a.shape}")
    if square is not None and a.shape[:2] != (square, square):
        raise TransferError(f"map {name!r}: expected ({square}, {square}, C) to match the resolution, got {a.shape}")
    if not np.issubdtype(a.dtype, np.floating):
        raise TransferError(f"map {name!r}: expected float pixels (linear), got {a.dtype}")
    a = a.astype(np.float32)
    if not np.isfinite(a).all():
        bad = np.argwhere(~np.isfinite(a))[0].tolist()
        raise TransferError(f"map {name!r}: non-finite pixel at [row, col, channel] {bad}")
    return a


class _Mesh:
    """A checked polygon mesh with face-varying UVs (module docstring for the forms)."""

    def __init__(self, points, faces, uvs, uv_faces, name: str):
        self.name = name
        self.points = _array(points, (3,), f"{name} points")
        self.uvs = _array(uvs, (2,), f"{name} uvs")
        self.counts, self.flat = _polygons(faces, len(self.points), f"{name} faces")
        uv_counts, self.uv_flat = _polygons(uv_faces, len(self.uvs), f"{name} uv faces")
        if not np.array_equal(uv_counts, self.counts):
            raise TransferError(f"{name} uv faces: their polygons do not match the faces' "
                                f"({len(uv_counts)} vs {len(self.counts)} faces)")
        self.tri_corners = fan_triangles(self.topology(), np.arange(len(self.counts)))  # (T, 3) corner ids

    def topology(self) -> MeshTopology:
        return MeshTopology(
            path=self.name, face_vertex_counts=self.counts.astype(np.int32),
            face_vertex_indices=self.flat.astype(np.int32), rest_points=self.points.astype(np.float32),
            rest_normals=None, normals_interpolation=None, st=self.uvs.astype(np.float32),
            st_indices=self.uv_flat.astype(np.int32), st_interpolation="faceVarying", subsets={},
            subset_materials={}, material=None, world_from_mesh=np.eye(4))

    def vertex_normals(self) -> np.ndarray:
        """(N, 3) float64 unit area-weighted vertex normals (right-handed winding)."""
        tri = self.flat[self.tri_corners]
        p = self.points
        fn = np.cross(p[tri[:, 1]] - p[tri[:, 0]], p[tri[:, 2]] - p[tri[:, 0]])
        n = np.zeros_like(p)
        for k in range(3):
            np.add.at(n, tri[:, k], fn)
        return n / np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-12)


# --------------------------------------------------------------------------
# Ray casting against the source (Mitsuba)
# --------------------------------------------------------------------------

def _source_scene(src: _Mesh):
    """A Mitsuba scene of the source: one vertex per triangle corner, so face-varying UVs
    interpolate exactly; smooth vertex normals (for the shading frame)."""
    import mitsuba as mi

    mi.set_variant(MITSUBA_VARIANT)
    corners = src.tri_corners.ravel()
    pts = src.points[src.flat[corners]]
    nrm = src.vertex_normals()[src.flat[corners]]
    uv = src.uvs[src.uv_flat[corners]]
    mesh = mi.Mesh("transfer_source", len(corners), len(src.tri_corners), has_vertex_normals=True,
                   has_vertex_texcoords=True)
    params = mi.traverse(mesh)
    params[_KEY_FACES] = mi.UInt32(np.arange(len(corners), dtype=np.uint32))
    params[_KEY_POSITIONS] = mi.Float(pts.astype(np.float32).ravel())
    params[_KEY_NORMALS] = mi.Float(nrm.astype(np.float32).ravel())
    params[_KEY_TEXCOORDS] = mi.Float(uv.astype(np.float32).ravel())
    params.update()
    return mi.load_dict({"type": "scene", "source": mesh})


def _cast(scene, origins: np.ndarray, directions: np.ndarray, max_distance: float) -> dict:
    """One ray per row (world space, cm), first hits within ``max_distance``: dict of numpy
    arrays ``t`` (M,) (inf: none), ``prim`` (M,) source fan triangle, ``uv`` (M, 2) source st,
    ``n`` smooth normal, ``dp_du``, ``dp_dv`` (M, 3)."""
    import mitsuba as mi

    out = {"t": [], "prim": [], "uv": [], "n": [], "dp_du": [], "dp_dv": []}
    for s in range(0, len(origins), _RAY_CHUNK):
        o, d = origins[s:s + _RAY_CHUNK].astype(np.float32), directions[s:s + _RAY_CHUNK].astype(np.float32)
        ray = mi.Ray3f(mi.Point3f(*(mi.Float(o[:, k]) for k in range(3))),
                       mi.Vector3f(*(mi.Float(d[:, k]) for k in range(3))))
        ray.maxt = mi.Float(float(max_distance))
        si = scene.ray_intersect(ray)
        fields = {"t": dr.select(si.is_valid(), si.t, dr.inf), "prim": si.prim_index, "uv": si.uv,
                  "n": si.sh_frame.n, "dp_du": si.dp_du, "dp_dv": si.dp_dv}
        dr.eval(*fields.values())  # one kernel: converting field by field would trace once per field
        for key, v in fields.items():
            a = np.array(v)
            out[key].append(a.astype(np.int64) if key == "prim" else np.ascontiguousarray(a if a.ndim == 1 else a.T, np.float32))
    return {k: np.concatenate(v) for k, v in out.items()}


def project(scene, points: np.ndarray, normals: np.ndarray, max_distance: float, max_angle_deg: float):
    """Points (M, 3) with unit normals (M, 3), world cm → the nearer hit along ±normal.

    Returns (valid (M,) bool, hit dict as :func:`_cast` plus ``p`` the hit point (M, 3) cm,
    distance (M,) cm). A hit is valid within ``max_distance`` where
    |n_source · n_target| ≥ cos(max_angle_deg)."""
    fwd = _cast(scene, points, normals, max_distance)
    back = _cast(scene, points, -normals, max_distance)
    take_back = back["t"] < fwd["t"]
    hit = {k: np.where(take_back[:, None] if fwd[k].ndim == 2 else take_back, back[k], fwd[k]) for k in fwd}
    dist = hit["t"]
    step = np.where(take_back, -1.0, 1.0) * np.where(np.isfinite(dist), dist, 0.0)
    hit["p"] = points + normals * step[:, None]
    facing = np.abs(np.einsum("ij,ij->i", hit["n"], normals)) >= np.cos(np.radians(max_angle_deg))
    return np.isfinite(dist) & (dist <= max_distance) & facing, hit, dist


def ambient_occlusion(scene, points: np.ndarray, normals: np.ndarray, distance: float, rays: int = 32,
                      seed: int = 0) -> np.ndarray:
    """(M,) float64 fraction of cosine-weighted hemisphere rays (about ``normals``) leaving
    ``points`` (world cm; nudged 1e-3 · distance out) that hit nothing within ``distance`` cm."""
    rng = np.random.default_rng(seed)
    n = normals / np.maximum(np.linalg.norm(normals, axis=1, keepdims=True), 1e-12)
    a = np.where(np.abs(n[:, :1]) < 0.9, np.array([[1.0, 0, 0]]), np.array([[0, 1.0, 0]]))
    t = np.cross(n, a)
    t /= np.linalg.norm(t, axis=1, keepdims=True)
    b = np.cross(n, t)
    M = len(points)
    u1, u2 = rng.random((rays, M, 1)), rng.random((rays, M, 1))
    r, phi = np.sqrt(u1), 2 * np.pi * u2
    d = t * (r * np.cos(phi)) + b * (r * np.sin(phi)) + n * np.sqrt(1 - u1)  # (rays, M, 3)
    o = np.broadcast_to(points + n * (1e-3 * distance), d.shape)
    hit = _cast(scene, o.reshape(-1, 3), d.reshape(-1, 3), distance)["t"].reshape(rays, M)
    return (~np.isfinite(hit)).mean(axis=0)


def _occlusion_at(src: _Mesh, scene, hit: dict, valid: np.ndarray, distance: float) -> np.ndarray:
    """(V,) ambient occlusion of the source at the valid hits: computed once per source
    vertex (:func:`ambient_occlusion`, about its outward normal) and interpolated with the
    hit's barycentrics in its triangle."""
    n = src.vertex_normals()
    outward = np.sign(np.einsum("ij,ij->", n, src.points - src.points.mean(axis=0))) or 1.0
    ao_v = ambient_occlusion(scene, src.points, n * outward, distance)
    tri = src.flat[src.tri_corners[hit["prim"][valid]]]  # (V, 3) source points
    a, b, c = (src.points[tri[:, k]] for k in range(3))
    p = hit["p"][valid]
    e1, e2, ep = b - a, c - a, p - a
    d11, d12, d22 = (np.einsum("ij,ij->i", x, y) for x, y in ((e1, e1), (e1, e2), (e2, e2)))
    dp1, dp2 = np.einsum("ij,ij->i", ep, e1), np.einsum("ij,ij->i", ep, e2)
    det = np.maximum(d11 * d22 - d12 * d12, 1e-20)
    w1 = np.clip((d22 * dp1 - d12 * dp2) / det, 0, 1)
    w2 = np.clip((d11 * dp2 - d12 * dp1) / det, 0, 1 - w1)
    return ao_v[tri[:, 0]] * (1 - w1 - w2) + ao_v[tri[:, 1]] * w1 + ao_v[tri[:, 2]] * w2


# --------------------------------------------------------------------------
# Image kernels
# --------------------------------------------------------------------------

def sample_bilinear(image: np.ndarray, uv: np.ndarray) -> np.ndarray:
    """(H, W, C) image (row 0 at v = 1) at USD st ``uv`` (M, 2) in [0, 1]² → (M, C) float32,
    bilinear between texel centres, edges clamped."""
    H, W = image.shape[:2]
    x = np.clip(uv[:, 0] * W - 0.5, 0, W - 1)
    y = np.clip((1.0 - uv[:, 1]) * H - 0.5, 0, H - 1)
    x0, y0 = np.minimum(x.astype(np.int64), W - 2), np.minimum(y.astype(np.int64), H - 2)
    fx, fy = (x - x0).astype(np.float32)[:, None], (y - y0).astype(np.float32)[:, None]
    top = image[y0, x0] * (1 - fx) + image[y0, x0 + 1] * fx
    bot = image[y0 + 1, x0] * (1 - fx) + image[y0 + 1, x0 + 1] * fx
    return (top * (1 - fy) + bot * fy).astype(np.float32)


def box_blur(img: np.ndarray, radius: int, passes: int = 3) -> np.ndarray:
    """(R0, R1) float64 blur by ``passes`` box filters of width 2·radius + 1 (≈ a Gaussian of
    σ ≈ radius · sqrt(passes / 3)); zero outside. Cost independent of the radius (running sums)."""
    out = np.asarray(img, np.float64)
    r = int(radius)
    if r <= 0:
        return out.copy()
    for _ in range(passes):
        for axis in (0, 1):
            pad = [(0, 0), (0, 0)]
            pad[axis] = (r + 1, r)
            c = np.cumsum(np.pad(out, pad), axis=axis)
            n = out.shape[axis]
            hi = np.take(c, np.arange(2 * r + 1, 2 * r + 1 + n), axis=axis)
            lo = np.take(c, np.arange(0, n), axis=axis)
            out = (hi - lo) / (2 * r + 1)
    return out


def feather(valid: np.ndarray, inside: np.ndarray, feather_texels: int) -> np.ndarray:
    """(R, R) float32 blend weight in [0, 1]: 0 where the scan has no data, rising smoothly to 1
    about ``feather_texels`` inside the covered region.

    Normalised convolution over ``inside`` (the layout's texels): the fraction of valid
    texels near each texel, ignoring the gutter, so a chart border is not a coverage edge;
    then ``smoothstep(2 f − 1)`` (f ≤ ½ — at or outside the edge — gives 0)."""
    r = max(1, int(round(feather_texels / 2)))  # three box passes of radius r: full ramp ≈ 2r texels
    num = box_blur(valid & inside, r)
    den = box_blur(inside, r)
    f = np.where(den > 1e-9, num / np.maximum(den, 1e-9), 0.0)
    x = np.clip(2.0 * f - 1.0, 0.0, 1.0)
    return np.where(inside & valid, x * x * (3 - 2 * x), 0.0).astype(np.float32)


# --------------------------------------------------------------------------
# Tangent frames and normal maps
# --------------------------------------------------------------------------

def _orthonormal_frame(n: np.ndarray, du: np.ndarray, dv: np.ndarray):
    """Unit (T, B, N) per row: N = n, T = du ⟂ N, B = dv ⟂ N, T (keeps dv's sense: y along +v)."""
    n = n / np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-12)
    t = du - n * np.einsum("ij,ij->i", du, n)[:, None]
    t /= np.maximum(np.linalg.norm(t, axis=1, keepdims=True), 1e-12)
    b = dv - n * np.einsum("ij,ij->i", dv, n)[:, None] - t * np.einsum("ij,ij->i", dv, t)[:, None]
    b /= np.maximum(np.linalg.norm(b, axis=1, keepdims=True), 1e-12)
    return t, b, n


def _rotate_onto(v: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Rows of ``v`` turned by the smallest rotation taking unit ``a`` onto unit ``b`` (Rodrigues)."""
    axis = np.cross(a, b)
    c = np.einsum("ij,ij->i", a, b)[:, None]
    k = 1.0 / np.maximum(1.0 + c, 1e-6)
    return v * c + np.cross(axis, v) + axis * (np.einsum("ij,ij->i", axis, v)[:, None] * k)


def retarget_normals(detail: np.ndarray, source_frame, target_frame) -> np.ndarray:
    """Tangent-space normals (M, 3) in the source frame (T, B, N) → (M, 3) unit normals in the
    target frame: to world, turned from the source's N onto the target's, back to tangent space."""
    ts, bs, ns = source_frame
    tt, bt, nt = target_frame
    w = ts * detail[:, :1] + bs * detail[:, 1:2] + ns * detail[:, 2:3]
    w = _rotate_onto(w, ns, nt)
    out = np.stack([np.einsum("ij,ij->i", w, tt), np.einsum("ij,ij->i", w, bt), np.einsum("ij,ij->i", w, nt)], 1)
    return out / np.maximum(np.linalg.norm(out, axis=1, keepdims=True), 1e-12)


def _triangle_tangents(tgt: _Mesh, tile: tuple[int, int]):
    """Per fan triangle of the target: (dP/du, dP/dv) (T, 3) each, cm per UV unit."""
    c = tgt.tri_corners
    p = tgt.points[tgt.flat[c]]
    uv = tgt.uvs[tgt.uv_flat[c]] - np.asarray(tile, np.float64)
    e1, e2 = p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]
    d1, d2 = uv[:, 1] - uv[:, 0], uv[:, 2] - uv[:, 0]
    det = d1[:, 0] * d2[:, 1] - d2[:, 0] * d1[:, 1]
    inv = np.where(np.abs(det) > 1e-14, 1.0 / np.where(det == 0, 1, det), 0.0)[:, None]
    return (e1 * d2[:, 1:2] - e2 * d1[:, 1:2]) * inv, (e2 * d1[:, 0:1] - e1 * d2[:, 0:1]) * inv


def _texel_triangles(layout: UVLayout, tgt: _Mesh, texels: np.ndarray) -> np.ndarray:
    """Fan-triangle index of each covered texel: the layout stores a triangle's corner
    points in fan order, which identifies it (a triangle repeated with other UVs: the first)."""
    n = np.int64(len(tgt.points))
    tri_pts = tgt.flat[tgt.tri_corners]
    keys = (tri_pts[:, 0] * n + tri_pts[:, 1]) * n + tri_pts[:, 2]
    order = np.argsort(keys, kind="stable")
    p = layout.points_np[texels].astype(np.int64)
    want = (p[:, 0] * n + p[:, 1]) * n + p[:, 2]
    pos = np.clip(np.searchsorted(keys[order], want), 0, len(keys) - 1)
    return order[pos]


# --------------------------------------------------------------------------
# De-lighting
# --------------------------------------------------------------------------

def _shading_design(normals: np.ndarray, ao: np.ndarray) -> np.ndarray:
    """Columns 1, n − mean n, ao − mean ao: centred, so ``a`` is the mean luminance and a
    constant normal (no directional information) gives b = 0, not a share of ``a``."""
    return np.column_stack([np.ones(len(normals)), normals - normals.mean(axis=0), ao - ao.mean()])


def measure_shading(luminance: np.ndarray, normals: np.ndarray, ao: np.ndarray, iterations: int = 4) -> dict:
    """Fit ``Y ≈ a + b · n + c · ao`` (robust: texels beyond 2 σ of the residual are dropped
    and the fit repeated). luminance (M,), normals (M, 3) unit world space, ao (M,) in [0, 1].

    Returns dict: ``coef`` (5,) [a, bx, by, bz, c]; ``directional`` |b| / mean Y (how much the
    luminance swings with the normal's direction: 0 for no directional light);
    ``light_direction`` b / |b|; ``occlusion`` c · std(ao) / mean Y; ``r2`` of the fit
    (the share of luminance variance the lighting model explains); ``used`` texels."""
    A = _shading_design(normals, ao)
    keep = np.ones(len(luminance), bool)
    for _ in range(iterations):
        Ak = A[keep]  # normal equations: 5 × 5, millions of texels
        coef = np.linalg.lstsq(Ak.T @ Ak, Ak.T @ luminance[keep], rcond=None)[0]
        res = luminance - A @ coef
        keep = np.abs(res) <= 2.0 * res[keep].std()
    pred = A @ coef
    y = luminance[keep]
    ss = float(((y - y.mean()) ** 2).sum())
    mean = float(y.mean())
    b = coef[1:4]
    return {"coef": coef, "directional": float(np.linalg.norm(b) / mean),
            "light_direction": (b / max(np.linalg.norm(b), 1e-12)).tolist(),
            "occlusion": float(coef[4] * ao[keep].std() / mean),
            "r2": float(1.0 - ((y - pred[keep]) ** 2).sum() / max(ss, 1e-12)), "used": int(keep.sum())}


def _halves(luminance: np.ndarray, points: np.ndarray, normals: np.ndarray) -> dict:
    """Low-frequency luminance ratios: left/right of the median x, up/down-facing normals."""
    x = points[:, 0] > np.median(points[:, 0])
    up, down = normals[:, 1] > 0.3, normals[:, 1] < -0.3
    ratio = (lambda a, b: float(luminance[a].mean() / max(luminance[b].mean(), 1e-12))
             if a.any() and b.any() else float("nan"))
    return {"left_right": ratio(x, ~x), "up_down": ratio(up, down)}


def delight(albedo: np.ndarray, normals: np.ndarray, ao: np.ndarray, points: np.ndarray,
            clip=(0.5, 2.0)) -> tuple[np.ndarray, dict]:
    """Texel albedo (M, 3) linear → (M, 3) with the fitted low-frequency shading divided out.

    normals (M, 3) unit, points (M, 3) world cm (for the left/right figure), ao (M,).
    The shading ``a + b · n + c · ao`` is normalised to mean 1 over the texels and clipped
    to ``clip`` (a bad fit cannot blow the albedo up). Returns (albedo, report) with
    ``before`` / ``after`` (:func:`measure_shading` plus :func:`_halves`)."""
    normals, ao = np.asarray(normals, np.float64), np.asarray(ao, np.float64)
    sub = slice(None, None, max(1, len(albedo) // _FIT_SAMPLES))  # a fixed stride: the fit needs no more
    lum = albedo.astype(np.float64) @ LUMINANCE.astype(np.float64)
    before = measure_shading(lum[sub], normals[sub], ao[sub])
    before.update(_halves(lum[sub], points[sub], normals[sub]))
    # the fit's centring is the sample's; the design is rebuilt with its means for every texel
    centred = np.column_stack([np.ones(len(normals)), normals - normals[sub].mean(axis=0), ao - ao[sub].mean()])
    shade = centred @ before["coef"]
    shade = np.clip(shade / max(float(shade.mean()), 1e-12), *clip)
    out = (albedo / shade[:, None].astype(np.float32)).astype(np.float32)
    lum2 = out.astype(np.float64) @ LUMINANCE.astype(np.float64)
    after = measure_shading(lum2[sub], normals[sub], ao[sub])
    after.update(_halves(lum2[sub], points[sub], normals[sub]))
    return out, {"before": {k: v for k, v in before.items() if k != "coef"},
                 "after": {k: v for k, v in after.items() if k != "coef"}}


# --------------------------------------------------------------------------
# The transfer
# --------------------------------------------------------------------------

def _target_tile(tgt: _Mesh) -> tuple[int, int]:
    """The UV tile most of the target's triangles lie in (their lowest corner's)."""
    uv = tgt.uvs[tgt.uv_flat[tgt.tri_corners]].min(axis=1)
    tiles, n = np.unique(np.floor(uv + 1e-7).astype(np.int64), axis=0, return_counts=True)
    t = tiles[np.argmax(n)]
    return int(t[0]), int(t[1])


def _texel_samples(tgt: _Mesh, layout: UVLayout):
    """(texels (M,) flat indices of covered texels, points (M, 3) cm, unit normals (M, 3)), float32."""
    texels = np.flatnonzero(layout.covered_np.ravel())
    pts = layout.interpolate_np(tgt.points).reshape(-1, 3)[texels]  # float32: 4096² texels fit in memory
    nrm = layout.interpolate_np(tgt.vertex_normals()).reshape(-1, 3)[texels]
    nrm /= np.maximum(np.linalg.norm(nrm, axis=1, keepdims=True), 1e-12)
    return texels, pts, nrm


def _sample_maps(source_maps: dict, hit: dict, valid: np.ndarray, frames) -> dict:
    """Each source map at the valid hits: name → (V, C) float32 (normals retargeted)."""
    uv = hit["uv"][valid]
    out = {}
    for name, img in source_maps.items():
        v = sample_bilinear(img, uv)
        if name in NORMAL_MAPS:
            if v.shape[1] != 3:
                raise TransferError(f"map {name!r}: a normal map needs 3 channels, got {v.shape[1]}")
            src = _orthonormal_frame(hit["n"][valid], hit["dp_du"][valid], hit["dp_dv"][valid])
            v = retarget_normals(v, src, frames).astype(np.float32)
        out[name] = v
    return out


def _compose(name: str, scan: np.ndarray, weight: np.ndarray, fallback, pad_src: np.ndarray) -> np.ndarray:
    """One output map: the scan's texels ``scan`` (R, R, C, holes already bridged) blended over
    the fallback by ``weight`` (R, R), then padded into the gutter from ``pad_src``
    (:func:`shading.uv_layout.nearest_source` of the layout's texels)."""
    R, C = scan.shape[0], scan.shape[2]
    w = weight[..., None]
    if fallback is None:
        out = np.where(w > 0, scan, 0.0).astype(np.float32)
        if name in NORMAL_MAPS:
            out[w[..., 0] <= 0] = (0.0, 0.0, 1.0)
    else:
        fb = fallback.astype(np.float32)
        if name in MATCHED_MAPS:  # the fallback's mean brought to the scan's along the blend band
            band = (weight > 0.02) & (weight < 0.98)
            if band.sum() > 16:
                gain = scan[band].mean(axis=0) / np.maximum(fb[band].mean(axis=0), 1e-6)
                fb = fb * gain.astype(np.float32)
        out = (w * scan + (1 - w) * fb).astype(np.float32)
        if name in NORMAL_MAPS:
            out /= np.maximum(np.linalg.norm(out, axis=2, keepdims=True), 1e-12)
    flat = out.reshape(-1, C)
    ok = pad_src >= 0
    padded = flat.copy()
    padded[ok] = flat[pad_src[ok]]
    return padded.reshape(R, R, C)


def _scan_images(values: dict, texels: np.ndarray, R: int, bridge_texels: int) -> dict:
    """Valid texels' values → (R, R, C) images; small holes (within ``bridge_texels`` of data,
    where the feathered weight can still be > 0) take the nearest valid texel's value."""
    has = np.zeros(R * R, bool)
    has[texels] = True
    src = nearest_source(has.reshape(R, R), bridge_texels).ravel()
    ok = src >= 0
    out = {}
    for name, v in values.items():
        img = np.zeros((R * R, v.shape[1]), np.float32)
        img[texels] = v
        img[ok] = img[src[ok]]
        img[~ok] = 0.0
        out[name] = img.reshape(R, R, v.shape[1])
    return out


def transfer_maps(target_points, target_faces, target_uvs, target_uv_faces,
                  source_points, source_faces, source_uvs, source_uv_faces,
                  source_maps: dict, resolution: int, fallback_maps: dict | None = None, *,
                  max_distance: float = 1.0, max_angle_deg: float = 60.0, feather_texels: int | None = None,
                  pad_texels: int = 4, ao_distance: float = 4.0, report: dict | None = None):
    """The source (scan) maps in the target's UV layout (module docstring).

    target_*: the fitted head (world cm, its topology and face-varying UVs); source_*: the
    scan in the same space. source_maps: name → (H, W, C) float32 linear image (row 0 at
    v = 1); ``normal`` maps unit tangent-space vectors in [-1, 1]; ``albedo`` is de-lit.
    resolution: R. fallback_maps: name → (R, R, C) in the target layout (None: no fill).
    max_distance: cm along ±normal; max_angle_deg: the largest angle between the surfaces;
    feather_texels: blend ramp width (default R / 64); pad_texels: gutter padding;
    ao_distance: cm, the occlusion rays' reach; report: a dict to fill with figures
    (coverage, timings, de-lighting before / after).

    Returns (maps: name → (R, R, C) float32, coverage: (R, R) float32, 1 at texels where the
    scan gave data, else 0). Raises :class:`TransferError` naming the bad array or map."""
    t0 = time.perf_counter()
    R = int(resolution)
    if R < 2:
        raise TransferError(f"resolution must be >= 2, got {resolution}")
    if not (max_distance > 0 and 0 < max_angle_deg <= 90):
        raise TransferError(f"max_distance must be > 0 cm and max_angle_deg in (0, 90], got "
                            f"{max_distance}, {max_angle_deg}")
    if not source_maps:
        raise TransferError("source_maps is empty: nothing to transfer")
    maps_in = {k: _image(v, k) for k, v in source_maps.items()}
    fallback = {k: _image(v, f"fallback {k}", square=R) for k, v in (fallback_maps or {}).items()}
    for k, v in fallback.items():
        if k in maps_in and v.shape[2] != maps_in[k].shape[2]:
            raise TransferError(f"fallback {k!r}: {v.shape[2]} channels, the source map has {maps_in[k].shape[2]}")
    feather_texels = max(2, R // 64) if feather_texels is None else int(feather_texels)
    tgt = _Mesh(target_points, target_faces, target_uvs, target_uv_faces, "target")
    src = _Mesh(source_points, source_faces, source_uvs, source_uv_faces, "source")

    tile = _target_tile(tgt)
    layout = UVLayout.build(tgt.topology(), R, tile=tile, pad_texels=0)
    texels, pts, nrm = _texel_samples(tgt, layout)
    t1 = time.perf_counter()
    scene = _source_scene(src)
    valid, hit, dist = project(scene, pts, nrm, max_distance, max_angle_deg)
    t2 = time.perf_counter()

    du, dv = _triangle_tangents(tgt, tile)
    tri = _texel_triangles(layout, tgt, texels[valid])
    frames = _orthonormal_frame(nrm[valid], du[tri], dv[tri])
    values = _sample_maps(maps_in, hit, valid, frames)
    info = {"resolution": R, "tile": tile, "texels": int(len(texels)), "covered": int(valid.sum()),
            "distance_cm": {"median": float(np.median(dist[valid])) if valid.any() else float("nan"),
                            "p95": float(np.percentile(dist[valid], 95)) if valid.any() else float("nan")}}
    for name in DELIGHT_MAPS:
        if name in values and values[name].shape[1] == 3 and valid.sum() > 64:
            ns = hit["n"][valid]
            ns = ns * np.sign(np.einsum("ij,ij->i", ns, nrm[valid]))[:, None]  # outward, like the target's
            ao = _occlusion_at(src, scene, hit, valid, ao_distance)
            values[name], info[f"delight_{name}"] = delight(values[name], ns, ao, hit["p"][valid])
    t3 = time.perf_counter()

    valid_img = np.zeros(R * R, bool)
    valid_img[texels[valid]] = True
    valid_img = valid_img.reshape(R, R)
    weight = feather(valid_img, layout.covered_np, feather_texels)
    scan = _scan_images(values, texels[valid], R, feather_texels)
    pad_src = nearest_source(layout.covered_np, pad_texels).ravel()
    out = {name: _compose(name, scan[name], weight, fallback.get(name), pad_src) for name in values}
    t4 = time.perf_counter()
    info["seconds"] = {"layout": t1 - t0, "rays": t2 - t1, "sample_delight": t3 - t2, "blend_pad": t4 - t3,
                       "total": t4 - t0}
    if report is not None:
        report.update(info)
    return out, valid_img.astype(np.float32)


# --------------------------------------------------------------------------
# Reading source maps
# --------------------------------------------------------------------------

def read_map(path, kind: str = "colour") -> np.ndarray:
    """A scan's map file → (H, W, C) float32: ``colour`` sRGB-decoded to linear RGB;
    ``normal`` 8-bit ``0.5 n + 0.5`` decoded to unit vectors; ``raw`` as stored (grey: 1
    channel). Raises :class:`TransferError` naming the file when it is missing or does not decode."""
    import OpenImageIO as oiio

    from shading.colour import srgb_to_linear

    path = Path(path)
    if kind not in ("colour", "normal", "raw"):
        raise TransferError(f"{path}: unknown map kind {kind!r} (colour, normal, raw)")
    if not path.is_file():
        raise TransferError(f"{path}: the texture does not exist")
    inp = oiio.ImageInput.open(str(path))
    if inp is None:
        raise TransferError(f"{path}: the texture does not decode: {oiio.geterror()}")
    try:
        spec = inp.spec()
        pixels = inp.read_image(0, 0, 0, spec.nchannels, "float")
        if pixels is None:
            raise TransferError(f"{path}: the texture does not decode: {inp.geterror()}")
    finally:
        inp.close()
    img = np.asarray(pixels, np.float32).reshape(spec.height, spec.width, spec.nchannels)
    if kind == "raw":
        return np.ascontiguousarray(img[..., :1] if spec.nchannels in (1, 2) else img[..., :3])
    rgb = np.repeat(img[..., :1], 3, axis=2) if spec.nchannels < 3 else img[..., :3]
    if kind == "colour":
        return srgb_to_linear(np.clip(rgb, 0, 1)).astype(np.float32)
    n = 2.0 * rgb - 1.0
    return (n / np.maximum(np.linalg.norm(n, axis=2, keepdims=True), 1e-8)).astype(np.float32)


__all__ = ["TransferError", "transfer_maps", "read_map", "project", "ambient_occlusion", "sample_bilinear",
           "feather", "box_blur", "retarget_normals", "measure_shading", "delight", "NORMAL_MAPS",
           "DELIGHT_MAPS", "MATCHED_MAPS"]
