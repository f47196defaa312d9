"""Texture files of UsdPreviewSurface inputs (``UsdUVTexture``), decoded once for Mitsuba.

OpenImageIO reads the file; the pixels become linear working-space values the
way UsdUVTexture defines them: ``sourceColorSpace`` ``sRGB`` (or ``auto`` on an
8/16-bit integer file feeding a colour input) is decoded with the sRGB transfer
function (colour-science), ``raw`` (and float files under ``auto``) is kept;
then the output's channels are taken (``rgb``, ``r``, ``g``, ``b``, ``a``) and
``value · scale + bias`` applied. A ``normal`` input gives tangent-space
normals (x along +u, y along +v; UsdPreviewSurface's convention), handed to
Mitsuba's ``normalmap`` re-encoded as ``0.5 n + 0.5``.

Image order: row 0 is the top of the file (v = 1), as Mitsuba's ``bitmap``
reads it with the texcoords of :func:`shading.uv_layout.mitsuba_texcoords`.
Pixels are decoded once per (file, channels, colour space, scale, bias) in a
process and shared by every material that uses them; a skin set's resampled
files (:func:`decode` with a resolution) once per (file, colour space, scale,
bias, resolution) while the file is unchanged on disk, so a process that builds
a scene again (a job of several shots, a bench, the tests) does not resample
its 2048² scans again (seconds each) and two channels of one file are one read;
another process reads them from the disk cache (:mod:`shading.texture_cache`).
"""

from __future__ import annotations

from dataclasses import replace
from functools import lru_cache
from pathlib import Path

import numpy as np

from shading import texture_cache
from shading.colour import srgb_to_linear
from shading.materials import TEXTURE_INPUTS, Material, TextureFile

_CHANNEL = {"r": 0, "g": 1, "b": 2, "a": 3}


class TextureError(ValueError):
    """A texture file that cannot be used; the message names the material, the input and the file."""


def decode(tex: TextureFile, colour: bool, resolution: int | None = None) -> np.ndarray:
    """(H, W, C) float32 linear pixels of ``tex`` (C = 3 for ``rgb``, else 1), scale and bias applied;
    with ``resolution`` R resampled to (R, R) after decoding (filtered in linear light).
    A new array per call (the caller may write to it)."""
    if resolution is None:
        img = _decoded_rgba(tex, colour, None)
    elif int(resolution) > MAX_CACHED_RESOLUTION:
        img = _decoded_rgba(tex, colour, int(resolution))
    else:  # the cache's key ignores ``channels``: every output of one file shares one entry
        img = _resampled(_file_stamp(tex.path), replace(tex, channels="rgb"), bool(colour), int(resolution))
    if tex.channels == "rgb":
        return np.array(img[..., :3])
    return np.array(img[..., _CHANNEL[tex.channels]][..., None])


def _decoded_rgba(tex: TextureFile, colour: bool, resolution: int | None) -> np.ndarray:
    """(H, W, 4) float32 linear RGBA of ``tex``'s file (its ``channels`` not yet taken)."""
    import OpenImageIO as oiio

    inp = oiio.ImageInput.open(tex.path)
    if inp is None:
        raise TextureError(f"{tex.path}: cannot read the texture: {oiio.geterror()}")
    try:
        spec = inp.spec()
        pixels = inp.read_image(0, 0, 0, spec.nchannels, "float")
        if pixels is None:
            raise TextureError(f"{tex.path}: incomplete texture: {inp.geterror()}")
        is_float = spec.format.basetype in (oiio.FLOAT, oiio.HALF, oiio.DOUBLE)
    finally:
        inp.close()
    img = np.asarray(pixels, np.float32).reshape(spec.height, spec.width, spec.nchannels)
    if img.shape[2] == 1:  # grey: every colour channel is the grey one, alpha is 1
        img = np.concatenate([np.repeat(img, 3, axis=2), np.ones_like(img)], axis=2)
    elif img.shape[2] == 2:  # grey + alpha
        img = np.concatenate([np.repeat(img[..., :1], 3, axis=2), img[..., 1:2]], axis=2)
    elif img.shape[2] == 3:
        img = np.concatenate([img, np.ones_like(img[..., :1])], axis=2)
    img = img[..., :4]
    srgb = tex.colour_space == "sRGB" or (tex.colour_space == "auto" and colour and not is_float)
    if srgb:
        img[..., :3] = srgb_to_linear(np.clip(img[..., :3], 0.0, 1.0))
    img = img * np.asarray(tex.scale, np.float32) + np.asarray(tex.bias, np.float32)
    if resolution is not None and img.shape[:2] != (resolution, resolution):
        buf = oiio.ImageBuf(np.ascontiguousarray(img))
        buf = oiio.ImageBufAlgo.resize(buf, roi=oiio.ROI(0, resolution, 0, resolution, 0, 1, 0, 4))
        img = np.asarray(buf.get_pixels(oiio.FLOAT), np.float32).reshape(resolution, resolution, 4)
    return img


