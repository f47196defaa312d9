"""A mesh's UV layout rasterised once into a texel → (triangle corners, barycentrics) table.

Per frame, :func:`shading.maps.bake_mask` turns per-vertex values (blush,
wrinkle) into a UV-space mask by gathering the three corner values of each
texel's triangle and interpolating them with the stored barycentrics. This
module builds that table once per (mesh, faces, tile, resolution).

UV convention (say it once)

* USD ``primvars:st``: origin at the **bottom-left** of a tile, ``u`` to the
  right, ``v`` up. ICT's ``u`` runs 0..7, one unit tile per part (UDIM-like:
  tile ``(tu, tv)`` covers ``u ∈ [tu, tu+1)``, ``v ∈ [tv, tv+1)``). On the ICT
  head the face skin (``M_Face``) is tile ``(0, 0)`` — which the eyes' subsets
  (sclera, iris, occlusion, blend) overlap, so bake ``faces="M_Face"``, not
  every face of the tile.
* Maps are images, **row 0 at the top** (as OpenImageIO / OpenEXR write
  and read files): texel ``(row, col)`` of an ``R × R`` map has its centre at
  ``u = tu + (col + 0.5) / R``, ``v = tv + 1 - (row + 0.5) / R``. Flat texel
  index ``t = row * R + col``.
* Mitsuba's ``bitmap`` texture looks rows up by its texcoord ``v`` directly
  (row 0 at ``v = 0``; checked on mitsuba 3.9.1, and its OBJ/PLY loaders
  store ``1 − v`` for that reason). A Mitsuba mesh using these maps therefore
  gets texcoords :func:`mitsuba_texcoords` ``= (u − tu, 1 − (v − tv))``.

What a texel holds

* Covered texels (centre inside a fan-triangulated UV triangle of the chosen
  faces, edges inclusive): the triangle's three corner **point** indices
  (into ``rest_points``, i.e. the per-vertex attribute arrays) and the centre's
  barycentrics. Where triangles overlap, the lowest face / fan index wins.
* Padded texels (not covered, within ``pad_texels`` — Euclidean, in texels —
  of a covered texel): a copy of the nearest covered texel's entry, so a mask
  is held constant outward across chart borders and bilinear / mip lookups
  near a UV seam never blend in the empty background ("no dark seams").
  Nearness is exact (distance between texel centres; ties broken by a fixed
  offset order, so builds are deterministic).
* Empty texels: index :data:`EMPTY` and weights 0; masks are 0 there.

Storage: per texel ``i0, i1, i2`` (UInt32) and ``w1, w2`` (Float), the
barycentrics of corners 1 and 2; values are interpolated as ``v0 + w1 (v1 −
v0) + w2 (v2 − v0)``, which is exact for constant values and at a corner (no
``w0 = 1 − w1 − w2`` rounding: a constant-1 attribute bakes to exactly 1), the
same formula in the drjit and NumPy kernels. Row-major, one flat array
each: contiguous loads for the per-frame kernel, whose gathers of vertex
values then hit neighbouring indices.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from rig.backend import Float, UInt32
from rig.character import MeshTopology

EMPTY = np.uint32(0xFFFFFFFF)  # i0 of a texel no triangle covers or pads
_CANDIDATES_PER_CHUNK = 1 << 22  # texel candidates tested at once (caps float64 temporaries at ~200 MB)


def face_corner_uvs(mesh: MeshTopology) -> np.ndarray:
    """UV of every face-vertex: (sum(counts), 2) float64, USD ``st`` (origin bottom-left).

    Handles faceVarying (indexed or not) and vertex/varying ``st``."""
    if mesh.st is None:
        raise ValueError(f"{mesh.path}: the mesh has no primvars:st; a UV layout needs UVs")
    st = np.asarray(mesh.st, dtype=np.float64)
    fvi = np.asarray(mesh.face_vertex_indices, dtype=np.int64)
    interp = mesh.st_interpolation or "vertex"
    if interp == "faceVarying":
        k = np.arange(len(fvi)) if mesh.st_indices is None else np.asarray(mesh.st_indices, np.int64)
        if len(k) != len(fvi):
            raise ValueError(f"{mesh.path}: faceVarying st has {len(k)} entries for {len(fvi)} face-vertices")
        return st[k]
    if interp in ("vertex", "varying"):
        per_point = st if mesh.st_indices is None else st[np.asarray(mesh.st_indices, np.int64)]
        return per_point[fvi]
    raise ValueError(f"{mesh.path}: st interpolation {interp!r} is not supported (faceVarying, vertex, varying)")


def mitsuba_texcoords(st: np.ndarray, tile: tuple[int, int] = (0, 0)) -> np.ndarray:
    """USD st (…, 2) in ``tile`` → (…, 2) float32 Mitsuba mesh texcoords for maps in this
    module's image order: ``(u − tu, 1 − (v − tv))``."""
    st = np.asarray(st, np.float64)
    out = np.empty(st.shape, np.float32)
    out[..., 0] = st[..., 0] - tile[0]
    out[..., 1] = 1.0 - (st[..., 1] - tile[1])
    return out


