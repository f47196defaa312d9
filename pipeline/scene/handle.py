"""The one handle on a built scene's per-frame state (:class:`SceneHandle`).

Per frame, :meth:`SceneHandle.set_frame` gathers each mesh part's vertices out
of the rig's world-space output, blends the skin maps from the rig's blush and
wrinkle values (at ``final`` also the skin volume's albedo grid from those maps,
:mod:`shading.skin_volume`), applies the render DOFs that travel with the rig's output
(lights, materials, skin layers, hair: :mod:`pipeline.scene.dof_targets`), writes them (and the camera's and lights' per-frame values
from :mod:`pipeline.scene.sensor` / :mod:`pipeline.scene.emitters`) through ``mi.traverse``
parameters and calls ``update()`` once; :meth:`SceneHandle.render_layers`
renders the beauty and its AOV layers; the id layers and Cryptomatte name the curve
shapes too (an object per curves prim; its bound material, or ``<curves path>:hair`` for
the hair BSDF), so strands read as themselves in every data layer. Mitsuba's mesh parameter key names
live only in this module, the sensor's and emitters' in those two (they change
between releases). The scene itself is built by :func:`pipeline.scene.build.build_scene`.

Spaces: the rig hands over world-space points/normals; Mitsuba meshes are
stored in world space (identity ``to_world``).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from rig import backend
from rig.backend import dr
from pipeline.scene import cryptomatte
from pipeline.scene.dof_targets import BLENDED, DofTargets, Driver, scaled_channels
from pipeline.scene.emitters import light_updates
from pipeline.scene.guides import LOOK_THROUGH_SPP, look_through_guides
from pipeline.scene.hair import KEY_CONTROL_POINTS
from pipeline.scene.sensor import camera_updates
from pipeline.shot.data import Shot
from pipeline.shot.shutter import motion_timeline
from shading.skin_shader import SkinTextureSet, frame_values
from shading.skin_volume import SkinVolumeGrid

# Mitsuba 3.9 parameter names (see module docstring).
KEY_POSITIONS = "vertex_positions"
KEY_NORMALS = "vertex_normals"
KEY_FACES = "faces"
KEY_TEXCOORDS = "vertex_texcoords"
# The skin BSDF's bitmaps (shading.materials.skin_bsdf), by the end of their parameter
# key (the nesting above them differs between quality presets).
KEY_MAP_SUFFIXES = {"albedo": "base_color.data", "roughness": "roughness.data", "normal": "normalmap.data"}
# The final skin's volume (shading.skin_volume), under its shapes' interior medium.
KEY_VOLUME_SUFFIXES = ("interior_medium.albedo_grid", "interior_medium.bbox_min", "interior_medium.inv_size")

# AOVs: name -> (Mitsuba aov type, channels). The guides are an AOV-only pass at
# GUIDE_SPP samples; the data pass is one sample per pixel (SceneHandle.render_layers).
GUIDE_AOVS = {"albedo": ("albedo", 3), "N": ("sh_normal", 3)}
GUIDE_SPP = 16
# A denoised final frame's guides for OIDN alone (never written): past the see-through
# layers, at min(spp, LOOK_THROUGH_SPP) (pipeline.scene.guides); the frame loop's
# finish_layers takes them, a motion-blurred frame (which has none) keeps the AOV guides.
DENOISE_GUIDES = {"albedo": "denoise.albedo", "N": "denoise.N"}
# (No "depth": Mitsuba's is measured from the near-clip plane along the ray; Z and
# distance are computed from the position, from the camera itself.)
DATA_PASS = {"position": ("position", 3), "uv": ("uv", 2), "shape": ("shape_index", 1)}
# Cryptomatte: the first hit of min(spp, CRYPTO_SPP) camera rays per pixel, ranked
# per pixel (pipeline.scene.cryptomatte); each type is written as several RGBA layers.
CRYPTO_SPP = 16
AOV_NAMES = ("albedo", "N", "Z", "distance", "P", "uv", "objectId", "materialId", "blush", "wrinkle",
             *cryptomatte.TYPES)


def aov_layers(aov: str) -> tuple[str, ...]:
    """The file layers (``pipeline.output.image_io.LAYERS``) one AOV is written as: itself,
    or a Cryptomatte type's rank layers (``CryptoObject`` -> ``CryptoObject00``, ``01``, ``02``)."""
    return cryptomatte.layer_names(aov) if aov in cryptomatte.TYPES else (aov,)


