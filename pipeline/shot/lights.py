"""The shot's UsdLux lights, read once: kind, per-frame transform, colour and sizes.

What the shot asks for that has no Mitsuba counterpart (light filters,
shaping focus, IES profiles, animated inputs) is warned about here, naming
the prim; how the lights become Mitsuba emitters is :mod:`pipeline.scene.emitters`'.
"""

from __future__ import annotations

import warnings
from pathlib import Path

import numpy as np
from pxr import Usd, UsdGeom, UsdLux

from pipeline.shot.data import Light, shot_error
from pipeline.shot.environment import read_latlong
from pipeline.shot.values import finite_number, typed_value, world_transforms
from shading.colour import cct_to_linear_srgb

# UsdLux types read here; anything else with the LightAPI is warned and skipped.
LIGHT_KINDS = ("DistantLight", "SphereLight", "RectLight", "DiskLight", "CylinderLight", "DomeLight",
               "DomeLight_1")

# Dome texture layouts Mitsuba's envmap can take (either way the file must be a
# 2:1 latlong image, checked here by pipeline/shot/environment.py).
DOME_FORMATS = ("automatic", "latlong")


def _light_rgb(path: Path, prim: Usd.Prim, light: UsdLux.LightAPI, t: Usd.TimeCode) -> tuple[float, float, float]:
    colour = typed_value(path, prim, light.GetColorAttr(), t)
    colour = np.array((1, 1, 1) if colour is None else colour, dtype=np.float64)
    if not np.all(np.isfinite(colour)):
        raise shot_error(path, prim.GetPath(), f"inputs:color = {tuple(colour)} is not finite")
    intensity = finite_number(path, prim, light.GetIntensityAttr(), t, 0.0)
    exposure = finite_number(path, prim, light.GetExposureAttr(), t, 0.0)
    if typed_value(path, prim, light.GetEnableColorTemperatureAttr(), t):
        colour = colour * cct_to_linear_srgb(finite_number(path, prim, light.GetColorTemperatureAttr(), t, 6500.0))
    rgb = colour * intensity * 2.0 ** exposure
    if not np.all(np.isfinite(rgb)):  # a huge exposure overflows
        raise shot_error(path, prim.GetPath(), f"inputs:intensity {intensity:g} × 2^inputs:exposure "
                                               f"({exposure:g}) is not a finite colour")
    return tuple(float(c) for c in rgb)


def _size(path: Path, prim: Usd.Prim, attr: Usd.Attribute, t: Usd.TimeCode) -> float:
    value = finite_number(path, prim, attr, t, 0.0)
    if value < 0:
        raise shot_error(path, prim.GetPath(), f"{attr.GetName()} = {value:g} must be a size >= 0")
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
            cone = finite_number(path, prim, shaping.GetShapingConeAngleAttr(), t, 90.0)
            if 0 < cone < 90:
                params["cone_angle"] = cone
                softness = finite_number(path, prim, shaping.GetShapingConeSoftnessAttr(), t, 0.0)
                params["cone_softness"] = min(max(softness, 0.0), 1.0)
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
                raise shot_error(path, where, f"inputs:texture:format '{params['texture_format']}' is not supported "
                                         f"(supported: {', '.join(DOME_FORMATS)})")
            resolved = tex.resolvedPath
            if not resolved or not Path(resolved).is_file():
                raise shot_error(path, where, f"inputs:texture:file '{tex.path}' not found")
            read_latlong(path, where, resolved)  # refuse a bad HDRI before the first frame
            params["texture"] = resolved
        pole = "Y"
        if kind == "DomeLight_1":  # DomeLight's pole is always +Y; DomeLight_1 may ask for +Z
            pole = str(dome.GetPoleAxisAttr().Get() or "scene")
            if pole == "scene":
                pole = str(UsdGeom.GetStageUpAxis(stage))
        params["pole_axis"] = pole
    return params


def read_lights(path: Path, stage: Usd.Stage, frames: np.ndarray, times: np.ndarray | None = None):
    """The lights at each of ``frames``, sampled at ``times`` (their time codes; default the frames)."""
    times = [Usd.TimeCode(float(f)) for f in (frames if times is None else times)]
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
        world = world_transforms(path, prim, times)
        yield Light(str(prim.GetPath()), kind, world, _light_rgb(path, prim, light, times[0]), params)



__all__ = ["read_lights", "LIGHT_KINDS", "DOME_FORMATS"]
