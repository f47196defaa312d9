"""The Mitsuba scene of a shot, built once per process (:func:`build_scene`).

From a resolved :class:`~pipeline.shot.data.Shot` and its rigs (one per character):
one Mitsuba mesh per (USD mesh, material subset) of the characters and of the shot's
props (:mod:`pipeline.shot.props`; point instances flattened, one mesh each), with its faces triangulated
and its vertices split once where faceVarying UVs have seams; a skin group
also gets its texture set (:mod:`shading.skin_shader`) and, at ``final``, its
skin tone's volume (:mod:`shading.skin_volume`); a translucent shell (the teeth) its
scattering volume (:mod:`shading.translucency`). The camera and lights come
from :mod:`pipeline.scene.sensor` / :mod:`pipeline.scene.emitters`. What
changes per frame is written through the :class:`~pipeline.scene.handle.SceneHandle`
it returns.

Spaces: the rig hands over world-space points/normals; Mitsuba meshes are
stored in world space (identity ``to_world``). Mitsuba's camera looks down +Z
with +X to the left; USD's looks down -Z with +X to the right, i.e. the two
differ by a half turn about Y (:data:`pipeline.scene.sensor.MITSUBA_FROM_USD_CAMERA`).
"""

from __future__ import annotations

import re
import warnings

import numpy as np

from rig import backend
from pipeline.scene.dof_targets import blend_bsdf, blend_partners, render_drivers
from pipeline.scene.emitters import emitter_dicts, selection_weights
from pipeline.scene.hair import hair_shapes, refined_surface
from pipeline.scene.handle import (GUIDE_SPP, KEY_FACES, KEY_NORMALS, KEY_POSITIONS, KEY_TEXCOORDS, Part,
                                   SceneHandle, Volume)
from pipeline.scene.sampling import Sampling, sampler_dict, sampling
from pipeline.scene.sensor import sensor_dict
from pipeline.shot.shutter import motion_timeline, split_samples
from pipeline.shot.data import Shot
from rig.subdivision import SCHEMES, Refinement, SubdivisionError, refine
from shading.materials import (FINAL_FACE_TEXELS, FINAL_INTEGRATOR, FINAL_MAX_DEPTH, bsdf_for, emitter_for,
                               final_albedo_gain, opacity_cutout, skin_bsdf, vertex_attribute)
from shading.materials import skin_medium as skin_medium_homogeneous
from shading.eye_maps import bake_eye_map
from shading.skin_shader import SkinTextureSet
from shading.skin_volume import SkinVolumeGrid, register as register_skin_volume, skin_volume_dict
from shading.texture_files import load_inputs
from shading.translucency import translucent_medium, translucent_surface
from shading.uv_layout import face_corner_uvs, fan_triangles, mitsuba_texcoords


