"""Image files on disk: EXR frames and PNG previews, written atomically.

Every write goes to a temporary name in the target folder and is renamed into
place only once the file is complete and flushed, so a crash, a full disk or
a kill mid-write never leaves a truncated image under a final name. OpenImageIO
does the encoding; nothing here writes pixels by hand.

Layered EXR (:func:`write_exr_layers`, :func:`read_exr_layers`)
-----------------------------------------------------------------
One single-part, scanline, ZIP-compressed (lossless) EXR per frame: the beauty
``R, G, B, A`` (half) and then the AOV layers of :data:`LAYERS`. Channel names:

* a layer of several channels is ``layer.C``: the suffix names the
  component, the way Nuke and OIIO read it: ``R G B`` for colours
  (``albedo.R``), ``X Y Z`` for vectors and points (``N.X``, ``P.X``), ``U V``
  for texture coordinates (``uv.U``);
* a layer of one channel is a single channel named after the layer, with no
  suffix: ``Z`` (OpenEXR's standard depth name, which Nuke maps to
  ``depth.Z``), ``distance``, ``objectId``, ``materialId``, ``blush``,
  ``wrinkle``. Not ``blush.Y``: OpenEXR and OIIO read ``Y`` as luminance,
  which a mask is not.

Depth: ``Z`` is camera-space depth, what a compositor's ZDefocus or depth
merge expects of it: the distance from the camera's position along its view
axis, positive in front (so a plane facing the camera has one ``Z``), not the
distance along the pixel's ray, which is ``distance`` (from the camera's
position, the lens centre with depth of field; larger than ``Z`` off the
image centre by 1 / cos of the ray's angle to the axis; not Mitsuba's
``depth`` AOV, which starts at the near-clip plane). Both come from ``P``
and are 0 where no surface was hit; alpha says which.

Denoised frames (``facerender:denoise``): ``R G B A`` is the denoised render
and ``noisy.R/G/B/A`` the render as the path tracer gave it, the pair a
compositor needs to judge or redo the denoise (Blender's Cycles keeps the same
pair: the denoised Combined pass beside its "Noisy Image").

Cryptomatte (Psyop's specification, v1.2; :mod:`pipeline.scene.cryptomatte`):
a type (``CryptoObject``: objects by USD mesh prim path, as ``objectId``;
``CryptoMaterial``: by bound material path, as ``materialId``) is three float
RGBA layers ``<type>00``, ``<type>01``, ``<type>02``, each two ranks of (id,
coverage) in R G B A (ranks 0 and 1 in ``00``), largest coverage first; the
header holds ``cryptomatte/<key>/name`` (the type), ``/hash``
(``MurmurHash3_32``), ``/conversion`` (``uint32_to_float32``) and
``/manifest`` (JSON {name: id as 8 hex digits of its float bits}), ``<key>``
the first 7 hex digits of the type name's MurmurHash3. Every id in the layers
is in the manifest. Channel suffixes are upper case, as Arnold and Nuke write
them (the spec writes ``.r``; readers match either).

Texture coordinates are ``uv``, not RenderMan's ``st``: ``uv`` is what the
compositing side calls them (Nuke's STMap and ScanlineRender, Mitsuba's and
Blender's AOVs), and ``U V`` suffixes cannot be mistaken for a colour's.

OpenEXR stores channels sorted by name, and OIIO lists ``R G B A`` first, so
the order of channels in a file is not the order they were written in:
:func:`read_exr_layers` groups them by name.

Formats: half (11-bit mantissa, |v| <= 65504) for colour-like and unit-scale
values; float32 for values that address something, where half's ~1/2048
relative step is visible: depth, positions, texture coordinates (a 4K
texture needs 12 bits) and ids (whole numbers, exact in float32 up to 2**24).

Header contract (``metadata``; :data:`HEADER_TYPES`):

======================== ========== ========================================
``chromaticities``       float[8]   required; working-space primaries and white
                                    (``shading.colour.working_chromaticities``)
``framesPerSecond``      rational   required; int, ``(num, den)`` or Fraction;
                                    pass NTSC rates as ``(24000, 1001)``
``capDate``              string     required; ``YYYY:MM:DD HH:MM:SS`` local time
                                    (OIIO reads it back as ``DateTime``)
``facerender:version``   string     facerender's version
``facerender:shot``      string     the shot file
``facerender:frame``     int
``facerender:spp``       int        samples per pixel
``facerender:seed``      int        the sampler seed of this frame
``facerender:quality``   string     the quality preset's name
``facerender:renderSeconds`` float  wall time of the render
``facerender:gitCommit`` string     :func:`pipeline.output.version_info.git_commit`
``facerender:objectIds`` string     ``id=name`` pairs joined by ``;``, e.g.
                                    ``1=/Face/Head;2=/Face/EyeL``; required
                                    with an ``objectId`` layer. Pass a dict
                                    {int: str}; 0 means "no object"
``facerender:materialIds`` string   the same for ``materialId``
``cryptomatte/<key>/*``  string     ``name``, ``hash``, ``conversion``,
                                    ``manifest``: required with a type's
                                    layers (see Cryptomatte above)
======================== ========== ========================================

The namespaced keys are optional ("when known"); a value of None omits the
attribute. Other keys may be str, int or float.
"""

