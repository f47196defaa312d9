"""The skin's specular by region: the broad lobe's roughness and the sharp lobe's weight.

Two lobes, as measured on faces (Weyrich et al. 2006, "Analysis of human faces using a
measurement-based skin reflectance model", fit two Torrance–Sparrow lobes per region; Donner
& Jensen and production skin shaders alike use a sharp and a broad lobe): the principled
layer's own GGX lobe is the broad one (roughness ≈ 0.5, the map below) and its clearcoat
the sharp one (the oily film; weight map below, fixed gloss :data:`SHARP_GLOSS`). Both
share skin's F0 ≈ 0.028 (ior 1.4, the ICT materials' ``ior``).

By region (the weights of :func:`shading.skin_appearance.region_weights`):

* the T-zone (forehead, nose) is oilier: smoother broad lobe, stronger sharp lobe (Weyrich
  et al. find the forehead and nose the most specular);
* the lips are glossy: smoothest, with the strongest sharp lobe;
* pores and cavities hold less specular: the broad lobe is rougher and the sharp lobe
  fades with the pit's depth (a specular occlusion).

Per frame the wrinkle mask adds roughness in the creases (:mod:`shading.maps`).
"""

from __future__ import annotations

import numpy as np

BROAD_ROUGHNESS = 0.5
T_ZONE_ROUGHNESS, LIPS_ROUGHNESS, CHEEK_ROUGHNESS, PORE_ROUGHNESS = -0.12, -0.22, 0.04, 0.15
SHARP_WEIGHT = 0.2  # clearcoat weight of the plain skin
T_ZONE_SHARP, LIPS_SHARP = 1.0, 2.0  # relative increases
SHARP_GLOSS = 0.6  # principled clearcoat_gloss: the sharp lobe's width


def _pore_cavity(pores: np.ndarray) -> np.ndarray:
    """0 on the skin, 1 at the bottom of the deepest pits (pores: heights ≤ 0, cm)."""
    deepest = float(-pores.min()) if pores.size and pores.min() < 0 else 1.0
    return np.clip(-pores / max(deepest, 1e-9), 0.0, 1.0)


def t_zone(regions: dict) -> np.ndarray:
    return np.maximum(regions["forehead"], regions["nose_tip"])


def broad_roughness(regions: dict, pores: np.ndarray) -> np.ndarray:
    """(R, R) float32 principled roughness in [0.05, 1]: regions (R, R) by name, pores (R, R) cm."""
    r = BROAD_ROUGHNESS + T_ZONE_ROUGHNESS * t_zone(regions) + LIPS_ROUGHNESS * regions["lips"] \
        + CHEEK_ROUGHNESS * regions["cheeks"] + PORE_ROUGHNESS * _pore_cavity(pores)
    return np.clip(r, 0.05, 1.0).astype(np.float32)


def sharp_weight(regions: dict, pores: np.ndarray) -> np.ndarray:
    """(R, R) float32 clearcoat weight in [0, 1] (the sharp lobe), occluded in pores."""
    w = SHARP_WEIGHT * (1.0 + T_ZONE_SHARP * t_zone(regions) + LIPS_SHARP * regions["lips"])
    return np.clip(w * (1.0 - 0.8 * _pore_cavity(pores)), 0.0, 1.0).astype(np.float32)


__all__ = ["SHARP_GLOSS", "broad_roughness", "sharp_weight", "t_zone"]
