"""A shot's render settings and its render product, read from ``UsdRender``.

The settings prim (``renderSettingsPrimPath``, else the first
``UsdRender.Settings``) gives the resolution, the camera, facerender's own
``facerender:*`` settings (:data:`SETTING_DEFAULTS`; any other is an error)
and the render product. The product's ``productName`` is the output file
pattern (see :func:`format_product` for the frame tokens) and, through its
``orderedVars``, the AOVs to write (:data:`AOV_SOURCES`).
"""

from __future__ import annotations

import math
import re
import warnings
from pathlib import Path

from pxr import Sdf, Usd, UsdRender

from pipeline.shot.data import QUALITY_LEVELS, shot_error
from pipeline.shot.limits import INT32_MAX
from pipeline.shot.values import typed_value
from shading.colour import DEFAULT_VIEW, check_view
from rig.subdivision import MAX_LEVEL

# facerender:motionSamples above this is a mistake: the rig holds every sub-frame of a frame at once.
MAX_MOTION_SAMPLES = 64

# Render-setting attributes that USD does not name, on the UsdRender.Settings prim.
# Any other ``facerender:*`` attribute there is a typo and an error.
SETTING_DEFAULTS = {
    "facerender:samplesPerPixel": 16,
    "facerender:maxDepth": 6,
    "facerender:seed": 0,
    "facerender:quality": "preview",
    "facerender:denoise": False,
    # The display view of the PNG previews (shading.colour.display_views); the EXRs stay linear.
    "facerender:view": DEFAULT_VIEW,
    "facerender:subdivisionLevel": 0,
    # Sub-frame passes of a frame whose camera shutter is open (pipeline.shot.shutter);
    # None: not authored, 8 (a closed shutter renders one pass whatever this says).
    "facerender:motionSamples": None,
}

# How each setting is checked: "count" a whole number >= 1, "whole" a whole
# number >= 0, "bool" true/false, "view" a display view (shading.colour.check_view),
# a tuple: one of these tokens (or strings).
SETTING_TYPES = {
    "facerender:samplesPerPixel": "count",
    "facerender:maxDepth": "count",
    "facerender:seed": "whole",
    "facerender:quality": QUALITY_LEVELS,
    "facerender:denoise": "bool",
    "facerender:view": "view",
    "facerender:subdivisionLevel": "whole",
    "facerender:motionSamples": "count",
}

DEFAULT_RESOLUTION = (512, 512)

# The beauty (linear RGBA) is always rendered; a render var asking for it is
# accepted and adds nothing to ``Shot.aovs``.
BEAUTY = "beauty"

# UsdRender.Var sourceName -> the facerender AOV it is. Names are matched
# exactly (USD's are case-sensitive: N, P, Z, Ci); "C.*" only as an LPE.
AOV_SOURCES = {
    "color": BEAUTY, "beauty": BEAUTY, "Ci": BEAUTY, "C.*": BEAUTY,
    "albedo": "albedo",
    "N": "N",
    "Z": "Z", "depth": "Z",
    "distance": "distance",
    "P": "P",
    "st": "uv", "uv": "uv",
    "primId": "objectId", "objectId": "objectId",
    "materialId": "materialId",
    "blush": "blush",
    "wrinkle": "wrinkle",
    # Cryptomatte types (written as their <name>00.. rank layers; see pipeline.output.image_io).
    "CryptoObject": "CryptoObject", "CryptoMaterial": "CryptoMaterial",
}

# Channels each AOV has, to check a render var's dataType (warning only).
_AOV_CHANNELS = {BEAUTY: (3, 4), "albedo": (3,), "N": (3,), "P": (3,), "Z": (1,), "distance": (1,), "uv": (2,),
                 "objectId": (1,), "materialId": (1,)}

# Frame tokens in a productName: a run of '#' (padded to the run's length),
# "$F" (unpadded) or "$F<n>" (padded to n = 1..9 digits).
FRAME_TOKEN = re.compile(r"#+|\$F([1-9])?")


def format_product(pattern: str, frame: int) -> str:
    """The file name of ``frame`` from a productName pattern: every run of
    ``#`` becomes the frame padded to the run's length (``####`` -> ``0007``),
    ``$F`` the frame unpadded, ``$F<n>`` (n = 1..9) the frame padded to n
    digits. Other text is kept as is (a relative name is the caller's to place)."""

    def digits(m: re.Match) -> str:
        width = len(m.group(0)) if m.group(0).startswith("#") else int(m.group(1) or 1)
        return f"{frame:0{width}d}"

    return FRAME_TOKEN.sub(digits, pattern)