from __future__ import annotations

import json
import re
from dataclasses import dataclass
from fractions import Fraction
from pathlib import Path

import numpy as np
import OpenImageIO as oiio

from pipeline.output.atomic import replacing
from pipeline.scene import cryptomatte


class ImageWriteError(OSError):
    """An image could not be written; the message names the file and OIIO's reason."""


def _write_atomic(path: Path, spec: oiio.ImageSpec, pixels: np.ndarray) -> Path:
    path = Path(path)
    with replacing(path) as tmp:  # the temporary keeps the extension: OIIO picks the format by it
        out = oiio.ImageOutput.create(str(tmp))
        if out is None:
            raise ImageWriteError(f"{path}: OpenImageIO cannot write this format: {oiio.geterror()}")
        if not out.open(str(tmp), spec):
            raise ImageWriteError(f"{path}: cannot open for writing: {out.geterror()}")
        ok = out.write_image(np.ascontiguousarray(pixels))
        ok = out.close() and ok and not out.has_error
        if not ok:
            raise ImageWriteError(f"{path}: write failed: {out.geterror() or oiio.geterror()}")
        # OpenEXR's writer can report success for a file the OS cut short (a
        # full disk, a quota): only a file that decodes completely gets the name.
        try:
            read_image(tmp)
        except OSError as exc:
            raise ImageWriteError(f"{path}: the written file does not read back ({exc}); "
                                  "is the disk full?") from None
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


# --- Layered EXR: beauty + AOVs in one file (contract in the module docstring) ---

@dataclass(frozen=True)
class Layer:
    """One AOV layer of a layered EXR: channel suffixes (() for one channel
    named after the layer), the pixel format on disk, and what it holds."""

    channels: tuple[str, ...]
    format: str  # "half" or "float"
    holds: str

    def channel_names(self, name: str) -> tuple[str, ...]:
        return tuple(f"{name}.{c}" for c in self.channels) if self.channels else (name,)