def split_vertices(mesh, faces: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
    """Mitsuba vertices of a subset: one per distinct (point, UV) pair, so faceVarying UVs
    keep their seams. Returns (point_ids (V,) int64, triangles (T, 3) int64 into the V
    vertices, st (V, 2) float64 USD UVs or None when the mesh has none).

    Fan triangulation (corners 0, j, j+1) of each face, winding as authored."""
    corners = fan_triangles(mesh, np.asarray(faces, np.int64))  # (T, 3) face-vertex indices
    if len(corners) == 0:
        return np.zeros(0, np.int64), np.zeros((0, 3), np.int64), None
    fvi = np.asarray(mesh.face_vertex_indices, np.int64)
    point = fvi[corners.ravel()]
    if mesh.st is None:
        ids, local = np.unique(point, return_inverse=True)
        return ids, local.reshape(-1, 3), None
    uv = face_corner_uvs(mesh)[corners.ravel()]
    # identity of a vertex: its point and its UV (exact float compare: the same st entry)
    key = np.column_stack([point.astype(np.float64), uv])
    uniq, local = np.unique(key, axis=0, return_inverse=True)
    return uniq[:, 0].astype(np.int64), local.reshape(-1, 3), uniq[:, 1:]


def _safe_key(text: str) -> str:
    return re.sub(r"[^A-Za-z0-9_]", "_", text).strip("_")



def integrator_dict(shot: Shot, recipe: Sampling | None = None) -> dict:
    """``preview``: a unidirectional path tracer at the shot's depth, the recipe's
    (:mod:`pipeline.scene.sampling`: ``volpath``, whose shadow rays pass see-through layers);
    ``final``: the volume path tracer the skin's random walk needs, unbounded
    (FINAL_MAX_DEPTH; the shot's ``facerender:maxDepth`` applies to preview).
    hide_emitters: alpha is coverage (with a visible dome every pixel would count as
    covered); the dome still lights the face. A shot with emissive materials turns it off
    (:func:`_show_emissive_surfaces`): hidden emitters are passed through by camera rays."""
    if shot.quality == "final":
        return {"type": FINAL_INTEGRATOR, "max_depth": FINAL_MAX_DEPTH, "hide_emitters": True}
    recipe = recipe or sampling()
    return {"type": recipe.preview_integrator, "max_depth": shot.max_depth, "hide_emitters": True}


def sample_counts(shot: Shot) -> set[int]:
    """Every samples-per-pixel count the scene's sensor is rendered with: the beauty's, the
    guides' (min(spp, GUIDE_SPP)), the data pass's 1 and each motion-blur pass's (beauty and
    guides, :mod:`pipeline.scene.motion_blur`)."""
    counts = {shot.spp, min(shot.spp, GUIDE_SPP), 1}
    if shot.motion is not None:
        counts |= {int(n) for n in shot.motion.spp}
        counts |= set(split_samples(min(shot.spp, GUIDE_SPP), shot.motion.passes))
    return counts


SKIN_MEDIA = ("maps", "homogeneous")


def build_scene(shot: Shot, rig, texture_resolution: int | None = None, skin_medium: str = "maps",
                sampling_name: str | None = None) -> SceneHandle:
    """Mitsuba scene for ``shot`` with the rig's meshes at their rest pose and the shot's
    props (:attr:`Shot.props`) at its first frame.

    rig: a :class:`~rig.rig.Rig` (or ControlledRig), or a sequence of them, one per
    character (:attr:`Shot.characters`). Mesh indices (:attr:`Part.mesh_index`, the
    per-frame geometry list :meth:`SceneHandle.set_frame` reads) run over the rigs' meshes
    in order, then the props'.
    texture_resolution: texels per side of the skin texture sets (None: each
    material's own ``facerender:skinMaps:resolution``).
    skin_medium: the final skin's volume: ``maps`` (coloured by the skin maps,
    :mod:`shading.skin_volume`) or ``homogeneous`` (Mitsuba's, one colour per skin
    tone: what ``facerender bench volume`` compares against).
    sampling_name: the sampling recipe (:data:`pipeline.scene.sampling.SAMPLINGS`; None: the
    current one; ``facerender bench convergence`` builds the previous one beside it)."""
    import mitsuba as mi

    if skin_medium not in SKIN_MEDIA:
        raise ValueError(f"skin_medium {skin_medium!r}: choose one of {', '.join(SKIN_MEDIA)}")

    mi.set_variant(backend.MITSUBA_VARIANT)
    rigs = list(rig) if isinstance(rig, (list, tuple)) else [rig]
    drivers = render_drivers(shot, rigs)  # each character's render DOFs, their targets resolved
    blends = blend_partners(shot, drivers)  # material -> its blend partner
    recipe = sampling(sampling_name)
    scene_dict = _scene_dict(shot, recipe, _subject(rigs, shot))
    parts: list[Part] = []
    n_points = []
    # final: (character, skin tone) -> (its SkinVolume, [(part index, texcoords, map resolution, gain, rest albedo)])
    media: dict = {}
    if shot.quality == "final":
        register_skin_volume()
    meters_per_unit = getattr(rigs[0].character, "meters_per_unit", 0.01) if rigs else 0.01  # (skin, translucent shells)
    emissive: dict[str, str] = {}  # emitting material -> the first mesh it is bound to
    refinements: dict[int, Refinement] = {}  # mesh index -> its per-frame subdivision
    hidden = {subset for curves in shot.curves for subset in curves.hides}  # lash cards the curves replace
    sources = mesh_sources(rigs, shot)
    surfaces = []  # per mesh: its refined rest surface, which bound strands stand on, or None
    bound = {c.binding.mesh for c in shot.curves if c.binding is not None}
    for mesh_index, (cage, owner, double_sided, static) in enumerate(sources):
        n_points.append(len(cage.rest_points))
        mesh, refined, rest_world, has_normals = _render_mesh(cage, shot.subdivision_level)
        surfaces.append(refined_surface(cage, mesh, refined.face_parent, rest_world)
                        if refined is not None and cage.path in bound else None)
        if refined is not None:
            refinements[mesh_index] = Refinement(refined)
        cage_groups = material_groups(cage)  # the skin maps are baked over the cage's UV layout
        for name, faces in material_groups(mesh).items():
            if f"{cage.path}/{name}" in hidden:
                continue
            point_ids, local, st = split_vertices(mesh, faces)
            if len(local) == 0:
                continue
            if mesh.orientation == "leftHanded":  # clockwise front faces: flip to Mitsuba's CCW
                local = local[:, ::-1]
            material_path = mesh.subset_materials.get(name) if name in mesh.subset_materials else mesh.material
            material = shot.materials.get(material_path)
            partner = shot.materials[blends[material_path]] if material_path in blends else None
            attributes = _vertex_attributes(mesh, material, partner)
            skin = None
            props = mi.Properties()
            if material is not None and material.skin_maps is not None and st is not None:
                gain = final_albedo_gain(material.diffuse_color) if shot.quality == "final" else None
                texels = texture_resolution
                if texels is None and shot.quality == "final" and material.skin_maps.wrinkles:
                    texels = max(material.skin_maps.resolution, FINAL_FACE_TEXELS)
                skin = SkinTextureSet(cage, cage_groups[name], material, texels, albedo_gain=gain)
                maps = skin.frame(None, None)
                bsdf = skin_bsdf(material, maps["albedo"], maps["roughness"], maps["normal"], shot.quality,
                                 sharp_lobe=skin.sharp_lobe)
                if shot.quality == "final":
                    medium, groups = _skin_tone_medium(media, (owner, tuple(material.diffuse_color)),
                                                       skin_medium, meters_per_unit)
                    props["interior"] = medium
                    if skin_medium == "maps":
                        groups.append((len(parts), mitsuba_texcoords(st, skin.tile), skin.resolution, gain,
                                       maps["albedo"]))
            else:
                bsdf = _plain_bsdf(shot, mesh, name, material, attributes, st, double_sided)
                if shot.quality == "final" and material is not None and material.mean_free_path_mm is not None:
                    bsdf = translucent_surface(bsdf)  # a closed shell around a scattering volume
                    props["interior"] = mi.load_dict(translucent_medium(
                        material.diffuse_color, material.mean_free_path_mm, meters_per_unit))
            if partner is not None:
                bsdf = blend_bsdf(bsdf, _plain_bsdf(shot, mesh, name, partner, attributes, st, double_sided))
            props["bsdf"] = mi.load_dict(bsdf)
            emitter = emitter_for(material, load_inputs(material) if st is not None else None)
            if emitter is not None:
                props["emitter"] = mi.load_dict(emitter)
                emissive.setdefault(material.path, mesh.path)
            key = _safe_key(f"{mesh.path}_{name}")
            tile = None
            if st is not None:
                tile = skin.tile if skin is not None else tuple(int(t) for t in np.floor(st.min(axis=0) + 1e-7))
            vertex_attributes = {k: v[point_ids].reshape(len(point_ids), -1) for k, v in attributes.items()}
            scene_dict[key] = _mitsuba_mesh(key, props, local, rest_world[point_ids],
                                            mitsuba_texcoords(st, tile) if st is not None else None,
                                            _world_normals(mesh, point_ids) if has_normals else None,
                                            vertex_attributes)
            gather3 = (3 * point_ids[:, None] + np.arange(3)).ravel().astype(np.uint32)
            parts.append(Part(key, mesh_index, point_ids, backend.UInt32(gather3), has_normals, skin=skin,
                              name=name, tile=tile, material=material_path, mesh_path=mesh.path,
                              blended=partner is not None, static=static, owner=owner))
    if emissive:
        _show_emissive_surfaces(shot, scene_dict, emissive)
    volumes = _skin_volumes(media)
    curve_shapes, hair = hair_shapes(shot, [c.path for c, *_ in sources], [_world_rest(c) for c, *_ in sources],
                                     surfaces)
    scene_dict.update(curve_shapes)
    # optimize=False: Mitsuba 3.9.1's load optimisations (merging top-level geometry) return
    # the shapes it instantiates from dicts (the lights) in an order that varies from one
    # load to the next; the emitter list follows it, and a light sample picks emitter
    # floor(u · count), so a swapped order is another noise pattern (README, Known problems).
    # Without them the scene's children keep this dict's order: the shot's lights in order.
    scene = mi.load_dict(scene_dict, optimize=False)
    return SceneHandle(scene, mi.traverse(scene), parts, shot, n_points, volumes, refinements,
                       drivers=tuple(drivers), hair=hair)


def _world_rest(cage) -> np.ndarray:
    """(N, 3) float64 world rest points of a mesh (what the strands bound to it are authored on)."""
    world = cage.world_from_mesh
    return cage.rest_points.astype(np.float64) @ world[:3, :3].T + world[:3, 3]


def _render_mesh(cage, level: int):
    """(mesh to render, its :class:`rig.subdivision.Refined` or None, (N, 3) float64 world rest
    points, whether it has per-point normals) for ``cage`` at subdivision ``level``. Per-point
    normals go to Mitsuba as vertex normals; faceVarying normals would need split vertices, so
    such meshes shade with face normals for now."""
    refined = refine_for_render(cage, level)
    mesh = refined.topology if refined is not None else cage
    world = mesh.world_from_mesh
    rest_world = mesh.rest_points.astype(np.float64) @ world[:3, :3].T + world[:3, 3]
    has_normals = mesh.rest_normals is not None and mesh.normals_interpolation in ("vertex", "varying")
    return mesh, refined, rest_world, has_normals


def refine_for_render(mesh, level: int):
    """The :class:`rig.subdivision.Refined` mesh to render for ``mesh`` at ``level``, or None
    to render its cage (level 0, scheme ``none``, or a mesh its scheme cannot refine:
    warned about, naming it). Authored creases and corners are warned about: they are
    not applied (the surface is smooth across them)."""
    if level == 0 or mesh.subdivision_scheme == "none":
        return None
    if mesh.subdivision_scheme not in SCHEMES:
        warnings.warn(f"{mesh.path}: subdivisionScheme {mesh.subdivision_scheme!r} is not one of "
                      f"{', '.join(SCHEMES)}; rendered as its cage")
        return None
    try:
        refined = refine(mesh, level)
    except SubdivisionError as exc:
        warnings.warn(f"{exc}; rendered as its cage")
        return None
    if mesh.subdivision_tags:
        warnings.warn(f"{mesh.path}: {' and '.join(mesh.subdivision_tags)} are not applied by the "
                      f"{mesh.subdivision_scheme} subdivision: smooth there")
    return refined


def _subject(rigs, shot: Shot) -> np.ndarray:
    """(3,) world point the light samples are aimed at: the centre of the characters' rest
    bounds (the props' without characters; the origin with neither)."""
    sources = [(cage, owner) for cage, owner, *_ in mesh_sources(rigs, shot) if len(cage.rest_points)]
    cages = [cage for cage, owner in sources if owner is not None] or [cage for cage, _ in sources]
    if not cages:
        return np.zeros(3)
    points = np.concatenate([_world_rest(cage) for cage in cages])
    return 0.5 * (points.min(axis=0) + points.max(axis=0))


def _scene_dict(shot: Shot, recipe: Sampling, subject) -> dict:
    """The scene's dict without its meshes: integrator, sensor (film, sampler) and emitters
    (their selection weights by the recipe, aimed at ``subject``, (3,) world)."""
    scene_dict: dict = {
        "type": "scene",
        "integrator": integrator_dict(shot, recipe),
        "sensor": {
            # The sub-frames' camera too: a thin lens only between frames still needs its parameters.
            **sensor_dict(motion_timeline(shot)),
            # Box filter: no splatting across pixels, so frames are repeatable.
            "film": {"type": "hdrfilm", "width": shot.width, "height": shot.height,
                     "pixel_format": "rgba", "rfilter": {"type": "box"}},
            "sampler": sampler_dict(recipe, sample_counts(shot)),
        },
    }
    weights = selection_weights(shot, subject) if recipe.emitter_selection == "irradiance" else None
    scene_dict.update(emitter_dicts(shot, weights))
    if not shot.lights:
        scene_dict["light_default"] = {"type": "constant", "radiance": {"type": "rgb", "value": [0.2] * 3}}
    return scene_dict


# Lights without a visible shape or background: unaffected by hide_emitters.
_UNSEEN_LIGHTS = ("DistantLight",)


def _show_emissive_surfaces(shot: Shot, scene_dict: dict, emissive: dict[str, str]) -> None:
    """Let camera rays see emitters, so that surfaces with an ``emissiveColor`` render
    (Mitsuba's ``hide_emitters`` makes a camera ray pass through every emitting shape).
    That makes the shot's own lights visible too: warned about, naming them, when there
    are any with a shape or a background (a dome, or the default environment, then also
    fills the alpha)."""
    scene_dict["integrator"]["hide_emitters"] = False
    seen = [light.path for light in shot.lights if light.kind not in _UNSEEN_LIGHTS]
    if not shot.lights:
        seen = ["the default environment"]
    if seen:
        first = next(iter(emissive))
        warnings.warn(f"{emissive[first]}: {first} emits (inputs:emissiveColor): for it to be seen, the "
                      f"lights are visible to the camera too ({', '.join(seen)}); a dome or environment "
                      "also makes the alpha 1 everywhere")


def material_groups(mesh) -> dict[str, np.ndarray]:
    """The mesh's material subsets by name (face indices each), plus ``_unassigned``:
    the faces no subset holds, when there are any."""
    groups = dict(mesh.subsets)
    covered = np.zeros(len(mesh.face_vertex_counts), dtype=bool)
    for faces in groups.values():
        covered[faces] = True
    if not covered.all():
        groups["_unassigned"] = np.nonzero(~covered)[0]
    return groups


def _vertex_attributes(mesh, material, partner=None) -> dict:
    """{primvar: (N, C)} the mesh's vertex primvars that ``material`` (or the ``partner`` a
    blend DOF mixes it with) reads, a cut-out opacity thresholded per vertex."""
    wanted = {p for m in (material, partner) if m is not None
              for p in (m.diffuse_primvar, m.opacity_primvar, m.roughness_primvar)}
    attributes = {k: v for k, v in mesh.vertex_primvars.items() if k in wanted}
    if material is not None and material.opacity_threshold > 0 and material.opacity_primvar in attributes:
        attributes[material.opacity_primvar] = opacity_cutout(attributes[material.opacity_primvar],
                                                              material.opacity_threshold)
    return attributes


def _plain_bsdf(shot: Shot, mesh, name: str, material, attributes: dict, st, double_sided: bool = False) -> dict:
    """The BSDF dict of a group that is not skin: its material's inputs, with the
    material's texture files where the mesh has UVs (``st``); ``double_sided`` (a prop's
    ``doubleSided``): wrapped in a ``twosided`` (a mask's layer already is)."""
    if material is not None and material.textures and st is None:
        warnings.warn(f"{mesh.path}: {name}: {material.path} reads texture files but the mesh has no "
                      "primvars:st; its textures are not used")
    textures = load_inputs(material) if st is not None else None
    if material is not None and material.eye_map is not None and st is not None:
        textures = dict(textures, diffuseColor=_eye_map_texture(mesh, name, material))
    bsdf = bsdf_for(material, attributes, shot.quality, textures)
    if double_sided and bsdf["type"] not in ("twosided", "mask"):
        bsdf = {"type": "twosided", "material": bsdf}
    return bsdf


def _eye_map_texture(mesh, name: str, material):
    """The TensorXf (R, R, 3) linear albedo of ``material``'s procedural eye map over the
    subset ``name`` of ``mesh`` (:func:`shading.eye_maps.bake_eye_map`), baked once here."""
    from rig.backend import TensorXf

    faces = material_groups(mesh)[name]
    return TensorXf(bake_eye_map(mesh, faces, material.eye_map, material.diffuse_color))


def mesh_sources(rigs, shot: Shot) -> list[tuple]:
    """The scene's meshes in mesh-index order: (topology, the index of its character in
    ``rigs`` or None for a prop, double-sided, static: never written per frame) for every
    rig's meshes, then the props'."""
    sources = [(cage, owner, False, False) for owner, r in enumerate(rigs) for cage in r.meshes]
    return sources + [(prop.topology, None, prop.double_sided, not prop.animated) for prop in shot.props]


def _skin_tone_medium(media: dict, key: tuple, skin_medium: str, meters_per_unit: float) -> tuple:
    """(interior medium, its groups) of ``key`` = (character index, skin tone) at ``final``:
    one medium per tone of a character, loaded on first use and shared by its groups (a
    random walk may cross between them; two characters get a grid each, not one spanning
    both); the caller appends the groups its albedo grid covers."""
    import mitsuba as mi

    tone = key[1]
    if key not in media:
        medium = skin_volume_dict(tone, meters_per_unit) if skin_medium == "maps" else \
            skin_medium_homogeneous(tone, meters_per_unit)
        media[key] = (mi.load_dict(medium), [])
    return media[key]


def _skin_volumes(media: dict) -> list[Volume]:
    """The albedo grid of each skin tone's volume over its groups (none with skin_medium="homogeneous")."""
    volumes = []
    for (_, tone), (_, groups) in media.items():
        if groups:
            index, uv, res, gain, rest = zip(*groups)
            volumes.append(Volume(SkinVolumeGrid(list(zip(uv, res, gain)), tone), list(index), list(rest)))
    return volumes


def _world_normals(mesh, point_ids: np.ndarray) -> np.ndarray:
    """(V, 3) float64 unit rest normals of the vertices ``point_ids``, world space
    (normals go through the inverse of the mesh's linear part, from the right)."""
    nrm = mesh.rest_normals[point_ids] @ np.linalg.inv(mesh.world_from_mesh[:3, :3])
    nrm /= np.maximum(np.linalg.norm(nrm, axis=1, keepdims=True), 1e-12)
    return nrm


def _mitsuba_mesh(key: str, props, triangles: np.ndarray, points: np.ndarray, texcoords: np.ndarray | None,
                  normals: np.ndarray | None, attributes: dict):
    """One Mitsuba mesh with its rest pose written.

    triangles: (T, 3) int64 into the V vertices; points: (V, 3) float64 world space;
    texcoords: (V, 2) Mitsuba texcoords (tile-relative) or None; normals: (V, 3)
    world space or None; attributes: {primvar: (V, C)} the BSDF reads per vertex."""
    import mitsuba as mi

    mm = mi.Mesh(key, len(points), len(triangles), props, has_vertex_normals=normals is not None,
                 has_vertex_texcoords=texcoords is not None)
    for primvar, values in attributes.items():
        mm.add_attribute(vertex_attribute(primvar), values.shape[1], values.ravel().tolist())
    mp = mi.traverse(mm)
    mp[KEY_FACES] = mi.UInt32(triangles.astype(np.uint32).ravel())
    mp[KEY_POSITIONS] = mi.Float(points.astype(np.float32).ravel())
    if texcoords is not None:
        mp[KEY_TEXCOORDS] = mi.Float(texcoords.ravel())
    if normals is not None:
        mp[KEY_NORMALS] = mi.Float(normals.astype(np.float32).ravel())
    mp.update()
    return mm


__all__ = ["SKIN_MEDIA", "build_scene", "split_vertices", "material_groups", "integrator_dict", "sample_counts"]
