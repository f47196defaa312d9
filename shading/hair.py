"""Hair fibres as Mitsuba's ``hair`` BSDF (Chiang, Bitterli, Tappan and Burley 2016).

A strand group's pigment is either melanin (eumelanin, pheomelanin: Mitsuba's
concentrations; dark brown ≈ 1.3 / 0.2, blond ≈ 0.3 / 0.1, vellus ≈ 0.1 / 0.05) or a
colour (linear Rec.709 reflectance of the fibre), turned into the absorption
coefficient σ_a that gives that colour after multiple scattering at azimuthal roughness
β_n (the paper's fit, eq. 9). Roughness, cuticle tilt and index are the paper's
defaults unless a strand group says otherwise.
"""

from __future__ import annotations

import numpy as np

# Mitsuba 3.9's own defaults (the paper's): β_m, β_n, α (degrees), η
LONGITUDINAL_ROUGHNESS = 0.3
AZIMUTHAL_ROUGHNESS = 0.3
CUTICLE_TILT_DEGREES = 2.0
HAIR_ETA = 1.55
DEFAULT_EUMELANIN = 1.3  # dark brown, when a curves prim authors no pigment
DEFAULT_PHEOMELANIN = 0.2


def sigma_a_from_colour(colour, beta_n: float = AZIMUTHAL_ROUGHNESS) -> np.ndarray:
    """(3,) absorption per unit fibre diameter that makes a fibre look ``colour`` (3,)
    linear RGB in (0, 1], after Chiang et al. 2016 eq. 9 (the polynomial in β_n)."""
    c = np.clip(np.asarray(colour, np.float64), 1e-4, 1.0)
    b = beta_n
    denom = 5.969 - 0.215 * b + 2.532 * b ** 2 - 10.73 * b ** 3 + 5.574 * b ** 4 + 0.245 * b ** 5
    return (np.log(c) / denom) ** 2


def hair_bsdf(eumelanin: float | None = None, pheomelanin: float | None = None, colour=None,
              longitudinal_roughness: float = LONGITUDINAL_ROUGHNESS,
              azimuthal_roughness: float = AZIMUTHAL_ROUGHNESS) -> dict:
    """The Mitsuba ``hair`` BSDF dict: melanin when either concentration is given, else
    the ``colour``'s absorption, else the default dark brown."""
    bsdf = {"type": "hair", "longitudinal_roughness": float(longitudinal_roughness),
            "azimuthal_roughness": float(azimuthal_roughness), "scale_tilt": CUTICLE_TILT_DEGREES,
            "int_ior": HAIR_ETA}
    if eumelanin is None and pheomelanin is None and colour is not None:
        bsdf["sigma_a"] = {"type": "rgb", "value": sigma_a_from_colour(colour, azimuthal_roughness).tolist()}
        return bsdf
    bsdf["eumelanin"] = float(DEFAULT_EUMELANIN if eumelanin is None else eumelanin)
    bsdf["pheomelanin"] = float(DEFAULT_PHEOMELANIN if pheomelanin is None else pheomelanin)
    return bsdf


__all__ = ["hair_bsdf", "sigma_a_from_colour", "DEFAULT_EUMELANIN", "DEFAULT_PHEOMELANIN"]