def named_or_first(path: Path, stage: Usd.Stage, wanted, schema, what: str):
    """The prim at ``wanted`` (which must be a ``schema``; ``what`` says who named
    it), or with nothing named the first ``schema`` prim in the stage, or None."""
    if wanted:
        prim = stage.GetPrimAtPath(wanted)
        if not prim or not prim.IsA(schema):
            type_name = Usd.SchemaRegistry.GetSchemaTypeName(schema)
            raise shot_error(path, wanted, f"{what} does not name a {type_name} prim")
        return prim
    return next((p for p in stage.Traverse() if p.IsA(schema)), None)


def _resolution(path: Path, prim: Usd.Prim, base: UsdRender.SettingsBase):
    """The authored resolution as (width, height) ints, or None; each 1..2**31-1."""
    attr = base.GetResolutionAttr()
    res = typed_value(path, prim, attr)
    if res is None:
        return None
    if not all(1 <= int(v) <= INT32_MAX for v in res):
        raise shot_error(path, prim.GetPath(), f"resolution = {tuple(res)} must be two whole numbers in "
                                               f"1..{INT32_MAX}")
    return int(res[0]), int(res[1])


def read_render_settings(path: Path, stage: Usd.Stage) -> dict:
    """Resolution, camera, the first render product and facerender's own
    settings from UsdRender.Settings."""
    # origin: where each of width/height/spp was set, for messages (pipeline.shot.limits)
    default = f"{path}: facerender's default"
    out = dict(SETTING_DEFAULTS, resolution=DEFAULT_RESOLUTION, camera=None, product=None,
               origin={"width": default, "height": default, "spp": default})
    prim = named_or_first(path, stage, stage.GetMetadata("renderSettingsPrimPath"), UsdRender.Settings,
                           "renderSettingsPrimPath")
    if prim is None:
        return out
    rs = UsdRender.Settings(prim)
    res = _resolution(path, prim, rs)
    if res is not None:
        out["resolution"] = res
        out["origin"]["width"] = out["origin"]["height"] = f"{path}: {prim.GetPath()}: resolution"
    targets = rs.GetCameraRel().GetForwardedTargets()
    if targets:
        out["camera"] = targets[0]
    products = rs.GetProductsRel().GetForwardedTargets()
    for extra in products[1:]:
        warnings.warn(f"{path}: {extra}: only the first render product ({products[0]}) is rendered; ignored")
    if products:
        out["product"] = products[0]
    for attr in prim.GetAttributes():
        name = attr.GetName()
        if not name.startswith("facerender:"):
            continue
        if name not in SETTING_DEFAULTS:
            known = ", ".join(sorted(SETTING_DEFAULTS))
            raise shot_error(path, prim.GetPath(), f"unknown setting '{name}' (known: {known})")
        out[name] = _check_setting(path, prim, name, attr.Get())
        if name == "facerender:subdivisionLevel" and out[name] > MAX_LEVEL:
            raise shot_error(path, prim.GetPath(), f"{name} = {out[name]} must be at most {MAX_LEVEL} (each level "
                                                   "has about 4 times the faces of the last)")
        if name == "facerender:motionSamples" and out[name] > MAX_MOTION_SAMPLES:
            raise shot_error(path, prim.GetPath(), f"{name} = {out[name]} must be at most {MAX_MOTION_SAMPLES} "
                                                   "(sub-frame passes per frame)")
        if name == "facerender:samplesPerPixel":
            out["origin"]["spp"] = f"{path}: {prim.GetPath()}: {name}"
    return out


def _check_setting(path: Path, prim: Usd.Prim, name: str, value):
    """``value`` of setting ``name`` checked against :data:`SETTING_TYPES`."""
    rule = SETTING_TYPES[name]
    where = prim.GetPath()
    if isinstance(rule, tuple):
        if not isinstance(value, str) or value not in rule:
            raise shot_error(path, where, f"{name} = {value!r} is not one of: {', '.join(rule)}")
        return value
    if rule == "view":
        if not isinstance(value, str):
            raise shot_error(path, where, f"{name} = {value!r} is not a string")
        try:
            return check_view(value, name)
        except ValueError as exc:
            raise shot_error(path, where, str(exc)) from None
    if rule == "bool":
        if not isinstance(value, bool):
            raise shot_error(path, where, f"{name} = {value!r} is not a bool (true or false)")
        return value
    # bool is an int to Python: a numeric setting authored as a bool is a mistake.
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise shot_error(path, where, f"{name} = {value!r} is not a number")
    if value != int(value):
        raise shot_error(path, where, f"{name} = {value!r} must be a whole number")
    low = 1 if rule == "count" else 0
    if value < low:
        raise shot_error(path, where, f"{name} = {value!r} must be at least {low}")
    if value > INT32_MAX:  # Mitsuba takes these as 32-bit integers
        raise shot_error(path, where, f"{name} = {value!r} must be at most {INT32_MAX}")
    return int(value)


