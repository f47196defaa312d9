"""Colour management: the one place where colour-science is called.

Working space: linear Rec.709 / sRGB primaries, D65 (Mitsuba's ``*_rgb``
variants). Display: the sRGB transfer function (IEC 61966-2-1), not a gamma
2.2 approximation.
"""

from __future__ import annotations

import warnings

import numpy as np

with warnings.catch_warnings():
    # colour-science warns at import about optional SciPy/Matplotlib features we do not use.
    warnings.simplefilter("ignore")
    import colour

WORKING_SPACE = "sRGB"  # linear; primaries and white point of ITU-R BT.709


def working_chromaticities() -> tuple[float, ...]:
    """(rx, ry, gx, gy, bx, by, wx, wy) of the working space, for EXR metadata."""
    cs = colour.RGB_COLOURSPACES[WORKING_SPACE]
    return tuple(float(v) for v in np.concatenate([cs.primaries.ravel(), cs.whitepoint]))


def cct_to_linear_srgb(kelvin: float) -> np.ndarray:
    """Linear working-space RGB of a black-body-like white at ``kelvin`` with
    luminance 1 (USD's ``colorTemperature``). Valid 1667 K – 25000 K."""
    if not (1667.0 <= kelvin <= 25000.0):
        raise ValueError(f"colour temperature {kelvin} K is outside 1667..25000 K")
    xy = colour.temperature.CCT_to_xy(kelvin, method="Kang 2002")
    xyz = colour.xy_to_XYZ(xy)  # Y = 1
    rgb = colour.XYZ_to_RGB(xyz, WORKING_SPACE)
    return np.asarray(rgb, dtype=np.float64)


def linear_to_display(rgb: np.ndarray, exposure: float = 0.0) -> np.ndarray:
    """Linear working-space RGB (…, 3) → 8-bit sRGB display values (…, 3) uint8.

    Values are scaled by ``2**exposure``, clipped to [0, 1] (no tone curve),
    then sRGB-encoded."""
    scaled = np.clip(np.asarray(rgb, dtype=np.float64) * 2.0 ** exposure, 0.0, 1.0)
    encoded = colour.cctf_encoding(scaled, function="sRGB")
    return np.round(encoded * 255.0).astype(np.uint8)


def srgb_to_linear(encoded: np.ndarray) -> np.ndarray:
    """sRGB-encoded values in [0, 1] → linear (the IEC 61966-2-1 decoding), float32."""
    return colour.cctf_decoding(np.asarray(encoded, dtype=np.float64), function="sRGB").astype(np.float32)


def display_to_linear(values: np.ndarray) -> np.ndarray:
    """8-bit sRGB display values → linear working-space floats (inverse of the above)."""
    return colour.cctf_decoding(np.asarray(values, dtype=np.float64) / 255.0, function="sRGB")
