"""A face's melanin and haemoglobin maps in UV: regions, mottling, freckles and small vessels.

After Jimenez et al. 2010 ("A practical appearance model for dynamic facial color"): skin
colour is two chromophore maps — melanin in the epidermis, haemoglobin (blood) in the
dermis — turned into albedo through a two-layer skin model (:mod:`shading.skin_spectral`,
a table over the two fractions). Jimenez et al. measure the maps from photographs; here
they are built from rules, per texel of a :class:`shading.uv_layout.UVLayout`, at the
texel's **rest position** on the head (cm), in Dr.Jit:

1. a base ``(Cm, Ch)`` fitted to the material's tone (:func:`shading.skin_spectral.
   fit_chromophores`);
2. region factors (:data:`REGION_CHROMOPHORES`: lips, cheeks, nose tip, ears, eyelids,
   beard shadow, forehead), multiplied in with each region's smooth weight
   (:func:`region_weights`, placed from :class:`shading.skin_textures.Landmarks` and the
   ears found on the mesh); overridable from a TOML region file
   (:func:`read_region_file`);
3. multi-scale mottling (solid fractal noise in both maps), freckles (melanin spots on
   Worley cells, mostly on the nose and cheeks) and small vessels (thin lines of
   haemoglobin on the cheeks and nose wings, where a noise crosses zero).

The albedo at blush 0 is ``shade · table(Cm, Ch)``; ``shade`` (R, R, 3) is a per-channel
gain that makes the face's mean albedo the material's tone exactly (so preview, final and
the volume's calibration keep their tone; a departure from a pure model) and darkens the
beard shadow (stubble under the skin is not one of the two chromophores). Per frame,
:mod:`shading.maps` raises ``Ch`` with the blush (vascular expression) and looks the
table up again.

**A scanned albedo** (:func:`with_scanned_albedo`) gives the low and mid frequencies:
``shade`` becomes ``blur(scan) / blur(model)`` times the model's own, so the product
keeps the scan's colour at scales above the blur and the model's freckles, vessels and
its dynamic haemoglobin below it. That is the one boundary a scan-textured character
crosses.

Built once per (layout, tone, seed, regions) and cached in this process
(:func:`appearance_maps`).
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from rig.character import MeshTopology
from shading.skin_spectral import BLOOD_RANGE, MELANIN_RANGE, fit_chromophores, lut_lookup_np
from shading.skin_textures import Landmarks, gaussian_blur
from shading.uv_layout import UVLayout

REGIONS = ("lips", "cheeks", "nose_tip", "ears", "eyelids", "beard", "forehead")
#: region -> (melanin factor, blood factor, shade) at full region weight. Lips: thin
#: epidermis over dense capillaries (Jimenez et al. 2010 fig. 4: the highest haemoglobin
#: of the face); cheeks, nose tip and ears: more blood than the forehead; eyelids: thin,
#: darker skin; forehead: a little more melanin (sun) and less blood; beard shadow:
#: stubble below the surface, darker (shade) with slightly less red.
REGION_CHROMOPHORES: dict[str, tuple[float, float, float]] = {
    "lips": (0.8, 5.0, 1.0),
    "cheeks": (1.0, 2.0, 1.0),
    "nose_tip": (1.05, 1.8, 1.0),
    "ears": (0.95, 1.7, 1.0),
    "eyelids": (1.3, 1.3, 1.0),
    "beard": (1.05, 0.92, 0.93),
    "forehead": (1.1, 0.85, 1.0),
}
REGION_KEYS = ("melanin", "blood", "shade")
DEFAULT_SEED = 20261217
SCAN_BLUR_CM = 0.5  # the scan's albedo above this scale, the model's below it


def read_region_file(path) -> dict[str, tuple[float, float, float]]:
    """:data:`REGION_CHROMOPHORES` with the overrides of a TOML file: one table per region,
    keys ``melanin``, ``blood``, ``shade`` (positive factors). An unknown region or key,
    or a value that is not a positive finite number, is a ValueError naming the file, the
    region and the value."""
    path = Path(path)
    try:
        data = tomllib.loads(path.read_text())
    except (OSError, tomllib.TOMLDecodeError) as err:
        raise ValueError(f"{path}: cannot read the skin region file: {err}") from None
    out = dict(REGION_CHROMOPHORES)
    for region, table in data.items():
        if region not in REGION_CHROMOPHORES:
            raise ValueError(f"{path}: unknown skin region {region!r} (regions: {', '.join(REGIONS)})")
        if not isinstance(table, dict):
            raise ValueError(f"{path}: [{region}] must be a table of {', '.join(REGION_KEYS)}, got {table!r}")
        values = list(out[region])
        for key, value in table.items():
            if key not in REGION_KEYS:
                raise ValueError(f"{path}: [{region}] unknown key {key!r} (keys: {', '.join(REGION_KEYS)})")
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value) \
                    or value <= 0:
                raise ValueError(f"{path}: [{region}] {key} = {value!r} must be a positive number")
            values[REGION_KEYS.index(key)] = float(value)
        out[region] = tuple(values)
    return out


def ear_centres(mesh: MeshTopology, lm: Landmarks, face_subset: str = "M_Face") -> tuple[np.ndarray, np.ndarray]:
    """(left, right) ear centres, cm: the centroid of the face group's points farther from
    the midline than 2.4 × the eyes' half-distance, per side (the ears stick out most)."""
    counts = np.asarray(mesh.face_vertex_counts, np.int64)
    starts = np.concatenate([[0], np.cumsum(counts)[:-1]])
    faces = np.asarray(mesh.subsets[face_subset], np.int64)
    corners = np.concatenate([np.arange(s, s + c) for s, c in zip(starts[faces], counts[faces])])
    p = mesh.rest_points[np.unique(mesh.face_vertex_indices[corners])].astype(np.float64)
    half = 0.5 * (lm.eye_left[0] - lm.eye_right[0])
    out = []
    for sign in (1.0, -1.0):
        side = p[sign * (p[:, 0] - lm.mouth[0]) > 2.4 * half]
        if len(side) == 0:
            raise ValueError(f"{mesh.path}: no {face_subset} points beside the head to place the ears")
        out.append(side.mean(axis=0))
    return out[0], out[1]


