"""Read a USD shot once into plain Python data: frame range, camera, lights,
render settings and products, and the materials its characters are bound to.

Nothing here is called per frame; after :func:`read_shot` the frame loop never
touches ``pxr``. Everything the shot asks for that facerender cannot do yet is
reported with a warning naming the prim, never dropped silently. How the
camera and the lights become Mitsuba objects is :mod:`pipeline.scene.sensor`'s and
:mod:`pipeline.scene.emitters`' business; this module only reads and validates.

Spaces and units: transforms are 4×4 float64 **column-vector** matrices
(``world_from_camera``, ``world_from_light``), one per frame of the shot,
converted from USD's row-vector form by :func:`rig.transforms.from_usd_matrix`;
lengths are in the stage's units, except the camera's lens lengths, which keep
USD's tenths of a scene unit (see :mod:`pipeline.scene.sensor`).

Render products: the settings' first ``UsdRender.Product`` gives the output
file pattern (``productName``; see :func:`format_product` for the frame
tokens) and, through its ``orderedVars``, the AOVs to write (:data:`AOV_SOURCES`).
"""

from __future__ import annotations

import math
import re
import warnings
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from pxr import Sdf, Usd, UsdGeom, UsdLux, UsdRender, UsdShade, UsdSkel

from pipeline.scene.sensor import horizontal_fov
from rig.transforms import from_usd_matrix
from rig.usd_import import open_stage
from shading.colour import cct_to_linear_srgb
from shading.materials import TEXTURE_INPUTS, Material, SkinMapsSpec, TextureFile

QUALITY_LEVELS = ("preview", "final")

# Render-setting attributes that USD does not name, on the UsdRender.Settings prim.
# Any other ``facerender:*`` attribute there is a typo and an error.
SETTING_DEFAULTS = {
    "facerender:samplesPerPixel": 16,
    "facerender:maxDepth": 6,
    "facerender:seed": 0,
    "facerender:quality": "preview",
    "facerender:denoise": False,
}

# How each setting is checked: "count" a whole number >= 1, "whole" a whole
# number >= 0, "bool" true/false, a tuple: one of these tokens (or strings).
SETTING_TYPES = {
    "facerender:samplesPerPixel": "count",
    "facerender:maxDepth": "count",
    "facerender:seed": "whole",
    "facerender:quality": QUALITY_LEVELS,
    "facerender:denoise": "bool",
}

DEFAULT_RESOLUTION = (512, 512)

# The beauty (linear RGBA) is always rendered; a render var asking for it is
# accepted and adds nothing to ``Shot.aovs``.
BEAUTY = "beauty"

# AOVs written beside the beauty when the shot names no render product.
DEFAULT_AOVS = ("albedo", "N", "Z", "P", "uv", "objectId", "materialId", "blush", "wrinkle")

# UsdRender.Var sourceName -> the facerender AOV it is. Names are matched
# exactly (USD's are case-sensitive: N, P, Z, Ci); "C.*" only as an LPE.
AOV_SOURCES = {
    "color": BEAUTY, "beauty": BEAUTY, "Ci": BEAUTY, "C.*": BEAUTY,
    "albedo": "albedo",
    "N": "N",
    "Z": "Z", "depth": "Z",
    "P": "P",
    "st": "uv", "uv": "uv",
    "primId": "objectId", "objectId": "objectId",
    "materialId": "materialId",
    "blush": "blush",
    "wrinkle": "wrinkle",
}

# Channels each AOV has, to check a render var's dataType (warning only).
_AOV_CHANNELS = {BEAUTY: (3, 4), "albedo": (3,), "N": (3,), "P": (3,), "Z": (1,), "uv": (2,),
                 "objectId": (1,), "materialId": (1,)}

# Frame tokens in a productName: a run of '#' (padded to the run's length),
# "$F" (unpadded) or "$F<n>" (padded to n = 1..9 digits).
FRAME_TOKEN = re.compile(r"#+|\$F([1-9])?")

# UsdLux types read here; anything else with the LightAPI is warned and skipped.
LIGHT_KINDS = ("DistantLight", "SphereLight", "RectLight", "DiskLight", "CylinderLight", "DomeLight",
               "DomeLight_1")

