"""The Mitsuba scene of a shot and the one handle on its per-frame state.

Built once per process from a resolved :class:`~pipeline.shot.Shot` and a
:class:`~rig.rig.Rig`: one Mitsuba mesh per (USD mesh, material subset), with
its faces triangulated and its vertices compacted once. Per frame,
:meth:`SceneHandle.set_frame` gathers the subset's vertices out of the rig's
world-space output, writes them through ``mi.traverse`` parameters and calls
``update()`` once. Mitsuba's parameter key names live only in this module
(they change between releases).

Spaces: the rig hands over world-space points/normals; Mitsuba meshes are
stored in world space (identity ``to_world``). Mitsuba's camera looks down +Z
with +X to the left; USD's looks down -Z with +X to the right, i.e. the two
differ by a half turn about Y (:data:`MITSUBA_FROM_USD_CAMERA`).
"""

from __future__ import annotations

import re
from dataclasses import dataclass

import numpy as np

from rig import backend
from rig.backend import dr
from pipeline.shot import Light, Shot
from shading.materials import bsdf_for, vertex_attribute

# Half turn about Y: Mitsuba camera/light local frame -> USD's.
MITSUBA_FROM_USD_CAMERA = np.diag([-1.0, 1.0, -1.0, 1.0])

# Mitsuba 3.9 parameter names (see module docstring).
KEY_POSITIONS = "vertex_positions"
KEY_NORMALS = "vertex_normals"
KEY_FACES = "faces"
KEY_SENSOR_TO_WORLD = "sensor.to_world"


def triangulate(face_vertex_counts: np.ndarray, face_vertex_indices: np.ndarray,
                faces: np.ndarray | None = None) -> np.ndarray:
    """Fan-triangulate polygons. Returns (T, 3) int64 point indices.

    faces: optional face indices to keep (a GeomSubset); default all faces.
    Winding is kept (USD's default right-handed, counter-clockwise front)."""
    counts = np.asarray(face_vertex_counts, dtype=np.int64)
    indices = np.asarray(face_vertex_indices, dtype=np.int64)
    starts = np.concatenate([[0], np.cumsum(counts)[:-1]])
    if faces is not None:
        counts, starts = counts[faces], starts[faces]
    tris = []
    for k in range(1, int(counts.max(initial=0)) - 1):
        sel = counts > k + 1
        s = starts[sel]
        tris.append(np.stack([indices[s], indices[s + k], indices[s + k + 1]], axis=1))
    if not tris:
        return np.zeros((0, 3), dtype=np.int64)
    # Keep each face's triangles together (stable order helps debugging, not correctness).
    return np.concatenate(tris, axis=0)


@dataclass
class _Part:
    """One Mitsuba mesh: a material group of one rig mesh."""

    key: str
    mesh_index: int  # into rig.meshes / the rig's per-mesh outputs
    point_ids: np.ndarray  # (V,) rig point index of each Mitsuba vertex
    gather3: object  # UInt32 (3V,): flat xyz offsets into one frame's (N, 3) array
    has_normals: bool


def _safe_key(text: str) -> str:
    return re.sub(r"[^A-Za-z0-9_]", "_", text).strip("_")


def _emitter(light: Light) -> dict | None:
    m = light.world_from_light
    rgb = {"type": "rgb", "value": list(light.rgb)}
    if light.kind == "DistantLight":
        direction = -m[:3, 2]  # UsdLux lights shine down their local -Z
        return {"type": "directional", "direction": (direction / np.linalg.norm(direction)).tolist(),
                "irradiance": rgb}
    if light.kind == "DomeLight":
        return {"type": "constant", "radiance": rgb}
    import mitsuba as mi

    # Area lights: Mitsuba's shapes face +Z, UsdLux's emit towards -Z. A half
    # turn about X (diag(1, -1, -1)) maps one onto the other.
    if light.kind == "SphereLight":
        r = max(light.params["radius"], 1e-4)
        return {"type": "sphere", "center": m[:3, 3].tolist(), "radius": r,
                "emitter": {"type": "area", "radiance": rgb}}
    if light.kind == "RectLight":
        scale = np.diag([light.params["width"] / 2, -light.params["height"] / 2, -1.0, 1.0])
        return {"type": "rectangle", "to_world": mi.ScalarTransform4f(m @ scale),
                "emitter": {"type": "area", "radiance": rgb}}
    if light.kind == "DiskLight":
        r = light.params["radius"]
        return {"type": "disk", "to_world": mi.ScalarTransform4f(m @ np.diag([r, -r, -1.0, 1.0])),
                "emitter": {"type": "area", "radiance": rgb}}
    return None


