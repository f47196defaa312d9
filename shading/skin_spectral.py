"""Skin reflectance from melanin and haemoglobin: a two-layer spectral model and its RGB table.

The appearance model of Jimenez et al. 2010 ("A practical appearance model for dynamic
facial color", SIGGRAPH Asia) describes skin colour by two chromophore maps — the
epidermis's melanin and the dermis's haemoglobin — and turns them into colour through a
spectral two-layer skin model (theirs: Donner & Jensen 2006, "A spectral BSSRDF for
shading human skin"), precomputed as a 2-D table. This module does the same, with these
absorption data (all cm⁻¹ unless said):

* eumelanin ``µa = 6.6e11 · λ⁻³·³³`` and pheomelanin ``µa = 2.9e14 · λ⁻⁴·⁷⁵`` (λ in nm;
  S. Jacques, OMLC "Skin optics summary", the fits Donner & Jensen 2006 use), mixed
  :data:`EUMELANIN_SHARE` : 1 − that;
* whole blood of 150 g/L haemoglobin, fully oxygenated:
  ``µa = ln 10 · ε_HbO2(λ) · 150 / 64500`` (Prahl's tabulated ε,
  :data:`HBO2_EXTINCTION`);
* the bloodless tissue baseline ``0.244 + 85.3 · exp(−(λ − 154) / 66.2)`` and reduced
  scattering ``µs' = 8.3 (λ/1000)⁻¹ + 1.7 (λ/1000)⁻⁴`` (Jacques 2008, as in
  :func:`shading.maps.skin_penetration_depth_cm`).

Layers: an epidermis :data:`EPIDERMIS_CM` thick whose absorption is melanin volume
fraction ``Cm`` of melanosomes plus the baseline, over a semi-infinite dermis whose
absorption is blood volume fraction ``Ch`` plus the baseline. Where this departs from
Donner & Jensen: each layer's reflectance and transmittance come from Kubelka–Munk
theory (``K = 2 µa``, ``S = 0.75 µs'``; the finite layer by the hyperbolic solution,
the dermis by ``R∞``) and the layers are composed by the Kubelka formula
``R = R₁ + T₁² R₂ / (1 − R₁ R₂)``, not by multipole diffusion and convolution; there is
no deoxy-haemoglobin (one blood oxygenation) and no β-carotene; the surface's own
Fresnel reflection is the BSDF's specular lobe, not part of this table. The
reflectance spectrum, 380–780 nm every 10 nm, becomes linear Rec.709 under D65 through
colour-science, as :func:`shading.maps.blush_tint` does.

:func:`appearance_lut` tabulates it on a grid of ``Cm`` × ``Ch``
(:data:`MELANIN_RANGE`, :data:`BLOOD_RANGE`); :mod:`shading.maps` looks the table up
per texel and per frame (bilinearly), so a flush is more haemoglobin, not a tint.
"""

from __future__ import annotations

import functools

import numpy as np

from shading.colour import WORKING_SPACE, colour

#: Molar extinction coefficient of oxy-haemoglobin, cm⁻¹/M, 380–780 nm every
#: 10 nm (S. Prahl, OMLC, compiled from W. B. Gratzer and N. Kollias).
HBO2_EXTINCTION = {
    380: 109564, 390: 167748, 400: 266232, 410: 466840, 420: 480360, 430: 246072,
    440: 102580, 450: 62816, 460: 44480, 470: 33209.2, 480: 26629.2, 490: 23684.4,
    500: 20932.8, 510: 20035.2, 520: 24202.4, 530: 39956.8, 540: 53236, 550: 43016,
    560: 32613.2, 570: 44496, 580: 50104, 590: 14400.8, 600: 3200, 610: 1506,
    620: 942, 630: 610, 640: 442, 650: 368, 660: 319.6, 670: 294, 680: 277.6,
    690: 276, 700: 290, 710: 314, 720: 348, 730: 390, 740: 446, 750: 518,
    760: 586, 770: 650, 780: 710,
}
HB_G_PER_L, HB_G_PER_MOL = 150.0, 64500.0  # whole blood: haemoglobin concentration, molar mass