def fan_triangles(mesh: MeshTopology, faces: np.ndarray) -> np.ndarray:
    """Fan triangulation of ``faces``: (T, 3) int64 **face-vertex** indices (k, into
    ``face_vertex_indices`` / faceVarying UVs), corners (0, j, j+1) of each face,
    faces in the given order."""
    counts = np.asarray(mesh.face_vertex_counts, dtype=np.int64)
    starts = np.concatenate([[0], np.cumsum(counts)[:-1]])
    faces = np.asarray(faces, dtype=np.int64)
    n = counts[faces]
    ntri = np.maximum(n - 2, 0)
    face_of = np.repeat(np.arange(len(faces)), ntri)
    first = np.concatenate([[0], np.cumsum(ntri)[:-1]])
    j = np.arange(int(ntri.sum())) - np.repeat(first, ntri) + 1  # 1 .. n-2
    s = starts[faces][face_of]
    return np.stack([s, s + j, s + j + 1], axis=1)


def _select_faces(mesh: MeshTopology, faces) -> np.ndarray:
    if faces is None:
        return np.arange(mesh.num_faces)
    if isinstance(faces, str):
        if faces not in mesh.subsets:
            raise KeyError(f"{mesh.path}: no GeomSubset {faces!r}; subsets are {sorted(mesh.subsets)}")
        return np.asarray(mesh.subsets[faces], dtype=np.int64)
    faces = np.asarray(faces, dtype=np.int64)
    if faces.size and (faces.min() < 0 or faces.max() >= mesh.num_faces):
        raise IndexError(f"{mesh.path}: face indices outside 0..{mesh.num_faces - 1}")
    return faces


