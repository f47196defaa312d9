"""One skin material group's texture set, rebuilt every frame from the rig's blush and wrinkle.

Built once per (mesh, material subset) whose material carries a
:class:`shading.materials.SkinMapsSpec`: a :class:`shading.uv_layout.UVLayout`
of the subset's faces, the procedural base maps (tone = the material's
``diffuseColor``) and, when the spec asks for them, the wrinkle detail maps,
all uploaded to the device once. Where the material reads ``diffuseColor``,
``roughness`` or ``normal`` from a texture file (``UsdUVTexture``), that file,
resampled to the layout's resolution, is the base map instead of the
procedural one; blush and wrinkle blend into it the same way. Per frame, :meth:`SkinTextureSet.frame`
takes the mesh's per-point blush and wrinkle values ((N,) drjit ``Float``)
and returns the maps the renderer binds, evaluated in one combine kernel
(:class:`shading.fused_maps.FusedMaps`; :func:`shading.maps.blend_frame` is the reference).

Colour spaces of what it hands out (also what the renderer expects):

* ``albedo``: (R, R, 3) linear Rec.709 reflectance (the working space);
* ``normal``: (R, R, 3) tangent-space normal **encoded** as ``0.5 · n + 0.5``
  (x along +u, y along +v, z out; Mitsuba's ``normalmap`` decodes ``2 v − 1``);
* ``roughness``: (R, R, 1) linear, ``principled`` roughness (one channel, as a bitmap holds it);
* ``blush_mask`` / ``wrinkle_mask``: (L, L) in [0, 1], on :attr:`SkinTextureSet.mask_layout`.

Image order is :mod:`shading.uv_layout`'s (row 0 at the top, v = 1); the
renderer gives Mitsuba texcoords through :func:`shading.uv_layout.mitsuba_texcoords`.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from rig.backend import Float, TensorXf, UInt32, dr
from rig.character import MeshTopology
from shading.fused_maps import FusedMaps
from shading.maps import blush_tint
from shading.materials import Material
from shading.map_cache import cached_face_maps
from shading.skin_appearance import texel_size_cm, with_scanned_albedo
from shading.skin_textures import base_maps
from shading.texture_files import decode
from shading.uv_layout import UVLayout, face_corner_uvs


def _subset_tile(mesh: MeshTopology, faces: np.ndarray) -> tuple[int, int]:
    """The UV tile most of the faces' corners lie in (ICT: one tile per group)."""
    counts = np.asarray(mesh.face_vertex_counts, np.int64)
    starts = np.concatenate([[0], np.cumsum(counts)[:-1]])
    k = starts[np.asarray(faces, np.int64)]  # each face's first corner
    uv = face_corner_uvs(mesh)[k]
    tiles, n = np.unique(np.floor(uv + 1e-7).astype(np.int64), axis=0, return_counts=True)
    t = tiles[np.argmax(n)]
    return int(t[0]), int(t[1])