@dataclass
class Part:
    """One Mitsuba mesh: a material group of one rig mesh."""

    key: str
    mesh_index: int  # into rig.meshes / the rig's per-mesh outputs
    point_ids: np.ndarray  # (V,) rig point index of each Mitsuba vertex (repeats where UVs split)
    gather3: object  # UInt32 (3V,): flat xyz offsets into one frame's (N, 3) array
    has_normals: bool
    skin: SkinTextureSet | None = None  # per-frame maps of a skin group
    name: str = ""  # the material subset
    tile: tuple[int, int] | None = None  # UV tile of its texcoords (Mitsuba's are tile-relative)
    map_keys: dict = field(default_factory=dict)  # skin map name -> its bitmap's parameter key
    material: str | None = None  # bound material path
    mesh_path: str = ""
    blended: bool = False  # its BSDF is a blend DOF's blendbsdf (the second material under bsdf.bsdf_1)
    static: bool = False  # a static prop: never written after the build
    owner: int | None = None  # its character (index into the shot's characters), None for a prop


@dataclass
class Volume:
    """The final skin volume of one skin tone and the skin groups (parts) inside it."""

    grid: SkinVolumeGrid
    part_indices: list[int]  # into SceneHandle.parts, in the grid's group order
    rest_albedo: list  # per group: its albedo map without blush or wrinkle (frames without attributes)
    keys: tuple = ()  # its albedo_grid, bbox_min, inv_size parameter keys


def _param_value(value):
    """A plain per-frame value from pipeline.scene.sensor / pipeline.scene.emitters as the
    Mitsuba type its parameter holds: (4, 4) -> Transform4f, (3,) -> Point3f,
    a number -> float."""
    import mitsuba as mi

    value = np.asarray(value)
    if value.shape == (4, 4):
        return mi.Transform4f(value)
    if value.shape == (3,):
        return mi.Point3f(*(float(v) for v in value))
    return float(value)


def _gained(values, gain):
    """Per-point layer values (N,) Float times a skin-layer DOF's gain (opaque: one kernel for
    every frame; the mask bake clamps to [0, 1]); unchanged without a gain."""
    if values is None or gain is None:
        return values
    return values * dr.opaque(backend.Float, float(gain))


def _scaled_maps(maps: dict, gains: dict) -> dict:
    """A skin group's maps with a material DOF's ``tint`` (3,) on the albedo and ``roughness``
    factor on the roughness (clamped to [0, 1]); the maps as they are without them."""
    if "tint" in gains:
        maps["albedo"] = scaled_channels(maps["albedo"], gains["tint"])
    if "roughness" in gains:
        r = maps["roughness"]
        maps["roughness"] = backend.TensorXf(dr.clip(r.array * dr.opaque(backend.Float, float(gains["roughness"])),
                                                     0.0, 1.0), r.shape)
    if gains:
        dr.eval(maps["albedo"], maps["roughness"])
    return maps


