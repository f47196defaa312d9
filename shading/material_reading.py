"""Read a shot's UsdShade materials into :class:`shading.materials.Material`.

Every ``UsdShade.Material`` whose surface is a ``UsdPreviewSurface`` gives its
inputs (diffuse colour, roughness, metallic, opacity and opacityThreshold, ior,
normal, emissive colour, clearcoat and its roughness, and the specular workflow's
specular colour), a
``UsdPrimvarReader_*`` feeding one of them gives the primvar it reads, a
``UsdUVTexture`` the texture file (:class:`shading.materials.TextureFile`),
and ``facerender:skinMaps*`` the procedural skin maps
(:class:`shading.materials.SkinMapsSpec`), ``facerender:translucency:meanFreePathMm``
a final-quality scattering volume (:mod:`shading.translucency`), ``facerender:eyeMap*`` a
procedural eye map (:class:`shading.materials.EyeMapSpec`). Anything else is warned about,
naming the prim and the input; nothing is dropped silently. Two inputs are
read only to be warned about: ``occlusion`` (for real-time renderers; a path
tracer computes occlusion itself) and ``displacement`` (Mitsuba 3 has none). Read once per shot (by
the shot reader), never per frame.
"""

from __future__ import annotations

import math
import warnings
from pathlib import Path

from pxr import Usd, UsdShade

from shading.materials import (CLEARCOAT_ROUGHEST, EYE_MAP_KINDS, TEXTURE_INPUTS, EyeMapSpec, Material, SkinMapsSpec,
                               TextureFile)
from shading.translucency import TRANSLUCENCY_ATTRIBUTE


class MaterialError(ValueError):
    """A material that cannot be rendered as written; the message names file, prim and value
    (the shot reader raises it on as its own ShotError)."""


def _error(path, prim, what) -> MaterialError:
    return MaterialError(f"{path}: {prim}: {what}")


# The UsdPreviewSurface inputs read, with the spec's fallback of each (UsdPreviewSurface
# specification, "Preview Surface").
_PREVIEW_INPUTS = {
    "diffuseColor": (0.18, 0.18, 0.18), "emissiveColor": (0.0, 0.0, 0.0), "useSpecularWorkflow": 0,
    "specularColor": (0.0, 0.0, 0.0), "metallic": 0.0, "roughness": 0.5, "clearcoat": 0.0,
    "clearcoatRoughness": 0.01, "opacity": 1.0, "opacityThreshold": 0.0, "ior": 1.5, "normal": None,
    "displacement": 0.0, "occlusion": 1.0,
}
_COLOUR_INPUTS = ("diffuseColor", "emissiveColor", "specularColor")
# Inputs that a UsdPrimvarReader may drive (Material has a primvar field for them).
_PRIMVAR_INPUTS = ("diffuseColor", "opacity", "roughness")
# Read only to say why they are not used, when authored with an effect (connected, or a
# value other than the fallback).
_NOT_RENDERED = {
    "occlusion": "is not used: it is ambient occlusion for real-time renderers, and a path tracer "
                 "computes occlusion itself",
    "displacement": "is not rendered: Mitsuba 3 has no displacement; the surface renders undisplaced "
                    "(bake it into the points, or use a normal map)",
}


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
        raise _error(path, where, f"UsdUVTexture for inputs:{name} has no inputs:file")
    if not asset.resolvedPath:
        raise _error(path, where, f"texture file '{asset.path}' (inputs:{name}) does not exist")
    if output not in _TEXTURE_OUTPUTS:
        raise _error(path, where, f"output '{output}' is not one of {', '.join(_TEXTURE_OUTPUTS)}")
    space = str(get("sourceColorSpace", "auto"))
    if space not in ("auto", "raw", "sRGB"):
        raise _error(path, where, f"sourceColorSpace '{space}' is not auto, raw or sRGB")
    wrap_s, wrap_t = str(get("wrapS", "useMetadata")), str(get("wrapT", "useMetadata"))
    for w in (wrap_s, wrap_t):
        if w not in _WRAP:
            raise _error(path, where, f"wrap mode '{w}' is not one of {', '.join(_WRAP)}")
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
        raise _error(path, prim.GetPath(), f"facerender:skinMaps = {kind!r}; the only kind is 'procedural'")
    values = {}
    for name, kind_ok in (("resolution", int), ("seed", int), ("wrinkles", bool)):
        a = prim.GetAttribute(f"facerender:skinMaps:{name}")
        if a and a.Get() is not None:
            v = a.Get()
            if not isinstance(v, kind_ok) or (name == "resolution" and not 16 <= v <= 8192):
                raise _error(path, prim.GetPath(), f"facerender:skinMaps:{name} = {v!r} is not valid"
                            + (" (16..8192 texels)" if name == "resolution" else ""))
            values[name] = v
    return SkinMapsSpec(**values)


