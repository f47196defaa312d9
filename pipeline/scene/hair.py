"""The shot's curves (:mod:`pipeline.shot.curves`) as Mitsuba curve shapes, and their
per-frame control points.

Build (:func:`hair_shapes`): each BasisCurves prim becomes one Mitsuba ``bsplinecurve``
or ``linearcurve`` per pigment group (the ``hair`` BSDF, :mod:`shading.hair`, is one per
shape, so strands are grouped by their melanin or colour quantised to
:data:`PIGMENT_LEVELS` levels over the prim's range; a bound material makes one group
with its UsdPreviewSurface), its control points converted to B-splines by
:mod:`pipeline.scene.curve_basis`. Mitsuba 3.9 loads curves only from a text file (one
"x y z radius" line per control point, a blank line between curves): written to a
temporary folder, loaded, deleted.

A mesh rendered subdivided (:mod:`rig.subdivision`) is not where its cage is: each bound
strand is moved along its root normal onto the refined rest surface (:func:`root_offsets`:
the nearest hit of the normal line through the root on the refined triangles of its cage
face and the faces around it), and carried by the cage's triangle from there.

Per frame (:meth:`HairPart.control_points`): a strand bound to a character's mesh is
carried by it (:class:`rig.strands.StrandBinding` over the rig's world points), then
the basis stencil makes Mitsuba's control points; the handle writes them through
``mi.traverse`` (``control_points``: x, y, z, radius per point). Free curves are static.

Spaces: world space, stage units (Mitsuba's shapes have an identity ``to_world``).
"""

from __future__ import annotations

import re
import tempfile
import warnings
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from pipeline.scene.curve_basis import Stencil, stencil
from rig import backend
from rig.backend import dr
from rig.strands import StrandBinding, root_points, tangent_frames
from shading.hair import hair_bsdf
from shading.materials import bsdf_for

KEY_CONTROL_POINTS = "control_points"  # Mitsuba 3.9's curve parameter: (x, y, z, radius) per point
PIGMENT_LEVELS = 6  # per pigment channel and prim: a BSDF (a shape) per level combination in use
MIN_RADIUS = 1e-6  # a converted width can dip below 0 between steep widths: clamped


@dataclass
class HairPart:
    """One Mitsuba curve shape: a pigment group of one curves prim.

    key: its id in the scene; curves_path: the prim; mesh_index: the mesh (into the
    scene's per-frame geometry) its strands ride, or the curves' own entry there when the
    rig skins them (their own joint influences), None for static curves; binding: the
    group's :class:`StrandBinding` (None when skinned or static); taps: [(UInt32 index into
    the group's points (or the skinned prim's), Float weight)] the basis stencil's K taps;
    radius: (M,) Float per control point; num_points: the skinned prim's points (N);
    colour: (3,) the group's mean displayColor when that is its pigment (a ``tint`` DOF
    scales it), else None; material: the bound material's path, or None."""

    key: str
    curves_path: str
    strands: int
    mesh_index: int | None = None
    binding: StrandBinding | None = None
    taps: tuple = ()
    radius: object = None
    num_points: int = 0
    colour: np.ndarray | None = None
    material: str | None = None

    @property
    def static(self) -> bool:
        return self.mesh_index is None

    def control_points(self, points, frame, lift=None) -> object:
        """Flat Float (4M,) control points at frame ``frame`` (an opaque UInt32) of the world
        ``points`` (the rig's flat (F, N, 3) Float of the bound mesh, or of the skinned curves);
        ``lift``: None or an opaque Float, a bound group's lift (:meth:`StrandBinding.carry`)."""
        if self.binding is not None:
            source, base = dr.ravel(self.binding.carry(points, frame, lift)), 0
        else:
            source, base = points, frame * self.num_points
        out = None
        for index, weight in self.taps:
            term = dr.gather(backend.Array3f, source, index + base) * weight
            out = term if out is None else out + term
        return dr.ravel(backend.Array4f(out.x, out.y, out.z, self.radius))