EPIDERMIS_CM = 0.01  # 100 µm of epidermis over the dermis (Donner & Jensen 2006: 0.25 mm whole, 0.1 of it epidermis)
EUMELANIN_SHARE = 0.7  # Donner & Jensen's β, the brown-black share of the melanin
MELANIN_RANGE = (0.0, 0.5)  # epidermal melanosome volume fraction Cm (light skin ~0.01–0.05; dark ~0.2–0.5)
BLOOD_RANGE = (0.0, 0.2)  # dermal blood volume fraction Ch (Jacques: ~0.002 bloodless–0.05 flushed; lips more)
LUT_MELANIN, LUT_BLOOD = 64, 64  # table entries per axis, spaced by the square root of each fraction:
# light skin and resting blood sit at the low end, where the colour changes fastest
WAVELENGTHS_NM = np.arange(380.0, 781.0, 10.0)


def _absorption(wl: np.ndarray) -> dict[str, np.ndarray]:
    eps = np.interp(wl, sorted(HBO2_EXTINCTION), [HBO2_EXTINCTION[k] for k in sorted(HBO2_EXTINCTION)])
    return {
        "melanin": EUMELANIN_SHARE * 6.6e11 * wl ** -3.33 + (1.0 - EUMELANIN_SHARE) * 2.9e14 * wl ** -4.75,
        "blood": np.log(10.0) * eps * HB_G_PER_L / HB_G_PER_MOL,
        "baseline": 0.244 + 85.3 * np.exp(-(wl - 154.0) / 66.2),
        "scattering": 8.3 * (wl / 1000.0) ** -1 + 1.7 * (wl / 1000.0) ** -4,
    }


def _km_layer(mua: np.ndarray, mus_r: np.ndarray, thickness_cm: float | None):
    """Kubelka–Munk reflectance and transmittance of a layer (None: semi-infinite, T = 0)."""
    K, S = 2.0 * mua, 0.75 * mus_r
    a = 1.0 + K / S
    b = np.sqrt(a * a - 1.0)
    if thickness_cm is None:
        return a - b, np.zeros_like(a)
    bsd = b * S * thickness_cm
    denom = a * np.sinh(bsd) + b * np.cosh(bsd)
    return np.sinh(bsd) / denom, b / denom


def reflectance_spectrum(melanin, blood) -> np.ndarray:
    """Diffuse reflectance of skin, (..., 41) over :data:`WAVELENGTHS_NM`.

    melanin: epidermal melanosome volume fraction Cm; blood: dermal blood volume fraction
    Ch (broadcastable arrays, fractions in [0, 1]). Module docstring: the model."""
    cm = np.asarray(melanin, np.float64)[..., None]
    ch = np.asarray(blood, np.float64)[..., None]
    if np.any((cm < 0) | (cm > 1) | (ch < 0) | (ch > 1)) or not (np.isfinite(cm).all() and np.isfinite(ch).all()):
        raise ValueError("melanin and blood volume fractions must be finite and in [0, 1]")
    ab = _absorption(WAVELENGTHS_NM)
    mua_epi = cm * ab["melanin"] + (1.0 - cm) * ab["baseline"]
    mua_der = ch * ab["blood"] + (1.0 - ch) * ab["baseline"]
    r1, t1 = _km_layer(mua_epi, ab["scattering"], EPIDERMIS_CM)
    r2, _ = _km_layer(mua_der, ab["scattering"] + 0.0 * ch, None)
    return r1 + t1 * t1 * r2 / (1.0 - r1 * r2)


@functools.cache
def _rgb_matrix() -> np.ndarray:
    """(41, 3): reflectance spectrum → linear Rec.709 under D65 (white reflector → (1, 1, 1))."""
    shape = colour.SpectralShape(380, 780, 10)
    cmfs = colour.MSDS_CMFS["CIE 1931 2 Degree Standard Observer"].copy().align(shape)
    d65 = colour.SDS_ILLUMINANTS["D65"].copy().align(shape)
    cs = colour.RGB_COLOURSPACES[WORKING_SPACE]
    weights = cmfs.values * d65.values[:, None]  # (41, 3) XYZ per unit reflectance
    weights = weights / weights[:, 1].sum()
    to_rgb = np.asarray(cs.matrix_XYZ_to_RGB, np.float64)
    m = weights @ to_rgb.T
    return m / m.sum(axis=0, keepdims=True)  # exact white: D65 is the space's white point


