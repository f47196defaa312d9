"""A DomeLight's latlong texture, read and checked: what an HDRI file must be to light a shot.

The shot reader (:mod:`pipeline.shot.lights`) calls :func:`read_latlong` once to
refuse a bad file before the first frame; the scene build
(:mod:`pipeline.scene.emitters`) calls it again for the pixels it hands Mitsuba.

Refused, as a :class:`ShotError` naming the shot file, the DomeLight prim and the
texture: a file OpenImageIO cannot read, an image that is not 2:1 (a latlong map
is 2N × N, UsdLux and OpenEXR say so), fewer than three channels, and NaN or
infinite pixels (one would make Mitsuba's sampling distribution NaN and blacken
or speckle every frame). Tiny negatives, which lossy EXR compression leaves
around zero, are clamped to 0: radiance cannot be negative and Mitsuba's
luminance warp needs weights ≥ 0.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from pipeline.shot.data import shot_error


def read_latlong(shot_path, prim_path, texture: str | Path) -> np.ndarray:
    """(H, W, 3) float32 linear radiance of the latlong image ``texture``
    (row 0 = the +Y pole, OpenEXR's latlong layout), negatives clamped to 0.
    Raises ShotError naming ``shot_path``, ``prim_path`` and the file."""
    import OpenImageIO as oiio

    where = f"inputs:texture:file '{texture}'"
    image = oiio.ImageInput.open(str(texture))
    if image is None:
        raise shot_error(shot_path, prim_path, f"{where} cannot be read: {oiio.geterror() or 'unknown format'}")
    try:
        spec = image.spec()
        w, h, channels = spec.width, spec.height, spec.nchannels
        if w != 2 * h:
            raise shot_error(shot_path, prim_path, f"{where} is {w}x{h}: a latlong environment must be 2:1 "
                                                   f"(width = 2 × height, e.g. {2 * h}x{h})")
        if channels < 3:
            raise shot_error(shot_path, prim_path, f"{where} has {channels} channel(s); an environment needs R, G, B")
        pixels = image.read_image(0, 0, 0, 3, oiio.FLOAT)
    finally:
        image.close()
    if pixels is None:
        raise shot_error(shot_path, prim_path, f"{where} cannot be read: {oiio.geterror()}")
    pixels = np.asarray(pixels, dtype=np.float32).reshape(h, w, 3)
    bad = ~np.isfinite(pixels)
    if bad.any():
        y, x, _ = np.argwhere(bad)[0]
        raise shot_error(shot_path, prim_path, f"{where} has {int(bad.any(axis=-1).sum())} NaN or infinite "
                                               f"pixel(s), the first at x={x}, y={y} ({pixels[y, x].tolist()})")
    return np.maximum(pixels, 0.0)


__all__ = ["read_latlong"]