def _smooth_window(t, lo, hi, soft):
    """1 inside [lo, hi], smoothstep to 0 over ``soft`` outside (drjit Float)."""
    from rig.backend import dr

    lo, hi, soft = float(lo), float(hi), float(soft)  # numpy scalars would take over the arithmetic
    a = dr.clip((t - (lo - soft)) / soft, 0.0, 1.0)
    b = dr.clip(((hi + soft) - t) / soft, 0.0, 1.0)
    return (a * a * (3.0 - 2.0 * a)) * (b * b * (3.0 - 2.0 * b))


def _blob(p, centre, radii):
    from rig.backend import Array3f, dr

    d = (p - Array3f(*[float(c) for c in centre])) * Array3f(*[1.0 / r for r in radii])
    return dr.exp(-0.5 * dr.squared_norm(d))


def region_weights(p, lm: Landmarks, ears) -> dict:
    """Each region's weight in [0, 1] at rest positions ``p`` (Array3f, cm; ICT's head: y up,
    facing +z): drjit Floats by :data:`REGIONS` name. Placed by rules of thumb from the
    landmarks (eye and mouth centres, nose tip, ears), not sculpted; the lips by an
    ellipse through the mouth corners (the teeth's width) and the vermilion's height."""
    from rig.backend import dr

    eye_y = float(0.5 * (lm.eye_left[1] + lm.eye_right[1]))
    eye_z = float(0.5 * (lm.eye_left[2] + lm.eye_right[2]))
    mx, my = float(lm.mouth[0]), float(lm.mouth[1])
    front = _smooth_window(p.z, eye_z - 1.0, 1e6, 2.0)
    # lips: a super-ellipse (exponent 2.5: the upper lip stays high across its width) through
    # the corners, the upper lip 1.05 cm up, the lower 1.15 cm down from a line 0.2 cm below
    # the teeth's centre, in front of the teeth; weight about 1/2 on it (the vermilion border)
    dx = dr.abs(p.x - mx) / float(lm.mouth_half_width + 0.2)
    dy = p.y - (my - 0.2)
    dy = dr.select(dy > 0, dy / 1.05, -dy / 1.15)
    r = dr.power(dr.power(dx, 2.5) + dr.power(dy, 2.5), 0.4)
    t = dr.clip((r - 0.85) / 0.3, 0.0, 1.0)
    lips = (1.0 - t * t * (3.0 - 2.0 * t)) * _smooth_window(p.z, float(lm.mouth[2]) + 1.2, 1e6, 0.5)
    out = {"lips": lips}
    s = float(np.linalg.norm(lm.eye_left - lm.eye_right))
    cheeks = dr.maximum(*[_blob(p, e + np.array([np.sign(e[0] - mx) * 0.06 * s, -0.45 * s, 0.0]),
                                (0.3 * s, 0.24 * s, 0.5 * s)) for e in (lm.eye_left, lm.eye_right)])
    out["cheeks"] = cheeks * front * (1.0 - lips)
    out["nose_tip"] = _blob(p, lm.nose_tip + np.array([0.0, 0.0, -0.3]), (1.0, 0.9, 0.9))
    out["ears"] = dr.maximum(_blob(p, ears[0], (1.4, 2.6, 2.0)), _blob(p, ears[1], (1.4, 2.6, 2.0)))
    out["eyelids"] = dr.maximum(*[_blob(p, e + np.array([0.0, 0.15, 0.6]), (1.6, 1.0, 1.6))
                                  for e in (lm.eye_left, lm.eye_right)])
    beard = _smooth_window(p.y, my - 6.0, float(lm.nose_tip[1]) - 1.6, 1.0) * \
        _smooth_window(dr.abs(p.x - mx), 0.0, 5.5, 1.5)
    out["beard"] = beard * front * (1.0 - lips) * (1.0 - out["nose_tip"])
    out["forehead"] = _smooth_window(p.y, eye_y + 2.0, eye_y + 9.0, 1.2) * \
        _smooth_window(dr.abs(p.x - mx), 0.0, 4.0, 2.0) * front
    return out


