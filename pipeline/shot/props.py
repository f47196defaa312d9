"""Geometry outside the characters, read once into plain data (:class:`Prop`).

Every ``UsdGeom.Mesh`` that no SkelRoot holds — props, a set, a backdrop — and every
instance of one: native instances (``instanceable`` prims, walked as instance proxies)
and each instance of a ``UsdGeom.PointInstancer``'s prototypes. A mesh is rendered
when it is active, defined, visible (``ComputeVisibility``, per frame where it varies)
and of purpose ``default`` or ``render`` (``guide`` and ``proxy`` are not).

Point instancers are flattened: each (instance, prototype mesh) becomes its own Prop
in world space, so a scene of many instances holds many meshes (no Mitsuba
``shapegroup``; see the README). An instance whose prototype index changes over the
shot is one Prop per prototype it takes, each visible at its frames.

Spaces and units: a Prop's ``topology`` is read as the character's meshes are
(:class:`rig.character.MeshTopology`, mesh space, stage units) with its
``world_from_mesh`` at the shot's first frame (column-vector float64). What changes
over the shot is kept per shot frame (index ``frame - frame_start``): world
transforms, mesh-space points and normals, visibility. A static Prop has none of
them and is built once.
"""

from __future__ import annotations

import contextlib
import warnings
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
from pxr import Tf, Usd, UsdGeom, UsdSkel

from pipeline.shot.data import ShotError, shot_error
from rig.character import MeshTopology
from rig.errors import RigError
from rig.transforms import from_usd_matrix
from rig.usd_import import check_attribute_types, read_mesh_topology

RENDER_PURPOSES = ("default", "render")


@dataclass(frozen=True)
class Prop:
    """One mesh outside the characters, as the renderer needs it.

    topology: the mesh at the shot's first frame (``path`` is its name in the scene:
        the prim path, or ``<instancer>[i]/<prototype path>`` for a point instance).
    double_sided: USD's ``doubleSided`` (both faces render; a one-sided back face is black).
    world_from_mesh: (F, 4, 4) float64 per shot frame, or None when it is static.
    points: (F, N, 3) float32 mesh-space points per shot frame, or None when static.
    normals: (F, N, 3) float32 mesh-space normals per shot frame, or None when static.
    visible: (F,) bool per shot frame, or None when visible at every frame.
    """

    topology: MeshTopology
    double_sided: bool = False
    world_from_mesh: np.ndarray | None = None
    points: np.ndarray | None = None
    normals: np.ndarray | None = None
    visible: np.ndarray | None = None

    @property
    def path(self) -> str:
        return self.topology.path

    @property
    def animated(self) -> bool:
        return any(v is not None for v in (self.world_from_mesh, self.points, self.normals, self.visible))

    def world_frames(self, indices) -> tuple[np.ndarray, np.ndarray | None]:
        """(points (F, N, 3), normals (F, N, 3) or None), float32 world space, at shot frame
        ``indices`` (0 = the first frame). At a frame where it is invisible every point
        sits on the first one: no triangle has an area, so no ray hits it."""
        idx = np.asarray(indices, np.int64)
        topo = self.topology
        pts = self.points[idx] if self.points is not None else np.broadcast_to(topo.rest_points, (len(idx),) +
                                                                               topo.rest_points.shape)
        world = self.world_from_mesh[idx] if self.world_from_mesh is not None else \
            np.broadcast_to(topo.world_from_mesh, (len(idx), 4, 4))
        out = np.einsum("fij,fnj->fni", world[:, :3, :3], pts.astype(np.float64)) + world[:, None, :3, 3]
        nrm = None
        if topo.rest_normals is not None and topo.normals_interpolation in ("vertex", "varying"):
            n = self.normals[idx] if self.normals is not None else np.broadcast_to(
                topo.rest_normals, (len(idx),) + topo.rest_normals.shape)
            inv_t = np.transpose(np.linalg.inv(world[:, :3, :3]), (0, 2, 1))  # normals: inverse transpose
            nrm = np.einsum("fij,fnj->fni", inv_t, n.astype(np.float64))
            nrm /= np.maximum(np.linalg.norm(nrm, axis=-1, keepdims=True), 1e-12)
        if self.visible is not None:
            hidden = ~self.visible[idx]
            out[hidden] = out[hidden][:, :1]
        return out.astype(np.float32), None if nrm is None else nrm.astype(np.float32)