LAYERS: dict[str, Layer] = {
    "albedo": Layer(("R", "G", "B"), "half", "first-hit diffuse reflectance, linear working space, [0, 1]"),
    "N": Layer(("X", "Y", "Z"), "half", "first-hit shading normal, world space, unit length"),
    "Z": Layer((), "float", "camera-space depth of the first hit: distance from the camera's position along "
                            "its view axis, positive in front, cm; 0 where no surface was hit"),
    "distance": Layer((), "float", "distance from the camera's position to the first hit (along the ray "
                                   "of a pinhole camera), cm; 0 where no surface was hit"),
    "P": Layer(("X", "Y", "Z"), "float", "first-hit position, world space, cm"),
    "uv": Layer(("U", "V"), "float", "first-hit texture coordinates (USD st), v up"),
    "objectId": Layer((), "float", "whole-number object id, 0 = none; names in facerender:objectIds"),
    "materialId": Layer((), "float", "whole-number material id, 0 = none; names in facerender:materialIds"),
    "blush": Layer((), "half", "blush mask weight, [0, 1]"),
    "wrinkle": Layer((), "half", "wrinkle mask weight, [0, 1]"),
    "noisy": Layer(("R", "G", "B", "A"), "half", "the beauty before denoising (denoised frames only), "
                                                 "linear working space, alpha = coverage"),
    **{name: Layer(("R", "G", "B", "A"), "float", f"Cryptomatte {typename}: (id, coverage) of ranks "
                                                  f"{2 * i} and {2 * i + 1}; names in the header's manifest")
       for typename in cryptomatte.TYPES for i, name in enumerate(cryptomatte.layer_names(typename))},
}

BEAUTY_CHANNELS = ("R", "G", "B", "A")

# Id layers and the header attribute that names their ids.
ID_NAME_ATTRIBUTES = {"objectId": "facerender:objectIds", "materialId": "facerender:materialIds"}

HALF_MAX = 65504.0
FLOAT_EXACT_INT = 2 ** 24  # whole numbers above this are not all representable in float32

HEADER_TYPES = {
    "chromaticities": "float[8]", "framesPerSecond": "rational", "capDate": "string",
    "facerender:version": "string", "facerender:shot": "string", "facerender:frame": "int",
    "facerender:spp": "int", "facerender:seed": "int", "facerender:quality": "string",
    "facerender:renderSeconds": "float", "facerender:gitCommit": "string",
    "facerender:objectIds": "id names", "facerender:materialIds": "id names",
}
REQUIRED_HEADER = ("chromaticities", "framesPerSecond", "capDate")
# Cryptomatte header attributes (all strings): cryptomatte/<7 hex digits>/<field>.
CRYPTOMATTE_HEADER = re.compile(r"cryptomatte/[0-9a-f]{7}/(name|hash|conversion|manifest)")
_CAP_DATE = re.compile(r"\d{4}:\d\d:\d\d \d\d:\d\d:\d\d")


def _check_values(path, name: str, values: np.ndarray, fmt: str) -> None:
    bad = ~np.isfinite(values)
    if bad.any():
        raise ValueError(f"{path}: layer {name!r} has {int(bad.sum())} non-finite values; refusing to write it")
    if fmt == "half" and values.size and float(np.abs(values).max()) > HALF_MAX:
        raise ValueError(f"{path}: layer {name!r} has values beyond half's range (|v| > {HALF_MAX:g}), "
                         "which would be stored as infinity")


def _layer_pixels(path, name: str, values, height: int, width: int) -> np.ndarray:
    """(H, W, C) float32 pixels of one AOV layer, checked against LAYERS."""
    layer = LAYERS[name]
    values = np.asarray(values, dtype=np.float32)
    given = values.shape
    nc = len(layer.channel_names(name))
    if values.ndim == 2 and nc == 1:
        values = values[..., None]
    if values.shape != (height, width, nc):
        want = f"({height}, {width})" if nc == 1 else f"({height}, {width}, {nc})"
        raise ValueError(f"{path}: layer {name!r} has shape {given}, expected {want} to match the beauty")
    _check_values(path, name, values, layer.format)
    return values