class SceneHandle:
    """The Mitsuba scene plus everything needed to move it to another frame."""

    def __init__(self, scene, params, parts: list[_Part], shot: Shot, n_points: list[int]):
        self.scene = scene
        self.params = params
        self.parts = parts
        self.shot = shot
        self._n_points = n_points
        self._camera_index = 0

    def __repr__(self) -> str:
        verts = sum(len(p.point_ids) for p in self.parts)
        return (f"SceneHandle({self.shot.name}: {len(self.parts)} meshes, {verts} vertices, "
                f"{self.shot.width}x{self.shot.height}, {self.shot.spp} spp)")

    def set_frame(self, geometry, batch_index: int, camera_index: int) -> None:
        """Write frame ``batch_index`` of the rig output into the scene.

        geometry: the rig's per-mesh outputs for a batch of frames, world space,
            points (F, N, 3) float32 (and normals) as drjit tensors.
        camera_index: index into ``shot.camera.world_from_camera``.
        """
        import mitsuba as mi

        for part in self.parts:
            frames = geometry[part.mesh_index]
            n = self._n_points[part.mesh_index]
            # The offset must be opaque: a Python literal would be baked into the
            # gather kernel and force a recompilation every frame.
            offset = dr.opaque(backend.UInt32, batch_index * n * 3)
            idx = part.gather3 + offset
            self.params[f"{part.key}.{KEY_POSITIONS}"] = dr.gather(mi.Float, frames.points.array, idx)
            if part.has_normals and frames.normals is not None:
                self.params[f"{part.key}.{KEY_NORMALS}"] = dr.gather(mi.Float, frames.normals.array, idx)
        cams = self.shot.camera.world_from_camera
        if camera_index != self._camera_index and not np.array_equal(cams[camera_index], cams[self._camera_index]):
            self.params[KEY_SENSOR_TO_WORLD] = mi.Transform4f(cams[camera_index] @ MITSUBA_FROM_USD_CAMERA)
        self._camera_index = camera_index
        self.params.update()

    def render(self, seed: int) -> np.ndarray:
        """Render the current frame. Returns (H, W, 4) float32 linear RGBA."""
        import mitsuba as mi

        img = mi.render(self.scene, spp=self.shot.spp, seed=seed)
        return np.array(img, dtype=np.float32)  # np.array copies out of drjit memory


def build_scene(shot: Shot, rig) -> SceneHandle:
    """Mitsuba scene for ``shot`` with the rig's meshes at their rest pose."""
    import mitsuba as mi

    mi.set_variant(backend.MITSUBA_VARIANT)
    scene_dict: dict = {
        "type": "scene",
        # hide_emitters: alpha is coverage (with a visible dome every pixel would
        # count as covered); the dome still lights the face.
        "integrator": {"type": "path", "max_depth": shot.max_depth, "hide_emitters": True},
        "sensor": {
            "type": "perspective",
            "fov": shot.camera.fov_x, "fov_axis": "x",
            "near_clip": shot.camera.near, "far_clip": shot.camera.far,
            "to_world": mi.ScalarTransform4f(shot.camera.world_from_camera[0] @ MITSUBA_FROM_USD_CAMERA),
            # Box filter: no splatting across pixels, so frames are repeatable.
            "film": {"type": "hdrfilm", "width": shot.width, "height": shot.height,
                     "pixel_format": "rgba", "rfilter": {"type": "box"}},
            "sampler": {"type": "independent"},
        },
    }
    for i, light in enumerate(shot.lights):
        emitter = _emitter(light)
        if emitter is not None:
            scene_dict[f"light_{i}_{_safe_key(light.path)}"] = emitter
    if not shot.lights:
        scene_dict["light_default"] = {"type": "constant", "radiance": {"type": "rgb", "value": [0.2] * 3}}

    parts: list[_Part] = []
    n_points = []
    for mesh_index, mesh in enumerate(rig.meshes):
        n = len(mesh.rest_points)
        n_points.append(n)
        world = mesh.world_from_mesh
        rest_world = mesh.rest_points.astype(np.float64) @ world[:3, :3].T + world[:3, 3]
        groups = dict(mesh.subsets)
        covered = np.zeros(len(mesh.face_vertex_counts), dtype=bool)
        for faces in groups.values():
            covered[faces] = True
        if not covered.all():
            groups["_unassigned"] = np.nonzero(~covered)[0]
        # Per-point normals go to Mitsuba as vertex normals; faceVarying normals
        # would need split vertices, so such meshes shade with face normals for now.
        has_normals = mesh.rest_normals is not None and mesh.normals_interpolation in ("vertex", "varying")
        for name, faces in groups.items():
            tris = triangulate(mesh.face_vertex_counts, mesh.face_vertex_indices, faces)
            if len(tris) == 0:
                continue
            if mesh.orientation == "leftHanded":  # clockwise front faces: flip to Mitsuba's CCW
                tris = tris[:, ::-1]
            point_ids, local = np.unique(tris.ravel(), return_inverse=True)
            material_path = mesh.subset_materials.get(name) if name in mesh.subset_materials else mesh.material
            material = shot.materials.get(material_path)
            wanted = {material.diffuse_primvar, material.opacity_primvar} if material else set()
            attributes = {k: v for k, v in mesh.vertex_primvars.items() if k in wanted}
            props = mi.Properties()
            props["bsdf"] = mi.load_dict(bsdf_for(material, attributes))
            key = _safe_key(f"{mesh.path}_{name}")
            mm = mi.Mesh(key, len(point_ids), len(tris), props, has_vertex_normals=has_normals,
                         has_vertex_texcoords=False)
            for primvar, values in attributes.items():
                values = values[point_ids].reshape(len(point_ids), -1)
                mm.add_attribute(vertex_attribute(primvar), values.shape[1], values.ravel().tolist())
            mp = mi.traverse(mm)
            mp[KEY_FACES] = mi.UInt32(local.astype(np.uint32))
            mp[KEY_POSITIONS] = mi.Float(rest_world[point_ids].astype(np.float32).ravel())
            if has_normals:
                nrm = mesh.rest_normals[point_ids] @ np.linalg.inv(world[:3, :3])
                nrm /= np.maximum(np.linalg.norm(nrm, axis=1, keepdims=True), 1e-12)
                mp[KEY_NORMALS] = mi.Float(nrm.astype(np.float32).ravel())
            mp.update()
            scene_dict[key] = mm
            gather3 = (3 * point_ids[:, None] + np.arange(3)).ravel().astype(np.uint32)
            parts.append(_Part(key, mesh_index, point_ids, backend.UInt32(gather3), has_normals))
    scene = mi.load_dict(scene_dict)
    return SceneHandle(scene, mi.traverse(scene), parts, shot, n_points)
