"""Mitsuba BSDF dictionaries from UsdPreviewSurface inputs.

This is the foundation look: a surface BSDF per material group, no textures
yet. Mitsuba's ``principled`` takes sRGB-primaries *linear* base colours, which
is what UsdPreviewSurface's ``diffuseColor`` holds.
"""

from __future__ import annotations

from dataclasses import dataclass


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