def read_props(path: Path, stage: Usd.Stage, times: np.ndarray) -> tuple[Prop, ...]:
    """Every renderable mesh outside the SkelRoots at the shot's ``times`` ((F,) time
    codes, one per frame), in stage order. Raises ShotError naming the file, the prim
    and the value; warns, naming the prim, about gprims it does not render."""
    times = np.asarray(times, np.float64)
    caches = [UsdGeom.XformCache(float(t)) for t in times]
    props: list[Prop] = []
    it = iter(Usd.PrimRange.Stage(stage, Usd.TraverseInstanceProxies()))
    for prim in it:
        if prim.IsA(UsdSkel.Root):
            it.PruneChildren()  # the characters: rig/
            continue
        if not prim.IsA(UsdGeom.Imageable):
            continue
        imageable = UsdGeom.Imageable(prim)
        if imageable.ComputePurpose() not in RENDER_PURPOSES:
            it.PruneChildren()  # a guide or proxy subtree: never rendered
            continue
        if prim.IsA(UsdGeom.PointInstancer):
            it.PruneChildren()  # its prototypes render through it
        if prim.IsA(UsdGeom.PointInstancer) or prim.IsA(UsdGeom.Mesh):
            with _reading(path, prim):
                found = _prim_props(path, stage, prim, times, caches)
            for prop in found:
                _check_world_points(path, prop, times)
            props += found
        elif prim.IsA(UsdGeom.Gprim) and not prim.IsA(UsdGeom.BasisCurves):  # (curves: shot/curves.py)
            warnings.warn(f"{path}: {prim.GetPath()}: {prim.GetTypeName()} outside a SkelRoot is not rendered "
                          "(of the gprims, only Mesh and BasisCurves prims are)")
    return tuple(props)


def _prim_props(path: Path, stage, prim, times, caches) -> list[Prop]:
    """The Props of one PointInstancer or Mesh prim (none for a mesh invisible throughout)."""
    if prim.IsA(UsdGeom.PointInstancer):
        return _instancer_props(path, stage, UsdGeom.PointInstancer(prim), times, caches)
    visible = _visibility(prim, times)
    if visible is not None and not visible.any():
        return []
    prop = _mesh_prop(path, prim, times, caches)
    return [] if prop is None else [replace(prop, visible=visible)]


@contextlib.contextmanager
def _reading(path: Path, prim):
    """A value pxr itself refuses to compute (an xformOp of the wrong type: Tf.ErrorException)
    or one the characters' checks refuse (RigError) is a ShotError naming the file and the
    prim, not a traceback."""
    try:
        yield
    except RigError as exc:  # (the checks shared with the characters' reader)
        raise ShotError(str(exc)) from None
    except Tf.ErrorException as exc:
        text = " ".join(str(exc).split())
        raise shot_error(path, prim.GetPath(), f"cannot be read: {text[-300:]}") from None


def _check_world_points(path: Path, prop: Prop, times, chunk: int = 64) -> None:
    """ShotError when the prop's world-space points are not finite in float32 at some frame
    (a huge transform of huge points): checked here, before the first frame renders."""
    frames = len(times) if prop.animated else 1
    for start in range(0, frames, chunk):
        idx = np.arange(start, min(frames, start + chunk))
        with np.errstate(over="ignore", invalid="ignore"):
            points, _ = prop.world_frames(idx)
        bad = ~np.isfinite(points).all(axis=(1, 2))
        if bad.any():
            f = int(idx[np.flatnonzero(bad)[0]])
            raise shot_error(path, prop.path, f"its world-space points are not finite in float32 at time code "
                             f"{times[f]:g} (a transform or point beyond ±3.4e38)")


def _visibility(prim, times) -> np.ndarray | None:
    """(F,) bool where the prim's computed visibility varies over the shot, all False
    when it is invisible throughout, None when visible throughout."""
    chain, p = [], prim
    while p and not p.IsPseudoRoot():
        chain.append(UsdGeom.Imageable(p).GetVisibilityAttr())
        p = p.GetParent()
    varying = any(a and a.ValueMightBeTimeVarying() for a in chain)
    samples = times if varying else times[:1]
    vis = np.array([UsdGeom.Imageable(prim).ComputeVisibility(float(t)) != UsdGeom.Tokens.invisible
                    for t in samples])
    if not varying:
        return None if vis[0] else np.zeros(len(times), bool)
    return None if vis.all() else vis