# Dome texture layouts Mitsuba's envmap can take ("automatic" is checked to be
# a 2:1 image when the texture is loaded, see pipeline/scene/emitters.py).
DOME_FORMATS = ("automatic", "latlong")


class ShotError(ValueError):
    """A shot that cannot be rendered as written; the message names file, prim and value."""


@dataclass(frozen=True)
class Camera:
    """A perspective camera, per frame (F = the shot's frame count). The
    conventions and units are written down in :mod:`pipeline.scene.sensor`.

    world_from_camera: (F, 4, 4) float64 column-vector, USD camera convention
        (looks down -Z, +Y up).
    fov_x: horizontal field of view in degrees at the first frame.
    near, far: clipping range at the first frame, scene units.
    focal_length, horizontal_aperture: (F,) float64, tenths of a scene unit.
    f_stop: (F,) float64, unitless; 0 = no depth of field.
    focus_distance: (F,) float64, scene units; 0 = not set.
    """

    path: str
    world_from_camera: np.ndarray
    fov_x: float
    near: float
    far: float
    focal_length: np.ndarray
    horizontal_aperture: np.ndarray
    f_stop: np.ndarray
    focus_distance: np.ndarray


@dataclass(frozen=True)
class Light:
    """One light. ``kind`` is the UsdLux type name; ``rgb`` is
    ``colour * intensity * 2**exposure`` (times the colour temperature's
    colour) in linear Rec.709 at the shot's first frame: radiance for area and
    dome lights, irradiance for a DistantLight. ``inputs:normalize`` is *not*
    applied yet: it depends on the world-space size (:mod:`pipeline.scene.emitters`).

    world_from_light: (F, 4, 4) float64 column-vector, one per frame of the shot.
    params: light-local sizes in scene units at the first frame, by kind:
        all: ``normalize`` (bool);
        DistantLight: ``angle`` (degrees);
        SphereLight: ``radius``, ``treat_as_point`` and, when shaped by a
            ShapingAPI cone under 90°, ``cone_angle`` (degrees off the -Z axis)
            and ``cone_softness`` (0..1);
        RectLight: ``width``, ``height``; DiskLight: ``radius``;
        CylinderLight: ``radius``, ``length`` (along local X);
        DomeLight / DomeLight_1: ``texture`` (resolved file path or None),
        ``texture_format``, ``pole_axis`` ("Y" or "Z").
    """

    path: str
    kind: str
    world_from_light: np.ndarray
    rgb: tuple[float, float, float]
    params: dict = field(default_factory=dict)

    @property
    def animated(self) -> bool:
        """True when the light's transform changes over the shot."""
        return bool(np.any(self.world_from_light != self.world_from_light[0]))


@dataclass(frozen=True)
class Shot:
    """Everything the renderer needs from a shot file, resolved once.

    product_pattern: the render product's ``productName`` (frame tokens as in
        :func:`format_product`), or None when the shot names no product.
    aovs: AOV names to write beside the beauty, in the product's order
        (:data:`DEFAULT_AOVS` without a product).
    quality: one of :data:`QUALITY_LEVELS`; denoise: run the denoiser.
    """

    path: Path
    name: str
    stage: Usd.Stage  # kept for the rig's own one-time resolve step
    frame_start: int
    frame_end: int
    fps: float
    width: int
    height: int
    spp: int
    max_depth: int
    seed: int
    camera: Camera
    lights: tuple[Light, ...]
    materials: dict[str, Material]
    product_pattern: str | None = None
    aovs: tuple[str, ...] = DEFAULT_AOVS
    quality: str = "preview"
    denoise: bool = False

    @property
    def frames(self) -> list[int]:
        return list(range(self.frame_start, self.frame_end + 1))


def _fail(path, prim, what) -> ShotError:
    return ShotError(f"{path}: {prim}: {what}")


def format_product(pattern: str, frame: int) -> str:
    """The file name of ``frame`` from a productName pattern: every run of
    ``#`` becomes the frame padded to the run's length (``####`` -> ``0007``),
    ``$F`` the frame unpadded, ``$F<n>`` (n = 1..9) the frame padded to n
    digits. Other text is kept as is (a relative name is the caller's to place)."""

    def digits(m: re.Match) -> str:
        width = len(m.group(0)) if m.group(0).startswith("#") else int(m.group(1) or 1)
        return f"{frame:0{width}d}"

    return FRAME_TOKEN.sub(digits, pattern)


