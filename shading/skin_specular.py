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


def pore_cavity(pores: np.ndarray) -> np.ndarray:
    """0 on the skin, 1 at the bottom of the deepest pits (pores: heights ≤ 0, cm)."""
    deepest = float(-pores.min()) if pores.size and pores.min() < 0 else 1.0
    return np.clip(-pores / max(deepest, 1e-9), 0.0, 1.0)


def t_zone(regions: dict) -> np.ndarray:
    return np.maximum(regions["forehead"], regions["nose_tip"])


def broad_roughness(regions: dict, pores: np.ndarray) -> np.ndarray:
    """(R, R) float32 principled roughness in [0.05, 1]: regions (R, R) by name, pores (R, R) cm."""
    r = BROAD_ROUGHNESS + T_ZONE_ROUGHNESS * t_zone(regions) + LIPS_ROUGHNESS * regions["lips"] \
        + CHEEK_ROUGHNESS * regions["cheeks"] + PORE_ROUGHNESS * pore_cavity(pores)
    return np.clip(r, 0.05, 1.0).astype(np.float32)


def sharp_weight(regions: dict, pores: np.ndarray) -> np.ndarray:
    """(R, R) float32 clearcoat weight in [0, 1] (the sharp lobe), occluded in pores."""
    w = SHARP_WEIGHT * (1.0 + T_ZONE_SHARP * t_zone(regions) + LIPS_SHARP * regions["lips"])
    return np.clip(w * (1.0 - 0.8 * pore_cavity(pores)), 0.0, 1.0).astype(np.float32)




#: Broad-lobe roughness per doubling of the scan's specular intensity over the region model's
#: (ours: the scan's map gives intensity, not width; shinier skin is taken as also smoother)
SCAN_ROUGHNESS_PER_DOUBLING = 0.06


def with_scanned_specular(sharp: np.ndarray, rough: np.ndarray, regions: dict, pores: np.ndarray,
                          scan_sharp: np.ndarray, coverage: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(sharp weight, broad roughness) (R, R) float32 with a scanned specular map where the
    scan has data: ``scan_sharp`` (R, R) the sharp lobe's weight the scan implies
    (:data:`SHARP_WEIGHT` × its intensity over its median, ``pipeline/scan_textures.py``),
    ``coverage`` (R, R) in [0, 1] the feathered weight of the scan's data. The scan replaces
    the region factors of the sharp lobe (its own T-zone and lips are in it; the pores still
    occlude it), and where it is shinier or duller than the region model the broad lobe is
    smoother or rougher by :data:`SCAN_ROUGHNESS_PER_DOUBLING` per doubling."""
    c = np.clip(coverage, 0.0, 1.0)
    cavity = pore_cavity(pores)
    region_factor = 1.0 + T_ZONE_SHARP * t_zone(regions) + LIPS_SHARP * regions["lips"]
    scan_factor = np.clip(scan_sharp / SHARP_WEIGHT, 0.125, 8.0)
    sharp_scan = np.clip(scan_sharp * (1.0 - 0.8 * cavity), 0.0, 1.0)
    rough_scan = rough - SCAN_ROUGHNESS_PER_DOUBLING * np.log2(scan_factor / region_factor)
    return ((sharp + c * (sharp_scan - sharp)).astype(np.float32),
            np.clip(rough + c * (rough_scan - rough), 0.05, 1.0).astype(np.float32))


__all__ = ["SHARP_GLOSS", "SHARP_WEIGHT", "broad_roughness", "pore_cavity", "sharp_weight", "t_zone",
           "with_scanned_specular"]