def _check_product_name(path: Path, target, name: str, n_frames: int) -> None:
    """A productName facerender can write: frames are multi-layer EXRs in the output
    folder (only the name's last component is used, so it cannot point elsewhere)."""
    if n_frames > 1 and not FRAME_TOKEN.search(name):
        raise shot_error(path, target, f"productName '{name}' has no frame token (####, $F or $F4) but the shot "
                                       f"has {n_frames} frames: every frame would overwrite the last")
    file_name = Path(format_product(name, 1)).name
    if "\0" in name or Path(file_name).suffix.lower() != ".exr" or Path(file_name).stem in ("", "."):
        raise shot_error(path, target, f"productName {name!r} must name an .exr file (e.g. 'shot.####.exr'): "
                                       "frames are written as multi-layer OpenEXR")
    if Path(name).name != name:
        warnings.warn(f"{path}: {target}: productName '{name}' has folders; frames are written as "
                      f"'{Path(name).name}' in the output folder (-o)")


def _channels(data_type: str) -> int:
    """Component count of a render var dataType token (color3f -> 3, float -> 1)."""
    m = re.search(r"(\d)[fdh]?$", data_type)
    return int(m.group(1)) if m else 1


def read_render_product(path: Path, stage: Usd.Stage, target: Sdf.Path | None, n_frames: int) -> dict:
    """The product's file pattern, its AOVs and any resolution/camera it
    overrides. Empty when the settings name no product."""
    if target is None:
        return {}
    prim = stage.GetPrimAtPath(target)
    if not prim or not prim.IsA(UsdRender.Product):
        raise shot_error(path, target, "the render settings' products target is not a RenderProduct prim")
    product = UsdRender.Product(prim)
    out: dict = {}
    res = _resolution(path, prim, product) if product.GetResolutionAttr().HasAuthoredValue() else None
    if res is not None:
        out["resolution"] = res
        out["origin"] = f"{path}: {target}: resolution"
    cams = product.GetCameraRel().GetForwardedTargets()
    if cams:
        out["camera"] = cams[0]
    kind = product.GetProductTypeAttr().Get() or "raster"
    if kind != "raster":
        warnings.warn(f"{path}: {target}: productType '{kind}' is not supported; rendered as raster")
    name = str(typed_value(path, prim, product.GetProductNameAttr()) or "")
    if not name:
        warnings.warn(f"{path}: {target}: the product has no productName; frames get facerender's own names")
    else:
        _check_product_name(path, target, name, n_frames)
    out["pattern"] = name or None

    aovs: list[str] = []
    for var_path in product.GetOrderedVarsRel().GetForwardedTargets():
        var_prim = stage.GetPrimAtPath(var_path)
        if not var_prim or not var_prim.IsA(UsdRender.Var):
            raise shot_error(path, target, f"orderedVars target {var_path} is not a RenderVar prim")
        var = UsdRender.Var(var_prim)
        # An unset sourceName falls back to the var's prim name (as most authoring tools write them).
        source = var.GetSourceNameAttr().Get() or var_prim.GetName()
        source_type = var.GetSourceTypeAttr().Get() or "raw"
        data_type = str(var.GetDataTypeAttr().Get() or "color3f")
        aov = AOV_SOURCES.get(source)
        if (source_type == "lpe") != (source == "C.*"):
            aov = None  # LPEs other than the beauty are not evaluated; "C.*" is one only as an LPE
        if aov is None:
            known = ", ".join(AOV_SOURCES)
            warnings.warn(f"{path}: {var_path}: render var '{source}' ({source_type}, {data_type}) is not an "
                          f"output facerender can produce (known: {known}); skipped")
            continue
        # Only an authored dataType is checked: its fallback (color3f) says nothing.
        if (var.GetDataTypeAttr().HasAuthoredValue() and aov in _AOV_CHANNELS
                and _channels(data_type) not in _AOV_CHANNELS[aov]):
            warnings.warn(f"{path}: {var_path}: render var '{source}' has dataType {data_type}, but {aov} has "
                          f"{'/'.join(map(str, _AOV_CHANNELS[aov]))} channel(s); written with its own channels")
        if aov != BEAUTY and aov not in aovs:
            aovs.append(aov)
    out["aovs"] = tuple(aovs)
    return out



__all__ = ["read_render_settings", "read_render_product", "format_product", "named_or_first", "SETTING_DEFAULTS",
           "SETTING_TYPES", "MAX_MOTION_SAMPLES", "DEFAULT_RESOLUTION", "AOV_SOURCES", "FRAME_TOKEN", "BEAUTY"]