def _mesh_prop(path: Path, prim, times, caches) -> Prop | None:
    """A Prop of the Mesh ``prim`` (None, warned, when it has no faces): its points,
    normals and local-to-world transform sampled at every frame where they vary. The
    mesh is read as a character's (:func:`rig.usd_import.read_mesh_topology`: NaN points,
    counts that do not sum, indices out of range; a RigError that :func:`_reading` turns
    into a ShotError)."""
    mesh = UsdGeom.Mesh(prim)
    if not len(mesh.GetFaceVertexCountsAttr().Get() or ()):
        warnings.warn(f"{path}: {prim.GetPath()}: mesh has no faces; skipped")
        return None
    topo = read_mesh_topology(prim, str(path))
    for attr in (mesh.GetFaceVertexCountsAttr(), mesh.GetFaceVertexIndicesAttr()):
        if attr.ValueMightBeTimeVarying():
            warnings.warn(f"{path}: {prim.GetPath()}: {attr.GetName()} is time-sampled; the topology of the "
                          "first sample is rendered at every frame")
    worlds = np.stack([from_usd_matrix(c.GetLocalToWorldTransform(prim)) for c in caches])
    _check_matrices(path, prim.GetPath(), worlds, times)
    topo = replace(topo, world_from_mesh=worlds[0])
    points = normals = None
    if mesh.GetPointsAttr().ValueMightBeTimeVarying():
        points = _sampled(path, prim, mesh.GetPointsAttr(), times, topo.num_points)
    normals_attr = _normals_attr(prim)
    if normals_attr is not None and normals_attr.ValueMightBeTimeVarying() and \
            topo.normals_interpolation in ("vertex", "varying"):
        normals = _sampled(path, prim, normals_attr, times, topo.num_points)
    if points is not None:
        topo = replace(topo, rest_points=points[0])
    if normals is not None:
        topo = replace(topo, rest_normals=normals[0])
    return Prop(topo, bool(mesh.GetDoubleSidedAttr().Get()),
                worlds if np.any(worlds != worlds[0]) else None, points, normals)


def _normals_attr(prim):
    primvar = UsdGeom.PrimvarsAPI(prim).GetPrimvar("normals")
    if primvar and primvar.HasValue():
        return primvar.GetAttr()
    attr = UsdGeom.Mesh(prim).GetNormalsAttr()
    return attr if attr.HasValue() else None


def _sampled(path: Path, prim, attr, times, n: int) -> np.ndarray:
    """(F, n, 3) float32 values of a point-like ``attr`` at ``times``, each finite and of ``n`` entries."""
    out = np.empty((len(times), n, 3), np.float32)
    for i, t in enumerate(times):
        value = np.asarray(attr.Get(float(t)), np.float32).reshape(-1, 3)
        if value.shape[0] != n:
            raise shot_error(path, prim.GetPath(), f"{attr.GetName()} has {value.shape[0]} entries at time code "
                             f"{t:g} but {n} at the first frame (a changing point count is not supported)")
        bad = ~np.isfinite(value).all(axis=1)
        if bad.any():
            k = int(np.flatnonzero(bad)[0])
            raise shot_error(path, prim.GetPath(), f"{attr.GetName()} at time code {t:g} has a non-finite value "
                             f"at element {k} ({value[k].tolist()})")
        out[i] = value
    return out


def _check_matrices(path: Path, prim_path, worlds: np.ndarray, times) -> None:
    for i, m in enumerate(worlds):
        if not np.all(np.isfinite(m)) or abs(np.linalg.det(m[:3, :3])) < 1e-300:
            raise shot_error(path, prim_path, f"the local-to-world transform at time code {times[i]:g} is "
                             f"not finite or is singular ({m.tolist()})")


def _instancer_props(path: Path, stage, instancer, times, caches) -> list[Prop]:
    """One Prop per (instance, prototype mesh) of a PointInstancer, in world space per frame
    (``ComputeInstanceTransformsAtTime``, prototype roots' transforms included; the
    instancer's own transform after). Instances outside the mask, in ``invisibleIds``, or
    beyond the count at a frame are invisible there."""
    prim = instancer.GetPrim()
    where = prim.GetPath()
    check_attribute_types(prim, str(path))  # (a RigError: _reading makes it a ShotError)
    if _visibility(prim, times) is not None:
        warnings.warn(f"{path}: {where}: the visibility of a PointInstancer is not applied per frame; "
                      "it is rendered where visible at the first frame")
        if UsdGeom.Imageable(prim).ComputeVisibility(float(times[0])) == UsdGeom.Tokens.invisible:
            return []
    prototypes = instancer.GetPrototypesRel().GetForwardedTargets()
    per_frame = [_instances_at(path, instancer, t, len(prototypes)) for t in times]
    count = max(len(p) for p, _, _ in per_frame)
    above = np.stack([from_usd_matrix(c.GetLocalToWorldTransform(prim)) for c in caches])
    props = []
    for proto, target in enumerate(prototypes):
        # Each prototype mesh is read once: (its Prop, its name below the instancer, mesh-to-prototype-root (F, 4, 4))
        bases = []
        for mesh_prim, root in _prototype_meshes(path, stage, where, target):
            base = _mesh_prop(path, mesh_prim, times, caches)
            if base is not None:
                below = np.stack([from_usd_matrix(c.ComputeRelativeTransform(mesh_prim, root)[0]) for c in caches])
                bases.append((base, str(mesh_prim.GetPath().MakeRelativePath(root.GetPath().GetParentPath())),
                              below))
        for i in range(count):
            seen = np.array([i < len(p) and p[i] == proto and shown[i] for p, _, shown in per_frame])
            if not seen.any():
                continue
            xf = np.stack([x[i] if i < len(x) else np.eye(4) for _, x, _ in per_frame])
            for base, rel, below in bases:
                worlds = above @ xf @ below  # the mesh below its root, then the instance, then the instancer
                _check_matrices(path, where, worlds, times)
                topo = replace(base.topology, path=f"{where}[{i}]/{rel}", world_from_mesh=worlds[0])
                props.append(replace(base, topology=topo, world_from_mesh=worlds if np.any(worlds != worlds[0])
                                     else None, visible=None if seen.all() else seen))
    return props