class SceneHandle:
    """The Mitsuba scene plus everything needed to move it to another frame."""

    def __init__(self, scene, params, parts: list[Part], shot: Shot, n_points: list[int],
                 volumes: list[Volume] = (), refinements: dict | None = None, drivers: tuple[Driver, ...] = (),
                 hair=()):
        """drivers: the characters' render DOFs (light / material / skinLayer / hair,
        :func:`pipeline.scene.dof_targets.render_drivers`, :class:`DofTargets`); hair: the
        curve shapes (:class:`pipeline.scene.hair.HairPart`), those bound to a mesh moved with it."""
        import mitsuba as mi

        self.scene = scene
        self.params = params
        self.parts = parts
        self.volumes = list(volumes)
        for volume in self.volumes:  # a shared medium is listed under each of its shapes: take the first
            first = parts[volume.part_indices[0]].key + "."
            volume.keys = tuple(next(k for k in params.keys() if k.startswith(first) and k.endswith(suffix))
                                for suffix in KEY_VOLUME_SUFFIXES)
        self.shot = shot
        self._n_points = n_points
        # mesh index -> rig.subdivision.Refinement of a mesh rendered subdivided (its parts'
        # point_ids index the refined points)
        self.refinements = dict(refinements or {})
        for part in parts:
            if part.skin is not None:  # (not the second material of a blend)
                keys = [k for k in params.keys() if k.startswith(part.key + ".")
                        and not (part.blended and k.startswith(f"{part.key}.{BLENDED}"))]
                part.map_keys = {name: next(k for k in keys if k.endswith(suffix))
                                 for name, suffix in KEY_MAP_SUFFIXES.items()}
        # A static prop's parameters are never written: out of the map, so that update(),
        # which schedules every parameter it holds, costs nothing per static prop.
        self.hair = list(hair)
        self.targets = DofTargets(shot, params, parts, drivers, self.hair)
        static = tuple(f"{p.key}." for p in [*parts, *self.hair] if p.static)
        kept = self.targets.keys  # (a static shape's parameters a DOF writes)
        for key in [k for k in params.keys() if k.startswith(static) and k not in kept] if static else ():
            del params[key]
        self._integrators: dict = {}
        # Registry id of each part's Mitsuba shape (what the shape_index AOV holds).
        self._shape_ids = {s.id(): int(dr.reinterpret_array(mi.UInt32, mi.ShapePtr(s))[0]) for s in scene.shapes()}
        # Ids for the objectId / materialId layers: 1.. in order of first appearance, 0 = nothing;
        # the meshes' parts, then the curve shapes (an object per curves prim).
        self._id_shapes = [*parts, *self.hair]
        objects = [(p.mesh_index, p.mesh_path) for p in parts] + [((None, h.curves_path), h.curves_path)
                                                                   for h in self.hair]
        looks = [p.material or f"<none>:{p.key}" for p in parts] + [h.material or f"{h.curves_path}:hair"
                                                                    for h in self.hair]
        object_keys = list(dict.fromkeys(k for k, _ in objects))
        materials = list(dict.fromkeys(looks))
        self.object_id_of = {s.key: object_keys.index(k) + 1 for s, (k, _) in zip(self._id_shapes, objects)}
        self.material_id_of = {s.key: materials.index(m) + 1 for s, m in zip(self._id_shapes, looks)}
        object_paths = dict(objects)
        self.object_names = {i + 1: object_paths[k] for i, k in enumerate(object_keys)}
        self.material_names = {i + 1: n for i, n in enumerate(materials)}
        # Cryptomatte names of each shape (parts, then curves), by type: the same names as the id layers'.
        self.crypto_names = {
            "CryptoObject": [self.object_names[self.object_id_of[p.key]] for p in self._id_shapes],
            "CryptoMaterial": [self.material_names[self.material_id_of[p.key]] for p in self._id_shapes],
        }
        self._crypto_sampler = None
        # The camera and lights by frame, then by sub-frame (pipeline.shot.shutter.timeline_index);
        # the shot's own when no frame is motion blurred.
        self._timeline = motion_timeline(shot)
        self._camera_index = 0  # the index (into the timeline's camera data) the scene holds
        # The skin maps of the current frame, by part key (for AOVs and mask output).
        self.maps: dict[str, dict] = {}
        # Seconds of the last set_frame: blending the skin maps, and everything else it did.
        self.timings = {"maps": 0.0, "update": 0.0}
        # Camera/light values the scene holds now (it is built at frame 0).
        self._written = {**camera_updates(self._timeline, 0), **light_updates(self._timeline, 0)}

    def __repr__(self) -> str:
        verts = sum(len(p.point_ids) for p in self.parts)
        return (f"SceneHandle({self.shot.name}: {len(self.parts)} meshes, {verts} vertices, "
                f"{self.shot.width}x{self.shot.height}, {self.shot.spp} spp)")

    def set_frame(self, geometry, batch_index: int, camera_index: int) -> None:
        """Write frame ``batch_index`` of the rig output into the scene.

        geometry: per mesh (:attr:`Part.mesh_index`) its outputs for a batch of frames,
            world space, points (F, N, 3) float32 (and normals) as drjit tensors: the
            rigs' MeshFrames, then the props' (:func:`pipeline.scene.prop_frames.prop_frames`);
            None for a static prop, which is not written.
        camera_index: frame index into the shot's per-frame camera and light
            data (0 = the shot's first frame), or past the frames a sub-frame's
            (:func:`pipeline.shot.shutter.timeline_index`).
        The render DOFs' values travel with ``geometry`` (:class:`rig.controls.RigFrames`
        ``render_values``; a plain list has none, and the scene keeps its last values).
        """
        import mitsuba as mi

        maps_seconds = 0.0
        t_start = time.perf_counter()
        values = getattr(geometry, "render_values", None)
        writes, skin_gains, layer_gains, lifts = self.targets.frame(values, batch_index) \
            if self.targets and values else ({}, {}, {}, {})
        positions = []
        refined = self._refined_frame(geometry, batch_index)
        for part in self.parts:
            frames = geometry[part.mesh_index]
            if frames is None:  # static: as built
                positions.append(None)
                continue
            n = self._n_points[part.mesh_index]
            # The offset must be opaque: a Python literal would be baked into the
            # gather kernel and force a recompilation every frame.
            offset = dr.opaque(backend.UInt32, batch_index * n * 3)
            points, normals = frames.points.array, None if frames.normals is None else frames.normals.array
            if part.mesh_index in refined:
                points, normals, offset = refined[part.mesh_index]
            idx = part.gather3 + offset
            positions.append(dr.gather(mi.Float, points, idx))
            self.params[f"{part.key}.{KEY_POSITIONS}"] = positions[-1]
            if part.has_normals and normals is not None:
                self.params[f"{part.key}.{KEY_NORMALS}"] = dr.gather(mi.Float, normals, idx)
            if part.skin is not None and (frames.attributes or part.key in skin_gains):
                t_maps = time.perf_counter()
                layers = [_gained(frame_values(frames.attributes, layer, batch_index, n),
                                  layer_gains.get((part.owner or 0, layer))) for layer in ("blush", "wrinkle")]
                strain = None if getattr(frames, "strain", None) is None else dr.gather(  # the cage's, not the refined mesh's
                    mi.Float, frames.strain.array,
                    dr.arange(backend.UInt32, 3 * n) + dr.opaque(backend.UInt32, batch_index * n * 3))
                pallor = frame_values(frames.attributes, "pallor", batch_index, n)
                maps = _scaled_maps(part.skin.frame(*layers, strain=strain, pallor=pallor),
                                    skin_gains.get(part.key, {}))
                for name, key in part.map_keys.items():
                    self.params[key] = maps[name]
                self.maps[part.key] = maps
                dr.sync_thread()  # kernels run asynchronously: count them here, not in the update
                maps_seconds += time.perf_counter() - t_maps
        for hair in self.hair:  # strands ride their mesh's deformed triangles
            frames = None if hair.static else geometry[hair.mesh_index]
            if frames is not None:
                frame = dr.opaque(backend.UInt32, batch_index)  # (opaque: one kernel for every frame)
                lift = dr.opaque(backend.Float, lifts[hair.key]) if hair.key in lifts else None
                points = hair.control_points(frames.points.array, frame, lift)
                self.params[f"{hair.key}.{KEY_CONTROL_POINTS}"] = points
        for volume in self.volumes:  # the skin's scattering albedo follows the maps and the vertices
            t_maps = time.perf_counter()
            albedo = [self.maps[self.parts[i].key]["albedo"] if self.parts[i].key in self.maps else rest
                      for i, rest in zip(volume.part_indices, volume.rest_albedo)]
            values = volume.grid.frame([positions[i] for i in volume.part_indices], albedo)
            for key, value in zip(volume.keys, values):
                self.params[key] = value
            dr.sync_thread()
            maps_seconds += time.perf_counter() - t_maps
        for key, value in writes.items():
            self.params[key] = value
        updates = {**camera_updates(self._timeline, camera_index), **light_updates(self._timeline, camera_index)}
        for key, value in updates.items():
            if not np.array_equal(self._written.get(key), value):  # write only what changed
                self.params[key] = _param_value(value)
                self._written[key] = value
        self.params.update()
        self._camera_index = camera_index
        dr.sync_thread()  # the update's kernels belong to this frame's update time
        total = time.perf_counter() - t_start
        self.timings = {"maps": maps_seconds, "update": total - maps_seconds}

    def _refined_frame(self, geometry, batch_index: int) -> dict:
        """Mesh index -> (points, vertex normals or None, offset 0) of frame ``batch_index``
        of each subdivided mesh, refined from the rig's cage (rig.subdivision.Refinement)."""
        out = {}
        for i, refinement in self.refinements.items():
            frames = geometry[i]
            if frames is None:
                continue
            offset = dr.opaque(backend.UInt32, batch_index * self._n_points[i] * 3)
            normals = None
            if frames.normals is not None and refinement.refined.topology.normals_interpolation in ("vertex",
                                                                                                  "varying"):
                normals = refinement.frame(frames.normals.array, offset)
            out[i] = (refinement.frame(frames.points.array, offset), normals, dr.opaque(backend.UInt32, 0))
        return out

    def render_layers(self, seed: int, aovs=AOV_NAMES) -> tuple[np.ndarray, dict[str, np.ndarray]]:
        """Render the current frame with AOV layers (names of :data:`AOV_NAMES`).

        Returns (RGBA (H, W, 4), {layer: (H, W, C) float32}), layers named as
        ``pipeline.output.image_io.LAYERS`` (:func:`aov_layers`), units and
        spaces as it says. Four passes, each only when needed: the beauty with
        the scene's own integrator; ``albedo`` and ``N`` from an AOV-only pass
        at min(spp, :data:`GUIDE_SPP`) samples per pixel (anti-aliased like the
        beauty, and noise-free enough to guide a denoiser; riding on the
        beauty's samples through Mitsuba's ``aov`` integrator doubled the
        render time); ``Z``, ``distance``, ``P``, ``uv``, the ids and the
        screen-space ``blush`` / ``wrinkle`` masks from one sample per pixel
        (data must not average across an edge: an id or a depth halfway
        between two surfaces is neither); the Cryptomatte types from the first
        hits of min(spp, :data:`CRYPTO_SPP`) camera rays per pixel
        (:meth:`crypto_samples`), ranked by coverage."""
        unknown = [a for a in aovs if a not in AOV_NAMES]
        if unknown:
            raise ValueError(f"unknown AOV(s) {unknown}; known: {', '.join(AOV_NAMES)}")
        rgba = self.render_beauty(seed, self.shot.spp)
        layers = self.render_guides(seed, min(self.shot.spp, GUIDE_SPP), aovs)
        if self.shot.denoise and self.shot.quality == "final":  # the denoiser's own guides (pipeline.scene.guides)
            through = look_through_guides(self, seed, min(self.shot.spp, LOOK_THROUGH_SPP))
            layers.update({DENOISE_GUIDES[k]: v for k, v in through.items()})
        layers.update(self.render_data(seed, aovs))
        types = [a for a in cryptomatte.TYPES if a in aovs]
        if types:
            layers.update(self.crypto_layers([self.crypto_samples(seed, min(self.shot.spp, CRYPTO_SPP))], types))
        return rgba, layers

    # The passes of render_layers, one by one (pipeline.scene.motion_blur renders each sub-frame's).
    def render_beauty(self, seed: int, spp: int) -> np.ndarray:
        """(H, W, 4) float32 linear RGBA of the current state at ``spp`` samples per pixel."""
        import mitsuba as mi

        return np.array(mi.render(self.scene, spp=spp, seed=seed), dtype=np.float32)  # a copy out of drjit

    def render_guides(self, seed: int, spp: int, aovs) -> dict[str, np.ndarray]:
        """The denoiser guides among ``aovs`` (:data:`GUIDE_AOVS`) at ``spp`` samples per pixel;
        {} when none is wanted or ``spp`` is 0."""
        import mitsuba as mi

        guides = [a for a in GUIDE_AOVS if a in aovs]
        if not guides or spp < 1:
            return {}
        img = np.array(mi.render(self.scene, integrator=self._integrator(("guides",)), spp=spp, seed=seed),
                       dtype=np.float32)
        layers, c = {}, 0
        for a, (_, n) in GUIDE_AOVS.items():
            if a in guides:
                layers[a] = img[..., c:c + n]
            c += n
        return layers

    def render_data(self, seed: int, aovs) -> dict[str, np.ndarray]:
        """The one-sample data layers among ``aovs`` (Z, distance, P, uv, ids, masks); {} for none."""
        import mitsuba as mi

        data_aovs = [a for a in aovs if a not in GUIDE_AOVS and a not in cryptomatte.TYPES]
        if not data_aovs:
            return {}
        data = np.array(mi.render(self.scene, integrator=self._integrator(("data",)), spp=1, seed=seed),
                        dtype=np.float32)
        return self._data_layers(data, data_aovs)

    def crypto_layers(self, samples: list[np.ndarray], types) -> dict[str, np.ndarray]:
        """The rank layers of the Cryptomatte ``types`` from :meth:`crypto_samples` arrays, joined
        along the sample axis (several passes' samples are one pixel's)."""
        parts = np.concatenate(samples, axis=-1)
        layers = {}
        for typename in types:
            bits = np.array([0] + [cryptomatte.id_bits(n) for n in self.crypto_names[typename]], np.uint32)
            layers.update(cryptomatte.rank_layers(typename, bits[parts + 1]))
        return layers

    def crypto_header(self, typename: str) -> dict[str, str]:
        """The EXR header attributes of a Cryptomatte type (:func:`pipeline.scene.cryptomatte.header`),
        its manifest naming every object or material of the scene."""
        return cryptomatte.header(typename, self.crypto_names[typename])

    def _part_table(self) -> np.ndarray:
        """Shape index (into :attr:`parts`, then :attr:`hair` past them) by shape registry id,
        -1 for other ids."""
        part_of = np.full(max(self._shape_ids.values(), default=0) + 1, -1, np.int64)
        for i, part in enumerate(self._id_shapes):
            part_of[self._shape_ids[part.key]] = i
        return part_of

    def crypto_samples(self, seed: int, spp: int) -> np.ndarray:
        """(H, W, spp) int32: the shape (part, then curve shape) each of a pixel's ``spp`` camera
        rays hits first, -1 for none.

        One wavefront of H × W × spp rays, sampled as the beauty's are (box
        filter: uniform over the pixel; a lens sample for depth of field; the
        shutter's open time), intersected with the scene; only the hit shape's
        registry id comes back, 4 bytes a sample. The sampler, its seed and the
        order of its draws are the beauty's (Mitsuba 3.9's ``render_sample``), so
        at spp <= :data:`CRYPTO_SPP` these are the beauty's own sample positions
        and a pixel's coverages sum to its alpha exactly (tests/test_cryptomatte.py)."""
        import mitsuba as mi

        sensor = self.scene.sensors()[0]
        w, h = (int(v) for v in sensor.film().crop_size())
        n = w * h * spp
        if self._crypto_sampler is None:  # the beauty's kind (a stratified one draws by sample index)
            self._crypto_sampler = sensor.sampler().clone()
        sampler = self._crypto_sampler
        sampler.set_sample_count(spp)
        sampler.set_samples_per_wavefront(spp)
        sampler.seed(dr.opaque(mi.UInt32, seed), n)  # opaque: no recompilation per frame
        idx = dr.arange(mi.UInt32, n)
        pixel = idx // spp
        pos = mi.Vector2f(mi.Float(pixel % w), mi.Float(pixel // w)) + sampler.next_2d()
        film_sample = pos / mi.ScalarVector2f(w, h)
        aperture_sample = sampler.next_2d()
        ray, _ = sensor.sample_ray(sensor.shutter_open(), 0.5, film_sample, aperture_sample)
        si = self.scene.ray_intersect(ray)
        shape = np.array(dr.select(si.is_valid(), dr.reinterpret_array(mi.UInt32, si.shape), 0), np.int64)
        part_of = self._part_table().astype(np.int32)
        hit = np.where(shape < len(part_of), part_of[np.clip(shape, 0, len(part_of) - 1)], -1)
        return hit.astype(np.int32).reshape(h, w, spp)

    def _integrator(self, which: tuple):
        """An AOV-only ``aov`` integrator (cached): ``("guides",)`` for albedo and normals,
        ``("data",)`` for the one-sample data pass."""
        import mitsuba as mi

        hit = self._integrators.get(which)
        if hit is None:
            table = GUIDE_AOVS if which == ("guides",) else DATA_PASS
            hit = mi.load_dict({"type": "aov", "aovs": ",".join(f"{k}:{v}" for k, (v, _) in table.items())})
            self._integrators[which] = hit
        return hit

    def _depths(self, position: np.ndarray, hit: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(Z, distance), each (H, W, 1) float32, of world points ``position`` (H, W, 3):
        camera-space depth (the distance from the camera's position along its view
        axis, USD's -Z, positive in front) and the straight distance from the camera's
        position (the pinhole; the lens centre with depth of field); 0 where ``hit``
        (H, W) is False."""
        world_from_camera = self._timeline.camera.world_from_camera[self._camera_index]
        eye = world_from_camera[:3, 3]
        forward = -world_from_camera[:3, 2] / np.linalg.norm(world_from_camera[:3, 2])
        offset = position.astype(np.float64) - eye
        z = np.where(hit, offset @ forward, 0.0)
        distance = np.where(hit, np.linalg.norm(offset, axis=-1), 0.0)
        return z[..., None].astype(np.float32), distance[..., None].astype(np.float32)

    def _data_layers(self, data: np.ndarray, wanted) -> dict[str, np.ndarray]:
        """Z, distance, P, uv, ids and screen-space masks from the data pass (channels: DATA_PASS order)."""
        ch, c = {}, 0
        for k, (_, n) in DATA_PASS.items():
            ch[k] = data[..., c:c + n]
            c += n
        shape = np.rint(ch["shape"][..., 0]).astype(np.int64)  # registry id of the hit shape, 0 = none
        part_of = self._part_table()
        hit = part_of[np.clip(shape, 0, len(part_of) - 1)]
        out = {}
        if "Z" in wanted or "distance" in wanted:
            z, distance = self._depths(ch["position"], hit >= 0)
            out.update({k: v for k, v in (("Z", z), ("distance", distance)) if k in wanted})
        if "P" in wanted:
            out["P"] = np.where(hit[..., None] >= 0, ch["position"], 0.0).astype(np.float32)
        uv_usd = np.zeros(hit.shape + (2,), np.float32)
        for i, part in enumerate(self.parts):
            sel = hit == i
            if sel.any() and part.tile is not None:
                m = ch["uv"][sel]
                uv_usd[sel] = np.column_stack([m[:, 0] + part.tile[0], 1.0 - m[:, 1] + part.tile[1]])
        strands = hit >= len(self.parts)  # a curve's own: u along it (Mitsuba's v), v around it (its u)
        uv_usd[strands] = ch["uv"][strands][:, ::-1]
        if "uv" in wanted:
            out["uv"] = uv_usd
        if "objectId" in wanted:
            ids = np.array([self.object_id_of[p.key] for p in self._id_shapes], np.float32)
            out["objectId"] = np.where(hit >= 0, ids[np.maximum(hit, 0)], 0.0)[..., None].astype(np.float32)
        if "materialId" in wanted:
            ids = np.array([self.material_id_of[p.key] for p in self._id_shapes], np.float32)
            out["materialId"] = np.where(hit >= 0, ids[np.maximum(hit, 0)], 0.0)[..., None].astype(np.float32)
        for mask in ("blush", "wrinkle"):
            if mask not in wanted:
                continue
            m = np.zeros(hit.shape, np.float32)
            for i, part in enumerate(self.parts):
                maps = self.maps.get(part.key)
                sel = hit == i
                if part.skin is None or not sel.any():
                    continue
                tex = np.array(maps[f"{mask}_mask"]) if maps else None
                if tex is None:
                    continue
                rc = part.skin.mask_layout.texel_of_uv(uv_usd[sel])
                m[sel] = tex[rc[:, 0], rc[:, 1]]
            out[mask] = m[..., None]
        return out



__all__ = ["SceneHandle", "Part", "Volume", "AOV_NAMES", "GUIDE_AOVS", "GUIDE_SPP", "DENOISE_GUIDES", "DATA_PASS", "CRYPTO_SPP",
           "aov_layers"]
