"""Procedural skin texture set for a character's face: base maps and wrinkle detail.

Generated once per (layout, seed) in NumPy, deterministic (``numpy.random.
default_rng(seed)``, fixed stream order); the per-frame work is in
:mod:`shading.maps`. Conventions (image order, spaces) as in
:mod:`shading.maps`: albedo linear Rec.709, tangent-space normals in [-1, 1]
(x along +u, y along +v, z out), roughness in [0, 1].

Base maps
* ``albedo``: a skin tone (sRGB 8-bit :data:`SKIN_TONE_SRGB` decoded to linear
  with colour-science) modulated by two octaves of smooth value noise (±6 %
  brightness, a separate ±4 % redness field) and sparse darker speckles.
* ``normal``: pores — a few thousand small Gaussian dimples per million
  texels over low-amplitude fine noise, as a height field converted to
  tangent-space normals by central differences.
* ``roughness``: 0.45 ± 0.05 smooth noise, +0.05 in pores.

Wrinkle detail (``wrinkle_height`` per region, summed into ``wrinkle_normal``
and a roughness delta ``wrinkle_roughness`` that makes creases rougher)

How regions are placed, simply and honestly: every texel gets its **rest
position** on the head (the layout's barycentric interpolation of
``rest_points``); wrinkles are grooves defined in that 3-D space (cm; the ICT
head is y-up, facing +z) relative to landmarks found from the mesh's own
material groups:

* eye centres: centroids of ``M_ScleraLeft`` / ``M_ScleraRight`` points;
* mouth: centroid of ``M_Teeth`` points (x, y), half-width 0.75 × the teeth's
  half-width (≈ the lip corners);
* nose tip: the ``M_Face`` point with the largest z.

Then forehead lines (four horizontal grooves from 1.2 cm above the brow),
glabella (two vertical grooves between the brows), crow's feet (a fan of
radial grooves at each outer eye corner), nasolabial folds (one deep groove
from the nose wing past the mouth corner on each side), bunny lines (short
diagonal grooves on the sides of the nose bridge), lip lines (short vertical
grooves across both lips). Positions are anatomical rules of thumb, not a
sculpt; :class:`Landmarks` can be given explicitly for another head.
Height → normal: the height gradient per texel divided by the texel's size
on the rest surface (|∂P/∂col|, |∂P/∂row| in cm), so a groove has the same
slope wherever the UV map stretches.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from rig.character import MeshTopology
from shading.colour import display_to_linear
from shading.uv_layout import UVLayout

SKIN_TONE_SRGB = (224, 172, 150)  # 8-bit sRGB, a light skin tone
DEFAULT_SEED = 20240601
WRINKLE_REGIONS = ("forehead", "glabella", "crows_feet", "nasolabial", "bunny", "lip_lines")


# --------------------------------------------------------------------------
# Noise and height → normal
# --------------------------------------------------------------------------

def value_noise(rng: np.random.Generator, resolution: int, cells: int) -> np.ndarray:
    """(R, R) float32 smooth noise in [-1, 1]: a (cells+1)² random grid, smoothstep-interpolated."""
    R = resolution
    grid = rng.uniform(-1.0, 1.0, size=(cells + 1, cells + 1))
    t = (np.arange(R) + 0.5) / R * cells
    i = np.minimum(t.astype(np.int64), cells - 1)
    f = t - i
    f = f * f * (3.0 - 2.0 * f)
    top = grid[i][:, i] * (1 - f)[None, :] + grid[i][:, i + 1] * f[None, :]
    bot = grid[i + 1][:, i] * (1 - f)[None, :] + grid[i + 1][:, i + 1] * f[None, :]
    return (top * (1 - f)[:, None] + bot * f[:, None]).astype(np.float32)


def gaussian_blur(img: np.ndarray, sigma: float) -> np.ndarray:
    """Separable Gaussian blur, edges clamped; sigma in texels."""
    r = max(1, int(np.ceil(3 * sigma)))
    k = np.exp(-0.5 * (np.arange(-r, r + 1) / sigma) ** 2)
    k /= k.sum()
    out = img.astype(np.float32)
    for axis in (0, 1):
        pad = [(0, 0), (0, 0)]
        pad[axis] = (r, r)
        p = np.pad(out, pad, mode="edge")
        n = out.shape[axis]
        acc = np.zeros_like(out)
        for j, w in enumerate(k.astype(np.float32)):
            acc += w * (p[j:j + n] if axis == 0 else p[:, j:j + n])
        out = acc
    return out


def height_to_normal(height: np.ndarray, texel_size_col=1.0, texel_size_row=1.0) -> np.ndarray:
    """(R, R) height → (R, R, 3) float32 unit tangent-space normals.

    ``n ∝ (−∂h/∂x, −∂h/∂y, 1)`` with x along +u (columns) and y along +v (up,
    i.e. rows decreasing); gradients by central differences divided by the
    texel sizes (scalars or (R, R), in the height's units)."""
    h = height.astype(np.float64)
    d_col = np.gradient(h, axis=1) / texel_size_col
    d_row = np.gradient(h, axis=0) / texel_size_row
    n = np.stack([-d_col, d_row, np.ones_like(h)], axis=-1)  # ∂h/∂y = −∂h/∂row
    n /= np.linalg.norm(n, axis=-1, keepdims=True)
    return n.astype(np.float32)


# --------------------------------------------------------------------------
# Landmarks and wrinkle regions
# --------------------------------------------------------------------------

@dataclass(frozen=True)
class Landmarks:
    """Face landmarks in mesh rest space (cm, y up, facing +z).

    eye_left / eye_right: eye centres (3,); mouth: centre (3,); mouth_half_width;
    nose_tip: (3,)."""

    eye_left: np.ndarray
    eye_right: np.ndarray
    mouth: np.ndarray
    mouth_half_width: float
    nose_tip: np.ndarray

    @classmethod
    def from_mesh(cls, mesh: MeshTopology, face_subset: str = "M_Face") -> "Landmarks":
        """Landmarks of an ICT-like head from its material groups (see the module docstring)."""
        need = ("M_ScleraLeft", "M_ScleraRight", "M_Teeth", face_subset)
        missing = [s for s in need if s not in mesh.subsets]
        if missing:
            raise KeyError(f"{mesh.path}: cannot place wrinkles without GeomSubsets {missing}; "
                           "pass Landmarks explicitly")
        counts = np.asarray(mesh.face_vertex_counts, np.int64)
        starts = np.concatenate([[0], np.cumsum(counts)[:-1]])

        def points_of(name):
            faces = np.asarray(mesh.subsets[name], np.int64)
            k = np.repeat(starts[faces], counts[faces]) + (
                np.arange(int(counts[faces].sum())) - np.repeat(np.cumsum(counts[faces]) - counts[faces],
                                                                 counts[faces]))
            return mesh.rest_points[np.unique(mesh.face_vertex_indices[k])].astype(np.float64)

        eye_l, eye_r = points_of("M_ScleraLeft").mean(0), points_of("M_ScleraRight").mean(0)
        if eye_l[0] < eye_r[0]:  # the subject's left is +x on the ICT head; keep left = larger x
            eye_l, eye_r = eye_r, eye_l
        teeth = points_of("M_Teeth")
        face = points_of(face_subset)
        return cls(eye_left=eye_l, eye_right=eye_r, mouth=teeth.mean(0),
                   mouth_half_width=0.75 * float(np.abs(teeth[:, 0] - teeth[:, 0].mean()).max()),
                   nose_tip=face[np.argmax(face[:, 2])])


def _groove(dist, width):
    return -np.exp(-(dist / width) ** 2)


def _window(t, lo, hi, soft):
    """1 inside [lo, hi], smooth fall-off over ``soft`` outside."""
    a = np.clip((t - (lo - soft)) / soft, 0, 1)
    b = np.clip(((hi + soft) - t) / soft, 0, 1)
    return (a * a * (3 - 2 * a)) * (b * b * (3 - 2 * b))


def _segment_distance(x, y, p, q):
    """Distance from (x, y) to segment p→q and the parameter along it in [0, 1]."""
    d = np.asarray(q, float) - np.asarray(p, float)
    t = np.clip(((x - p[0]) * d[0] + (y - p[1]) * d[1]) / (d @ d), 0, 1)
    return np.hypot(x - (p[0] + t * d[0]), y - (p[1] + t * d[1])), t


def wrinkle_heights(points: np.ndarray, lm: Landmarks) -> dict[str, np.ndarray]:
    """Per-region groove heights (cm, ≤ 0) at rest positions ``points`` (..., 3)."""
    x, y, z = points[..., 0].astype(np.float64), points[..., 1].astype(np.float64), points[..., 2]
    eye_y = 0.5 * (lm.eye_left[1] + lm.eye_right[1])
    eye_x = 0.5 * (lm.eye_left[0] - lm.eye_right[0])
    eye_z = 0.5 * (lm.eye_left[2] + lm.eye_right[2])
    front = _window(z, eye_z - 2.0, 1e9, 1.0)  # the front of the face only
    mx, my = lm.mouth[0], lm.mouth[1]
    out = {}

    brow = eye_y + 1.6
    h = np.zeros_like(x)
    for k in range(4):
        yk = brow + 1.2 + 0.9 * k + 0.03 * (x - mx) ** 2
        h += 0.04 * _groove(y - yk, 0.12)
    out["forehead"] = h * _window(np.abs(x - mx), 0, 4.0, 1.0) * front

    h = sum(0.035 * _groove(x - (mx + s * 0.45), 0.09) for s in (-1, 1))
    out["glabella"] = h * _window(y, eye_y + 0.4, eye_y + 2.0, 0.4) * front

    h = np.zeros_like(x)
    for side in (-1, 1):
        cx = mx + side * (eye_x + 1.6)
        for ang in (-35, -12, 10, 32):
            a = np.radians(ang)
            p = (cx + side * 0.3 * np.cos(a), eye_y + 0.3 * np.sin(a))
            q = (cx + side * 1.9 * np.cos(a), eye_y + 1.9 * np.sin(a))
            d, t = _segment_distance(x, y, p, q)
            h += 0.03 * _groove(d, 0.08) * np.sin(np.pi * t)
    out["crows_feet"] = h * front

    h = np.zeros_like(x)
    wing_y = lm.nose_tip[1] - 1.0
    for side in (-1, 1):
        p = (mx + side * 1.6, wing_y)
        q = (mx + side * (lm.mouth_half_width + 0.7), my - 1.3)
        d, t = _segment_distance(x, y, p, q)
        h += 0.12 * _groove(d, 0.22) * np.sin(np.pi * (0.1 + 0.8 * t))
    out["nasolabial"] = h * front

    h = np.zeros_like(x)
    for side in (-1, 1):
        for k in range(3):
            p = (mx + side * 0.5, eye_y - 0.8 - 0.35 * k)
            q = (mx + side * 1.3, eye_y - 1.4 - 0.35 * k)
            d, t = _segment_distance(x, y, p, q)
            h += 0.025 * _groove(d, 0.07) * np.sin(np.pi * t)
    out["bunny"] = h * front

    h = np.zeros_like(x)
    for k in np.arange(-6, 7):
        xk = mx + k * 0.35
        h += 0.015 * _groove(x - xk, 0.05)
    lips = _window(y, my + 0.1, my + 1.1, 0.2) + _window(y, my - 1.4, my - 0.4, 0.2)
    out["lip_lines"] = h * lips * _window(np.abs(x - mx), 0, lm.mouth_half_width - 0.3, 0.3) * front
    return {k: out[k].astype(np.float32) for k in WRINKLE_REGIONS}


# --------------------------------------------------------------------------
# The texture set
# --------------------------------------------------------------------------

@dataclass(frozen=True, eq=False)
class SkinMaps:
    """A face's texture set at one resolution (NumPy, image order, row 0 at the top).

    albedo (R, R, 3) linear Rec.709; roughness (R, R); normal (R, R, 3) pores;
    wrinkle_normal (R, R, 3) all regions; wrinkle_roughness (R, R) roughness
    delta at wrinkle mask 1; wrinkle_height: region → (R, R) cm (≤ 0).
    """

    albedo: np.ndarray
    roughness: np.ndarray
    normal: np.ndarray
    wrinkle_normal: np.ndarray
    wrinkle_roughness: np.ndarray
    wrinkle_height: dict[str, np.ndarray] = field(default_factory=dict)
    seed: int = DEFAULT_SEED
    # the appearance model's chromophore maps (shading.skin_appearance), or None: then the
    # blush is a tint of ``albedo`` (shading.maps.blend_albedo), else more blood
    appearance: "AppearanceMaps | None" = None
    # the sharp specular lobe's weight (R, R) (shading.skin_specular) and the microstructure's
    # pore and fine-line heights (R, R), cm (shading.skin_microstructure), or None
    sharp_lobe: np.ndarray | None = None
    pores: np.ndarray | None = None
    lines: np.ndarray | None = None

    MAP_NAMES = ("albedo", "roughness", "normal", "wrinkle_normal", "wrinkle_roughness")
    APPEARANCE_NAMES = ("melanin", "blood", "shade")

    @property
    def resolution(self) -> int:
        return int(self.albedo.shape[0])

    def arrays(self) -> dict[str, np.ndarray]:
        """The maps :func:`shading.maps.blend_frame_np` takes, by name."""
        out = {k: getattr(self, k) for k in self.MAP_NAMES}
        if self.appearance is not None:
            out.update({k: getattr(self.appearance, k) for k in self.APPEARANCE_NAMES})
        return out

    def to_device(self) -> dict:
        """The same as drjit ``TensorXf`` (uploaded once; :func:`shading.maps.blend_frame`)."""
        from rig.backend import TensorXf

        return {k: TensorXf(np.ascontiguousarray(v, np.float32)) for k, v in self.arrays().items()}

    def __repr__(self) -> str:
        R = self.resolution
        return f"SkinMaps({R}x{R}, seed={self.seed}, wrinkle regions={list(self.wrinkle_height)})"


def base_maps(resolution: int, seed: int = DEFAULT_SEED,
              tone_linear=None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(albedo (R,R,3), roughness (R,R), normal (R,R,3)) float32, deterministic in ``seed``.

    tone_linear: (3,) linear Rec.709 mean albedo (a material's diffuseColor);
    default :data:`SKIN_TONE_SRGB` decoded."""
    R = int(resolution)
    rng = np.random.default_rng(seed)
    tone = (display_to_linear(np.asarray(SKIN_TONE_SRGB, np.float64)) if tone_linear is None
            else np.asarray(tone_linear, np.float64).reshape(3))
    bright = 0.06 * (0.7 * value_noise(rng, R, 8) + 0.3 * value_noise(rng, R, 32))
    red = 0.04 * value_noise(rng, R, 12)
    speck = (rng.random((R, R)) < 2e-4).astype(np.float32)
    speck = gaussian_blur(speck, max(R / 1024.0, 0.6)) * 0.5
    albedo = tone[None, None, :] * (1.0 + bright[..., None])
    albedo[..., 0] *= 1.0 + red
    albedo[..., 1:] *= (1.0 - 0.5 * red)[..., None]
    albedo *= (1.0 - np.clip(speck, 0, 0.25))[..., None]
    albedo = np.clip(albedo, 0.0, 1.0).astype(np.float32)

    pores = (rng.random((R, R)) < 4e-3).astype(np.float32)
    pores = gaussian_blur(pores, max(0.8 * R / 1024.0, 0.5))
    pores /= max(float(pores.max()), 1e-6)
    fine = value_noise(rng, R, max(R // 4, 2))
    height = -pores + 0.15 * fine
    normal = height_to_normal(0.6 * height)

    roughness = 0.45 + 0.05 * value_noise(rng, R, 16) + 0.05 * pores
    return albedo, np.clip(roughness, 0, 1).astype(np.float32), normal


def texel_sizes(layout: UVLayout, pos: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(R, R) float64 texel sizes on the rest surface along columns and rows, cm (|∂P/∂col|,
    |∂P/∂row|), for slopes independent of UV stretch; 1 outside the layout.
    pos: (R, R, 3) rest positions per texel (:meth:`UVLayout.interpolate_np`)."""
    filled = layout.filled_np
    size_col = np.linalg.norm(np.gradient(pos.astype(np.float64), axis=1), axis=-1)
    size_row = np.linalg.norm(np.gradient(pos.astype(np.float64), axis=0), axis=-1)
    floor = 1e-3 * 20.0 / layout.resolution
    return np.where(filled, np.maximum(size_col, floor), 1.0), np.where(filled, np.maximum(size_row, floor), 1.0)


def skin_maps(mesh: MeshTopology, layout: UVLayout, seed: int = DEFAULT_SEED,
              landmarks: Landmarks | None = None, face_subset: str = "M_Face", tone_linear=None) -> SkinMaps:
    """The face's texture set at ``layout.resolution``: base maps (``tone_linear``, see
    :func:`base_maps`) plus wrinkle detail placed from ``landmarks`` (default:
    :meth:`Landmarks.from_mesh`). Its albedo is :func:`base_maps`' (a tint blushes it);
    :func:`shading.skin_appearance.face_maps` puts the appearance model's in."""
    albedo, roughness, normal = base_maps(layout.resolution, seed, tone_linear)
    lm = landmarks or Landmarks.from_mesh(mesh, face_subset)
    pos = layout.interpolate_np(mesh.rest_points)  # (R, R, 3) cm, 0 outside the layout
    filled = layout.filled_np
    # grooves are evaluated only where some region can reach: the front of the face between
    # below the mouth and above the forehead lines (a bounding box; most texels are outside)
    eye_x = 0.5 * (lm.eye_left[0] - lm.eye_right[0])
    eye_y = 0.5 * (lm.eye_left[1] + lm.eye_right[1])
    x, y, z = pos[..., 0], pos[..., 1], pos[..., 2]
    near = filled & (np.abs(x - lm.mouth[0]) < eye_x + 4.5) & (y > lm.mouth[1] - 3.5) & (y < eye_y + 7.5) \
        & (z > 0.5 * (lm.eye_left[2] + lm.eye_right[2]) - 3.0)
    sub = wrinkle_heights(pos[near], lm)
    heights = {}
    for k, v in sub.items():
        full = np.zeros(filled.shape, np.float32)
        full[near] = v
        heights[k] = full
    total = sum(heights.values())
    size_col, size_row = texel_sizes(layout, pos)
    wrinkle_normal = height_to_normal(total, size_col, size_row)
    depth = -total / max(float(-total.min()), 1e-6)  # 0 … 1, 1 at the deepest crease
    return SkinMaps(albedo=albedo, roughness=roughness, normal=normal, wrinkle_normal=wrinkle_normal,
                    wrinkle_roughness=(0.12 * depth).astype(np.float32), wrinkle_height=heights, seed=seed)


__all__ = ["SkinMaps", "Landmarks", "WRINKLE_REGIONS", "DEFAULT_SEED", "base_maps", "skin_maps",
           "wrinkle_heights", "value_noise", "gaussian_blur", "height_to_normal", "texel_sizes"]