def _id_names_attribute(path, key: str, names) -> str:
    """{id: name} as ``1=/Face/Head;2=/Face/EyeL`` (names may not contain ; = or a newline)."""
    if isinstance(names, str):
        names = parse_id_names(names)
    if not isinstance(names, dict):
        raise TypeError(f"{path}: header {key!r} must be a dict {{int: str}}, got {type(names).__name__}")
    parts = []
    for ident, name in sorted(names.items()):
        if isinstance(ident, bool) or not isinstance(ident, int) or not 0 <= ident < FLOAT_EXACT_INT:
            raise ValueError(f"{path}: header {key!r}: id {ident!r} is not a whole number in [0, 2**24)")
        if not isinstance(name, str) or not name or any(c in name for c in ";=\n"):
            raise ValueError(f"{path}: header {key!r}: name {name!r} for id {ident} must be a non-empty "
                             "string without ';', '=' or a newline")
        parts.append(f"{ident}={name}")
    return ";".join(parts)


def parse_id_names(text: str) -> dict[int, str]:
    """The {id: name} map of a ``facerender:objectIds`` / ``materialIds`` attribute."""
    out = {}
    for part in filter(None, text.split(";")):
        ident, sep, name = part.partition("=")
        if not sep or not ident.strip().isdigit():
            raise ValueError(f"malformed id entry {part!r} in {text!r}; expected id=name")
        out[int(ident)] = name
    return out


def _frames_per_second(path, value) -> tuple[int, int]:
    if isinstance(value, tuple):
        num, den = (int(v) for v in value)
    else:
        # Floats: the nearest fraction with a denominator up to NTSC's 1001
        # (so 24.0 -> 24/1); 23.976 stays 2997/125, so pass (24000, 1001).
        frac = Fraction(value).limit_denominator(1001) if isinstance(value, float) else Fraction(value)
        num, den = frac.numerator, frac.denominator
    if num <= 0 or den <= 0:
        raise ValueError(f"{path}: framesPerSecond must be positive, got {value!r}")
    return num, den


def _set_header(path, spec: oiio.ImageSpec, metadata: dict) -> dict[str, dict[int, str]]:
    """Header attributes from ``metadata`` (see the module's contract table);
    returns the id-name maps, to check the id layers against."""
    missing = [k for k in REQUIRED_HEADER if metadata.get(k) is None]
    if missing:
        raise ValueError(f"{path}: metadata lacks required header attribute(s) {', '.join(missing)}")
    id_names = {}
    for key, value in metadata.items():
        if value is None:  # "not known": omit
            continue
        kind = HEADER_TYPES.get(key, "string" if CRYPTOMATTE_HEADER.fullmatch(key) else None)
        if kind == "float[8]":
            value = tuple(float(v) for v in value)
            if len(value) != 8:
                raise ValueError(f"{path}: chromaticities needs 8 floats (xy of R, G, B, white), got {len(value)}")
            spec.attribute(key, oiio.TypeDesc("float[8]"), value)
        elif kind == "rational":
            spec.attribute(key, oiio.TypeDesc("rational"), _frames_per_second(path, value))
        elif kind == "id names":
            text = _id_names_attribute(path, key, value)
            id_names[key] = parse_id_names(text)
            spec.attribute(key, text)
        elif kind is not None:
            ok = {"string": isinstance(value, str),
                  "int": isinstance(value, (int, np.integer)) and not isinstance(value, bool),
                  "float": isinstance(value, (int, float, np.number)) and not isinstance(value, bool)}[kind]
            if not ok:
                raise TypeError(f"{path}: header {key!r} must be {kind}, got {type(value).__name__} {value!r}")
            if key == "capDate":
                if not _CAP_DATE.fullmatch(value):
                    raise ValueError(f"{path}: capDate {value!r} is not 'YYYY:MM:DD HH:MM:SS'")
                # OIIO's name for EXR's capDate; given as "capDate" it is
                # dropped and OIIO writes the current time instead.
                key = "DateTime"
            spec.attribute(key, {"string": str, "int": int, "float": float}[kind](value))
        elif isinstance(value, (str, int, float)) and not isinstance(value, bool):
            spec.attribute(key, value)
        else:
            raise TypeError(f"{path}: header {key!r}: unsupported value type {type(value).__name__}")
    return id_names