#: Resampled files are cached up to this many texels per side (64 MB of RGBA float32 each, a
#: preview's 1024² skin sets and the tests' 64² ones): a final face's 4096² (256 MB each) is
#: decoded once per build and not kept for the life of the process.
MAX_CACHED_RESOLUTION = 2048


def _file_stamp(path: str) -> tuple | None:
    """The file as it is on disk now (a file rewritten in place decodes anew); None where it
    cannot be read (:func:`_decoded_rgba` then says why)."""
    try:
        st = Path(path).stat()
    except OSError:
        return None
    return (st.st_ino, st.st_size, st.st_mtime_ns)


@lru_cache(maxsize=12)
def _resampled(stamp: tuple | None, tex: TextureFile, colour: bool, resolution: int) -> np.ndarray:
    """:func:`_decoded_rgba` at ``resolution``, read-only, cached per file ``stamp``
    (:func:`_file_stamp`), ``tex`` (its path, colour space, scale and bias), ``colour`` and
    ``resolution``; in a new process from the disk cache (:mod:`shading.texture_cache`)."""
    entry = texture_cache.entry_path(tex.path, tex.colour_space, tex.scale, tex.bias, colour, resolution)
    img = texture_cache.load(entry, resolution)
    if img is None:
        img = _decoded_rgba(tex, colour, resolution)
        texture_cache.store(entry, img)
    img.setflags(write=False)
    return img


@lru_cache(maxsize=64)
def _decoded_pixels(tex: TextureFile, colour: bool, normal: bool) -> np.ndarray:
    img = decode(tex, colour)
    if normal:
        if img.shape[2] != 3:
            raise TextureError(f"{tex.path}: a normal map needs the rgb output, not {tex.channels!r}")
        n = img / np.maximum(np.linalg.norm(img, axis=2, keepdims=True), 1e-8)
        img = (0.5 * n + 0.5).astype(np.float32)
    img = np.array(img, np.float32)
    img.setflags(write=False)
    return img


def _decoded(tex: TextureFile, colour: bool, normal: bool):
    """A new TensorXf of the (cached) decoded pixels per call: a Mitsuba ``bitmap`` built from
    a tensor takes it over, so a tensor shared between two scene builds came back empty
    ("Bitmap raw tensor has dimension 0") the second time."""
    from rig.backend import TensorXf

    return TensorXf(np.array(_decoded_pixels(tex, colour, normal)))  # a copy: drjit must not share NumPy's buffer


def load_inputs(material: Material | None) -> dict:
    """Input name -> TensorXf (H, W, C) for every texture file of ``material``.
    Raises TextureError naming the material, the input and the file."""
    out = {}
    if material is None:
        return out
    for name, tex in material.textures.items():
        if name not in TEXTURE_INPUTS:
            continue
        if not Path(tex.path).is_file():
            raise TextureError(f"{material.path}: inputs:{name} reads {tex.path}, which does not exist")
        try:
            out[name] = _decoded(tex, TEXTURE_INPUTS[name], name == "normal")
        except TextureError as exc:
            raise TextureError(f"{material.path}: inputs:{name}: {exc}") from None
    return out


__all__ = ["TextureError", "decode", "load_inputs"]
