"""Read a USD shot once into plain Python data: frame range, camera, lights,
render settings and the materials its characters are bound to.

Nothing here is called per frame; after :func:`read_shot` the frame loop never
touches ``pxr``. Everything the shot asks for that facerender cannot do yet is
reported with a warning naming the prim, never dropped silently.

Spaces and units: transforms are 4×4 float64 **column-vector** matrices
(``world_from_camera``), converted from USD's row-vector form by
:func:`rig.transforms.from_usd_matrix`; lengths are in the stage's units.
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from pxr import Sdf, Usd, UsdGeom, UsdLux, UsdRender, UsdShade, UsdSkel

from rig.transforms import from_usd_matrix
from rig.usd_import import open_stage
from shading.colour import cct_to_linear_srgb
from shading.materials import Material

# Render-setting attributes that USD does not name, on the UsdRender.Settings prim.
# Any other ``facerender:*`` attribute there is a typo and an error.
SETTING_DEFAULTS = {
    "facerender:samplesPerPixel": 16,
    "facerender:maxDepth": 6,
    "facerender:seed": 0,
}

DEFAULT_RESOLUTION = (512, 512)


class ShotError(ValueError):
    """A shot that cannot be rendered as written; the message names file, prim and value."""


@dataclass(frozen=True)
class Camera:
    """A pinhole camera.

    world_from_camera: (F, 4, 4) float64 column-vector, one per frame, USD camera
        convention (looks down -Z, +Y up).
    fov_x: horizontal field of view in degrees (from focal length and aperture).
    """

    path: str
    world_from_camera: np.ndarray
    fov_x: float
    near: float
    far: float


@dataclass(frozen=True)
class Light:
    """One light. ``kind`` is the UsdLux type name; radiance/irradiance is
    ``colour * intensity * 2**exposure`` in linear Rec.709 (USD's convention)."""

    path: str
    kind: str
    world_from_light: np.ndarray  # (4, 4) float64 column-vector, at the shot's first frame
    rgb: tuple[float, float, float]
    params: dict = field(default_factory=dict)  # radius, width, height, angle, ...


@dataclass(frozen=True)
class Shot:
    """Everything the renderer needs from a shot file, resolved once."""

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

    @property
    def frames(self) -> list[int]:
        return list(range(self.frame_start, self.frame_end + 1))


def _fail(path, prim, what) -> ShotError:
    return ShotError(f"{path}: {prim}: {what}")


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
    width, height = settings["resolution"]
    camera = _camera(path, stage, settings["camera"], frames)
    lights = tuple(_lights(path, stage, frames[0]))
    if not lights:
        warnings.warn(f"{path}: the shot has no UsdLux lights; rendering with a dim grey environment")
    if not any(p.IsA(UsdSkel.Root) for p in stage.Traverse()):
        raise _fail(path, "/", "no UsdSkel SkelRoot (character) in the shot")
    _warn_unrendered_geometry(path, stage)

    return Shot(
        path=path, name=path.stem, stage=stage,
        frame_start=int(start), frame_end=int(end), fps=float(fps),
        width=width, height=height,
        spp=int(settings["facerender:samplesPerPixel"]),
        max_depth=int(settings["facerender:maxDepth"]),
        seed=int(settings["facerender:seed"]),
        camera=camera, lights=lights, materials=_materials(path, stage),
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


def _render_settings(path: Path, stage: Usd.Stage) -> dict:
    """Resolution, camera and facerender's own settings from UsdRender.Settings."""
    out = dict(SETTING_DEFAULTS, resolution=DEFAULT_RESOLUTION, camera=None)
    prim = _named_or_first(path, stage, stage.GetMetadata("renderSettingsPrimPath"), UsdRender.Settings,
                           "renderSettingsPrimPath")
    if prim is None:
        return out
    rs = UsdRender.Settings(prim)
    res = rs.GetResolutionAttr().Get()
    if res is not None:
        if res[0] <= 0 or res[1] <= 0:
            raise _fail(path, prim.GetPath(), f"resolution {tuple(res)} must be positive")
        out["resolution"] = (int(res[0]), int(res[1]))
    targets = rs.GetCameraRel().GetForwardedTargets()
    if targets:
        out["camera"] = targets[0]
    for attr in prim.GetAttributes():
        name = attr.GetName()
        if not name.startswith("facerender:"):
            continue
        if name not in SETTING_DEFAULTS:
            known = ", ".join(sorted(SETTING_DEFAULTS))
            raise _fail(path, prim.GetPath(), f"unknown setting '{name}' (known: {known})")
        value = attr.Get()
        if value is None or not isinstance(value, (int, float)) or not math.isfinite(value):
            raise _fail(path, prim.GetPath(), f"{name} = {value!r} is not a number")
        if name != "facerender:seed" and value < 1:
            raise _fail(path, prim.GetPath(), f"{name} = {value!r} must be at least 1")
        out[name] = value
    return out


def _camera(path: Path, stage: Usd.Stage, wanted: Sdf.Path | None, frames: np.ndarray) -> Camera:
    prim = _named_or_first(path, stage, wanted, UsdGeom.Camera, "the render settings' camera")
    if prim is None:
        raise _fail(path, "/", "no UsdGeom.Camera in the shot")
    cam = UsdGeom.Camera(prim)
    if cam.GetProjectionAttr().Get() not in (None, UsdGeom.Tokens.perspective):
        raise _fail(path, prim.GetPath(), f"projection '{cam.GetProjectionAttr().Get()}' is not supported")
    if cam.GetFStopAttr().Get():
        warnings.warn(f"{path}: {prim.GetPath()}: depth of field (fStop) is not rendered yet; pinhole used")
    xf_cache = UsdGeom.XformCache()
    world_from_camera = []
    for t in frames:
        xf_cache.SetTime(Usd.TimeCode(float(t)))
        world_from_camera.append(from_usd_matrix(xf_cache.GetLocalToWorldTransform(prim)))
    gf = cam.GetCamera(Usd.TimeCode(float(frames[0])))
    focal, h_ap = gf.focalLength, gf.horizontalAperture
    if not (focal > 0 and h_ap > 0):
        raise _fail(path, prim.GetPath(), f"focalLength {focal} and horizontalAperture {h_ap} must be positive")
    # USD fits the aperture to the image: with the horizontal aperture kept, the
    # vertical one follows the image aspect (conform policy "adjustApertureHeight").
    fov_x = math.degrees(2.0 * math.atan(0.5 * h_ap / focal))
    near, far = gf.clippingRange.min, gf.clippingRange.max
    return Camera(str(prim.GetPath()), np.stack(world_from_camera), fov_x, float(near), float(far))


def _light_rgb(light: UsdLux.LightAPI, t: Usd.TimeCode) -> tuple[float, float, float]:
    colour = np.array(light.GetColorAttr().Get(t) or (1, 1, 1), dtype=np.float64)
    intensity = float(light.GetIntensityAttr().Get(t) or 0.0)
    exposure = float(light.GetExposureAttr().Get(t) or 0.0)
    if light.GetEnableColorTemperatureAttr().Get(t):
        colour = colour * cct_to_linear_srgb(float(light.GetColorTemperatureAttr().Get(t)))
    rgb = colour * intensity * 2.0 ** exposure
    return tuple(float(c) for c in rgb)


def _lights(path: Path, stage: Usd.Stage, first_frame: float):
    t = Usd.TimeCode(float(first_frame))
    xf_cache = UsdGeom.XformCache(t)
    for prim in stage.Traverse():
        if not prim.HasAPI(UsdLux.LightAPI):
            continue
        light = UsdLux.LightAPI(prim)
        kind = prim.GetTypeName()
        params = {}
        if kind == "DistantLight":
            params["angle"] = float(UsdLux.DistantLight(prim).GetAngleAttr().Get(t))
        elif kind == "SphereLight":
            params["radius"] = float(UsdLux.SphereLight(prim).GetRadiusAttr().Get(t))
        elif kind == "RectLight":
            rect = UsdLux.RectLight(prim)
            params["width"] = float(rect.GetWidthAttr().Get(t))
            params["height"] = float(rect.GetHeightAttr().Get(t))
        elif kind == "DiskLight":
            params["radius"] = float(UsdLux.DiskLight(prim).GetRadiusAttr().Get(t))
        elif kind == "DomeLight":
            tex = UsdLux.DomeLight(prim).GetTextureFileAttr().Get(t)
            if tex and tex.path:
                warnings.warn(f"{path}: {prim.GetPath()}: DomeLight texture '{tex.path}' is not loaded yet; "
                              "using its colour as a constant environment")
        else:
            warnings.warn(f"{path}: {prim.GetPath()}: light type '{kind}' is not supported; skipped")
            continue
        world = from_usd_matrix(xf_cache.GetLocalToWorldTransform(prim))
        yield Light(str(prim.GetPath()), kind, world, _light_rgb(light, t), params)


_PREVIEW_INPUTS = ("diffuseColor", "roughness", "metallic", "opacity", "ior", "specularColor")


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
        values, primvars = {}, {}
        for name in _PREVIEW_INPUTS:
            inp = surface.GetInput(name)
            if not inp:
                continue
            value = inp.Get()
            if inp.HasConnectedSource():
                source = inp.GetConnectedSource()[0]
                reader = UsdShade.Shader(source.GetPrim())
                if str(reader.GetIdAttr().Get() or "").startswith("UsdPrimvarReader_"):
                    primvars[name] = str(reader.GetInput("varname").Get())
                    value = reader.GetInput("fallback").Get() if reader.GetInput("fallback") else value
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
        out[str(prim.GetPath())] = Material(str(prim.GetPath()), **kwargs)
    return out


__all__ = ["Shot", "Camera", "Light", "Material", "ShotError", "read_shot",
           "SETTING_DEFAULTS"]