class SkinTextureSet:
    """The per-frame maps of one skin material group (module docstring).

    mesh: the group's mesh; faces: the subset's face indices; material: its
    :class:`Material` (``skin_maps`` set); resolution: override of the spec's
    texels per side (a job's quality setting), or None; albedo_gain: (3,) factor
    on the albedo handed out (``final`` quality's calibration,
    :func:`shading.materials.final_albedo_gain`), or None.
    """

    def __init__(self, mesh: MeshTopology, faces: np.ndarray, material: Material, resolution: int | None = None,
                 albedo_gain=None):
        spec = material.skin_maps
        if spec is None:
            raise ValueError(f"{material.path}: the material has no facerender:skinMaps recipe")
        R = int(resolution or spec.resolution)
        self.material = material
        self.tile = _subset_tile(mesh, faces)
        self.layout = UVLayout.build(mesh, R, faces=np.asarray(faces), tile=self.tile)
        tone = np.asarray(material.diffuse_color, np.float64)
        look = None
        if spec.wrinkles:
            texture_set = cached_face_maps(mesh, self.layout, spec.seed, tone)  # on disk at film size
            maps, look = texture_set.arrays(), texture_set.appearance
        else:
            albedo, roughness, normal = base_maps(R, spec.seed, tone_linear=tone)
            maps = {"albedo": albedo, "roughness": roughness, "normal": normal,
                    "wrinkle_normal": np.broadcast_to(np.float32([0, 0, 1]), normal.shape).copy(),
                    "wrinkle_roughness": np.zeros_like(roughness)}
        self.from_files = []
        if look is not None:
            scanned = _scanned_detail(mesh, self.layout, material, texture_set, R)
            self.from_files += [k for k in ("sharp_lobe", "height") if k in scanned]
            texture_set = replace(texture_set, sharp_lobe=scanned.pop("sharp_lobe", texture_set.sharp_lobe))
            scanned.pop("height", None)
            maps.update(scanned)  # roughness, normal
        for name, usd_input in (("albedo", "diffuseColor"), ("roughness", "roughness"), ("normal", "normal")):
            tex = material.textures.get(usd_input)
            if tex is None:
                continue
            img = decode(tex, usd_input == "diffuseColor", R)
            if name == "albedo" and look is not None:
                # a scanned albedo: its low and mid frequencies, the model's fine detail and blood
                look = with_scanned_albedo(look, img, texel_size_cm(mesh, self.layout), source=str(tex.path))
                maps["shade"], img = look.shade, look.albedo()
            elif name == "roughness":
                img = img[..., 0]
            elif name == "normal":  # tangent space in [-1, 1] after scale/bias, renormalised
                img = img / np.maximum(np.linalg.norm(img, axis=2, keepdims=True), 1e-8)
                if look is not None:  # the scan's detail under the microstructure's (whiteout)
                    img = whiteout(img, maps["normal"])
            maps[name] = img
            self.from_files.append(name)
        # the sharp specular lobe's weight (shading.skin_specular, the scan's where it has one): static
        sharp = None if look is None else texture_set.sharp_lobe
        self.sharp_lobe = None if sharp is None else TensorXf(np.array(sharp, np.float32)[..., None])
        self.tint = blush_tint()
        # the per-frame path: static texels once, blush / wrinkle / strain coarse (shading.fused_maps)
        self.fused = FusedMaps.build(mesh, self.layout, maps, tint=self.tint, gain=albedo_gain)
        self.num_points = mesh.num_points
        self._zeros = dr.zeros(Float, mesh.num_points)

    @property
    def resolution(self) -> int:
        return self.layout.resolution

    def __repr__(self) -> str:
        return f"SkinTextureSet({self.material.path}, {self.resolution}x{self.resolution}, tile={self.tile})"

    @property
    def wants_strain(self) -> bool:
        """Whether the maps hold microstructure that the surface's strain deforms."""
        return self.sharp_lobe is not None

    @property
    def mask_layout(self) -> UVLayout:
        """The layout of the ``blush_mask`` / ``wrinkle_mask`` handed out (coarser than the maps at
        film resolution: :func:`shading.fused_maps.mask_resolution`)."""
        return self.fused.mask_layout

    def frame(self, blush: Float | None, wrinkle: Float | None, strain: Float | None = None,
              pallor: Float | None = None) -> dict[str, TensorXf]:
        """The blended maps for per-point ``blush`` / ``wrinkle`` ((N,) Float in [0, 1];
        None: 0 everywhere), ``strain`` ((3N,) Float, :func:`rig.strain.vertex_strain`'s
        frame; None: at rest) and ``pallor`` ((N,) Float in [0, 1], fear's; None: none). Returns TensorXf: ``albedo``, ``normal`` (encoded),
        ``roughness`` (R, R, 1), ``blush_mask`` / ``wrinkle_mask`` (on :attr:`mask_layout`),
        evaluated (:meth:`shading.fused_maps.FusedMaps.frame`: two kernels over texels, coarse and fine)."""
        return self.fused.frame(self._zeros if blush is None else blush, self._zeros if wrinkle is None else wrinkle,
                                strain=strain if self.wants_strain else None, pallor=pallor)


def whiteout(base: np.ndarray, detail: np.ndarray) -> np.ndarray:
    """(R, R, 3) unit tangent normals: ``detail`` laid over ``base`` (whiteout blending, as
    :mod:`shading.maps` lays wrinkles over pores)."""
    n = np.concatenate([base[..., :2] + detail[..., :2], base[..., 2:] * detail[..., 2:]], axis=2)
    return (n / np.maximum(np.linalg.norm(n, axis=2, keepdims=True), 1e-12)).astype(np.float32)


def _scanned_detail(mesh: MeshTopology, layout: UVLayout, material: Material, texture_set, R: int) -> dict:
    """A scanned character's specular and displacement files (``pipeline/scan_textures.py``)
    folded into the model's static maps: ``clearcoat`` (grey: the sharp lobe's weight, alpha:
    the scan's coverage) → ``sharp_lobe`` and ``roughness`` (:func:`shading.skin_specular.
    with_scanned_specular`); ``displacement`` (cm) added to the pores and fine lines before
    they become the pore normal map (``normal``) and the strain's detail. {} without them."""
    from shading.skin_specular import with_scanned_specular
    from shading.skin_textures import height_to_normal, texel_sizes

    out = {}
    regions, pores = texture_set.appearance.regions, texture_set.pores
    spec = material.textures.get("clearcoat")
    if spec is not None:
        weight = decode(spec, False, R)[..., 0]
        coverage = decode(replace(spec, channels="a"), False, R)[..., 0]
        out["sharp_lobe"], out["roughness"] = with_scanned_specular(
            texture_set.sharp_lobe, texture_set.roughness, regions, pores, weight, coverage)
    disp = material.textures.get("displacement")
    if disp is not None:
        height = decode(disp, False, R)[..., 0] * layout.filled_np
        # a floor of a quarter of the typical texel: in the layout's padding the rest positions
        # repeat (size ~0) while the scan's own gutter does not, and the slopes there blew up
        # (|∂h/∂u| up to ~450 in 0.1 % of the texels: normals in the tangent plane, fireflies)
        floor = 0.25 * texel_size_cm(mesh, layout)
        sizes = tuple(np.maximum(t, floor) for t in texel_sizes(layout, layout.interpolate_np(mesh.rest_points)))
        out["normal"] = height_to_normal(pores + texture_set.lines + height, *sizes)
        out["height"] = height
    return out


def frame_values(attributes: dict, name: str, frame: int, num_points: int) -> Float | None:
    """Frame ``frame`` of a rig attribute (TensorXf (F, N)) as a (N,) Float, or None when absent.
    The frame offset is opaque so one kernel serves every frame."""
    t = attributes.get(name)
    if t is None:
        return None
    idx = dr.arange(UInt32, num_points) + dr.opaque(UInt32, frame * num_points)
    return dr.gather(Float, t.array, idx)


__all__ = ["SkinTextureSet", "frame_values"]