def write_exr_layers(path: str | Path, beauty_rgba: np.ndarray, layers: dict[str, np.ndarray],
                     metadata: dict) -> Path:
    """Write one layered EXR: beauty plus AOV layers, ZIP, atomically.

    beauty_rgba: (H, W, 4) float, linear working space, alpha = coverage.
    layers: {name: pixels}, names from :data:`LAYERS`; pixels (H, W, C) with
        C the layer's channel count, or (H, W) for one-channel layers; units
        and spaces as in :data:`LAYERS`.
    metadata: header attributes, see the contract in the module docstring.
    Raises ValueError naming the layer for non-finite values, values beyond
    half's range in a half layer, a shape that disagrees with the beauty, or
    an id that is not a whole number or has no name; ImageWriteError (an
    OSError) when the file cannot be written, leaving nothing behind.
    """
    path = Path(path)
    beauty = np.asarray(beauty_rgba, dtype=np.float32)
    if beauty.ndim != 3 or beauty.shape[2] != 4:
        raise ValueError(f"{path}: expected (H, W, 4) RGBA beauty, got shape {beauty.shape}")
    _check_values(path, "beauty", beauty, "half")
    h, w, _ = beauty.shape

    unknown = [n for n in layers if n not in LAYERS]
    if unknown:
        raise ValueError(f"{path}: unknown layer(s) {', '.join(map(repr, unknown))}; known layers: "
                         f"{', '.join(LAYERS)} (a new AOV needs a row in image_io.LAYERS)")
    # Table order, so any dict order gives the same file.
    checked = {n: _layer_pixels(path, n, layers[n], h, w) for n in LAYERS if n in layers}
    names = list(BEAUTY_CHANNELS)
    formats = ["half"] * 4
    for name, pixels in checked.items():
        names += LAYERS[name].channel_names(name)
        formats += [LAYERS[name].format] * pixels.shape[2]

    spec = oiio.ImageSpec(w, h, len(names), "float")
    spec.channelnames = tuple(names)
    spec.channelformats = tuple(oiio.TypeDesc(f) for f in formats)
    spec.alpha_channel = 3
    if "Z" in names:
        spec.z_channel = names.index("Z")
    spec.attribute("compression", "zip")
    id_names = _set_header(path, spec, metadata)

    for layer, key in ID_NAME_ATTRIBUTES.items():
        if layer not in checked:
            continue
        ids = checked[layer]
        if np.any(ids != np.round(ids)) or ids.min() < 0 or ids.max() >= FLOAT_EXACT_INT:
            raise ValueError(f"{path}: layer {layer!r} must hold whole-number ids in [0, 2**24)")
        if key not in id_names:
            raise ValueError(f"{path}: layer {layer!r} needs metadata {key!r} ({{id: name}}) "
                             "to say what its ids are")
        unnamed = sorted(int(i) for i in np.unique(ids) if i != 0 and int(i) not in id_names[key])
        if unnamed:
            raise ValueError(f"{path}: layer {layer!r} has ids without a name in {key!r}: {unnamed[:10]}")

    for typename in cryptomatte.TYPES:
        _check_cryptomatte(path, typename, checked, metadata)

    return _write_atomic(path, spec, np.concatenate([beauty, *checked.values()], axis=2))


