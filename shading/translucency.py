"""Translucent shells at ``final`` quality: a short-mean-free-path scattering volume inside a
closed, non-skin mesh (the teeth) or a side of one (the ICT mouth's lining, which closes
the head with the skin), behind the skin's half-coated boundary.

A material asks for it with ``uniform float3 facerender:translucency:meanFreePathMm`` on
its Material prim (R, G, B diffuse mean free paths, mm); at ``preview`` it is ignored (the
surface alone, as authored). At ``final`` its BSDF becomes
:func:`shading.materials.skin_final_surface` around the material's own surface (its
per-vertex colour, enamel's gloss and clear coat): half the light meets that layer, half
enters a homogeneous medium of the material's ``diffuseColor`` (set up by the same
van de Hulst / Christensen–Burley inversion and boundary calibration as the skin's,
:mod:`shading.materials`), so thin parts — an incisor's edge, 1–2 mm of enamel — let light
through and show the dark of the mouth behind them, as teeth do.

Why a volume and not a coat: the translucency of a tooth is light that crosses it, which a
coated opaque surface cannot give; the mesh is closed (each ICT tooth is a closed shell), so
its interior is well defined. The medium is one colour per material: the per-vertex colour
stays on the surface layer. The mouth's lining is tissue like the skin around it, with
skin's mean free paths: a walk that enters the head through the lining scatters in this
medium, one that enters through the face in the skin's, and either may leave through the
other side (Mitsuba follows the medium of the surface a path last crossed).

The ICT teeth's mean free paths follow Fried, Glena, Featherstone and Seka (1995), "Nature
of light scattering in dental enamel and dentin at visible and near-infrared wavelengths"
(Applied Optics 34(7)): scattering coefficients of ~100 cm⁻¹ (enamel) and ~260 cm⁻¹ (dentin)
at 543 nm with strongly forward phase functions (g ≈ 0.96 and 0.93) give transport mean free
paths of about 2.4 mm and 0.55 mm; a whole tooth, enamel over dentin, is set between, near
1 mm, shorter in blue (enamel scatters short wavelengths more: the incisal edge's blue
opalescence).
"""

from __future__ import annotations

import numpy as np

from shading.materials import calibrated_albedo, single_scattering_albedo, skin_final_surface

TRANSLUCENCY_ATTRIBUTE = "facerender:translucency:meanFreePathMm"


def translucent_surface(surface: dict) -> dict:
    """The boundary of a translucent shell around its surface BSDF dict ``surface``: the
    skin's blend of that layer and an index-matched entry into the volume."""
    return skin_final_surface(surface)


def translucent_medium(albedo, mean_free_path_mm, meters_per_unit: float = 0.01) -> dict:
    """A Mitsuba ``homogeneous`` medium, in stage units (``meters_per_unit`` m each), whose
    multiple scattering behind :func:`translucent_surface` renders as the linear RGB
    ``albedo`` with the diffuse mean free paths ``mean_free_path_mm`` (3,), mm.

    σt = 1 / (d · (1.9 − A + 3.5 (A − 0.8)²)) with A the calibrated albedo, and the
    single-scattering albedo from van de Hulst's inversion (see shading.materials)."""
    A = np.clip(calibrated_albedo(albedo), 1e-3, 0.999)
    d_units = np.asarray(mean_free_path_mm, np.float64) * (0.001 / meters_per_unit)
    sigma_t = 1.0 / (d_units * (1.9 - A + 3.5 * (A - 0.8) ** 2))
    top = float(sigma_t.max())  # an RGB value <= 1: the magnitude goes into scale
    return {"type": "homogeneous", "sigma_t": {"type": "rgb", "value": (sigma_t / top).tolist()},
            "scale": top, "albedo": {"type": "rgb", "value": single_scattering_albedo(A).tolist()},
            "phase": {"type": "isotropic"}}


__all__ = ["TRANSLUCENCY_ATTRIBUTE", "translucent_medium", "translucent_surface"]