def read_shot(path: str | Path) -> Shot:
    """Resolve a shot file. Raises :class:`ShotError` for anything unrenderable."""
    path = Path(path)
    stage, _ = open_stage(path)
    start, end = stage.GetStartTimeCode(), stage.GetEndTimeCode()
    if not stage.HasAuthoredTimeCodeRange():
        start = end = 1.0
    if not (math.isfinite(start) and math.isfinite(end)) or end < start:
        raise _fail(path, "/", f"time code range {start}..{end} makes no sense")
    if start != int(start) or end != int(end):
        raise _fail(path, "/", f"start/end time codes must be whole frames, got {start}..{end}")
    fps = stage.GetFramesPerSecond() or 24.0
    frames = np.arange(int(start), int(end) + 1, dtype=np.float64)

    settings = _render_settings(path, stage)
    product = _render_product(path, stage, settings["product"], len(frames))
    width, height = product.get("resolution", settings["resolution"])
    camera = _camera(path, stage, product.get("camera", settings["camera"]), frames)
    lights = tuple(_lights(path, stage, frames))
    if not lights:
        warnings.warn(f"{path}: the shot has no UsdLux lights; rendering with a dim grey environment")
    if not any(p.IsA(UsdSkel.Root) for p in stage.Traverse()):
        raise _fail(path, "/", "no UsdSkel SkelRoot (character) in the shot")
    _warn_unrendered_geometry(path, stage)

    return Shot(
        path=path, name=path.stem, stage=stage,
        frame_start=int(start), frame_end=int(end), fps=float(fps),
        width=width, height=height,
        spp=settings["facerender:samplesPerPixel"],
        max_depth=settings["facerender:maxDepth"],
        seed=settings["facerender:seed"],
        camera=camera, lights=lights, materials=_materials(path, stage),
        product_pattern=product.get("pattern"), aovs=product.get("aovs", DEFAULT_AOVS),
        quality=settings["facerender:quality"], denoise=settings["facerender:denoise"],
    )


def _warn_unrendered_geometry(path: Path, stage: Usd.Stage) -> None:
    """Only characters (geometry under a SkelRoot) are rendered so far: say so
    for any other gprim instead of leaving it out silently."""
    it = iter(Usd.PrimRange(stage.GetPseudoRoot()))
    for prim in it:
        if prim.IsA(UsdSkel.Root):
            it.PruneChildren()
        elif prim.IsA(UsdGeom.Gprim):
            warnings.warn(f"{path}: {prim.GetPath()}: {prim.GetTypeName()} outside a SkelRoot is not rendered yet")


def _named_or_first(path: Path, stage: Usd.Stage, wanted, schema, what: str):
    """The prim at ``wanted`` (which must be a ``schema``; ``what`` says who named
    it), or with nothing named the first ``schema`` prim in the stage, or None."""
    if wanted:
        prim = stage.GetPrimAtPath(wanted)
        if not prim or not prim.IsA(schema):
            type_name = Usd.SchemaRegistry.GetSchemaTypeName(schema)
            raise _fail(path, wanted, f"{what} does not name a {type_name} prim")
        return prim
    return next((p for p in stage.Traverse() if p.IsA(schema)), None)


def _resolution(path: Path, prim: Usd.Prim, base: UsdRender.SettingsBase):
    res = base.GetResolutionAttr().Get()
    if res is None:
        return None
    if res[0] <= 0 or res[1] <= 0:
        raise _fail(path, prim.GetPath(), f"resolution {tuple(res)} must be positive")
    return int(res[0]), int(res[1])


def _render_settings(path: Path, stage: Usd.Stage) -> dict:
    """Resolution, camera, the first render product and facerender's own
    settings from UsdRender.Settings."""
    out = dict(SETTING_DEFAULTS, resolution=DEFAULT_RESOLUTION, camera=None, product=None)
    prim = _named_or_first(path, stage, stage.GetMetadata("renderSettingsPrimPath"), UsdRender.Settings,
                           "renderSettingsPrimPath")
    if prim is None:
        return out
    rs = UsdRender.Settings(prim)
    out["resolution"] = _resolution(path, prim, rs) or DEFAULT_RESOLUTION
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
            raise _fail(path, prim.GetPath(), f"unknown setting '{name}' (known: {known})")
        out[name] = _check_setting(path, prim, name, attr.Get())
    return out