@dataclass(frozen=True, eq=False)
class AppearanceMaps:
    """A face's chromophore maps (NumPy, image order, :mod:`shading.uv_layout`).

    melanin, blood: (R, R) float32 volume fractions (:mod:`shading.skin_spectral`);
    shade: (R, R, 3) float32 per-channel gain; base: the fitted (Cm, Ch);
    regions: (R, R) float32 weights by name (for tests and the microstructure)."""

    melanin: np.ndarray
    blood: np.ndarray
    shade: np.ndarray
    base: tuple[float, float]
    regions: dict

    def albedo(self) -> np.ndarray:
        """(R, R, 3) linear albedo at blush 0 (NumPy; the renderer's is :mod:`shading.maps`)."""
        return self.shade * lut_lookup_np(self.melanin, self.blood)


def _build(mesh: MeshTopology, layout: UVLayout, tone, seed: int, chromophores, face_subset: str) -> AppearanceMaps:
    from rig.backend import Array3f, Float, TensorXf, dr
    from shading.solid_noise import fractal_noise, value_noise, worley

    lm = Landmarks.from_mesh(mesh, face_subset)
    ears = ear_centres(mesh, lm, face_subset)
    R = layout.resolution
    pos = layout.interpolate_np(mesh.rest_points).reshape(-1, 3)
    filled = layout.filled_np.ravel()
    p = Array3f(*[Float(np.ascontiguousarray(pos[:, k])) for k in range(3)])
    w = region_weights(p, lm, ears)
    cm0, ch0 = fit_chromophores(tone)
    log_m, log_b, log_s = Float(math.log(cm0)), Float(math.log(ch0)), Float(0.0)
    for name in REGIONS:
        fm, fb, fs = chromophores[name]
        log_m = dr.fma(w[name], math.log(fm), log_m)
        log_b = dr.fma(w[name], math.log(fb), log_b)
        log_s = dr.fma(w[name], math.log(fs), log_s)
    # mottling: centimetre blotches and millimetre grain, stronger in the blood
    log_m += 0.12 * fractal_noise(p, 2.5, 3, seed) + 0.06 * fractal_noise(p, 0.25, 2, seed + 1)
    log_b += 0.22 * fractal_noise(p, 1.8, 3, seed + 2) + 0.10 * fractal_noise(p, 0.2, 2, seed + 3)
    # freckles: spots 0.4–1.2 mm in radius on a quarter of 3.5 mm cells, most on the nose and cheeks
    d, h = worley(p, 0.35, seed + 4, occupancy=0.25)
    radius = 0.04 + 0.08 * Float(h & 0xFF) * (1.0 / 255.0)
    where = dr.clip(0.25 + 0.9 * dr.maximum(w["nose_tip"], w["cheeks"]), 0.0, 1.0) * (1.0 - w["lips"])
    log_m += 1.0 * where * dr.exp(-(d * d) / (radius * radius))
    # small vessels: thin lines where a 6 mm noise crosses zero, in patches on the cheeks and nose
    line = dr.clip(1.0 - dr.abs(value_noise(p, 0.6, seed + 5)) / 0.035, 0.0, 1.0)
    patch = dr.clip(value_noise(p, 1.5, seed + 6) * 2.0 - 0.2, 0.0, 1.0)
    near_nose = dr.maximum(w["cheeks"], w["nose_tip"])
    log_b += 1.1 * line * line * patch * near_nose
    melanin = dr.clip(dr.exp(log_m), *MELANIN_RANGE)
    blood = dr.clip(dr.exp(log_b), *BLOOD_RANGE)
    shade = dr.exp(log_s)
    dr.eval(melanin, blood, shade, *w.values())
    mel = np.where(filled, melanin.numpy(), cm0).astype(np.float32).reshape(R, R)
    bl = np.where(filled, blood.numpy(), ch0).astype(np.float32).reshape(R, R)
    sh = np.where(filled, shade.numpy(), 1.0).astype(np.float32).reshape(R, R)
    regions = {k: np.where(filled, v.numpy(), 0.0).astype(np.float32).reshape(R, R) for k, v in w.items()}
    albedo = sh[..., None] * lut_lookup_np(mel, bl)
    mean = albedo[layout.filled_np].mean(axis=0) if layout.filled_np.any() else albedo.reshape(-1, 3).mean(0)
    gain = np.asarray(tone, np.float64).reshape(3) / np.maximum(mean, 1e-6)  # the face's mean is the tone
    shade3 = (sh[..., None] * gain[None, None, :]).astype(np.float32)
    return AppearanceMaps(melanin=mel, blood=bl, shade=shade3, base=(cm0, ch0), regions=regions)


