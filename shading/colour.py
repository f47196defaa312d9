"""Colour management: the one place where colour-science and OpenColorIO are called.

Working space: linear Rec.709 / sRGB primaries, D65 (Mitsuba's ``*_rgb``
variants). EXRs stay in it (scene-linear, with its chromaticities); only the
8-bit display images (PNG previews, contact sheets, the turntable MP4, the diff
report's pictures) go through a *view* (:func:`linear_to_display`):

* ``sRGB`` (:data:`DEFAULT_VIEW`): clip to [0, 1], then the sRGB transfer
  function (IEC 61966-2-1, not a gamma 2.2 approximation), by colour-science.
  No tone curve: what is above 1.0 clips.
* a view of :data:`OCIO_DISPLAY` in OpenColorIO's built-in ACES CG config
  :data:`OCIO_CONFIG` (:func:`display_views` lists them), e.g.
  ``ACES 2.0 - SDR 100 nits (Rec.709)``, which rolls highlights off instead of
  clipping them. The config is compiled into OpenColorIO, which the
  OpenImageIO wheel links: no file to ship or find. Its input space is
  :data:`OCIO_WORKING_SPACE`, the config's name for our working space.
"""

from __future__ import annotations

import functools
import warnings

import numpy as np
import OpenImageIO as oiio

with warnings.catch_warnings():
    # colour-science warns at import about optional SciPy/Matplotlib features we do not use.
    warnings.simplefilter("ignore")
    import colour

WORKING_SPACE = "sRGB"  # linear; primaries and white point of ITU-R BT.709

# The display side. The config is named with its version, not ``ocio://cg-config-latest``:
# "latest" moves with OpenColorIO releases, and the previews would change with it.
OCIO_CONFIG = "ocio://cg-config-v4.0.0_aces-v2.0_ocio-v2.5"
OCIO_DISPLAY = "sRGB - Display"  # the PNGs are tagged sRGB (pipeline/output/image_io.py)
OCIO_WORKING_SPACE = "Linear Rec.709 (sRGB)"  # = WORKING_SPACE, by the config's name
SRGB_VIEW = "sRGB"  # colour-science's transfer function, no OCIO
DEFAULT_VIEW = SRGB_VIEW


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


@functools.cache
def display_views() -> tuple[str, ...]:
    """The views :func:`linear_to_display` knows: ``sRGB`` first, then the views of
    :data:`OCIO_DISPLAY` in :data:`OCIO_CONFIG`, in the config's order."""
    config = oiio.ColorConfig(OCIO_CONFIG)
    views = tuple(config.getViewNames(OCIO_DISPLAY)) if config.getNumDisplays() else ()
    if not views:  # an OpenImageIO built without OpenColorIO, or a config it lacks
        warnings.warn(f"facerender: OpenImageIO has no OpenColorIO config {OCIO_CONFIG} "
                      f"({config.geterror() or 'no displays'}); only the '{SRGB_VIEW}' view is available")
    return (SRGB_VIEW, *views)


def check_view(view: str, where: str = "view") -> str:
    """``view`` when :func:`display_views` has it, else ValueError naming ``where`` and the choices."""
    views = display_views()
    if view not in views:
        raise ValueError(f"{where} {view!r} is not a display view; choose one of: "
                         + ", ".join(repr(v) for v in views))
    return view


def linear_to_display(rgb: np.ndarray, exposure: float = 0.0, view: str = DEFAULT_VIEW) -> np.ndarray:
    """Linear working-space RGB (…, 3) → 8-bit display values (…, 3) uint8 for an
    sRGB display, through ``view`` (:func:`display_views`).

    Values are scaled by ``2**exposure`` first. ``sRGB``: clipped to [0, 1] (no tone
    curve), then sRGB-encoded by colour-science. Any other view: OpenColorIO's
    display-view transform from :data:`OCIO_WORKING_SPACE` to :data:`OCIO_DISPLAY`;
    its output, clipped to [0, 1], is rounded to 8 bits. NaN shows black."""
    scaled = np.asarray(rgb, dtype=np.float64) * 2.0 ** exposure
    if view == SRGB_VIEW:
        encoded = colour.cctf_encoding(np.clip(scaled, 0.0, 1.0), function="sRGB")
    else:
        encoded = _ocio_display(scaled, check_view(view))
    return np.round(np.nan_to_num(np.clip(encoded, 0.0, 1.0), nan=0.0) * 255.0).astype(np.uint8)


def _ocio_display(rgb: np.ndarray, view: str) -> np.ndarray:
    """(…, 3) linear working-space float → the same shape through OCIO's ``view``."""
    if rgb.shape[-1:] != (3,):
        raise ValueError(f"expected (..., 3) RGB, got shape {rgb.shape}")
    flat = np.ascontiguousarray(rgb.reshape(1, -1, 3), dtype=np.float32)
    if flat.shape[1] == 0:
        return rgb
    # A NaN or inf would spread through OCIO's fixed functions; NaN shows black as in the
    # sRGB view, +inf as the brightest half-float (what an EXR could have held).
    flat = np.nan_to_num(flat, nan=0.0, posinf=65504.0, neginf=-65504.0)
    src = oiio.ImageBuf(oiio.ImageSpec(flat.shape[1], 1, 3, "float"))
    src.set_pixels(oiio.ROI(), flat)
    out = oiio.ImageBufAlgo.ociodisplay(src, OCIO_DISPLAY, view, fromspace=OCIO_WORKING_SPACE,
                                        unpremult=False, colorconfig=OCIO_CONFIG)
    if out.has_error:
        raise RuntimeError(f"OpenColorIO view {view!r} ({OCIO_CONFIG}) failed: {out.geterror()}")
    return np.asarray(out.get_pixels(oiio.FLOAT), dtype=np.float64).reshape(rgb.shape)


def srgb_to_linear(encoded: np.ndarray) -> np.ndarray:
    """sRGB-encoded values in [0, 1] → linear (the IEC 61966-2-1 decoding), float32."""
    return colour.cctf_decoding(np.asarray(encoded, dtype=np.float64), function="sRGB").astype(np.float32)


def display_to_linear(values: np.ndarray) -> np.ndarray:
    """8-bit sRGB display values → linear working-space floats (inverse of the above)."""
    return colour.cctf_decoding(np.asarray(values, dtype=np.float64) / 255.0, function="sRGB")