def _mean_free_path(path: Path, prim) -> tuple[float, float, float] | None:
    """``facerender:translucency:meanFreePathMm`` on a Material prim: three finite
    lengths > 0, mm (see :mod:`shading.translucency`), or None when not authored."""
    attr = prim.GetAttribute(TRANSLUCENCY_ATTRIBUTE)
    if not attr or attr.Get() is None:
        return None
    value = attr.Get()
    try:
        mfp = tuple(float(v) for v in value)
    except TypeError:
        mfp = ()
    if len(mfp) != 3 or not all(math.isfinite(v) and v > 0.0 for v in mfp):
        raise _error(path, prim.GetPath(), f"{TRANSLUCENCY_ATTRIBUTE} = {value!r} is not three lengths > 0 (mm)")
    return mfp


# facerender:eyeMap:<name> -> (EyeMapSpec field, what it must be)
_EYE_MAP_VALUES = {"center": ("center", "a point3f"), "axis": ("axis", "a non-zero vector3f"),
                   "limbusDeg": ("limbus_deg", "an angle in (0, 90) degrees"),
                   "pupilDeg": ("pupil_deg", "an angle in (0, limbusDeg) degrees"),
                   "resolution": ("resolution", "16..8192 texels"), "seed": ("seed", "an int")}


def _eye_map_spec(path: Path, prim) -> EyeMapSpec | None:
    """``facerender:eyeMap*`` on a Material prim (see :class:`shading.materials.EyeMapSpec`)."""
    attr = prim.GetAttribute("facerender:eyeMap")
    if not attr or attr.Get() is None:
        return None
    kind = str(attr.Get())
    if kind not in EYE_MAP_KINDS:
        raise _error(path, prim.GetPath(), f"facerender:eyeMap = {kind!r}; choose one of {', '.join(EYE_MAP_KINDS)}")
    values = {}
    for name, (field_name, what) in _EYE_MAP_VALUES.items():
        a = prim.GetAttribute(f"facerender:eyeMap:{name}")
        v = a.Get() if a else None
        if v is None:
            if name in ("center", "axis"):
                raise _error(path, prim.GetPath(), f"facerender:eyeMap = {kind!r} needs facerender:eyeMap:{name}")
            continue
        try:
            if name in ("center", "axis"):
                v = tuple(float(c) for c in v)
                ok = len(v) == 3 and all(abs(c) < 1e30 for c in v) and (name != "axis" or max(map(abs, v)) > 0)
            elif name in ("resolution", "seed"):
                ok = isinstance(v, int) and not isinstance(v, bool) and (name != "resolution" or 16 <= v <= 8192)
            else:
                v = float(v)
                ok = 0.0 < v < 90.0
        except (TypeError, ValueError):
            ok = False
        if not ok:
            raise _error(path, prim.GetPath(), f"facerender:eyeMap:{name} = {v!r} is not {what}")
        values[field_name] = v
    spec = EyeMapSpec(kind, **values)
    if spec.pupil_deg >= spec.limbus_deg:
        raise _error(path, prim.GetPath(), f"facerender:eyeMap:pupilDeg = {spec.pupil_deg:g} is not smaller "
                     f"than facerender:eyeMap:limbusDeg = {spec.limbus_deg:g}")
    return spec