def hair_shapes(shot, mesh_paths: list[str], rest_points: list[np.ndarray],
                surfaces=None) -> tuple[dict, list[HairPart]]:
    """({scene key: loaded Mitsuba shape}, [HairPart]) for every curves prim of ``shot``.

    mesh_paths / rest_points: the scene's meshes in mesh-index order and their world rest
    points (N, 3), for strands bound to one; a binding to a mesh the scene does not hold
    (a prop or an unrendered mesh) is warned about and the curves render unbound.
    surfaces: per mesh index None (rendered as its cage) or its refined rest surface
    (:func:`refined_surface`), which the strands' roots are moved onto (:func:`root_offsets`)."""
    import mitsuba as mi

    shapes, parts = {}, []
    with tempfile.TemporaryDirectory(prefix="facerender-curves-") as folder:
        for curves in getattr(shot, "curves", ()):
            mesh_index, skinned = None, curves.path in mesh_paths  # (the rig skins it: its own influences)
            if skinned:
                mesh_index = mesh_paths.index(curves.path)
                if curves.binding is not None:
                    warnings.warn(f"{curves.path}: skinned through UsdSkel and bound to {curves.binding.mesh}; "
                                  "the skinning is used")
            elif curves.binding is not None:
                if curves.binding.mesh in mesh_paths:
                    mesh_index = mesh_paths.index(curves.binding.mesh)
                else:
                    warnings.warn(f"{curves.path}: bound to {curves.binding.mesh}, which is not a character's "
                                  "mesh in this shot; rendered where authored, not moved with it")
            for g, strands in enumerate(_pigment_groups(curves)):
                key = re.sub(r"[^A-Za-z0-9_]", "_", f"{curves.path}_hair{g}").strip("_")
                surface = None if mesh_index is None or surfaces is None else surfaces[mesh_index]
                part, shape = _group_shape(shot, curves, strands, key, mesh_index, skinned,
                                           None if mesh_index is None else rest_points[mesh_index], Path(folder),
                                           surface)
                shapes[key] = mi.load_dict(shape)
                parts.append(part)
    return shapes, parts


def _group_shape(shot, curves, strands: np.ndarray, key: str, mesh_index, skinned: bool, rest, folder: Path,
                 surface=None):
    """(HairPart, Mitsuba shape dict) of the strands ``strands`` (indices) of ``curves``;
    ``surface``: the bound mesh's refined rest surface (:func:`hair_shapes`) or None."""
    starts = np.concatenate([[0], np.cumsum(curves.counts)[:-1]])
    counts = curves.counts[strands]
    ids = np.concatenate([np.arange(starts[s], starts[s] + curves.counts[s]) for s in strands])
    world = curves.world_points[ids]
    if mesh_index is not None and not skinned and surface is not None:  # onto the rendered surface
        b = curves.binding
        offsets = root_offsets(rest, b.corners[strands], b.barycentric[strands], b.face[strands], *surface)
        frames = tangent_frames(*(rest[b.corners[strands][:, i]].astype(np.float64) for i in range(3)))
        world = world + np.repeat(offsets[:, None] * frames[:, 2], counts, axis=0)
    else:
        offsets = None
    st: Stencil = stencil(counts, curves.curve_type, curves.basis, curves.wrap)
    radius = np.maximum(st.apply(curves.widths[ids].astype(np.float64) / 2), MIN_RADIUS)
    control = np.column_stack([st.apply(world), radius])
    lines, at = [], 0
    for n in st.lengths:
        lines += [" ".join(f"{v:.9g}" for v in row) for row in control[at:at + n]] + [""]
        at += n
    file = folder / f"{key}.txt"
    file.write_text("\n".join(lines))
    binding = None
    index = ids[st.index] if skinned else st.index  # skinned: into the prim's own points, as the rig outputs them
    if mesh_index is not None and not skinned:
        b = curves.binding
        binding = StrandBinding.at_rest(rest, b.corners[strands], b.barycentric[strands], curves.world_points[ids],
                                        counts, offsets)
    taps = tuple((backend.UInt32(index[:, k].astype(np.uint32)), backend.Float(st.weight[:, k].astype(np.float32)))
                 for k in range(st.index.shape[1]))
    colour, material = None, curves.material if curves.material in shot.materials else None
    if material is None and curves.eumelanin is None and curves.pheomelanin is None and curves.colour is not None:
        colour = np.mean(curves.colour[strands], axis=0).astype(np.float64)
    part = HairPart(key, curves.path, len(strands), mesh_index, binding, taps,
                    backend.Float(radius.astype(np.float32)), len(curves.points), colour, material)
    return part, {"type": st.shape, "filename": str(file), "bsdf": _bsdf(shot, curves, strands)}


def refined_surface(cage, topology, face_parent: np.ndarray, rest_world: np.ndarray) -> tuple:
    """(points (M, 3) world, triangles (T, 3) point indices, cage face (T,), per cage face the
    cage faces sharing a point with it) of a refined mesh (``cage``: its cage's MeshTopology,
    ``topology``: the refined one, ``face_parent`` its faces' cage faces, ``rest_world`` (M, 3)
    its world rest points), for :func:`root_offsets`: faces fanned as the renderer fans them."""
    from scipy import sparse

    from shading.uv_layout import fan_triangles

    faces = np.arange(len(topology.face_vertex_counts))
    corners = fan_triangles(topology, faces)
    fvi = np.asarray(topology.face_vertex_indices, np.int64)
    face_of = np.repeat(faces, np.maximum(np.asarray(topology.face_vertex_counts, np.int64) - 2, 0))
    counts = np.asarray(cage.face_vertex_counts, np.int64)
    points = np.asarray(cage.face_vertex_indices, np.int64)
    incidence = sparse.csr_matrix((np.ones(len(points)), (np.repeat(np.arange(len(counts)), counts), points)),
                                  shape=(len(counts), int(points.max()) + 1 if len(points) else 0))
    adjacency = (incidence @ incidence.T).tocsr()  # faces sharing a point
    neighbours = [adjacency.indices[adjacency.indptr[f]:adjacency.indptr[f + 1]] for f in range(len(counts))]
    return rest_world, fvi[corners], np.asarray(face_parent, np.int64)[face_of], neighbours


