"""Image files on disk: EXR frames and PNG previews, written atomically.

Every write goes to a temporary name in the target folder and is renamed into
place only once the file is complete and flushed, so a crash, a full disk or
a kill mid-write never leaves a truncated image under a final name. OpenImageIO
does the encoding; nothing here writes pixels by hand.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import OpenImageIO as oiio


class ImageWriteError(OSError):
    """An image could not be written; the message names the file and OIIO's reason."""


def _temporary_name(path: Path) -> Path:
    # Same folder (so the rename is atomic), same extension (so OIIO picks the
    # format), hidden, and unique per process.
    return path.with_name(f".{path.stem}.tmp{os.getpid()}{path.suffix}")


def _write_atomic(path: Path, spec: oiio.ImageSpec, pixels: np.ndarray) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = _temporary_name(path)
    try:
        out = oiio.ImageOutput.create(str(tmp))
        if out is None:
            raise ImageWriteError(f"{path}: OpenImageIO cannot write this format: {oiio.geterror()}")
        if not out.open(str(tmp), spec):
            raise ImageWriteError(f"{path}: cannot open for writing: {out.geterror()}")
        ok = out.write_image(np.ascontiguousarray(pixels))
        ok = out.close() and ok and not out.has_error
        if not ok:
            raise ImageWriteError(f"{path}: write failed: {out.geterror() or oiio.geterror()}")
        with open(tmp, "rb+") as fh:  # data on disk before the name points at it
            os.fsync(fh.fileno())
        # OpenEXR's writer can report success for a file the OS cut short (a
        # full disk, a quota): only a file that decodes completely gets the name.
        try:
            read_image(tmp)
        except OSError as exc:
            raise ImageWriteError(f"{path}: the written file does not read back ({exc}); "
                                  "is the disk full?") from None
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    return path


def write_exr(path: str | Path, rgba: np.ndarray, metadata: dict | None = None) -> Path:
    """Write a half-float RGBA EXR with ZIP compression, atomically.

    rgba: (H, W, 4) float, linear working space, alpha = coverage.
    metadata: header attributes; values are str, int, float, or a tuple of
        floats (e.g. ``chromaticities``); ``framesPerSecond`` may be a float.
    """
    rgba = np.asarray(rgba, dtype=np.float32)
    if rgba.ndim != 3 or rgba.shape[2] != 4:
        raise ValueError(f"{path}: expected (H, W, 4) RGBA pixels, got shape {rgba.shape}")
    if not np.all(np.isfinite(rgba)):
        raise ValueError(f"{path}: refusing to write non-finite pixels "
                         f"({int(np.sum(~np.isfinite(rgba)))} values)")
    h, w, _ = rgba.shape
    spec = oiio.ImageSpec(w, h, 4, "half")
    spec.channelnames = ("R", "G", "B", "A")
    spec.alpha_channel = 3
    spec.attribute("compression", "zip")
    for key, value in (metadata or {}).items():
        if key == "framesPerSecond":
            num, den = float(value).as_integer_ratio() if float(value) != int(value) else (int(value), 1)
            spec.attribute(key, oiio.TypeDesc("rational"), (num, den))
        elif key == "chromaticities":
            spec.attribute(key, oiio.TypeDesc("float[8]"), tuple(float(v) for v in value))
        else:
            spec.attribute(key, value)
    return _write_atomic(Path(path), spec, rgba)


def write_png(path: str | Path, rgb8: np.ndarray) -> Path:
    """Write an 8-bit sRGB PNG, atomically. rgb8: (H, W, 3) uint8, display-encoded."""
    rgb8 = np.asarray(rgb8)
    if rgb8.dtype != np.uint8 or rgb8.ndim != 3 or rgb8.shape[2] != 3:
        raise ValueError(f"{path}: expected (H, W, 3) uint8, got {rgb8.dtype} {rgb8.shape}")
    h, w, _ = rgb8.shape
    spec = oiio.ImageSpec(w, h, 3, "uint8")
    spec.attribute("oiio:ColorSpace", "sRGB")
    return _write_atomic(Path(path), spec, rgb8)


def read_image(path: str | Path) -> tuple[np.ndarray, oiio.ImageSpec]:
    """Read every channel of an image as float32 (H, W, C); raises OSError if
    the file is missing, unreadable or truncated."""
    inp = oiio.ImageInput.open(str(path))
    if inp is None:
        raise OSError(f"{path}: cannot open image: {oiio.geterror()}")
    try:
        spec = inp.spec()
        pixels = inp.read_image(0, 0, 0, spec.nchannels, "float")
        if pixels is None or inp.has_error:
            raise OSError(f"{path}: incomplete or corrupt image: {inp.geterror()}")
    finally:
        inp.close()
    return np.asarray(pixels, dtype=np.float32).reshape(spec.height, spec.width, spec.nchannels), spec


def image_is_complete(path: str | Path) -> bool:
    """True when the file exists and decodes completely (a truncated EXR is False)."""
    try:
        read_image(path)
    except OSError:
        return False
    return True