_cache: dict = {}


def appearance_maps(mesh: MeshTopology, layout: UVLayout, tone_linear, seed: int = DEFAULT_SEED,
                    chromophores=None, face_subset: str = "M_Face") -> AppearanceMaps:
    """The face's :class:`AppearanceMaps` at ``layout.resolution`` (module docstring).

    tone_linear: (3,) linear Rec.709 mean albedo (the material's diffuseColor);
    chromophores: region factors (default :data:`REGION_CHROMOPHORES`, or
    :func:`read_region_file`'s). Cached per (mesh, layout, tone, seed, factors)."""
    tone = tuple(float(c) for c in np.asarray(tone_linear, np.float64).reshape(3))
    chromophores = dict(chromophores or REGION_CHROMOPHORES)
    key = (id(mesh), layout.source, layout.resolution, layout.tile, tone, int(seed),
           tuple(sorted(chromophores.items())), face_subset)
    hit = _cache.get(key)
    if hit is None or hit[0] is not mesh:
        maps = _build(mesh, layout, tone, int(seed), chromophores, face_subset)
        if len(_cache) >= 4:
            _cache.pop(next(iter(_cache)))
        _cache[key] = (mesh, maps)
        return maps
    return hit[1]


def with_scanned_albedo(maps: AppearanceMaps, scan_albedo: np.ndarray, texel_cm: float,
                        blur_cm: float = SCAN_BLUR_CM, source: str = "scan") -> AppearanceMaps:
    """The maps with a scanned albedo's low and mid frequencies (module docstring).

    scan_albedo: (R, R, 3) linear Rec.709, the layout's resolution; texel_cm: the typical
    texel size on the skin (cm), which turns ``blur_cm`` into texels. Raises ValueError
    naming ``source`` for a map of another size or channel count, or non-finite pixels."""
    R = maps.melanin.shape[0]
    scan = np.asarray(scan_albedo, np.float32)
    if scan.shape != (R, R, 3):
        raise ValueError(f"{source}: a scanned albedo must be ({R}, {R}, 3) for this layout, got {scan.shape}")
    if not np.isfinite(scan).all():
        raise ValueError(f"{source}: the scanned albedo has NaN or infinite pixels")
    sigma = max(blur_cm / max(texel_cm, 1e-6), 0.5)
    model = maps.albedo()
    ratio = np.stack([gaussian_blur(scan[..., c], sigma) / np.maximum(gaussian_blur(model[..., c], sigma), 1e-4)
                      for c in range(3)], axis=-1)
    return AppearanceMaps(melanin=maps.melanin, blood=maps.blood, shade=(maps.shade * ratio).astype(np.float32),
                          base=maps.base, regions=maps.regions)