def _check_setting(path: Path, prim: Usd.Prim, name: str, value):
    """``value`` of setting ``name`` checked against :data:`SETTING_TYPES`."""
    rule = SETTING_TYPES[name]
    where = prim.GetPath()
    if isinstance(rule, tuple):
        if not isinstance(value, str) or value not in rule:
            raise _fail(path, where, f"{name} = {value!r} is not one of: {', '.join(rule)}")
        return value
    if rule == "bool":
        if not isinstance(value, bool):
            raise _fail(path, where, f"{name} = {value!r} is not a bool (true or false)")
        return value
    # bool is an int to Python: a numeric setting authored as a bool is a mistake.
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise _fail(path, where, f"{name} = {value!r} is not a number")
    if value != int(value):
        raise _fail(path, where, f"{name} = {value!r} must be a whole number")
    low = 1 if rule == "count" else 0
    if value < low:
        raise _fail(path, where, f"{name} = {value!r} must be at least {low}")
    return int(value)


def _channels(data_type: str) -> int:
    """Component count of a render var dataType token (color3f -> 3, float -> 1)."""
    m = re.search(r"(\d)[fdh]?$", data_type)
    return int(m.group(1)) if m else 1


def _render_product(path: Path, stage: Usd.Stage, target: Sdf.Path | None, n_frames: int) -> dict:
    """The product's file pattern, its AOVs and any resolution/camera it
    overrides. Empty when the settings name no product."""
    if target is None:
        return {}
    prim = stage.GetPrimAtPath(target)
    if not prim or not prim.IsA(UsdRender.Product):
        raise _fail(path, target, "the render settings' products target is not a RenderProduct prim")
    product = UsdRender.Product(prim)
    out: dict = {}
    res = _resolution(path, prim, product) if product.GetResolutionAttr().HasAuthoredValue() else None
    if res is not None:
        out["resolution"] = res
    cams = product.GetCameraRel().GetForwardedTargets()
    if cams:
        out["camera"] = cams[0]
    kind = product.GetProductTypeAttr().Get() or "raster"
    if kind != "raster":
        warnings.warn(f"{path}: {target}: productType '{kind}' is not supported; rendered as raster")
    name = str(product.GetProductNameAttr().Get() or "")
    if not name:
        warnings.warn(f"{path}: {target}: the product has no productName; frames get facerender's own names")
    elif n_frames > 1 and not FRAME_TOKEN.search(name):
        raise _fail(path, target, f"productName '{name}' has no frame token (####, $F or $F4) but the shot "
                                  f"has {n_frames} frames: every frame would overwrite the last")
    out["pattern"] = name or None

    aovs: list[str] = []
    for var_path in product.GetOrderedVarsRel().GetForwardedTargets():
        var_prim = stage.GetPrimAtPath(var_path)
        if not var_prim or not var_prim.IsA(UsdRender.Var):
            raise _fail(path, target, f"orderedVars target {var_path} is not a RenderVar prim")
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


