"""Read a shot's UsdShade materials into :class:`shading.materials.Material`.

Every ``UsdShade.Material`` whose surface is a ``UsdPreviewSurface`` gives its
inputs (diffuse colour, roughness, metallic, opacity, ior, normal), a
``UsdPrimvarReader_*`` feeding one of them gives the primvar it reads, a
``UsdUVTexture`` the texture file (:class:`shading.materials.TextureFile`),
and ``facerender:skinMaps*`` the procedural skin maps
(:class:`shading.materials.SkinMapsSpec`). Anything else is warned about,
naming the prim; nothing is dropped silently. Read once per shot (by
the shot reader), never per frame.
"""

from __future__ import annotations

import warnings
from pathlib import Path

from pxr import Usd, UsdShade

from shading.materials import TEXTURE_INPUTS, Material, SkinMapsSpec, TextureFile


class MaterialError(ValueError):
    """A material that cannot be rendered as written; the message names file, prim and value
    (the shot reader raises it on as its own ShotError)."""


def _error(path, prim, what) -> MaterialError:
    return MaterialError(f"{path}: {prim}: {what}")


# specularColor is read only so that a connection to it is warned about: no BSDF here
# takes a specular tint, so Material has no field for it.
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


def read_materials(path: Path, stage: Usd.Stage) -> dict[str, Material]:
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
        kwargs["diffuse_primvar"] = primvars.get("diffuseColor")
        kwargs["opacity_primvar"] = primvars.get("opacity")
        kwargs["skin_maps"] = _skin_maps_spec(path, prim)
        kwargs["textures"] = textures
        out[str(prim.GetPath())] = Material(str(prim.GetPath()), **kwargs)
    return out


__all__ = ["read_materials", "MaterialError"]