def texel_size_cm(mesh: MeshTopology, layout: UVLayout) -> float:
    """The typical texel's side on the rest surface, cm: √(area of the layout's faces / covered texels)."""
    from shading.uv_layout import fan_triangles

    tris = mesh.face_vertex_indices[fan_triangles(mesh, layout.faces)]
    p = mesh.rest_points.astype(np.float64)[tris]
    area = 0.5 * np.linalg.norm(np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]), axis=1).sum()
    return float(np.sqrt(area / max(int(layout.covered_np.sum()), 1)))


#: How much darker the bottom of the deepest pore is (a cavity map). A pore reads as a small
#: dark dot: its pit shadows itself and traps light, which a normal map on the surface layer
#: alone cannot show at ``final`` (the volume's entry is not normal-mapped, so most of the
#: light leaving the skin ignores the pits). Ours, chosen by looking at the macro.
PORE_CAVITY_DARKENING = 0.3


def with_pore_cavities(maps: AppearanceMaps, pores: np.ndarray, filled: np.ndarray,
                       darkening: float = PORE_CAVITY_DARKENING) -> AppearanceMaps:
    """The maps with the pores darkened in ``shade`` (static; the blush's blood still changes
    them per frame): × (1 − darkening · c²), c the pit's depth over the deepest one's, then
    renormalised so that the face's mean albedo (over ``filled`` (R, R)) is what it was.
    pores: (R, R) heights, cm (≤ 0)."""
    from shading.skin_specular import pore_cavity

    from dataclasses import replace

    c = pore_cavity(pores)
    shade = maps.shade * (1.0 - darkening * c * c)[..., None]
    before = maps.albedo()[filled].mean(axis=0) if filled.any() else np.ones(3)
    after = replace(maps, shade=shade).albedo()[filled].mean(axis=0) if filled.any() else np.ones(3)
    return replace(maps, shade=(shade * (before / np.maximum(after, 1e-6))).astype(np.float32))


def face_maps(mesh: MeshTopology, layout: UVLayout, seed: int = DEFAULT_SEED, tone_linear=None,
              chromophores=None, face_subset: str = "M_Face"):
    """The face's full texture set: :func:`shading.skin_textures.skin_maps` (normals,
    roughness, wrinkles) with the appearance model's albedo and chromophore maps
    (:func:`appearance_maps`), whose blood the blush raises per frame (:mod:`shading.maps`)."""
    from dataclasses import replace

    from shading.colour import display_to_linear
    from shading.skin_microstructure import microstructure_maps
    from shading.skin_specular import broad_roughness, sharp_weight
    from shading.skin_textures import SKIN_TONE_SRGB, height_to_normal, skin_maps, texel_sizes

    tone = (display_to_linear(np.asarray(SKIN_TONE_SRGB, np.float64)) if tone_linear is None
            else np.asarray(tone_linear, np.float64).reshape(3))
    maps = skin_maps(mesh, layout, seed=seed, face_subset=face_subset, tone_linear=tone)
    look = appearance_maps(mesh, layout, tone, seed, chromophores, face_subset)
    pores, lines = microstructure_maps(mesh, layout, look.regions, seed, texel_size_cm(mesh, layout))
    look = with_pore_cavities(look, pores, layout.filled_np)
    normal = height_to_normal(pores + lines, *texel_sizes(layout, layout.interpolate_np(mesh.rest_points)))
    return replace(maps, albedo=look.albedo(), normal=normal, roughness=broad_roughness(look.regions, pores),
                   sharp_lobe=sharp_weight(look.regions, pores), appearance=look, pores=pores, lines=lines)


__all__ = ["REGIONS", "PORE_CAVITY_DARKENING", "with_pore_cavities", "face_maps", "texel_size_cm", "REGION_CHROMOPHORES", "AppearanceMaps", "appearance_maps", "ear_centres",
           "read_region_file", "region_weights", "with_scanned_albedo"]