def root_offsets(rest: np.ndarray, corners: np.ndarray, barycentric: np.ndarray, faces: np.ndarray,
                 points: np.ndarray, triangles: np.ndarray, parents: np.ndarray, neighbours) -> np.ndarray:
    """(C,) float64 signed distances along each root's cage-triangle normal (stage units) from
    the root on the cage (``rest`` (N, 3) points; ``corners`` (C, 3), ``barycentric`` (C, 2),
    cage ``faces`` (C,)) to the refined surface (``points`` (M, 3), ``triangles`` (T, 3), their
    cage faces ``parents`` (T,), ``neighbours`` per cage face: :func:`refined_surface`): the
    nearest hit of the normal line on the refined triangles of the root's face and the faces
    around it; where it hits none, the nearest of those triangles' corners, along the normal."""
    frames = tangent_frames(*(rest[corners[:, i]].astype(np.float64) for i in range(3)))
    roots, normals = root_points(rest, corners, barycentric), frames[:, 2]
    out = np.zeros(len(roots))
    order = np.argsort(parents, kind="stable")
    first = np.searchsorted(parents[order], np.arange(len(neighbours) + 1))
    for f in np.unique(faces):  # the roots of one cage face against its neighbourhood's triangles
        mine = np.flatnonzero(faces == f)
        tri = triangles[np.concatenate([order[first[g]:first[g + 1]] for g in neighbours[f]])]
        if len(tri) == 0:
            continue
        a, b, d = (points[tri[:, i]].astype(np.float64)[None] for i in range(3))
        t = _line_hits(roots[mine, None], normals[mine, None], a, b - a, d - a)  # (R, T)
        nearest = np.take_along_axis(t, np.argmin(np.abs(t), axis=1)[:, None], axis=1)[:, 0]
        corners_off = points[np.unique(tri)].astype(np.float64)[None] - roots[mine, None]  # (R, K, 3)
        closest = np.argmin(np.linalg.norm(corners_off, axis=2), axis=1)
        along = np.einsum("rj,rj->r", corners_off[np.arange(len(mine)), closest], normals[mine])
        out[mine] = np.where(np.isfinite(nearest), nearest, along)
    return out


def _line_hits(origin, direction, v0, e1, e2) -> np.ndarray:
    """(R, T) the parameter t of the lines origin + t · direction ((R, 1, 3) each) where they cross
    each triangle (v0, v0 + e1, v0 + e2) ((1, T, 3) each), inf where they miss (Möller–Trumbore,
    both sides of the triangle)."""
    p = np.cross(direction, e2)
    det = np.sum(e1 * p, axis=-1)
    ok = np.abs(det) > 1e-14
    inv = np.where(ok, 1.0 / np.where(ok, det, 1.0), 0.0)
    s = origin - v0
    u = np.sum(s * p, axis=-1) * inv
    q = np.cross(s, e1)
    v = np.sum(q * direction, axis=-1) * inv
    t = np.sum(e2 * q, axis=-1) * inv
    eps = 1e-9
    hit = ok & (u >= -eps) & (v >= -eps) & (u + v <= 1 + eps)
    return np.where(hit, t, np.inf)


def _pigment_groups(curves) -> list[np.ndarray]:
    """Strand indices of each pigment group (one group with a material or one pigment)."""
    c = len(curves.counts)
    if curves.material is not None:
        return [np.arange(c)]
    channels = [v for v in (curves.eumelanin, curves.pheomelanin) if v is not None]
    if not channels and curves.colour is not None:
        channels = [curves.colour[:, i] for i in range(3)]
    if not channels:
        return [np.arange(c)]
    codes = np.zeros(c, np.int64)
    for values in channels:
        lo, hi = float(values.min()), float(values.max())
        level = np.zeros(c, np.int64) if hi - lo < 1e-6 else \
            np.minimum((values - lo) / (hi - lo) * PIGMENT_LEVELS, PIGMENT_LEVELS - 1).astype(np.int64)
        codes = codes * PIGMENT_LEVELS + level
    return [np.flatnonzero(codes == code) for code in np.unique(codes)]


def _bsdf(shot, curves, strands: np.ndarray) -> dict:
    """The group's BSDF: the bound material's, else the hair BSDF at the group's mean pigment."""
    if curves.material is not None:
        material = shot.materials.get(curves.material)
        if material is not None:
            return bsdf_for(material, (), shot.quality, None)
    mean = (lambda v: None if v is None else float(np.mean(v[strands])))
    colour = None if curves.colour is None else np.mean(curves.colour[strands], axis=0)
    return hair_bsdf(mean(curves.eumelanin), mean(curves.pheomelanin), colour)


__all__ = ["HairPart", "hair_shapes", "refined_surface", "root_offsets", "KEY_CONTROL_POINTS", "PIGMENT_LEVELS"]