def _camera(path: Path, stage: Usd.Stage, wanted: Sdf.Path | None, frames: np.ndarray) -> Camera:
    prim = _named_or_first(path, stage, wanted, UsdGeom.Camera, "the render settings' camera")
    if prim is None:
        raise _fail(path, "/", "no UsdGeom.Camera in the shot")
    where = prim.GetPath()
    cam = UsdGeom.Camera(prim)
    if cam.GetProjectionAttr().Get() not in (None, UsdGeom.Tokens.perspective):
        raise _fail(path, where, f"projection '{cam.GetProjectionAttr().Get()}' is not supported")
    for attr in (cam.GetHorizontalApertureOffsetAttr(), cam.GetVerticalApertureOffsetAttr()):
        if attr.Get():
            warnings.warn(f"{path}: {where}: {attr.GetName()} = {attr.Get()} (lens shift) is not rendered; "
                          "the image stays centred")
    times = [Usd.TimeCode(float(t)) for t in frames]
    xf_cache = UsdGeom.XformCache()
    world_from_camera = []
    for t in times:
        xf_cache.SetTime(t)
        world_from_camera.append(from_usd_matrix(xf_cache.GetLocalToWorldTransform(prim)))

    def per_frame(attr, fallback: float) -> np.ndarray:
        values = [attr.Get(t) for t in times]
        return np.array([fallback if v is None else v for v in values], dtype=np.float64)

    # Lens lengths stay in USD's tenths of a scene unit; pipeline/scene/sensor.py converts.
    focal = per_frame(cam.GetFocalLengthAttr(), 50.0)
    h_ap = per_frame(cam.GetHorizontalApertureAttr(), 20.955)
    f_stop = per_frame(cam.GetFStopAttr(), 0.0)
    focus = per_frame(cam.GetFocusDistanceAttr(), 0.0)
    if not (np.all(focal > 0) and np.all(h_ap > 0)):
        raise _fail(path, where, f"focalLength {focal.min()} and horizontalAperture {h_ap.min()} must be positive")
    if not (np.all(np.isfinite(f_stop)) and np.all(f_stop >= 0)):
        raise _fail(path, where, f"fStop {f_stop.min()} must be 0 (no depth of field) or positive")
    if not (np.all(np.isfinite(focus)) and np.all(focus >= 0)):
        raise _fail(path, where, f"focusDistance {focus.min()} must be 0 (unset) or positive")
    if np.any((f_stop > 0) & (focus <= 0)):
        warnings.warn(f"{path}: {where}: fStop is set but focusDistance is 0 on some frames; "
                      "those frames render without depth of field")
    gf = cam.GetCamera(times[0])
    near, far = gf.clippingRange.min, gf.clippingRange.max
    fov_x = float(horizontal_fov(focal[0], h_ap[0]))
    return Camera(str(where), np.stack(world_from_camera), fov_x, float(near), float(far),
                  focal, h_ap, f_stop, focus)


def _light_rgb(light: UsdLux.LightAPI, t: Usd.TimeCode) -> tuple[float, float, float]:
    colour = np.array(light.GetColorAttr().Get(t) or (1, 1, 1), dtype=np.float64)
    intensity = float(light.GetIntensityAttr().Get(t) or 0.0)
    exposure = float(light.GetExposureAttr().Get(t) or 0.0)
    if light.GetEnableColorTemperatureAttr().Get(t):
        colour = colour * cct_to_linear_srgb(float(light.GetColorTemperatureAttr().Get(t)))
    rgb = colour * intensity * 2.0 ** exposure
    return tuple(float(c) for c in rgb)


def _size(path: Path, prim: Usd.Prim, attr: Usd.Attribute, t: Usd.TimeCode) -> float:
    value = attr.Get(t)
    value = 0.0 if value is None else float(value)
    if not (math.isfinite(value) and value >= 0):
        raise _fail(path, prim.GetPath(), f"{attr.GetName()} = {value} must be a size >= 0")
    return value


def _warn_light_controls(path: Path, prim: Usd.Prim, light: UsdLux.LightAPI, kind: str) -> None:
    """Warn about UsdLux controls on ``prim`` that the Mitsuba mapping ignores."""
    where = prim.GetPath()
    for attr in (light.GetDiffuseAttr(), light.GetSpecularAttr()):
        value = attr.Get()
        if value is not None and value != 1.0:
            warnings.warn(f"{path}: {where}: {attr.GetName()} = {value} (a non-physical multiplier) is not "
                          "supported; rendered as 1")
    if light.GetFiltersRel().GetTargets():
        warnings.warn(f"{path}: {where}: light filters are not supported; ignored")
    animated = sorted(a.GetName() for a in prim.GetAttributes()
                      if a.GetName().startswith(("inputs:", "shaping:", "treatAs")) and a.ValueMightBeTimeVarying())
    if animated:
        warnings.warn(f"{path}: {where}: animated {', '.join(animated)} are not supported (only the light's "
                      "transform is); the first frame's values are used")
    if prim.HasAPI(UsdLux.ShapingAPI):
        shaping = UsdLux.ShapingAPI(prim)
        cone = shaping.GetShapingConeAngleAttr().Get()
        if kind != "SphereLight" and cone is not None and cone < 90:
            warnings.warn(f"{path}: {where}: a ShapingAPI cone ({cone}°) is only rendered on SphereLights "
                          f"(as a spot); this {kind} is unshaped")
        if shaping.GetShapingFocusAttr().Get():
            warnings.warn(f"{path}: {where}: shaping:focus is not supported; ignored")
        ies = shaping.GetShapingIesFileAttr().Get()
        if ies and ies.path:
            warnings.warn(f"{path}: {where}: IES profile '{ies.path}' is not supported; ignored")


