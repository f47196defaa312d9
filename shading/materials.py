"""Mitsuba BSDF dictionaries from UsdPreviewSurface inputs.

A surface BSDF per material group; a skin group with a per-frame texture set
(:class:`SkinMapsSpec`) gets :func:`skin_bsdf`, driven by bitmaps. Mitsuba's ``principled`` takes sRGB-primaries *linear* base colours, which
is what UsdPreviewSurface's ``diffuseColor`` holds.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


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


#: The kinds of procedural eye map (:mod:`shading.eye_maps`).
EYE_MAP_KINDS = ("iris", "sclera")


@dataclass(frozen=True)
class EyeMapSpec:
    """A material's recipe for a procedural eye albedo map (:mod:`shading.eye_maps`), baked
    once per scene build into the mesh's UV layout; it replaces ``diffuseColor`` (whose
    value is the map's mean tone). Authored on the Material prim (by the ICT importer for
    the iris and sclera groups)::

        uniform token    facerender:eyeMap = "iris" | "sclera"
        uniform point3f  facerender:eyeMap:center      (the eye's centre, mesh rest space, cm)
        uniform vector3f facerender:eyeMap:axis        (its optical axis, towards the cornea)
        uniform float    facerender:eyeMap:limbusDeg   (the iris's radius as an angle, default 20)
        uniform float    facerender:eyeMap:pupilDeg    (the pupil's at rest, default 6)
        uniform int      facerender:eyeMap:resolution  (texels per side, default 1024)
        uniform int      facerender:eyeMap:seed        (default 0)
    """

    kind: str
    center: tuple[float, float, float]
    axis: tuple[float, float, float]
    limbus_deg: float = 20.0
    pupil_deg: float = 6.0
    resolution: int = 1024
    seed: int = 0


@dataclass(frozen=True)
class TextureFile:
    """A ``UsdUVTexture`` that feeds one UsdPreviewSurface input (:mod:`shading.texture_files`).

    path: the resolved file. channels: the output read (``rgb``, ``r``, ``g``,
    ``b``, ``a``). colour_space: ``inputs:sourceColorSpace`` (``raw``, ``sRGB``,
    ``auto``). wrap: Mitsuba's wrap mode (``repeat``, ``mirror``, ``clamp``).
    scale, bias: ``inputs:scale`` / ``inputs:bias`` (RGBA), applied after decoding.
    """

    path: str
    channels: str = "rgb"
    colour_space: str = "auto"
    wrap: str = "repeat"
    scale: tuple[float, float, float, float] = (1.0, 1.0, 1.0, 1.0)
    bias: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 0.0)


#: UsdPreviewSurface inputs a texture may feed, and whether they are colours
#: (decoded from sRGB under ``auto``) or data. ``displacement`` is read on skin materials only
#: (a microstructure height, :mod:`shading.skin_shader`); elsewhere it is warned about.
TEXTURE_INPUTS = {"diffuseColor": True, "emissiveColor": True, "roughness": False, "metallic": False,
                  "clearcoat": False, "clearcoatRoughness": False, "opacity": False, "normal": False,
                  "displacement": False}

# Mitsuba's principled clearcoat lobe has roughness α = lerp(0.1, 0.001, clearcoat_gloss)
# (Burley's GTR1 coat); UsdPreviewSurface's α is clearcoatRoughness² (the spec's GGX
# convention). A coat rougher than √0.1 cannot be rendered: it is clamped there.
CLEARCOAT_ROUGHEST = 0.1 ** 0.5


def clearcoat_gloss(roughness):
    """Mitsuba's ``clearcoat_gloss`` for UsdPreviewSurface's ``clearcoatRoughness`` (the same
    α, see :data:`CLEARCOAT_ROUGHEST`): ``(0.1 − r²) / 0.099`` clamped to [0, 1].
    roughness: a number, or a TensorXf (H, W, 1) of a texture."""
    from rig.backend import dr

    gloss = (0.1 - roughness * roughness) / 0.099
    return min(max(float(gloss), 0.0), 1.0) if isinstance(gloss, (int, float)) else dr.clip(gloss, 0.0, 1.0)


def specular_eta(specular_color) -> float:
    """The dielectric ior whose Fresnel reflectance at normal incidence is the luminance of
    ``specular_color`` (UsdPreviewSurface's specular workflow: specularColor is F0):
    F0 = ((η − 1)/(η + 1))², η = (1 + √F0)/(1 − √F0), at least 1.01 (principled needs η > 1)."""
    r, g, b = (min(max(float(c), 0.0), 0.99) for c in specular_color)
    root = (0.2126 * r + 0.7152 * g + 0.0722 * b) ** 0.5  # Rec.709 luminance (linear)
    return max((1.0 + root) / (1.0 - root), 1.01)


@dataclass(frozen=True)
class Material:
    """A UsdPreviewSurface's inputs (linear values) for one bound material."""

    path: str
    diffuse_color: tuple[float, float, float] = (0.18, 0.18, 0.18)
    roughness: float = 0.5
    metallic: float = 0.0
    opacity: float = 1.0
    ior: float = 1.5
    # inputs:ior authored (not the spec's fallback): a translucent material then is a clear
    # interface at preview too (bsdf_for)
    ior_authored: bool = False
    emissive_color: tuple[float, float, float] = (0.0, 0.0, 0.0)
    clearcoat: float = 0.0
    clearcoat_roughness: float = 0.01
    # > 0: opacity is a cut-out mask, fully transparent below it and fully opaque from it.
    opacity_threshold: float = 0.0
    # UsdPreviewSurface's specular workflow (specularColor is F0; metallic is ignored).
    use_specular_workflow: bool = False
    specular_color: tuple[float, float, float] = (0.0, 0.0, 0.0)
    # Inputs driven by a UsdPrimvarReader: the vertex primvar's name (the
    # constant value above is then its fallback).
    diffuse_primvar: str | None = None
    opacity_primvar: str | None = None
    roughness_primvar: str | None = None
    # A per-frame skin texture set (blush and wrinkle blended in), or None.
    skin_maps: SkinMapsSpec | None = None
    # ``facerender:translucency:meanFreePathMm`` (R, G, B) of a closed shell that renders at
    # ``final`` as a scattering volume (shading/translucency.py: the teeth), or None.
    mean_free_path_mm: tuple[float, float, float] | None = None
    # A procedural eye albedo map (iris or sclera) in place of diffuseColor, or None.
    eye_map: EyeMapSpec | None = None
    # Inputs read from texture files: input name -> TextureFile (TEXTURE_INPUTS).
    textures: dict = field(default_factory=dict)


# Below this opacity a material is a thin, see-through layer (the ICT eye
# occlusion, eye blend and lacrimal meshes): rendered through a ``mask``.
OPAQUE_ABOVE = 0.999


def vertex_attribute(primvar: str) -> str:
    """Mitsuba mesh attribute name of a vertex primvar (Mitsuba wants a ``vertex_`` prefix)."""
    return f"vertex_{primvar}"


QUALITIES = ("preview", "final")
# Texels per side of the face's skin maps (a SkinMapsSpec with wrinkles) at ``final`` when the
# job does not say: pores (0.1–0.5 mm) need texels under 0.1 mm on the ICT face's 30 cm tile.
# ``preview`` keeps the asset's own resolution (1024), where pores fade out (sub-texel).
FINAL_FACE_TEXELS = 4096

# --- final quality: skin as a random walk in a participating medium ------------------
# Mitsuba 3 has no diffusion-SSS BSDF; its route is a boundary around a scattering
# medium, rendered with a volume path tracer (see skin_boundary for why the boundary is
# index-matched, FINAL_INTEGRATOR for the integrator). The medium is set so that its multiple
# scattering reproduces the material's own diffuseColor A as the skin's overall colour
# (so final and preview agree in tone), with skin's mean free paths per channel:
#   single-scattering albedo  α = 1 − (4.09712 + 4.20863 A − √(9.59217 + 41.6808 A + 17.7126 A²))²
#   extinction                σt = 1 / (d · (1.9 − A + 3.5 (A − 0.8)²))
# (van de Hulst's semi-infinite-slab inversion and Christensen–Burley's scaling, as the
# random-walk SSS of production renderers uses them), d the diffuse mean free path:
# Jensen et al. 2001 measured 3.67, 1.37, 0.68 mm (R, G, B) for skin — red light
# travels farthest, which softens shadow edges and reddens thin parts (ears, nostrils).
SKIN_MEAN_FREE_PATH_CM = (0.367, 0.137, 0.068)
# Share of the light that enters the skin's volume at the boundary; the rest meets
# the textured surface layer (albedo, blush and wrinkle maps). A blend, not physics:
# it keeps the maps visible while the volume carries the soft red transport.
SUBSURFACE_WEIGHT = 0.5
# The skin's two specular lobes: the principled layer's own (roughness map) and a
# sharper sheen of the oily surface film (clearcoat).
SKIN_CLEARCOAT, SKIN_CLEARCOAT_GLOSS = 0.25, 0.6
# Random walks need hundreds of bounces in red (single-scattering albedo ~0.99): the
# volume path of `final` is unbounded and ends by Russian roulette (Mitsuba's rr_depth),
# which stays unbiased. A cap of 128 rendered the red of skin 40 % too dark.
FINAL_MAX_DEPTH = -1
# volpathmis: spectral MIS for distance sampling. Skin's extinction differs 3x between
# red and blue; volpath samples distances by one channel and its estimate of the skin's
# brightness wandered by 30 % at 1024 spp.
FINAL_INTEGRATOR = "volpathmis"


# How bright the final skin renders (volpathmis, under uniform white light) when its
# volume is set up by the inversion above for a grey albedo a and its surface layer
# (skin_final_surface) has albedo a: measured by `python -m shading.skin_calibration`
# (4096 spp). calibrated_albedo inverts it per channel; the renderer then sets the
# volume up for that a and scales the surface layer's albedo map by a / A
# (final_albedo_gain), so that the skin renders with the material's colour A.
SKIN_BOUNDARY_RESPONSE = (  # (grey albedo in, rendered R, G, B)
    (0.05, (0.0372, 0.0359, 0.0356)),
    (0.1, (0.0745, 0.0720, 0.0714)),
    (0.2, (0.1497, 0.1451, 0.1438)),
    (0.3, (0.2268, 0.2200, 0.2184)),
    (0.4, (0.3076, 0.2984, 0.2965)),
    (0.5, (0.3934, 0.3825, 0.3798)),
    (0.6, (0.4862, 0.4733, 0.4695)),
    (0.7, (0.5887, 0.5734, 0.5686)),
    (0.8, (0.7031, 0.6850, 0.6779)),
    (0.85, (0.7675, 0.7421, 0.7341)),
    (0.9, (0.8220, 0.7974, 0.7879)),
    (0.95, (0.8772, 0.8478, 0.8368)),
    (0.98, (0.9061, 0.8746, 0.8627)),
    (0.999, (0.9229, 0.8895, 0.8773)),
)


def skin_boundary() -> dict:
    """The surface that light enters the skin's volume through: index-matched (``null``),
    so that the volume path tracer's light samples reach every scattering event inside
    (behind a dielectric they are blocked and only walks that happen to leave towards a
    light find it: with the shot's small area lights that was 20 % noise in the mean of
    131 k samples). The skin's specular reflection comes from the surface layer."""
    return {"type": "null"}


def calibrated_albedo(albedo) -> np.ndarray:
    """The albedo to set the volume up for so that it renders as ``albedo`` (per channel,
    inverting :data:`SKIN_BOUNDARY_RESPONSE`; beyond its brightest entry: that entry).
    ``albedo``: (3,) or any (..., 3) array of colours."""
    A = np.asarray(albedo, np.float64)
    if A.shape[-1:] != (3,):
        A = A.reshape(3)
    if not SKIN_BOUNDARY_RESPONSE:
        return A.copy()
    grid = np.array([g for g, _ in SKIN_BOUNDARY_RESPONSE])
    resp = np.maximum.accumulate(np.array([r for _, r in SKIN_BOUNDARY_RESPONSE]), axis=0)  # monotone for interp
    return np.stack([np.interp(A[..., c], resp[:, c], grid) for c in range(3)], axis=-1)


def final_albedo_gain(albedo) -> np.ndarray:
    """(3,) factor on a skin group's albedo map at ``final`` quality (see SKIN_BOUNDARY_RESPONSE)."""
    A = np.asarray(albedo, np.float64).reshape(3)
    return calibrated_albedo(A) / np.maximum(A, 1e-6)


def single_scattering_albedo(albedo) -> np.ndarray:
    """The medium's single-scattering albedo whose multiple scattering gives the diffuse
    colour ``albedo`` (any shape; van de Hulst's inversion, see above)."""
    A = np.clip(np.asarray(albedo, np.float64), 1e-3, 0.999)
    alpha = 1.0 - (4.09712 + 4.20863 * A - np.sqrt(9.59217 + 41.6808 * A + 17.7126 * A * A)) ** 2
    return np.clip(alpha, 0.0, 0.9999)


def skin_scattering(albedo, meters_per_unit: float = 0.01) -> tuple[list[float], list[float]]:
    """(single-scattering albedo (3,), extinction σt (3,) per stage unit) that give the
    diffuse colour ``albedo`` (linear RGB) with skin's mean free paths (see above),
    before the boundary's calibration."""
    A = np.clip(np.asarray(albedo, np.float64), 1e-3, 0.999)
    d_units = np.asarray(SKIN_MEAN_FREE_PATH_CM) * (0.01 / meters_per_unit)
    sigma_t = 1.0 / (d_units * (1.9 - A + 3.5 * (A - 0.8) ** 2))
    return single_scattering_albedo(A).tolist(), sigma_t.tolist()


def skin_medium(albedo, meters_per_unit: float = 0.01) -> dict:
    """A skin medium of one colour (Mitsuba ``homogeneous``), in stage units, calibrated so
    that behind :func:`skin_boundary` it renders as ``albedo``. The renderer's own medium,
    coloured by the maps, is :mod:`shading.skin_volume`'s, which this is for a constant map."""
    return skin_medium_raw(calibrated_albedo(albedo), meters_per_unit)


def skin_medium_raw(albedo, meters_per_unit: float = 0.01) -> dict:
    """:func:`skin_medium` without the boundary's calibration."""
    single, sigma_t = skin_scattering(albedo, meters_per_unit)
    top = max(sigma_t)  # an RGB texture holds values <= 1: the magnitude goes into scale
    return {"type": "homogeneous", "sigma_t": {"type": "rgb", "value": [v / top for v in sigma_t]},
            "scale": top, "albedo": {"type": "rgb", "value": single}, "phase": {"type": "isotropic"}}


def _check_quality(quality: str) -> None:
    if quality not in QUALITIES:
        raise ValueError(f"quality {quality!r}: choose one of {', '.join(QUALITIES)}")


def bsdf_for(material: Material | None, vertex_primvars=(), quality: str = "preview", textures=None) -> dict:
    """A Mitsuba BSDF dict for one UsdPreviewSurface (grey diffuse when None).

    vertex_primvars: names of the vertex primvars the mesh carries; an input
    read from one of them becomes a ``mesh_attribute`` texture.
    textures: input name -> decoded pixels (TensorXf (H, W, C), linear; ``normal``
    encoded ``0.5 n + 0.5``) of the material's texture files
    (:func:`shading.texture_files.load_inputs`); a textured input becomes a
    ``bitmap``, a normal texture wraps the BSDF in a ``normalmap``.

    Specular workflow (``use_specular_workflow``): metallic 0 and the ior whose F0 is the
    specular colour's luminance (:func:`specular_eta`; its hue is lost). Clearcoat: Mitsuba's
    coat lobe at the same roughness α (:func:`clearcoat_gloss`). Emission is not a BSDF:
    :func:`emitter_for`.

    ``opacity_threshold`` > 0: a cut-out, rendered through a ``mask`` of 0s and 1s
    (:func:`opacity_cutout`) at either quality.
    Otherwise opacity < 1 (or an opacity primvar) with an ``ior`` > 1 follows
    UsdPreviewSurface's meaning of a translucent surface: where it is not opaque it is a
    clear interface (:func:`clear_interface`: the ICT cornea, ior 1.376, and tear film),
    which at ``final`` refracts and reflects the lights; at ``preview`` it is one (a thin
    dielectric: the catch-lights) where the ior is authored (``ior_authored``), and a
    see-through ``mask`` where it is the spec's fallback (cards with an opacity map keep
    their clear alpha). A translucent material with ior 1 is a mask at both qualities
    (the eye-occlusion and eye-blend layers and lash cards, which soften and shadow
    rather than refract)."""
    _check_quality(quality)
    if material is None:
        return {"type": "diffuse", "reflectance": {"type": "rgb", "value": [0.18, 0.18, 0.18]}}
    textures = textures or {}

    def bitmap(name):
        wrap = material.textures[name].wrap if name in material.textures else "repeat"
        return {"type": "bitmap", "data": textures[name], "raw": True, "wrap_mode": wrap}

    base = {"type": "rgb", "value": list(material.diffuse_color)}
    if "diffuseColor" in textures:
        base = bitmap("diffuseColor")
    elif material.diffuse_primvar in vertex_primvars:
        base = {"type": "mesh_attribute", "name": vertex_attribute(material.diffuse_primvar)}
    cutout = material.opacity_threshold > 0.0
    opacity = None
    if "opacity" in textures:
        opacity = bitmap("opacity")
        if cutout:  # binary, texel by texel (a filtered lookup would blur the cut's edge)
            opacity.update(data=opacity_cutout(textures["opacity"], material.opacity_threshold),
                           filter_type="nearest")
    elif material.opacity_primvar in vertex_primvars:  # (cut-out: thresholded per vertex by the scene build)
        opacity = {"type": "mesh_attribute", "name": vertex_attribute(material.opacity_primvar)}
    elif cutout:
        opacity = None if material.opacity >= material.opacity_threshold else 0.0
    elif material.opacity < OPAQUE_ABOVE:
        opacity = float(material.opacity)
    specular = material.use_specular_workflow
    bsdf = {
        "type": "principled",
        "base_color": base,
        "roughness": bitmap("roughness") if "roughness" in textures
        else {"type": "mesh_attribute", "name": vertex_attribute(material.roughness_primvar)}
        if material.roughness_primvar in vertex_primvars
        else float(min(max(material.roughness, 0.0), 1.0)),
        # the specular workflow has no metallic; its specularColor sets the dielectric's F0
        "metallic": 0.0 if specular else bitmap("metallic") if "metallic" in textures
        else float(min(max(material.metallic, 0.0), 1.0)),
        "eta": specular_eta(material.specular_color) if specular
        else float(max(material.ior, 1.01)),  # principled needs eta > 1
    }
    if "clearcoat" in textures or material.clearcoat > 0.0:
        bsdf["clearcoat"] = bitmap("clearcoat") if "clearcoat" in textures \
            else float(min(max(material.clearcoat, 0.0), 1.0))
        if "clearcoatRoughness" in textures:
            bsdf["clearcoat_gloss"] = dict(bitmap("clearcoatRoughness"),
                                           data=clearcoat_gloss(textures["clearcoatRoughness"]))
        else:
            bsdf["clearcoat_gloss"] = clearcoat_gloss(material.clearcoat_roughness)
    if "normal" in textures:
        bsdf = {"type": "normalmap", "normalmap": bitmap("normal"), "bsdf": bsdf}
    if opacity is None:
        return bsdf
    if material.ior > 1.01 and not cutout and (quality == "final" or material.ior_authored):
        # weight 0 selects bsdf_0, the clear part: a smooth interface whose Fresnel reflection
        # shows the catch-lights; the opaque part is the surface
        return {"type": "blendbsdf", "weight": opacity, "bsdf_0": clear_interface(material.ior, quality),
                "bsdf_1": bsdf}
    if isinstance(opacity, float):
        opacity = {"type": "rgb", "value": [opacity] * 3}
    return {"type": "mask", "opacity": opacity, "material": {"type": "twosided", "material": bsdf}}


def clear_interface(ior: float, quality: str) -> dict:
    """The see-through part of a translucent material with an ior (a cornea, a tear film):
    ``preview``, a ``thindielectric`` (Fresnel reflection of the lights, light passing
    straight on); ``final``, the caustic-free cornea of :mod:`shading.cornea` (camera rays
    refract, light reaches what lies behind as through an index-matched surface: Mitsuba's
    shadow rays stop at a ``dielectric``)."""
    if quality == "final":
        from shading.cornea import cornea_dict

        return cornea_dict(ior)
    return {"type": "thindielectric", "int_ior": float(ior), "ext_ior": 1.0}


def opacity_cutout(opacity, threshold: float):
    """UsdPreviewSurface's cut-out (``opacityThreshold`` > 0): 1 where ``opacity`` >= the
    threshold, else 0. opacity: (N,) / (N, 1) vertex values (NumPy) or a TensorXf (H, W, 1)
    texture; returns the same kind."""
    if isinstance(opacity, np.ndarray):
        return (opacity >= threshold).astype(np.float32)
    from rig.backend import TensorXf

    return TensorXf((np.array(opacity) >= threshold).astype(np.float32))


def emitter_for(material: Material | None, textures=None) -> dict | None:
    """The ``area`` emitter of a material's ``emissiveColor`` (radiance, linear Rec.709; a
    texture's pixels as a ``bitmap``), or None when it does not emit. textures: as for
    :func:`bsdf_for`. Emission leaves the front of the surface only (Mitsuba's area lights)."""
    if material is None:
        return None
    textures = textures or {}
    if "emissiveColor" in textures:
        wrap = material.textures["emissiveColor"].wrap
        radiance = {"type": "bitmap", "data": textures["emissiveColor"], "raw": True, "wrap_mode": wrap}
    elif max(material.emissive_color) > 0.0:
        radiance = {"type": "rgb", "value": [max(float(c), 0.0) for c in material.emissive_color]}
    else:
        return None
    return {"type": "area", "radiance": radiance}


def skin_final_surface(surface: dict) -> dict:
    """The ``final`` skin boundary around ``surface`` (the textured layer, normal map
    included): a blend of it and :func:`skin_boundary`, :data:`SUBSURFACE_WEIGHT` into the
    volume. Two-sided: a walk that meets the surface from inside is sent back in (as total
    internal reflection does), not lost; a one-sided layer dropped half of every exit.
    The normal map wraps only the surface layer: around the blend, Mitsuba 3.9's
    ``normalmap`` halved the light leaving through the index-matched part."""
    return {"type": "blendbsdf", "weight": SUBSURFACE_WEIGHT,
            "bsdf_0": {"type": "twosided", "material": surface}, "bsdf_1": skin_boundary()}


def skin_bsdf(material: Material, albedo, roughness, normal, quality: str = "preview", sharp_lobe=None) -> dict:
    """The BSDF of a skin group with per-frame maps (:mod:`shading.skin_shader`).

    ``preview``: ``principled`` with bitmap base colour (linear Rec.709) and
    roughness, inside a ``normalmap`` (tangent-space normals encoded
    ``0.5 n + 0.5``). ``final``: a blend of that surface layer (with a
    clearcoat: two specular lobes) and the index-matched boundary into the
    skin's volume (:func:`skin_final_surface`; the volume, :mod:`shading.skin_volume`,
    is the shape's interior), :data:`SUBSURFACE_WEIGHT` of it.
    The tensors are (R, R, 3), (R, R, 1) and (R, R, 3) drjit TensorXf; the
    renderer replaces their data every frame (keys ending ``base_color.data``,
    ``roughness.data``, ``normalmap.data``). sharp_lobe: (R, R, 1) TensorXf, the weight of
    the sharp specular lobe by region (:mod:`shading.skin_specular`), or None: then the
    constant clearcoat above at ``final`` and one lobe at ``preview``."""
    _check_quality(quality)
    principled = {
        "type": "principled",
        # raw: the data is already linear reflectance, no colour conversion
        "base_color": {"type": "bitmap", "data": albedo, "raw": True},
        "roughness": {"type": "bitmap", "data": roughness, "raw": True},
        "metallic": float(min(max(material.metallic, 0.0), 1.0)),
        "eta": float(max(material.ior, 1.01)),
    }
    if sharp_lobe is not None:  # two lobes at both qualities: the broad GGX and a sharp clearcoat
        from shading.skin_specular import SHARP_GLOSS

        principled.update(clearcoat={"type": "bitmap", "data": sharp_lobe, "raw": True}, clearcoat_gloss=SHARP_GLOSS)
    elif quality == "final":
        principled.update(clearcoat=SKIN_CLEARCOAT, clearcoat_gloss=SKIN_CLEARCOAT_GLOSS)
    surface = {"type": "normalmap", "normalmap": {"type": "bitmap", "data": normal, "raw": True}, "bsdf": principled}
    return skin_final_surface(surface) if quality == "final" else surface
