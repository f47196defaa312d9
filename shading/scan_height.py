"""A scan's displacement and specular maps made ready for the skin (fit-scan's side).

**Displacement** (a grey map of the sculpt's detail over its base mesh, in the scan's UVs):

* Its zero is the map's **mid grey**: the Lee Perry-Smith map (8-bit, 4096²) holds 64–255,
  its gutter and most common value is 127 (:data:`MID_GREY`), the skin's median 135.
* Its units are not in the file (ZBrush exports a displacement with a free intensity), so the
  scale is **calibrated against the scan's tangent normal map** (the same sculpt, 1k):
  band-passed, the normal's slope ``−n_x / n_z`` along +u regressed on the height's gradient
  per cm (the scan's median texel size on its surface), likewise along +v; the slope of the
  fit is cm per grey unit (:func:`calibrate_height_scale`).
* The fitted mesh already has the low frequencies and the scan's normal map its ≥ 1 mm
  detail, so what is carried is the map's **finer band**: the height minus its blur at
  :data:`HEIGHT_HIGHPASS_CM` (normalised convolution over the map's skin texels, so the
  gutter does not leak in) — the 4k sculpt's 0.15–1 mm relief, which the 1k normal map cannot
  hold. :mod:`shading.skin_shader` adds it to the procedural pores before the normal map.

**Specular** (a grey specular-intensity map): turned into a relative factor, 1 at the map's
median over its skin texels (:func:`specular_factor`); the sharp lobe's weight is
:data:`shading.skin_specular.SHARP_WEIGHT` times it where the scan has data.
"""

from __future__ import annotations

import numpy as np

MID_GREY = 127.0 / 255.0  # the displacement map's zero: its gutter and most common value
HEIGHT_HIGHPASS_CM = 0.1  # the band above the 1k normal map's texels (≈ 0.5 mm) is carried
_BAND_SIGMAS = (3.0, 20.0)  # texels of the normal map: the band compared (finer: JPEG noise, 1–2 texel SmoothUV offsets)


def skin_mask(height: np.ndarray) -> np.ndarray:
    """(H, W) bool: the displacement map's texels that hold skin: not in the gutter, a patch
    (9 × 9 texels or more) of exact mid grey; skin crosses mid grey on its own in lines."""
    from scipy.ndimage import binary_dilation, binary_erosion

    flat = np.abs(height - MID_GREY) <= 0.5 / 255.0
    return ~binary_dilation(binary_erosion(flat, iterations=4), iterations=4)


def scan_texel_cm(points_cm: np.ndarray, triangles: np.ndarray, uv: np.ndarray, triangle_uv: np.ndarray,
                  resolution: int) -> float:
    """The median side of one texel of a ``resolution``² map on the scan's surface, cm
    (√(3-D area / UV area) per triangle, the median over triangles)."""
    p = np.asarray(points_cm, np.float64)[triangles]
    t = np.asarray(uv, np.float64)[triangle_uv]
    a3 = 0.5 * np.linalg.norm(np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]), axis=1)
    e1, e2 = t[:, 1] - t[:, 0], t[:, 2] - t[:, 0]
    a2 = 0.5 * np.abs(e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0])
    ok = (a2 > 1e-12) & (a3 > 0)
    return float(np.median(np.sqrt(a3[ok] / a2[ok]))) / float(resolution)


def _blur_masked(img: np.ndarray, mask: np.ndarray, sigma: float) -> np.ndarray:
    from scipy.ndimage import gaussian_filter

    m = mask.astype(np.float64)
    num = gaussian_filter(np.where(mask, img, 0.0).astype(np.float64), sigma)
    den = gaussian_filter(m, sigma)
    return np.where(den > 1e-6, num / np.maximum(den, 1e-6), 0.0)


