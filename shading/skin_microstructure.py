"""Skin microstructure as a height map: pores by region and a crosshatch of fine lines.

Evaluated in Dr.Jit at each texel's rest position (cm; :mod:`shading.solid_noise`), so the
detail has its real size wherever the UV map stretches; :func:`shading.skin_textures.
height_to_normal` turns it into the tangent-space normal map.

* **Pores**: pits on a jittered lattice (Worley 1996), a pit ``−depth · (1 − (d/r)²)²``
  within radius r of each feature point. Two lattices: a coarse one on the nose and
  cheeks (:data:`COARSE_PORES`), a fine one elsewhere (:data:`FINE_PORES`, the forehead
  and the rest), blended by the region weights of :func:`shading.skin_appearance.
  region_weights`; none on the lips. Feature points fill 3-D cells, so a pit shows where
  one lies within r of the surface: about ``2 r / cell³`` of them per cm², of radius up to r.
  Targets (:data:`PORE_DENSITY_PER_CM2`, :data:`PORE_DIAMETER_MM`): visible facial pores
  0.1–0.5 mm across, some tens to about 150 per cm² on the cheeks and nose — our reading
  of the dermatology literature (e.g. Flament et al. 2015, "Facial skin pores: a
  multiethnic study", Clin. Cosmet. Investig. Dermatol.); tests hold the map to them.
* **Fine lines**: two families of shallow grooves crossing at about 80° (the skin's
  primary lines form a rhombic net, 0.2–0.5 mm apart, tens of µm deep), warped and broken
  by noise so they do not read as a grid.

A pore smaller than a texel cannot be drawn: where the texel is larger than the pore
radius the pores fade out (:func:`microstructure_height`'s ``texel_cm``), as a
mip-mapped height map's would; 4096² at ``final`` draws them on the ICT face.
"""

from __future__ import annotations

import numpy as np

from rig.backend import Array3f, Float, dr

#: (cell cm, pit radius cm, depth cm) of the two pore lattices.
COARSE_PORES = (0.075, 0.02, 0.005)
FINE_PORES = (0.06, 0.013, 0.0035)
PORE_DENSITY_PER_CM2 = (30.0, 150.0)
PORE_DIAMETER_MM = (0.1, 0.5)
LINE_SPACING_CM, LINE_WIDTH_CM, LINE_DEPTH_CM = 0.035, 0.004, 0.0007


def _pits(p, cell: float, radius: float, depth: float, seed: int) -> Float:
    from shading.solid_noise import worley

    d, h = worley(p, cell, seed)
    r = radius * (0.6 + 0.4 * Float(h & 0xFF) * (1.0 / 255.0))  # pore to pore, 0.6–1 × the radius
    t = dr.clip(1.0 - (d * d) / (r * r), 0.0, 1.0)
    return -depth * t * t


def _lines(p, angle_deg: float, seed: int) -> Float:
    from shading.solid_noise import value_noise

    a = np.radians(angle_deg)
    direction = Array3f(float(np.cos(a)), float(np.sin(a)), float(0.5 * np.cos(a)))
    t = dr.dot(p, direction) * (1.0 / LINE_SPACING_CM) + 0.6 * value_noise(p, 0.25, seed)
    off = (t - dr.floor(t) - 0.5) * LINE_SPACING_CM
    broken = dr.clip(0.5 + 1.5 * value_noise(p, 0.12, seed + 1), 0.0, 1.0)
    return -LINE_DEPTH_CM * broken * dr.exp(-(off * off) * (1.0 / (LINE_WIDTH_CM * LINE_WIDTH_CM)))


def microstructure_height(p, regions: dict, texel_cm, seed: int):
    """(pores, lines) heights, cm (≤ 0), drjit Floats at rest positions ``p`` (Array3f, cm).

    regions: :func:`shading.skin_appearance.region_weights` at ``p`` (lips, cheeks,
    nose_tip used); texel_cm: the texel's size on the skin there (Float or float), which
    fades out what it cannot resolve."""
    coarse_w = dr.maximum(regions["cheeks"], regions["nose_tip"])
    coarse = _pits(p, *COARSE_PORES, seed)
    fine = _pits(p, *FINE_PORES, seed + 11)
    fade_c = dr.clip((COARSE_PORES[1] / texel_cm - 0.6) / 0.8, 0.0, 1.0)
    fade_f = dr.clip((FINE_PORES[1] / texel_cm - 0.6) / 0.8, 0.0, 1.0)
    no_lips = 1.0 - regions["lips"]
    pores = dr.lerp(fine * fade_f, coarse * fade_c, coarse_w) * no_lips
    fade_l = dr.clip((LINE_WIDTH_CM * 2.0 / texel_cm - 0.5) / 0.8, 0.0, 1.0)
    lines = (_lines(p, 40.0, seed + 21) + _lines(p, -40.0, seed + 23)) * fade_l
    return pores, lines


def microstructure_maps(mesh, layout, regions: dict, seed: int, texel_cm: float):
    """(pores (R, R), lines (R, R)) float32 height maps, cm, of a layout's texels.

    regions: (R, R) region weights by name (:class:`shading.skin_appearance.AppearanceMaps`
    ``regions``); texel_cm: the layout's typical texel size on the rest surface, cm
    (:func:`shading.skin_appearance.texel_size_cm`), which decides what can be drawn. One
    figure for the map, not each texel's own: those change from triangle to triangle, and
    fading by them drew the triangles as a patchwork of stronger and weaker lines."""
    R = layout.resolution
    pos = layout.interpolate_np(mesh.rest_points).reshape(-1, 3)
    p = Array3f(*[Float(np.ascontiguousarray(pos[:, k])) for k in range(3)])
    w = {k: Float(np.ascontiguousarray(regions[k], np.float32).ravel()) for k in ("lips", "cheeks", "nose_tip")}
    pores, lines = microstructure_height(p, w, float(texel_cm), seed)
    dr.eval(pores, lines)
    filled = layout.filled_np.ravel()
    out = [np.where(filled, a.numpy(), 0.0).astype(np.float32).reshape(R, R) for a in (pores, lines)]
    return out[0], out[1]


__all__ = ["COARSE_PORES", "FINE_PORES", "PORE_DENSITY_PER_CM2", "PORE_DIAMETER_MM", "microstructure_height",
           "microstructure_maps"]