def _preview_surface(path: Path, prim, surface) -> Material:
    """The Material of one UsdPreviewSurface ``surface`` of Material prim ``prim``."""
    where = surface.GetPath()
    values, primvars, textures, connected = {}, {}, {}, set()
    for name in _PREVIEW_INPUTS:
        inp = surface.GetInput(name)
        if not inp:
            continue
        value = inp.Get()
        if inp.HasConnectedSource():
            connected.add(name)
            source, output, _ = inp.GetConnectedSource()
            reader = UsdShade.Shader(source.GetPrim())
            shader_id = str(reader.GetIdAttr().Get() or "")
            if shader_id.startswith("UsdPrimvarReader_"):
                varname = str(reader.GetInput("varname").Get())
                value = reader.GetInput("fallback").Get() if reader.GetInput("fallback") else value
                if name in _PRIMVAR_INPUTS:
                    primvars[name] = varname
                else:
                    warnings.warn(f"{path}: {where}: inputs:{name} reads primvar '{varname}', which is not "
                                  f"read per vertex for inputs:{name}; the reader's fallback is used")
            elif shader_id == "UsdUVTexture" and name in TEXTURE_INPUTS:
                textures[name] = _texture_file(path, surface, name, reader, str(output))
                fallback = reader.GetInput("fallback")
                if value is None and fallback and fallback.Get() is not None and name != "normal":
                    fb = fallback.Get()
                    value = tuple(fb)[:3] if name in _COLOUR_INPUTS else tuple(fb)[0]
            elif name not in _NOT_RENDERED:
                warnings.warn(f"{path}: {where}: inputs:{name} is connected to {source.GetPath()} "
                              f"({shader_id or 'no id'}), which is not read for inputs:{name}; "
                              "its own value is used")
        if value is not None:
            values[name] = value
    skin_spec = _skin_maps_spec(path, prim)
    for name, why in _NOT_RENDERED.items():
        if name == "displacement" and skin_spec is not None and name in textures:
            continue  # a skin's microstructure height (shading.skin_shader)
        if name == "displacement":
            textures.pop(name, None)
        if name in connected or (name in values and float(values[name]) != _PREVIEW_INPUTS[name]):
            warnings.warn(f"{path}: {where}: inputs:{name} {why}")

    def colour(name):
        return tuple(float(c) for c in values.get(name, _PREVIEW_INPUTS[name]))

    def number(name):
        return float(values.get(name, _PREVIEW_INPUTS[name]))

    kwargs = {"diffuse_color": colour("diffuseColor"), "emissive_color": colour("emissiveColor"),
              "specular_color": colour("specularColor")}
    for usd_name, field_name in (("roughness", "roughness"), ("metallic", "metallic"), ("opacity", "opacity"),
                                 ("ior", "ior"), ("clearcoat", "clearcoat"),
                                 ("clearcoatRoughness", "clearcoat_roughness"),
                                 ("opacityThreshold", "opacity_threshold")):
        kwargs[field_name] = number(usd_name)
    kwargs["use_specular_workflow"] = bool(int(values.get("useSpecularWorkflow", 0)))
    kwargs["ior_authored"] = "ior" in values
    if kwargs["use_specular_workflow"]:
        spec = kwargs["specular_color"]
        if max(spec) - min(spec) > 1e-3 or "specularColor" in textures:
            warnings.warn(f"{path}: {where}: inputs:specularColor {spec} (useSpecularWorkflow = 1): Mitsuba's "
                          "principled BSDF is metallic-workflow; the specular colour's luminance sets the "
                          "reflectance at normal incidence (as an ior), its hue"
                          + (" and its texture are" if "specularColor" in textures else " is") + " dropped")
    if kwargs["clearcoat"] > 0 and kwargs["clearcoat_roughness"] > CLEARCOAT_ROUGHEST:
        warnings.warn(f"{path}: {where}: inputs:clearcoatRoughness {kwargs['clearcoat_roughness']:g} is rougher "
                      f"than Mitsuba's clearcoat can be (roughness {CLEARCOAT_ROUGHEST:.3g}); rendered at that")
    kwargs["diffuse_primvar"] = primvars.get("diffuseColor")
    kwargs["opacity_primvar"] = primvars.get("opacity")
    kwargs["roughness_primvar"] = primvars.get("roughness")
    kwargs["skin_maps"] = skin_spec
    kwargs["mean_free_path_mm"] = _mean_free_path(path, prim)
    if kwargs["mean_free_path_mm"] is not None and kwargs["skin_maps"] is not None:
        warnings.warn(f"{path}: {prim.GetPath()}: {TRANSLUCENCY_ATTRIBUTE} is not used on a material with "
                      "facerender:skinMaps: at final its groups scatter in the skin's own volume")
    kwargs["eye_map"] = _eye_map_spec(path, prim)
    kwargs["textures"] = textures
    return Material(str(prim.GetPath()), **kwargs)


def read_materials(path: Path, stage: Usd.Stage) -> dict[str, Material]:
    """UsdPreviewSurface inputs of every material in the shot, by material path (those inside
    instances too, by their instance-proxy paths: what an instance's meshes are bound to)."""
    out = {}
    for prim in Usd.PrimRange.Stage(stage, Usd.TraverseInstanceProxies()):
        if not prim.IsA(UsdShade.Material):
            continue
        surface = UsdShade.Material(prim).ComputeSurfaceSource()[0]
        if not surface or surface.GetIdAttr().Get() != "UsdPreviewSurface":
            warnings.warn(f"{path}: {prim.GetPath()}: surface is not a UsdPreviewSurface; grey used")
            out[str(prim.GetPath())] = Material(str(prim.GetPath()))
            continue
        out[str(prim.GetPath())] = _preview_surface(path, prim, surface)
    return out


__all__ = ["read_materials", "MaterialError"]