def _light_params(path: Path, prim: Usd.Prim, kind: str, t: Usd.TimeCode, stage: Usd.Stage) -> dict:
    """The ``Light.params`` of one light (see :class:`Light`)."""
    where = prim.GetPath()
    params: dict = {"normalize": bool(UsdLux.LightAPI(prim).GetNormalizeAttr().Get(t))}
    if kind == "DistantLight":
        angle_attr = UsdLux.DistantLight(prim).GetAngleAttr()
        params["angle"] = _size(path, prim, angle_attr, t)
        # Only an authored angle is reported: the 0.53° fallback (the Sun) would
        # warn on every DistantLight, and its penumbra is invisible at face scale.
        if angle_attr.HasAuthoredValue() and params["angle"] > 0:
            warnings.warn(f"{path}: {where}: inputs:angle = {params['angle']}° is rendered as 0 "
                          "(a sharp directional light)")
    elif kind == "SphereLight":
        sphere = UsdLux.SphereLight(prim)
        params["radius"] = _size(path, prim, sphere.GetRadiusAttr(), t)
        params["treat_as_point"] = bool(sphere.GetTreatAsPointAttr().Get(t))
        if params["radius"] == 0 and not params["normalize"]:
            warnings.warn(f"{path}: {where}: a SphereLight of radius 0 without inputs:normalize has no power "
                          "(radiance × area); it emits nothing")
        if prim.HasAPI(UsdLux.ShapingAPI):
            shaping = UsdLux.ShapingAPI(prim)
            cone = float(shaping.GetShapingConeAngleAttr().Get(t))
            if 0 < cone < 90:
                params["cone_angle"] = cone
                params["cone_softness"] = min(max(float(shaping.GetShapingConeSoftnessAttr().Get(t) or 0.0), 0.0), 1.0)
    elif kind == "RectLight":
        rect = UsdLux.RectLight(prim)
        params["width"] = _size(path, prim, rect.GetWidthAttr(), t)
        params["height"] = _size(path, prim, rect.GetHeightAttr(), t)
        tex = rect.GetTextureFileAttr().Get(t)
        if tex and tex.path:
            warnings.warn(f"{path}: {where}: RectLight texture '{tex.path}' is not supported; "
                          "the light's colour is used")
    elif kind == "DiskLight":
        params["radius"] = _size(path, prim, UsdLux.DiskLight(prim).GetRadiusAttr(), t)
    elif kind == "CylinderLight":
        cyl = UsdLux.CylinderLight(prim)
        params["radius"] = _size(path, prim, cyl.GetRadiusAttr(), t)
        params["length"] = _size(path, prim, cyl.GetLengthAttr(), t)
    else:  # DomeLight, DomeLight_1
        dome = UsdLux.DomeLight_1(prim) if kind == "DomeLight_1" else UsdLux.DomeLight(prim)
        params["texture"] = None
        params["texture_format"] = str(dome.GetTextureFormatAttr().Get(t) or "automatic")
        tex = dome.GetTextureFileAttr().Get(t)
        if tex and tex.path:
            if params["texture_format"] not in DOME_FORMATS:
                raise _fail(path, where, f"inputs:texture:format '{params['texture_format']}' is not supported "
                                         f"(supported: {', '.join(DOME_FORMATS)})")
            resolved = tex.resolvedPath
            if not resolved or not Path(resolved).is_file():
                raise _fail(path, where, f"inputs:texture:file '{tex.path}' not found")
            params["texture"] = resolved
        pole = "Y"
        if kind == "DomeLight_1":  # DomeLight's pole is always +Y; DomeLight_1 may ask for +Z
            pole = str(dome.GetPoleAxisAttr().Get() or "scene")
            if pole == "scene":
                pole = str(UsdGeom.GetStageUpAxis(stage))
        params["pole_axis"] = pole
    return params


