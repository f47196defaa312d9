"""Mitsuba BSDF dictionaries from UsdPreviewSurface inputs.

A surface BSDF per material group; a skin group with a per-frame texture set
(:class:`SkinMapsSpec`) gets :func:`skin_bsdf`, driven by bitmaps. Mitsuba's ``principled`` takes sRGB-primaries *linear* base colours, which
is what UsdPreviewSurface's ``diffuseColor`` holds.
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class SkinMapsSpec:
    """A material's recipe for a per-frame skin texture set (:mod:`shading.skin_shader`).

    Authored on the Material prim (by the ICT importer for the skin groups)::

        uniform token facerender:skinMaps = "procedural"
        uniform int   facerender:skinMaps:resolution   (texels per side, default 1024)
        uniform int   facerender:skinMaps:seed         (default shading.skin_textures.DEFAULT_SEED)
        uniform bool  facerender:skinMaps:wrinkles     (wrinkle detail maps; default true)

    The maps' mean tone is the material's ``diffuseColor``; the blush and
    wrinkle masks of the mesh's attributes blend into them every frame.
    """

    resolution: int = 1024
    seed: int = 20240601
    wrinkles: bool = True


@dataclass(frozen=True)
class Material:
    """A UsdPreviewSurface's inputs (linear values) for one bound material."""

    path: str
    diffuse_color: tuple[float, float, float] = (0.18, 0.18, 0.18)
    roughness: float = 0.5
    metallic: float = 0.0
    opacity: float = 1.0
    ior: float = 1.5
    specular_color: tuple[float, float, float] | None = None
    # Inputs driven by a UsdPrimvarReader: the vertex primvar's name (the
    # constant value above is then its fallback).
    diffuse_primvar: str | None = None
    opacity_primvar: str | None = None
    # A per-frame skin texture set (blush and wrinkle blended in), or None.
    skin_maps: SkinMapsSpec | None = None


# Below this opacity a material is a thin, see-through layer (the ICT eye
# occlusion, eye blend and lacrimal meshes): rendered through a ``mask``.
OPAQUE_ABOVE = 0.999


def vertex_attribute(primvar: str) -> str:
    """Mitsuba mesh attribute name of a vertex primvar (Mitsuba wants a ``vertex_`` prefix)."""
    return f"vertex_{primvar}"


def bsdf_for(material: Material | None, vertex_primvars=()) -> dict:
    """A Mitsuba BSDF dict for one UsdPreviewSurface (grey diffuse when None).

    vertex_primvars: names of the vertex primvars the mesh carries; an input
    read from one of them becomes a ``mesh_attribute`` texture."""
    if material is None:
        return {"type": "diffuse", "reflectance": {"type": "rgb", "value": [0.18, 0.18, 0.18]}}
    base = {"type": "rgb", "value": list(material.diffuse_color)}
    if material.diffuse_primvar in vertex_primvars:
        base = {"type": "mesh_attribute", "name": vertex_attribute(material.diffuse_primvar)}
    opacity = None
    if material.opacity_primvar in vertex_primvars:
        opacity = {"type": "mesh_attribute", "name": vertex_attribute(material.opacity_primvar)}
    elif material.opacity < OPAQUE_ABOVE:
        opacity = {"type": "rgb", "value": [material.opacity] * 3}
    bsdf = {
        "type": "principled",
        "base_color": base,
        "roughness": float(min(max(material.roughness, 0.0), 1.0)),
        "metallic": float(min(max(material.metallic, 0.0), 1.0)),
        "eta": float(max(material.ior, 1.01)),  # principled needs eta > 1
    }
    if opacity is not None:
        return {"type": "mask", "opacity": opacity, "material": {"type": "twosided", "material": bsdf}}
    return bsdf


def skin_bsdf(material: Material, albedo, roughness, normal) -> dict:
    """The BSDF of a skin group with per-frame maps (:mod:`shading.skin_shader`):
    ``principled`` with bitmap base colour (linear Rec.709) and roughness, inside a
    ``normalmap`` (tangent-space normals encoded ``0.5 n + 0.5``). The tensors are
    (R, R, 3), (R, R, 1) and (R, R, 3) drjit TensorXf; the renderer replaces their data
    every frame (pipeline/scene.py ``KEY_MAPS``)."""
    principled = {
        "type": "principled",
        # raw: the data is already linear reflectance, no colour conversion
        "base_color": {"type": "bitmap", "data": albedo, "raw": True},
        "roughness": {"type": "bitmap", "data": roughness, "raw": True},
        "metallic": float(min(max(material.metallic, 0.0), 1.0)),
        "eta": float(max(material.ior, 1.01)),
    }
    return {"type": "normalmap", "normalmap": {"type": "bitmap", "data": normal, "raw": True}, "bsdf": principled}