def calibrate_height_scale(height: np.ndarray, normal: np.ndarray, texel_cm_at_normal: float) -> dict:
    """cm per grey unit of ``height`` (H, W) in [0, 1], from the tangent ``normal`` map
    (h, w, 3) unit vectors (x along +u, y along +v) of the same sculpt; H = k·h.

    texel_cm_at_normal: one texel of the normal map's grid on the scan, cm. Returns
    ``{"cm_per_unit", "correlation_u", "correlation_v", "texels"}``; ValueError when the two
    maps do not correlate (> 0.1), i.e. are not of one sculpt or not in one layout."""
    h_res = normal.shape[0]
    k = height.shape[0] // h_res
    if k < 1 or height.shape[0] != k * h_res or height.shape[1] != k * normal.shape[1]:
        raise ValueError(f"the displacement ({height.shape}) is not a multiple of the normal map ({normal.shape})")
    from scipy.ndimage import binary_dilation, binary_erosion

    coarse = height.reshape(h_res, k, -1, k).mean(axis=(1, 3))
    # skin in both maps (the normal map's gutter: patches of flat normals), less a texel where
    # the central differences would reach into a gutter's step
    flat = np.linalg.norm(normal[..., :2], axis=-1) < 0.01
    mask = skin_mask(height).reshape(h_res, k, -1, k).all(axis=(1, 3)) & \
        ~binary_dilation(binary_erosion(flat, iterations=2), iterations=2)
    mask = binary_erosion(mask, iterations=2)
    band = lambda img: _blur_masked(img, mask, _BAND_SIGMAS[0]) - _blur_masked(img, mask, _BAND_SIGMAS[1])  # noqa: E731
    slope_u = -normal[..., 0] / np.maximum(normal[..., 2], 1e-3)
    slope_v = -normal[..., 1] / np.maximum(normal[..., 2], 1e-3)
    grad_u = np.gradient(coarse, axis=1) / texel_cm_at_normal
    grad_v = -np.gradient(coarse, axis=0) / texel_cm_at_normal  # +v is up: rows decrease
    inner = binary_erosion(mask, iterations=int(2 * _BAND_SIGMAS[0]))  # the band-pass is normalised: a margin
    gu, gv, su, sv = (band(a)[inner] for a in (grad_u, grad_v, slope_u, slope_v))
    # robust: the texels where either map has an outlier (seams the other map does not share,
    # the normal map's painted fixes) are left out, 2 % each
    keep = [(np.abs(a) <= np.percentile(np.abs(a), 98)) & (np.abs(b) <= np.percentile(np.abs(b), 98))
            for a, b in ((gu, su), (gv, sv))]
    gu, su, gv, sv = gu[keep[0]], su[keep[0]], gv[keep[1]], sv[keep[1]]
    g, s = np.concatenate([gu, gv]), np.concatenate([su, sv])
    cu, cv = float(np.corrcoef(gu, su)[0, 1]), float(np.corrcoef(gv, sv)[0, 1])
    if min(cu, cv) < 0.1:
        raise ValueError(f"the displacement's gradients do not follow the normal map (correlation "
                         f"{cu:.2f} along u, {cv:.2f} along v): not one sculpt in one UV layout")
    return {"cm_per_unit": float((g @ s) / (g @ g)), "correlation_u": cu, "correlation_v": cv,
            "texels": int(inner.sum())}


def height_detail_cm(height: np.ndarray, cm_per_unit: float, texel_cm: float,
                     highpass_cm: float = HEIGHT_HIGHPASS_CM) -> np.ndarray:
    """(H, W, 1) float32 cm: the displacement's band finer than ``highpass_cm`` (module
    docstring), 0 off the skin. texel_cm: one texel of ``height``'s own grid on the scan."""
    mask = skin_mask(height)
    h = (height.astype(np.float64) - MID_GREY) * cm_per_unit
    detail = h - _blur_masked(h, mask, max(highpass_cm / max(texel_cm, 1e-9), 0.5))
    return np.where(mask, detail, 0.0).astype(np.float32)[..., None]


def specular_factor(specular: np.ndarray) -> tuple[np.ndarray, float]:
    """((H, W, 1) float32 factor, 1 at the median of the skin texels; the median) of a grey
    specular map (H, W[, C]) in [0, 1]. Skin texels: not the flat grey of the gutter."""
    s = np.asarray(specular, np.float64)
    s = s[..., 0] if s.ndim == 3 else s
    values, counts = np.unique(np.round(s * 255.0).astype(np.int64), return_counts=True)
    gutter = values[np.argmax(counts)] / 255.0 if counts.max() > 0.05 * s.size else -1.0
    skin = np.abs(s - gutter) > 0.5 / 255.0
    median = float(np.median(s[skin])) if skin.any() else 1.0
    return (s / max(median, 1e-6)).astype(np.float32)[..., None], median


__all__ = ["MID_GREY", "HEIGHT_HIGHPASS_CM", "calibrate_height_scale", "height_detail_cm", "scan_texel_cm",
           "skin_mask", "specular_factor"]