def _check_cryptomatte(path, typename: str, layers: dict[str, np.ndarray], metadata: dict) -> None:
    """A Cryptomatte type's layers are all there or none, its header says what the
    spec asks, every id is in the manifest and a pixel's coverages lie in [0, 1]."""
    names = cryptomatte.layer_names(typename)
    present = [n for n in names if n in layers]
    if not present:
        return
    if len(present) != len(names):
        raise ValueError(f"{path}: Cryptomatte {typename} needs all of its layers {', '.join(names)}; "
                         f"got only {', '.join(present)}")
    prefix = f"cryptomatte/{cryptomatte.layer_key(typename)}/"
    want = {"name": typename, "hash": cryptomatte.HASH, "conversion": cryptomatte.CONVERSION}
    for field_name, value in want.items():
        if metadata.get(prefix + field_name) != value:
            raise ValueError(f"{path}: Cryptomatte {typename} needs header {prefix + field_name!r} = {value!r}, "
                             f"got {metadata.get(prefix + field_name)!r}")
    try:
        manifest = json.loads(metadata.get(prefix + "manifest") or "")
        known = {int(v, 16) for v in manifest.values()} if isinstance(manifest, dict) else None
    except (TypeError, ValueError):
        known = None
    if known is None:
        raise ValueError(f"{path}: Cryptomatte {typename} needs header {prefix + 'manifest'!r}: a JSON object "
                         "{name: 8 hex digits}")
    stacked = np.concatenate([layers[n] for n in names], axis=2)
    bits = np.ascontiguousarray(stacked[..., 0::2]).view(np.uint32)
    unnamed = sorted(f"{int(b):08x}" for b in np.unique(bits) if b != 0 and int(b) not in known)
    if unnamed:
        raise ValueError(f"{path}: Cryptomatte {typename} has ids not in its manifest: {unnamed[:10]}")
    coverage = stacked[..., 1::2]
    if coverage.min() < 0 or coverage.sum(axis=2).max() > 1 + 1e-5:
        raise ValueError(f"{path}: Cryptomatte {typename} coverage must be >= 0 and sum to at most 1 per pixel")


def write_masks_exr(path: str | Path, masks: dict[str, np.ndarray], metadata: dict) -> Path:
    """UV-space masks of one skin group for inspection: (R, R) arrays in [0, 1], one
    half channel per mask (named as the mask: ``blush``, ``wrinkle``), row 0 at
    v = 1 as the texture maps; ZIP, atomic. metadata: as :func:`write_exr_layers`'s."""
    path = Path(path)
    names = list(masks)
    stack = np.stack([np.asarray(masks[n], np.float32) for n in names], axis=-1)
    for n, m in masks.items():
        _check_values(path, n, np.asarray(m, np.float32), "half")
    h, w = stack.shape[:2]
    spec = oiio.ImageSpec(w, h, len(names), "half")
    spec.channelnames = tuple(names)
    spec.attribute("compression", "zip")
    _set_header(path, spec, {k: v for k, v in metadata.items() if k not in ID_NAME_ATTRIBUTES.values()})
    return _write_atomic(path, spec, stack)


def read_exr_layers(path: str | Path) -> tuple[np.ndarray, dict[str, np.ndarray], oiio.ImageSpec]:
    """Read a layered EXR back: beauty (H, W, 4) float32 RGBA, {layer: (H, W, C)
    float32} (C = 1 for one-channel layers) and OIIO's spec (header, channel
    names and per-channel formats as stored).

    Channels are grouped by name (``albedo.R`` -> layer ``albedo``), in the
    channel order of :data:`LAYERS` for known layers and file order for
    others. Raises OSError if the file is missing, truncated or corrupt,
    ValueError if it has no R, G, B, A.
    """
    pixels, spec = read_image(path)
    index = {n: i for i, n in enumerate(spec.channelnames)}
    missing = [c for c in BEAUTY_CHANNELS if c not in index]
    if missing:
        raise ValueError(f"{path}: no beauty channel(s) {', '.join(missing)} (has {', '.join(spec.channelnames)})")
    beauty = pixels[..., [index[c] for c in BEAUTY_CHANNELS]]

    grouped: dict[str, list[str]] = {}
    for channel in spec.channelnames:
        if channel in BEAUTY_CHANNELS:
            continue
        grouped.setdefault(channel.rpartition(".")[0] or channel, []).append(channel)
    layers = {}
    for name, channels in grouped.items():
        known = LAYERS.get(name)
        if known is not None and sorted(known.channel_names(name)) == sorted(channels):
            channels = list(known.channel_names(name))
        layers[name] = pixels[..., [index[c] for c in channels]]
    return beauty, layers, spec