def _lights(path: Path, stage: Usd.Stage, frames: np.ndarray):
    times = [Usd.TimeCode(float(f)) for f in frames]
    caches = [UsdGeom.XformCache(t) for t in times]
    dome = None
    for prim in stage.Traverse():
        if not prim.HasAPI(UsdLux.LightAPI):
            continue
        kind = prim.GetTypeName()
        if kind not in LIGHT_KINDS:
            warnings.warn(f"{path}: {prim.GetPath()}: light type '{kind}' is not supported; skipped")
            continue
        if kind.startswith("DomeLight"):
            if dome is not None:  # Mitsuba takes one environment emitter per scene
                warnings.warn(f"{path}: {prim.GetPath()}: only one DomeLight is rendered ({dome}); skipped")
                continue
            dome = prim.GetPath()
        light = UsdLux.LightAPI(prim)
        _warn_light_controls(path, prim, light, kind)
        params = _light_params(path, prim, kind, times[0], stage)
        world = np.stack([from_usd_matrix(c.GetLocalToWorldTransform(prim)) for c in caches])
        yield Light(str(prim.GetPath()), kind, world, _light_rgb(light, times[0]), params)


_PREVIEW_INPUTS = ("diffuseColor", "roughness", "metallic", "opacity", "ior", "specularColor")


_WRAP = {"repeat": "repeat", "useMetadata": "repeat", "mirror": "mirror", "clamp": "clamp", "black": "clamp"}
_TEXTURE_OUTPUTS = ("rgb", "r", "g", "b", "a")


def _texture_file(path: Path, surface, name: str, tex, output: str) -> TextureFile:
    """A UsdUVTexture feeding ``inputs:<name>`` of ``surface`` (see shading.materials.TextureFile)."""
    where = tex.GetPath()

    def get(input_name, default):
        inp = tex.GetInput(input_name)
        v = inp.Get() if inp else None
        return default if v is None else v

    asset = get("file", None)
    if asset is None or not asset.path:
        raise _fail(path, where, f"UsdUVTexture for inputs:{name} has no inputs:file")
    if not asset.resolvedPath:
        raise _fail(path, where, f"texture file '{asset.path}' (inputs:{name}) does not exist")
    if output not in _TEXTURE_OUTPUTS:
        raise _fail(path, where, f"output '{output}' is not one of {', '.join(_TEXTURE_OUTPUTS)}")
    space = str(get("sourceColorSpace", "auto"))
    if space not in ("auto", "raw", "sRGB"):
        raise _fail(path, where, f"sourceColorSpace '{space}' is not auto, raw or sRGB")
    wrap_s, wrap_t = str(get("wrapS", "useMetadata")), str(get("wrapT", "useMetadata"))
    for w in (wrap_s, wrap_t):
        if w not in _WRAP:
            raise _fail(path, where, f"wrap mode '{w}' is not one of {', '.join(_WRAP)}")
    if "black" in (wrap_s, wrap_t) or _WRAP[wrap_s] != _WRAP[wrap_t]:
        warnings.warn(f"{path}: {where}: wrapS '{wrap_s}' / wrapT '{wrap_t}': Mitsuba has one wrap mode per "
                      f"texture; '{_WRAP[wrap_s]}' is used for both (black borders become clamp)")
    st = tex.GetInput("st")
    if st and st.HasConnectedSource():
        reader = UsdShade.Shader(st.GetConnectedSource()[0].GetPrim())
        varname = reader.GetInput("varname").Get() if reader.GetInput("varname") else None
        if varname not in (None, "st"):
            warnings.warn(f"{path}: {where}: texture coordinates from primvar '{varname}'; the mesh's "
                          "primvars:st is used (one UV set per mesh)")
    scale, bias = tuple(float(v) for v in get("scale", (1, 1, 1, 1))), tuple(float(v) for v in get("bias", (0, 0, 0, 0)))
    return TextureFile(str(asset.resolvedPath), output, space, _WRAP[wrap_s], scale, bias)