def _rasterise(tri_xy: np.ndarray, resolution: int):
    """Texel centres inside each triangle. tri_xy: (T, 3, 2) float64 in texel space
    (x = column, y = row; texel centres at integers). Returns (texel, tri, bary)
    with texel (C,) int64 flat indices, tri (C,) int64, bary (C, 3) float64; a texel
    may appear several times (shared edges, overlaps)."""
    R = resolution
    lo = np.ceil(tri_xy.min(axis=1) - 1e-9).astype(np.int64)
    hi = np.floor(tri_xy.max(axis=1) + 1e-9).astype(np.int64)
    lo = np.clip(lo, 0, R - 1)
    hi = np.clip(hi, -1, R - 1)
    w = np.maximum(hi[:, 0] - lo[:, 0] + 1, 0)
    h = np.maximum(hi[:, 1] - lo[:, 1] + 1, 0)
    a, b, c = tri_xy[:, 0], tri_xy[:, 1], tri_xy[:, 2]
    area = (b[:, 0] - a[:, 0]) * (c[:, 1] - a[:, 1]) - (b[:, 1] - a[:, 1]) * (c[:, 0] - a[:, 0])
    ok = (np.abs(area) > 1e-14) & (w > 0) & (h > 0)  # degenerate UV triangles cover nothing
    count = np.where(ok, w * h, 0)
    out_t, out_tri, out_b = [], [], []
    bounds = np.concatenate([[0], np.cumsum(count)])
    start = 0
    T = len(tri_xy)
    while start < T:
        # as many triangles as fit in one chunk of candidates (at least one)
        stop = int(np.searchsorted(bounds, bounds[start] + _CANDIDATES_PER_CHUNK, side="right")) - 1
        stop = min(max(stop, start + 1), T)
        cnt = count[start:stop]
        tri = np.repeat(np.arange(start, stop), cnt)
        local = np.arange(int(cnt.sum())) - np.repeat(np.cumsum(cnt) - cnt, cnt)
        x = lo[tri, 0] + local % w[tri]
        y = lo[tri, 1] + local // w[tri]
        px, py = x.astype(np.float64), y.astype(np.float64)
        ax, ay = a[tri, 0], a[tri, 1]
        bx, by = b[tri, 0], b[tri, 1]
        cx, cy = c[tri, 0], c[tri, 1]
        inv = 1.0 / area[tri]
        w1 = ((px - ax) * (cy - ay) - (py - ay) * (cx - ax)) * inv
        w2 = ((bx - ax) * (py - ay) - (by - ay) * (px - ax)) * inv
        w0 = 1.0 - w1 - w2
        eps = -1e-9
        inside = (w0 >= eps) & (w1 >= eps) & (w2 >= eps)
        bary = np.stack([w0[inside], w1[inside], w2[inside]], axis=1)
        bary = np.clip(bary, 0.0, None)
        bary /= bary.sum(axis=1, keepdims=True)
        out_t.append(y[inside] * R + x[inside])
        out_tri.append(tri[inside])
        out_b.append(bary)
        start = stop
    if not out_t:
        return np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros((0, 3))
    return np.concatenate(out_t), np.concatenate(out_tri), np.concatenate(out_b)


def nearest_source(covered: np.ndarray, pad_texels: int) -> np.ndarray:
    """For an (R0, R1) bool coverage image: (R0, R1) int64 flat index of the nearest
    covered texel within ``pad_texels`` (Euclidean distance between texel centres)
    for every texel; the texel itself where covered, -1 where none is near enough.

    Exact: the uncovered texels near coverage (a square dilation) try the
    offsets of the disc in order of distance (ties: row, then column offset)
    and keep the first covered one."""
    R0, R1 = covered.shape
    rows, cols = np.indices((R0, R1))
    src = np.where(covered, rows * R1 + cols, -1).astype(np.int64)
    p = int(pad_texels)
    if p <= 0 or not covered.any():
        return src
    near = covered.copy()  # square dilation by p, separably
    for axis in (0, 1):
        grown = near.copy()
        for k in range(1, p + 1):
            sl_a = [slice(None)] * 2
            sl_b = [slice(None)] * 2
            sl_a[axis], sl_b[axis] = slice(k, None), slice(None, -k)
            grown[tuple(sl_a)] |= near[tuple(sl_b)]
            grown[tuple(sl_b)] |= near[tuple(sl_a)]
        near = grown
    r, c = np.nonzero(near & ~covered)
    best = np.full(len(r), -1, np.int64)
    offsets = sorted((dr_ * dr_ + dc * dc, dr_, dc) for dr_ in range(-p, p + 1) for dc in range(-p, p + 1)
                     if 0 < dr_ * dr_ + dc * dc <= p * p)
    for _, dr_, dc in offsets:
        todo = best < 0
        if not todo.any():
            break
        rr, cc = r + dr_, c + dc
        inside = todo & (rr >= 0) & (rr < R0) & (cc >= 0) & (cc < R1)
        hit = np.zeros(len(r), bool)
        hit[inside] = covered[rr[inside], cc[inside]]
        best[hit] = rr[hit] * R1 + cc[hit]
    src[r, c] = best
    return src