def skin_rgb(melanin, blood) -> np.ndarray:
    """(..., 3) linear Rec.709 albedo of skin with melanin fraction ``melanin`` and blood
    fraction ``blood`` (:func:`reflectance_spectrum` integrated under D65)."""
    return reflectance_spectrum(melanin, blood) @ _rgb_matrix()


@functools.cache
def appearance_lut() -> np.ndarray:
    """(LUT_MELANIN, LUT_BLOOD, 3) float32 linear albedo on the grid
    ``Cm = lo + (hi − lo) · (i / (n − 1))²`` per axis (:data:`MELANIN_RANGE`, :data:`BLOOD_RANGE`)."""
    cm = MELANIN_RANGE[0] + (MELANIN_RANGE[1] - MELANIN_RANGE[0]) * np.linspace(0, 1, LUT_MELANIN) ** 2
    ch = BLOOD_RANGE[0] + (BLOOD_RANGE[1] - BLOOD_RANGE[0]) * np.linspace(0, 1, LUT_BLOOD) ** 2
    return skin_rgb(cm[:, None], ch[None, :]).astype(np.float32)


def lut_lookup_np(melanin, blood) -> np.ndarray:
    """Bilinear lookup of :func:`appearance_lut` (clamped to its ranges), (..., 3) float32:
    the NumPy reference of the per-frame drjit lookup in :mod:`shading.maps`."""
    lut = appearance_lut()
    x = np.sqrt(np.clip((np.asarray(melanin, np.float32) - np.float32(MELANIN_RANGE[0]))
                        * np.float32(1.0 / (MELANIN_RANGE[1] - MELANIN_RANGE[0])), 0, 1)) * np.float32(LUT_MELANIN - 1)
    y = np.sqrt(np.clip((np.asarray(blood, np.float32) - np.float32(BLOOD_RANGE[0]))
                        * np.float32(1.0 / (BLOOD_RANGE[1] - BLOOD_RANGE[0])), 0, 1)) * np.float32(LUT_BLOOD - 1)
    i = np.minimum(x.astype(np.int64), LUT_MELANIN - 2)
    j = np.minimum(y.astype(np.int64), LUT_BLOOD - 2)
    fx, fy = (x - i)[..., None], (y - j)[..., None]
    top = lut[i, j] * (1 - fx) + lut[i + 1, j] * fx
    bot = lut[i, j + 1] * (1 - fx) + lut[i + 1, j + 1] * fx
    return (top * (1 - fy) + bot * fy).astype(np.float32)


def fit_chromophores(tone_linear) -> tuple[float, float]:
    """The (melanin, blood) fractions whose :func:`skin_rgb` is nearest ``tone_linear`` in
    chromaticity and lightness (a least-squares search over the table, refined on a finer
    grid around the best entry): the base a face's maps vary around."""
    tone = np.asarray(tone_linear, np.float64).reshape(3)
    target = np.log(np.maximum(tone, 1e-4))

    def best(cm, ch):
        rgb = skin_rgb(cm[:, None], ch[None, :])
        err = ((np.log(np.maximum(rgb, 1e-4)) - target) ** 2).sum(-1)
        i, j = np.unravel_index(np.argmin(err), err.shape)
        return cm[i], ch[j]

    cm, ch = best(np.linspace(*MELANIN_RANGE, 101), np.linspace(*BLOOD_RANGE, 101))
    dm, dh = (MELANIN_RANGE[1] - MELANIN_RANGE[0]) / 100, (BLOOD_RANGE[1] - BLOOD_RANGE[0]) / 100
    cm, ch = best(np.clip(np.linspace(cm - dm, cm + dm, 41), *MELANIN_RANGE),
                  np.clip(np.linspace(ch - dh, ch + dh, 41), *BLOOD_RANGE))
    return float(cm), float(ch)


__all__ = ["HBO2_EXTINCTION", "HB_G_PER_L", "HB_G_PER_MOL", "MELANIN_RANGE", "BLOOD_RANGE", "LUT_MELANIN", "LUT_BLOOD", "WAVELENGTHS_NM", "appearance_lut",
           "fit_chromophores", "lut_lookup_np", "reflectance_spectrum", "skin_rgb"]