def _skin_maps_spec(path: Path, prim) -> SkinMapsSpec | None:
    """``facerender:skinMaps*`` on a Material prim (see :class:`shading.materials.SkinMapsSpec`)."""
    attr = prim.GetAttribute("facerender:skinMaps")
    if not attr or attr.Get() is None:
        return None
    kind = str(attr.Get())
    if kind != "procedural":
        raise _fail(path, prim.GetPath(), f"facerender:skinMaps = {kind!r}; the only kind is 'procedural'")
    values = {}
    for name, kind_ok in (("resolution", int), ("seed", int), ("wrinkles", bool)):
        a = prim.GetAttribute(f"facerender:skinMaps:{name}")
        if a and a.Get() is not None:
            v = a.Get()
            if not isinstance(v, kind_ok) or (name == "resolution" and not 16 <= v <= 8192):
                raise _fail(path, prim.GetPath(), f"facerender:skinMaps:{name} = {v!r} is not valid"
                            + (" (16..8192 texels)" if name == "resolution" else ""))
            values[name] = v
    return SkinMapsSpec(**values)


def _materials(path: Path, stage: Usd.Stage) -> dict[str, Material]:
    """UsdPreviewSurface inputs of every material in the shot, by material path."""
    out = {}
    for prim in stage.Traverse():
        if not prim.IsA(UsdShade.Material):
            continue
        surface = UsdShade.Material(prim).ComputeSurfaceSource()[0]
        if not surface or surface.GetIdAttr().Get() != "UsdPreviewSurface":
            warnings.warn(f"{path}: {prim.GetPath()}: surface is not a UsdPreviewSurface; grey used")
            out[str(prim.GetPath())] = Material(str(prim.GetPath()))
            continue
        values, primvars, textures = {}, {}, {}
        for name in _PREVIEW_INPUTS + ("normal",):
            inp = surface.GetInput(name)
            if not inp:
                continue
            value = inp.Get()
            if inp.HasConnectedSource():
                source, output, _ = inp.GetConnectedSource()
                reader = UsdShade.Shader(source.GetPrim())
                shader_id = str(reader.GetIdAttr().Get() or "")
                if shader_id.startswith("UsdPrimvarReader_"):
                    primvars[name] = str(reader.GetInput("varname").Get())
                    value = reader.GetInput("fallback").Get() if reader.GetInput("fallback") else value
                elif shader_id == "UsdUVTexture" and name in TEXTURE_INPUTS:
                    textures[name] = _texture_file(path, surface, name, reader, str(output))
                    fallback = reader.GetInput("fallback")
                    if value is None and fallback and fallback.Get() is not None and name != "normal":
                        fb = fallback.Get()
                        value = tuple(fb)[:3] if name == "diffuseColor" else tuple(fb)[0]
                else:
                    warnings.warn(f"{path}: {surface.GetPath()}: inputs:{name} is connected to "
                                  f"{source.GetPath()}, which is not read yet; its own value is used")
            if value is not None:
                values[name] = value
        kwargs = {}
        if "diffuseColor" in values:
            kwargs["diffuse_color"] = tuple(float(c) for c in values["diffuseColor"])
        for usd_name, field_name in (("roughness", "roughness"), ("metallic", "metallic"),
                                     ("opacity", "opacity"), ("ior", "ior")):
            if usd_name in values:
                kwargs[field_name] = float(values[usd_name])
        if "specularColor" in values:
            kwargs["specular_color"] = tuple(float(c) for c in values["specularColor"])
        kwargs["diffuse_primvar"] = primvars.get("diffuseColor")
        kwargs["opacity_primvar"] = primvars.get("opacity")
        kwargs["skin_maps"] = _skin_maps_spec(path, prim)
        kwargs["textures"] = textures
        out[str(prim.GetPath())] = Material(str(prim.GetPath()), **kwargs)
    return out


__all__ = ["Shot", "Camera", "Light", "Material", "ShotError", "read_shot", "format_product",
           "SETTING_DEFAULTS", "SETTING_TYPES", "QUALITY_LEVELS", "DEFAULT_AOVS", "AOV_SOURCES"]
