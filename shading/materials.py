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


# Below this opacity a material is a thin, see-through layer (the ICT eye
# occlusion, eye blend and lacrimal meshes): rendered through a ``mask``.
OPAQUE_ABOVE = 0.999


def bsdf_for(material: Material | None) -> dict:
    """A Mitsuba BSDF dict for one UsdPreviewSurface (grey diffuse when None)."""
    if material is None:
        return {"type": "diffuse", "reflectance": {"type": "rgb", "value": [0.18, 0.18, 0.18]}}
    bsdf = {
        "type": "principled",
        "base_color": {"type": "rgb", "value": list(material.diffuse_color)},
        "roughness": float(min(max(material.roughness, 0.0), 1.0)),
        "metallic": float(min(max(material.metallic, 0.0), 1.0)),
        "eta": float(max(material.ior, 1.01)),  # principled needs eta > 1
    }
    if material.opacity < OPAQUE_ABOVE:
        return {"type": "mask", "opacity": {"type": "rgb", "value": [material.opacity] * 3},
                "material": {"type": "twosided", "material": bsdf}}
    return bsdf