def _instances_at(path: Path, instancer, t: float, n_prototypes: int):
    """(protoIndices (I,), instance-to-instancer transforms (I, 4, 4) column-vector,
    shown (I,) bool) at time code ``t``; a protoIndex outside the prototypes is a ShotError."""
    where = instancer.GetPrim().GetPath()
    proto = np.asarray(instancer.GetProtoIndicesAttr().Get(float(t)) or [], np.int64)
    bad = np.flatnonzero((proto < 0) | (proto >= n_prototypes))
    if bad.size:
        k = int(bad[0])
        raise shot_error(path, where, f"protoIndices[{k}] = {int(proto[k])} at time code {t:g} is outside the "
                         f"{n_prototypes} prototypes [0, {n_prototypes})")
    positions = instancer.GetPositionsAttr().Get(float(t))
    if positions is None or len(positions) != len(proto):
        raise shot_error(path, where, f"positions has {0 if positions is None else len(positions)} entries at "
                         f"time code {t:g} but protoIndices has {len(proto)}")
    xforms = instancer.ComputeInstanceTransformsAtTime(float(t), float(t), UsdGeom.PointInstancer.IncludeProtoXform,
                                                       UsdGeom.PointInstancer.IgnoreMask)
    if len(proto) and len(xforms) != len(proto):  # a scales/orientations array of the wrong length
        raise shot_error(path, where, f"the instance transforms cannot be computed at time code {t:g} (check "
                         "that orientations and scales have one entry per instance)")
    mats = np.array([from_usd_matrix(m) for m in xforms]).reshape(-1, 4, 4)
    if mats.size and not np.all(np.isfinite(mats)):
        k = int(np.flatnonzero(~np.isfinite(mats).reshape(len(mats), -1).all(axis=1))[0])
        raise shot_error(path, where, f"instance {k} has a non-finite transform at time code {t:g}")
    shown = np.asarray(instancer.ComputeMaskAtTime(float(t)) or [True] * len(proto), bool)
    ids = instancer.GetIdsAttr().Get(float(t))
    ids = np.arange(len(proto)) if ids is None or len(ids) != len(proto) else np.asarray(ids, np.int64)
    invisible = np.asarray(instancer.GetInvisibleIdsAttr().Get(float(t)) or [], np.int64)
    shown = shown & ~np.isin(ids, invisible)
    return proto, mats, shown


def _prototype_meshes(path: Path, stage, where, target) -> list:
    """[(mesh prim, prototype root prim)] of the renderable meshes under one prototype."""
    root = stage.GetPrimAtPath(target)
    if not root:
        raise shot_error(path, where, f"prototypes targets {target}, which is not a prim of the stage")
    out = []
    it = iter(Usd.PrimRange(root, Usd.TraverseInstanceProxies()))
    for prim in it:
        if not prim.IsA(UsdGeom.Imageable):
            continue
        if UsdGeom.Imageable(prim).ComputePurpose() not in RENDER_PURPOSES or \
                UsdGeom.Imageable(prim).GetVisibilityAttr().Get() == UsdGeom.Tokens.invisible:
            it.PruneChildren()
            continue
        if prim.IsA(UsdGeom.PointInstancer):
            warnings.warn(f"{path}: {prim.GetPath()}: a PointInstancer inside a prototype of {where} is not rendered")
            it.PruneChildren()
        elif prim.IsA(UsdGeom.Mesh):
            out.append((prim, root))
    return out


__all__ = ["Prop", "read_props", "RENDER_PURPOSES"]