@dataclass(frozen=True, eq=False)
class UVLayout:
    """The texel table of one mesh's faces in one UV tile; built by :meth:`build`.

    resolution: R (maps are R × R, row 0 at the top). tile: (tu, tv).
    num_points: N, the length of the per-vertex arrays it indexes.
    points_np: (R*R, 3) uint32 corner point indices (EMPTY in i0 for empty texels).
    weights_np: (R*R, 2) float32 barycentrics w1, w2 of corners 1 and 2.
    covered_np / padded_np: (R, R) bool, texel centre inside a triangle / filled by padding.
    i0, i1, i2: UInt32 (R*R,); w1, w2: Float (R*R,) — the same, on the drjit device.
    faces: the face indices rasterised; pad_texels: the padding radius;
    overlapped: texels more than one triangle claimed (centres on shared edges
    included; the first is kept).
    """

    resolution: int
    tile: tuple[int, int]
    num_points: int
    pad_texels: int
    faces: np.ndarray
    points_np: np.ndarray
    weights_np: np.ndarray
    covered_np: np.ndarray
    padded_np: np.ndarray
    overlapped: int
    source: str = ""
    _device: dict = field(default_factory=dict, repr=False)

    @classmethod
    def build(cls, mesh: MeshTopology, resolution: int, faces=None, tile: tuple[int, int] | None = None,
              pad_texels: int = 4) -> "UVLayout":
        """Rasterise ``faces`` (None: all; a GeomSubset name such as ``"M_Face"``; or
        face indices) of ``mesh`` into an R × R table for UV tile ``tile`` (None:
        the tile of the faces' UVs, which must all lie in one tile).

        Faces are fan-triangulated (corners 0, j, j+1); a triangle belongs to
        the tile of its lowest corner (others are skipped when ``tile`` is
        given: another part's tile) and is clipped at the tile's border. Vectorised numpy: bounding-box texel
        candidates per triangle, barycentric inside test, in chunks.
        """
        R = int(resolution)
        if R < 1:
            raise ValueError(f"resolution must be >= 1, got {resolution}")
        if pad_texels < 0:
            raise ValueError(f"pad_texels must be >= 0, got {pad_texels}")
        face_ids = _select_faces(mesh, faces)
        tris = fan_triangles(mesh, face_ids)
        uv = face_corner_uvs(mesh)[tris]  # (T, 3, 2)
        tile_of = np.floor(uv.reshape(-1, 3, 2).min(axis=1) + 1e-7).astype(np.int64)  # per triangle
        if tile is None:
            tiles = np.unique(tile_of, axis=0)
            if len(tiles) != 1:
                raise ValueError(f"{mesh.path}: the faces span UV tiles {tiles.tolist()}; pass tile=(tu, tv)")
            tile = (int(tiles[0][0]), int(tiles[0][1]))
        tile = (int(tile[0]), int(tile[1]))
        keep = (tile_of[:, 0] == tile[0]) & (tile_of[:, 1] == tile[1])
        tris, uv = tris[keep], uv[keep]
        local = uv - np.asarray(tile, np.float64)
        xy = np.empty_like(local)
        xy[..., 0] = local[..., 0] * R - 0.5  # column, texel centres at integers
        xy[..., 1] = (1.0 - local[..., 1]) * R - 0.5  # row, top-down
        texel, tri, bary = _rasterise(xy, R)
        order = np.lexsort((tri, texel))  # per texel, the lowest triangle first
        texel, tri, bary = texel[order], tri[order], bary[order]
        first = np.ones(len(texel), bool)
        first[1:] = texel[1:] != texel[:-1]
        overlapped = int(len(np.unique(texel[~first])))  # shared edges included
        texel, tri, bary = texel[first], tri[first], bary[first]

        fvi = np.asarray(mesh.face_vertex_indices, dtype=np.int64)
        points = np.zeros((R * R, 3), np.uint32)
        points[:, 0] = EMPTY
        weights = np.zeros((R * R, 2), np.float32)
        points[texel] = fvi[tris[tri]].astype(np.uint32)
        weights[texel] = bary[:, 1:].astype(np.float32)
        covered = np.zeros(R * R, bool)
        covered[texel] = True
        covered = covered.reshape(R, R)
        src = nearest_source(covered, pad_texels).ravel()
        fill = (src >= 0) & ~covered.ravel()
        points[fill] = points[src[fill]]
        weights[fill] = weights[src[fill]]
        return cls(resolution=R, tile=tile, num_points=mesh.num_points, pad_texels=int(pad_texels),
                   faces=face_ids, points_np=points, weights_np=weights, covered_np=covered,
                   padded_np=fill.reshape(R, R), overlapped=overlapped,
                   source=f"{mesh.path} faces={faces if isinstance(faces, str) else len(face_ids)}")

    # -- device arrays (uploaded on first use, then reused every frame) --------

    def _dev(self, name):
        d = self._device
        if not d:
            d["i0"] = UInt32(np.ascontiguousarray(self.points_np[:, 0]))
            d["i1"] = UInt32(np.ascontiguousarray(self.points_np[:, 1]))
            d["i2"] = UInt32(np.ascontiguousarray(self.points_np[:, 2]))
            d["w1"] = Float(np.ascontiguousarray(self.weights_np[:, 0]))
            d["w2"] = Float(np.ascontiguousarray(self.weights_np[:, 1]))
        return d[name]

    i0 = property(lambda self: self._dev("i0"))
    i1 = property(lambda self: self._dev("i1"))
    i2 = property(lambda self: self._dev("i2"))
    w1 = property(lambda self: self._dev("w1"))
    w2 = property(lambda self: self._dev("w2"))

    @property
    def filled_np(self) -> np.ndarray:
        """(R, R) bool: covered or padded (texels whose mask follows the vertices)."""
        return self.covered_np | self.padded_np

    def texel_of_uv(self, uv: np.ndarray) -> np.ndarray:
        """(…, 2) USD st in this tile → (…, 2) int64 (row, col) of the texel containing it."""
        uv = np.asarray(uv, np.float64) - np.asarray(self.tile, np.float64)
        R = self.resolution
        col = np.clip(np.floor(uv[..., 0] * R), 0, R - 1).astype(np.int64)
        row = np.clip(np.floor((1.0 - uv[..., 1]) * R), 0, R - 1).astype(np.int64)
        return np.stack([row, col], axis=-1)

    def interpolate_np(self, values: np.ndarray) -> np.ndarray:
        """Per-vertex values (N, ...) interpolated at texel centres, no clamping: (R, R, ...)
        float32, 0 at empty texels (e.g. rest positions per texel for placing detail)."""
        v = np.asarray(values, np.float32)
        idx = self.points_np.astype(np.int64)
        ok = idx[:, 0] != EMPTY
        idx = np.where(ok[:, None], idx, 0)
        shape = (-1,) + (1,) * (v.ndim - 1)
        w1, w2 = self.weights_np[:, 0].reshape(shape), self.weights_np[:, 1].reshape(shape)
        v0 = v[idx[:, 0]]
        out = v0 + w1 * (v[idx[:, 1]] - v0) + w2 * (v[idx[:, 2]] - v0)
        out = np.where(ok.reshape(shape), out, np.float32(0.0))
        return out.reshape((self.resolution, self.resolution) + v.shape[1:])

    def __repr__(self) -> str:
        R = self.resolution
        cov = int(self.covered_np.sum())
        pad = int(self.padded_np.sum())
        return (f"UVLayout({self.source}, tile={self.tile}, {R}x{R}: {cov} covered "
                f"({100.0 * cov / (R * R):.1f} %), {pad} padded within {self.pad_texels} texels, "
                f"{self.overlapped} overlapped, {self.num_points} points)")


__all__ = ["UVLayout", "EMPTY", "face_corner_uvs", "fan_triangles", "mitsuba_texcoords", "nearest_source"]
