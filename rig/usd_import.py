"""Resolve a UsdSkel character into plain arrays, once (the only pxr code of the rig).

``load_character(source, skel_root=None)`` opens the stage (or takes one),
finds the SkelRoot, lets ``UsdSkel.Cache`` resolve the bindings (inherited
``skel:skeleton``, ``skel:animationSource``, inherited constant joint
influences, per-mesh ``skel:joints``) and copies everything the frame loop
needs into the frozen dataclasses of :mod:`rig.character`. Input problems are
:class:`rig.errors.RigError` naming the file, the prim and the value.

Decisions (where UsdSkel only warns, we refuse):

* One skeleton per character. A stage with several SkelRoots needs
  ``skel_root=``; a SkelRoot binding several skeletons is an error.
* ``skel:joints`` naming a joint the skeleton lacks, a joint index outside the
  mesh's joint order, NaN/inf weights, offsets, point indices out of range or
  a sparse/dense size mismatch: errors (UsdSkel skips the mesh with a warning).
* A mesh with ``primvars:skel:jointIndices`` that UsdSkel does not accept as a
  skinning target (e.g. elementSize or interpolation mismatch): an error.
* A reference, payload or sublayer that does not load (missing or unreadable
  file, a prim path the asset lacks, a cycle): an error naming the asset path
  as authored, where it resolved to, the layer that authors it and why
  (:func:`open_stage`; USD only warns and composes the rest, so a missing
  character would read as "no SkelRoot").
* An attribute authored with another value type than its schema's (``string
  points = "3"``): an error naming the attribute, the type found and the type
  expected (USD returns the wrong-typed value as it is).
* Degenerate meshes: a mesh without faces (no faceVertexCounts and no
  faceVertexIndices) is skipped with a warning naming it; a character left
  without meshes is an error. A face of fewer than 3 vertices, a negative
  count, counts that do not sum to len(faceVertexIndices) or an index outside
  the points: errors.
* ``primvars:skel:skinningMethod`` (per mesh): ``classicLinear`` → "lbs",
  ``dualQuaternion`` → "dqs" (:mod:`rig.skinning`). Any other value is a
  warning naming the prim and the mesh is skinned with LBS (UsdSkel's own
  skinning refuses the mesh then). A ``skel:skinningMethod`` without the
  ``primvars:`` prefix, which UsdSkel 26.11 does not read, is a warning too.
* SkelAnimation joints the skeleton lacks: a warning naming them (UsdSkel maps
  by name and ignores them); a joint listed twice in the animation: an error.
* Missing ``restTransforms``: derived from ``bindTransforms``
  (``parent_from_joint = inverse(skel_from_parent_bind) · skel_from_joint_bind``);
  UsdSkel would have no rest pose for joints the animation does not drive.
* Rest data (points, normals, weights, offsets) are read at
  ``Usd.TimeCode.EarliestTime()`` (default value, or the first sample);
  ``world_from_mesh`` / ``world_from_skel`` at the default time. Where the
  transform of the Skeleton, a mesh or an ancestor of theirs might be
  time-varying (``TransformMightBeTimeVarying``), the Character names those
  prims (``animated_transforms``) and carries :func:`sample_world_transforms`
  bound to the stage: the rig samples them per time code (one
  ``UsdGeom.XformCache`` per time, shared by the prims), once per batch of
  times, never per frame. A non-finite or singular transform at a sampled
  time is an error naming the prim whose own transform is bad and the time.
* Shading attributes (blush, wrinkle; :class:`rig.character.MeshAttribute`):
  a mesh declares them in ``facerender:attributes``; a blend shape's
  ``facerender:offsets:<name>`` (and an in-between's
  ``facerender:inbetweens:<in-between>:offsets:<name>``) float[] pairs with its
  pointIndices. Offsets for an undeclared attribute, a length mismatch, NaN,
  or a neutral value outside [0, 1] are errors.
"""

from __future__ import annotations

import contextlib
import re
import warnings
from dataclasses import replace
from pathlib import Path

import numpy as np

from .character import (
    Animation, BlendShape, Character, InbetweenShape, MeshAttribute, MeshTopology, Skeleton, SkinnedMesh, Track,
    WorldTransforms,
)
from .errors import RigError
from .topology import parents_from_paths, validate_joint_paths
from .transforms import from_usd_matrix, invert_affine

_EPS_INBETWEEN = 1e-6  # UsdSkelBlendShapeQuery skips in-betweens this close to 0 or 1


# ----------------------------------------------------------------------------
# stage
# ----------------------------------------------------------------------------

def open_stage(source, *, check_composition: bool = True):
    """(stage, file name) from a path or an open ``Usd.Stage``; a missing or
    unreadable file is a :class:`RigError` naming it, and so (unless
    ``check_composition`` is false: call :func:`check_composition` later) is a
    reference, payload or sublayer that did not load."""
    from pxr import Tf, Usd

    if isinstance(source, Usd.Stage):
        layer = source.GetRootLayer()
        name = layer.realPath or layer.identifier or "<in-memory stage>"
        return source, name
    path = Path(source)
    if not path.exists():
        raise RigError(f"file not found (resolved to {str(path.resolve())!r})", file=str(path))
    try:
        stage = Usd.Stage.Open(str(path))
    except Tf.ErrorException as exc:
        msg = " ".join(str(exc).split())
        raise RigError(f"cannot open as a USD stage: {msg}", file=str(path)) from None
    if stage is None:
        raise RigError("cannot open as a USD stage", file=str(path))
    if check_composition:
        _check_composition(stage, str(path))
    return stage, str(path)


def check_composition(stage, file: str) -> None:
    """The check :func:`open_stage` makes, for a caller that had something to check first."""
    _check_composition(stage, file)


# Composition errors that mean part of the scene description did not load; the
# rest still composes, so without this a missing character reads as "no SkelRoot".
_FATAL_COMPOSITION = ("InvalidAssetPath", "InvalidSublayerPath", "UnresolvedPrimPath", "ArcCycle",
                      "SublayerCycle")


def _check_composition(stage, file: str) -> None:
    """RigError for a reference, payload or sublayer that did not load: the asset
    path as authored, what it resolved to, the layer that authors it and why."""
    from pxr import Ar, Sdf, Tf

    errors = [e for e in stage.GetCompositionErrors()
              if str(e.errorType).rsplit("_", 1)[-1] in _FATAL_COMPOSITION]
    if not errors:
        return
    # Pcp's errors name the anchored path only; the layers give the authored one
    # (only arcs Pcp reported are named: an unselected variant's stays quiet).
    deps = []
    for layer in stage.GetUsedLayers():
        for authored in layer.GetCompositionAssetDependencies():
            anchored = Sdf.ComputeAssetPathRelativeToLayer(layer, authored)
            deps.append((authored, anchored, layer.realPath or layer.identifier))
    lines = []
    for e in errors:
        text = " ".join(str(e).split())
        kind = "sublayer" if "sublayer" in text.lower() else \
            next((k for k in ("reference", "payload") if f"for {k}" in text), "asset")
        dep = next(((a, anc, lay) for a, anc, lay in deps if f"@{anc}@" in text), None)
        where = f" in <{e.rootSite.path}>" if str(e.rootSite.path) not in ("", "/") else ""
        if dep is None:
            lines.append(f"{text}{where}")
            continue
        authored, anchored, layer = dep
        resolved = str(Ar.GetResolver().Resolve(anchored))
        if str(e.errorType).endswith("UnresolvedPrimPath"):
            target = text.split(f"@{anchored}@", 1)[-1].split(" ", 1)[0]  # Pcp writes @asset@<prim>
            reason = ("it has no defaultPrim to reference (name one, or reference a prim path)"
                      if target == "<defaultPrim>" else f"it has no prim {target}")
        elif not resolved:
            reason = "the file does not exist"
        else:
            try:
                reason = text if Sdf.Layer.FindOrOpen(resolved) else "it cannot be opened"
            except Tf.ErrorException as exc:
                reason = "it cannot be read: " + " ".join(str(exc).split())[:300]
        lines.append(f"{kind} @{authored}@{where}, authored in {layer}, resolves to "
                     f"{resolved or 'nothing'} (looked for {anchored}): {reason}")
    more = f" (and {len(lines) - 3} more)" if len(lines) > 3 else ""
    raise RigError("the stage does not compose: " + "; ".join(lines[:3]) + more, file=file)


def find_skel_roots(stage) -> tuple[str, ...]:
    """The paths of every SkelRoot of ``stage`` (instance proxies included), in stage order;
    a SkelRoot inside another is part of it, not a character of its own."""
    from pxr import Usd, UsdSkel

    roots = []
    it = iter(Usd.PrimRange.Stage(stage, Usd.TraverseInstanceProxies()))
    for prim in it:
        if prim.IsA(UsdSkel.Root):
            roots.append(str(prim.GetPath()))
            it.PruneChildren()
    return tuple(roots)


def read_mesh_topology(prim, file: str) -> MeshTopology:
    """One ``UsdGeom.Mesh`` read and checked as a character's meshes are (types, NaN
    points, face counts and indices, normals, UVs, subsets and their materials), for
    meshes outside a SkelRoot. Raises RigError naming the file, the prim and the value."""
    _check_attribute_types(prim, file)
    with _reading(file, str(prim.GetPath())):
        return _read_topology(prim, file)


def check_attribute_types(prim, file: str) -> None:
    """RigError for an attribute of ``prim`` authored with another value type than its
    schema's (``string positions = "3"``), naming the file, the prim and the value."""
    _check_attribute_types(prim, file)


def _find_skel_root(stage, file, skel_root):
    from pxr import Usd, UsdSkel

    if skel_root is not None:
        prim = stage.GetPrimAtPath(str(skel_root))
        if not prim or not prim.IsValid():
            raise RigError(f"no prim at skel_root={str(skel_root)!r}", file=file, prim=str(skel_root))
        if not prim.IsA(UsdSkel.Root):
            raise RigError(f"prim is a {prim.GetTypeName() or 'typeless prim'!s}, not a SkelRoot",
                           file=file, prim=str(skel_root))
        return UsdSkel.Root(prim)
    roots = []
    it = iter(Usd.PrimRange.Stage(stage, Usd.TraverseInstanceProxies()))
    for prim in it:
        if prim.IsA(UsdSkel.Root):
            roots.append(prim)
            it.PruneChildren()
    if not roots:
        raise RigError("the stage has no SkelRoot prim (nothing to rig)", file=file)
    if len(roots) > 1:
        paths = ", ".join(str(p.GetPath()) for p in roots)
        raise RigError(f"the stage has {len(roots)} SkelRoots ({paths}); pass skel_root= to choose one",
                       file=file)
    return UsdSkel.Root(roots[0])


# ----------------------------------------------------------------------------
# small readers
# ----------------------------------------------------------------------------

def _earliest():
    from pxr import Usd
    return Usd.TimeCode.EarliestTime()


def _get(attr, time=None):
    if not attr or not attr.HasValue():
        return None
    return attr.Get(_earliest() if time is None else time)


# Primvars the rig reads that no schema may define (BindingAPI not applied, plain primvars).
_PRIMVAR_TYPES = {"primvars:normals": "normal3f[]", "primvars:st": "texCoord2f[]",
                  "primvars:skel:jointIndices": "int[]", "primvars:skel:jointWeights": "float[]",
                  "primvars:skel:geomBindTransform": "matrix4d"}


def _check_attribute_types(prim, file) -> None:
    """RigError for an attribute authored with another value type than the one its
    schema (or :data:`_PRIMVAR_TYPES`) gives it: USD hands back the wrong-typed
    value as it is (``string points = "3"``). Roles are not compared
    (``float3[]`` for ``point3f[]`` is the same value type)."""
    from pxr import Sdf

    definition = prim.GetPrimDefinition()
    for attr in prim.GetAuthoredAttributes():
        name = attr.GetName()
        schema = definition.GetAttributeDefinition(name)
        if schema:
            expected = schema.GetTypeName()
        elif name in _PRIMVAR_TYPES:
            expected = Sdf.ValueTypeNames.Find(_PRIMVAR_TYPES[name])
        else:
            continue
        spec = next((s for s in attr.GetPropertyStack() if s.typeName), None)
        if spec is None or spec.typeName.type == expected.type:
            continue
        value = repr(attr.Get())
        value = value if len(value) <= 60 else value[:57] + "..."
        layer = spec.layer.realPath or spec.layer.identifier
        at = "" if layer == file else f" (authored in {layer})"
        raise RigError(f"attribute {name!r} has type {spec.typeName} (value {value}){at}; expected {expected}",
                       file=file, prim=str(prim.GetPath()))


_FLOAT32_MAX = float(np.finfo(np.float32).max)


def _finite(arr, what, file, prim):
    a = np.asarray(arr)
    if a.size and not np.all(np.isfinite(a)):
        bad = np.argwhere(~np.isfinite(a.reshape(a.shape[0], -1)))[0][0] if a.ndim else 0
        raise RigError(f"{what} has a non-finite value at element {int(bad)} "
                       f"({a.reshape(a.shape[0], -1)[bad].tolist() if a.ndim else a!r})",
                       file=file, prim=prim)
    if a.size and a.dtype == np.float64 and np.abs(a).max() > _FLOAT32_MAX:
        # (matrices are read as double but evaluated in float32: 1e300 would become inf there)
        bad = np.argwhere(np.abs(a.reshape(a.shape[0], -1)) > _FLOAT32_MAX)[0][0] if a.ndim else 0
        raise RigError(f"{what} has a value beyond float32's range (±3.4e38, the rig computes in float32) "
                       f"at element {int(bad)} ({a.reshape(a.shape[0], -1)[bad].tolist() if a.ndim else a!r})",
                       file=file, prim=prim)
    return a


def _material_path(prim) -> str | None:
    from pxr import UsdShade

    mat, _rel = UsdShade.MaterialBindingAPI(prim).ComputeBoundMaterial()
    return str(mat.GetPath()) if mat else None


# ----------------------------------------------------------------------------
# skeleton
# ----------------------------------------------------------------------------

def _read_skeleton(skel_query, file) -> Skeleton:
    from pxr import Usd, UsdGeom

    skel = skel_query.GetSkeleton()
    prim_path = str(skel.GetPrim().GetPath())
    joints = tuple(str(j) for j in (_get(skel.GetJointsAttr()) or ()))
    if not joints:
        raise RigError("skeleton has no joints (the 'joints' attribute is empty or unauthored)",
                       file=file, prim=prim_path)
    ok, reason = validate_joint_paths(joints)
    if not ok:
        raise RigError(f"invalid skeleton topology: {reason}", file=file, prim=prim_path)
    parents = parents_from_paths(joints)
    J = len(joints)

    bind = _get(skel.GetBindTransformsAttr())
    if bind is None or len(bind) != J:
        n = "unauthored" if bind is None else f"{len(bind)} entries"
        raise RigError(f"bindTransforms is {n}; expected {J} (one per joint)", file=file, prim=prim_path)
    skel_from_joint_bind = _finite(from_usd_matrix(bind), "bindTransforms", file, prim_path)

    rest = _get(skel.GetRestTransformsAttr())
    if rest is None or len(rest) == 0:
        # Derived from the bind pose (documented above).
        inv = invert_affine(skel_from_joint_bind)
        rest_m = skel_from_joint_bind.copy()
        for j, p in enumerate(parents):
            if p >= 0:
                rest_m[j] = inv[p] @ skel_from_joint_bind[j]
    elif len(rest) != J:
        raise RigError(f"restTransforms has {len(rest)} entries; expected {J} (one per joint)",
                       file=file, prim=prim_path)
    else:
        rest_m = _finite(from_usd_matrix(rest), "restTransforms", file, prim_path)

    world_from_skel = from_usd_matrix(
        UsdGeom.Xformable(skel.GetPrim()).ComputeLocalToWorldTransform(Usd.TimeCode.Default()))
    return Skeleton(path=prim_path, joints=joints, parents=parents,
                    skel_from_joint_bind=skel_from_joint_bind, parent_from_joint_rest=rest_m,
                    world_from_skel=world_from_skel)


# ----------------------------------------------------------------------------
# animation
# ----------------------------------------------------------------------------

def _quats(v) -> np.ndarray:
    """(M, 4) float32 (real, i, j, k) of a Vt quaternion array. A GfQuat keeps its imaginary
    part first, so the array's buffer reads (i, j, k, real); reordering that beats a Python
    loop over the quaternions (40 ms for the bench's 240 frames × 6 joints)."""
    try:
        a = np.asarray(v)
    except (TypeError, ValueError):
        a = None
    if a is None or a.ndim != 2 or a.shape[1] != 4 or a.dtype.kind != "f":
        return np.array([[q.GetReal(), *q.GetImaginary()] for q in v], dtype=np.float32).reshape(-1, 4)
    return np.ascontiguousarray(a[:, [3, 0, 1, 2]], dtype=np.float32)


def _read_track(attr, dtype, width, file, prim, what) -> Track | None:
    if not attr or not attr.HasValue():
        return None
    times = np.asarray(attr.GetTimeSamples(), dtype=np.float64)
    if times.size:
        vals = [attr.Get(t) for t in times]
    else:
        vals = [attr.Get()]
    rows = []
    for t, v in zip(times if times.size else [None], vals):
        if dtype == "quat":
            a = _quats(v)
        else:
            a = np.asarray(v, dtype=np.float32).reshape((-1, width) if width else (-1,))
        at = "" if t is None else f" at time {t:g}"
        if a.size and not np.all(np.isfinite(a)):
            k = int(np.argwhere(~np.isfinite(a.reshape(a.shape[0], -1)))[0][0])
            raise RigError(f"{what}{at} has a non-finite value at element {k} ({a[k].tolist()})",
                           file=file, prim=prim)
        rows.append(a)
    sizes = {r.shape[0] for r in rows}
    if len(sizes) > 1:
        raise RigError(f"{what} changes length between time samples ({sorted(sizes)})", file=file, prim=prim)
    return Track(times=times, values=np.stack(rows).astype(np.float32))


def _read_animation(anim_prim, stage, file) -> Animation | None:
    from pxr import Usd, UsdSkel

    if not anim_prim:
        return None
    anim = UsdSkel.Animation(anim_prim)
    path = str(anim_prim.GetPath())
    if not anim:
        raise RigError(f"skel:animationSource targets a {anim_prim.GetTypeName()!s}, not a SkelAnimation",
                       file=file, prim=path)
    joints = tuple(str(j) for j in (anim.GetJointsAttr().Get() or ()))
    blend_shapes = tuple(str(s) for s in (anim.GetBlendShapesAttr().Get() or ()))
    tr = _read_track(anim.GetTranslationsAttr(), np.float32, 3, file, path, "translations")
    ro = _read_track(anim.GetRotationsAttr(), "quat", 4, file, path, "rotations")
    sc = _read_track(anim.GetScalesAttr(), np.float32, 3, file, path, "scales")
    bw = _read_track(anim.GetBlendShapeWeightsAttr(), np.float32, 0, file, path, "blendShapeWeights")
    for name, track, n in (("translations", tr, len(joints)), ("rotations", ro, len(joints)),
                           ("scales", sc, len(joints)), ("blendShapeWeights", bw, len(blend_shapes))):
        if track is not None and track.values.shape[1] != n:
            what = "joints" if name != "blendShapeWeights" else "blendShapes"
            raise RigError(f"{name} has {track.values.shape[1]} entries per sample but {what} has {n}",
                           file=file, prim=path)
    held = stage.GetInterpolationType() == Usd.InterpolationTypeHeld
    return Animation(path=path, joints=joints, translations=tr, rotations=ro, scales=sc,
                     blend_shapes=blend_shapes, blend_shape_weights=bw, held=held)


# ----------------------------------------------------------------------------
# meshes
# ----------------------------------------------------------------------------

def _read_topology(prim, file) -> MeshTopology:
    from pxr import Usd, UsdGeom

    mesh = UsdGeom.Mesh(prim)
    path = str(prim.GetPath())
    pts = _get(mesh.GetPointsAttr())
    if pts is None:
        raise RigError("mesh has no points", file=file, prim=path)
    points = _finite(np.asarray(pts, dtype=np.float32).reshape(-1, 3), "points", file, path)
    N = points.shape[0]
    counts = np.asarray(_get(mesh.GetFaceVertexCountsAttr()) or [], dtype=np.int32)
    indices = np.asarray(_get(mesh.GetFaceVertexIndicesAttr()) or [], dtype=np.int32)
    if counts.size and counts.min() < 3:  # also a negative count: no triangulation of it is right
        k = int(np.flatnonzero(counts < 3)[0])
        raise RigError(f"faceVertexCounts has {int(counts[k])} at face {k}; a face needs at least 3 vertices",
                       file=file, prim=path)
    if counts.sum(dtype=np.int64) != indices.size:
        raise RigError(f"faceVertexCounts sums to {int(counts.sum(dtype=np.int64))} but faceVertexIndices has "
                       f"{indices.size} entries", file=file, prim=path)
    if indices.size and (indices.min() < 0 or indices.max() >= N):
        bad = int(indices[(indices < 0) | (indices >= N)][0])
        raise RigError(f"faceVertexIndices has index {bad}, outside [0, {N})", file=file, prim=path)

    pv_api = UsdGeom.PrimvarsAPI(prim)
    normals, n_interp = None, None
    pv = pv_api.GetPrimvar("normals")
    if pv and pv.HasValue():
        normals = pv.ComputeFlattened(_earliest())
        n_interp = str(pv.GetInterpolation())
    elif mesh.GetNormalsAttr().HasValue():
        normals = _get(mesh.GetNormalsAttr())
        n_interp = str(mesh.GetNormalsInterpolation())
    if normals is not None:
        normals = _finite(np.asarray(normals, dtype=np.float32).reshape(-1, 3), "normals", file, path)
        expected = {"vertex": N, "varying": N, "faceVarying": indices.size}.get(n_interp)
        if expected is None:
            raise RigError(f"normals interpolation {n_interp!r} is not supported "
                           "(vertex, varying or faceVarying)", file=file, prim=path)
        if normals.shape[0] != expected:
            raise RigError(f"normals has {normals.shape[0]} entries but {n_interp} interpolation needs "
                           f"{expected}", file=file, prim=path)

    st = st_idx = st_interp = None
    pv = pv_api.GetPrimvar("st")
    if not (pv and pv.HasValue()):
        pv = next((p for p in pv_api.GetPrimvars()
                   if p.HasValue() and p.GetTypeName().role == "TextureCoordinate"), None)
    if pv is not None and pv and pv.HasValue():
        st = np.asarray(pv.Get(_earliest()), dtype=np.float32).reshape(-1, 2)
        st_interp = str(pv.GetInterpolation())
        if pv.IsIndexed():
            st_idx = np.asarray(pv.GetIndices(_earliest()), dtype=np.int32)

    vertex_primvars = {}
    for pv in pv_api.GetPrimvars():
        name = str(pv.GetPrimvarName())
        if (name in ("normals", "st") or name.startswith(("skel:", "facerender:")) or not pv.HasValue()
                or str(pv.GetInterpolation()) not in ("vertex", "varying")
                or pv.GetTypeName().role == "TextureCoordinate"):
            continue
        try:
            values = np.asarray(pv.ComputeFlattened(_earliest()), dtype=np.float32)
        except (TypeError, ValueError):
            continue  # strings, tokens, ...: not vertex data a renderer can use
        if values.shape[0] != N:
            raise RigError(f"primvars:{name} has {values.shape[0]} entries but vertex interpolation "
                           f"needs {N}", file=file, prim=path)
        vertex_primvars[name] = _finite(values, f"primvars:{name}", file, path)

    subsets, subset_mats = {}, {}
    for sub in UsdGeom.Subset.GetAllGeomSubsets(mesh):
        name = str(sub.GetPrim().GetName())
        if str(sub.GetElementTypeAttr().Get()) != "face":
            continue
        faces = np.asarray(sub.GetIndicesAttr().Get(_earliest()) or [], dtype=np.int32)
        if faces.size and (faces.min() < 0 or faces.max() >= counts.size):
            raise RigError(f"GeomSubset face index {int(faces.max())} outside [0, {counts.size})",
                           file=file, prim=str(sub.GetPrim().GetPath()))
        subsets[name] = faces
        subset_mats[name] = _material_path(sub.GetPrim())

    world = from_usd_matrix(UsdGeom.Xformable(prim).ComputeLocalToWorldTransform(Usd.TimeCode.Default()))
    orient = str(mesh.GetOrientationAttr().Get() or "rightHanded")
    scheme = str(mesh.GetSubdivisionSchemeAttr().Get() or "catmullClark")  # USD's fallback when unauthored
    tags = tuple(a.GetName() for a in (mesh.GetCreaseIndicesAttr(), mesh.GetCornerIndicesAttr())
                 if a.HasAuthoredValue() and len(a.Get() or ()))
    return MeshTopology(path=path, face_vertex_counts=counts, face_vertex_indices=indices,
                        rest_points=points, rest_normals=normals, normals_interpolation=n_interp,
                        st=st, st_indices=st_idx, st_interpolation=st_interp, subsets=subsets,
                        subset_materials=subset_mats, material=_material_path(prim),
                        world_from_mesh=world, orientation=orient, vertex_primvars=vertex_primvars,
                        subdivision_scheme=scheme, subdivision_tags=tags)


def _read_influences(sq, topo, skeleton, file):
    """(joint_indices (N, E) int32 in skeleton order, weights (N, E) float32, rigid, skinned,
    the mesh's joint order as (K,) int32 skeleton indices)."""
    path = topo.path
    N = topo.num_points
    if not sq.HasJointInfluences():
        return np.zeros((N, 1), np.int32), np.zeros((N, 1), np.float32), False, False, None
    E = int(sq.GetNumInfluencesPerComponent())
    idx_pv, w_pv = sq.GetJointIndicesPrimvar(), sq.GetJointWeightsPrimvar()
    idx = np.asarray(idx_pv.ComputeFlattened(_earliest()) or [], dtype=np.int64)
    w = np.asarray(w_pv.ComputeFlattened(_earliest()) or [], dtype=np.float32)
    rigid = bool(sq.IsRigidlyDeformed())
    need = E if rigid else N * E
    for name, arr in (("primvars:skel:jointIndices", idx), ("primvars:skel:jointWeights", w)):
        if arr.size != need:
            how = "constant interpolation: elementSize" if rigid else f"{N} points × elementSize {E}"
            raise RigError(f"{name} has {arr.size} values; expected {need} ({how})", file=file, prim=path)
    if not np.all(np.isfinite(w)):
        k = int(np.argwhere(~np.isfinite(w))[0][0])
        raise RigError(f"primvars:skel:jointWeights has a non-finite value ({w[k]}) at point {k // E}, "
                       f"influence {k % E}", file=file, prim=path)
    order = sq.GetJointOrder()
    skel_index = {j: i for i, j in enumerate(skeleton.joints)}
    if order:
        order = [str(j) for j in order]
        remap = []
        for j in order:
            if j not in skel_index:
                raise RigError(f"skel:joints names joint {j!r}, which skeleton <{skeleton.path}> lacks",
                               file=file, prim=path)
            remap.append(skel_index[j])
        remap = np.asarray(remap, dtype=np.int64)
    else:
        remap = np.arange(len(skeleton.joints), dtype=np.int64)
    bad = (idx < 0) | (idx >= remap.size)
    if bad.any():
        k = int(np.argwhere(bad)[0][0])
        src = "skel:joints" if order else f"skeleton <{skeleton.path}> joints"
        raise RigError(f"primvars:skel:jointIndices has joint index {int(idx[k])} at point {k // E}, "
                       f"outside [0, {remap.size}) ({src})", file=file, prim=path)
    idx = remap[idx].astype(np.int32).reshape(-1, E)
    w = w.reshape(-1, E)
    if rigid:
        idx = np.repeat(idx, N, axis=0)
        w = np.repeat(w, N, axis=0)
    return np.ascontiguousarray(idx), np.ascontiguousarray(w), rigid, True, remap.astype(np.int32)


# primvars:skel:skinningMethod token -> rig.skinning.SKINNING key
SKINNING_METHODS = {"classicLinear": "lbs", "dualQuaternion": "dqs"}


def _read_skinning_method(sq, file) -> str:
    """The SKINNING key of the mesh's skinning method (see the module docstring)."""
    prim = sq.GetPrim()
    path = str(prim.GetPath())
    old = prim.GetAttribute("skel:skinningMethod")
    if old and old.HasAuthoredValue():
        attr = sq.GetSkinningMethodAttr()
        if not (attr and attr.HasAuthoredValue()):
            warnings.warn(f"{file}: <{path}>: skel:skinningMethod = {str(old.Get())!r} is not read by UsdSkel "
                          "(the attribute is primvars:skel:skinningMethod); skinned with classicLinear (LBS)",
                          stacklevel=3)
    method = str(sq.GetSkinningMethod())
    if method not in SKINNING_METHODS:
        warnings.warn(f"{file}: <{path}>: primvars:skel:skinningMethod = {method!r} is not a skinning method "
                      f"facerender knows ({', '.join(SKINNING_METHODS)}); skinned with classicLinear (LBS)",
                      stacklevel=3)
        return "lbs"
    return SKINNING_METHODS[method]


def _read_offsets(attr, n, what, file, prim):
    v = _get(attr)
    if v is None or len(v) == 0:
        return None
    a = _finite(np.asarray(v, dtype=np.float32).reshape(-1, 3), what, file, prim)
    if a.shape[0] != n:
        raise RigError(f"{what} has {a.shape[0]} entries but the shape has {n} points "
                       "(pointIndices length, or the mesh's point count when dense)", file=file, prim=prim)
    return a


ATTRIBUTES_DECL = "facerender:attributes"  # uniform token[] on the Mesh
_ATTR_NAME = re.compile(r"^[A-Za-z_][A-Za-z0-9_]*$")


def _read_mesh_attributes(prim, topo, file) -> tuple[MeshAttribute, ...]:
    """The shading attributes a mesh declares (:class:`rig.character.MeshAttribute`)."""
    from pxr import UsdGeom

    path = topo.path
    decl = prim.GetAttribute(ATTRIBUTES_DECL)
    names = [str(n) for n in (decl.Get() or [])] if decl else []
    N = topo.num_points
    pv_api = UsdGeom.PrimvarsAPI(prim)
    out = []
    for name in names:
        if not _ATTR_NAME.match(name) or names.count(name) > 1:
            raise RigError(f"{ATTRIBUTES_DECL} entry {name!r} must be a unique identifier", file=file, prim=path)

        def values(primvar, default, check_unit):
            pv = pv_api.GetPrimvar(primvar)
            if not (pv and pv.HasValue()):
                return np.full(N, default, np.float32)
            if str(pv.GetInterpolation()) not in ("vertex", "varying"):
                raise RigError(f"primvars:{primvar} must have vertex interpolation, not "
                               f"{pv.GetInterpolation()}", file=file, prim=path)
            v = _finite(np.asarray(pv.ComputeFlattened(_earliest()), np.float32).reshape(-1),
                        f"primvars:{primvar}", file, path)
            if v.size != N:
                raise RigError(f"primvars:{primvar} has {v.size} entries but the mesh has {N} points",
                               file=file, prim=path)
            if check_unit and (v.min() < 0 or v.max() > 1):
                bad = float(v[(v < 0) | (v > 1)][0])
                raise RigError(f"primvars:{primvar} has value {bad}, outside [0, 1]", file=file, prim=path)
            return v

        out.append(MeshAttribute(name, values(f"facerender:{name}", 0.0, True),
                                 values(f"facerender:{name}:region", 1.0, False)))
    return tuple(out)


def _read_attribute_offsets(prim, prefix, declared, M, file, target, mesh_path) -> dict:
    """``<prefix><name>`` float[] attributes of a BlendShape prim -> {name: (M,) float32}."""
    out = {}
    for attr in prim.GetAttributes():
        full = attr.GetName()
        if not full.startswith(prefix) or ":" in full[len(prefix):]:
            continue
        name = full[len(prefix):]
        if name not in declared:
            raise RigError(f"{full} is for attribute {name!r}, which mesh <{mesh_path}> does not declare "
                           f"({ATTRIBUTES_DECL} = {sorted(declared)})", file=file, prim=target)
        v = _get(attr)
        if v is None:
            continue
        a = _finite(np.asarray(v, np.float32).reshape(-1), full, file, target)
        if a.size != M:
            raise RigError(f"{full} has {a.size} entries but the shape has {M} points "
                           "(pointIndices length, or the mesh's point count when dense)", file=file, prim=target)
        out[name] = a
    return out


def _read_blend_shapes(sq, topo, stage, file, declared=()) -> tuple[BlendShape, ...]:
    from pxr import UsdSkel

    if not sq.HasBlendShapes():
        return ()
    path = topo.path
    N = topo.num_points
    channels = [str(c) for c in (sq.GetBlendShapeOrder() or [])]
    targets = [str(t) for t in sq.GetBlendShapeTargetsRel().GetTargets()]
    if len(channels) != len(targets):
        raise RigError(f"skel:blendShapes has {len(channels)} names but skel:blendShapeTargets has "
                       f"{len(targets)} targets (they must pair up)", file=file, prim=path)
    shapes = []
    for channel, target in zip(channels, targets):
        prim = stage.GetPrimAtPath(target)
        shape = UsdSkel.BlendShape(prim) if prim else None
        if not shape:
            raise RigError(f"skel:blendShapeTargets entry {target!r} (channel {channel!r}) is not a BlendShape",
                           file=file, prim=path)
        if not prim.IsActive():
            continue  # UsdSkel: an inactive target contributes nothing
        pi = _get(shape.GetPointIndicesAttr())
        if pi is not None and len(pi):
            pidx = np.asarray(pi, dtype=np.int64)
            bad = (pidx < 0) | (pidx >= N)
            if bad.any():
                raise RigError(f"pointIndices has index {int(pidx[bad][0])}, outside [0, {N}) "
                               f"(mesh <{path}> has {N} points)", file=file, prim=target)
            pidx = pidx.astype(np.int32)
            M = pidx.size
        else:
            pidx, M = None, N
        offsets = _read_offsets(shape.GetOffsetsAttr(), M, "offsets", file, target)
        if offsets is None:
            offsets = np.zeros((M, 3), np.float32)
        normal_offsets = _read_offsets(shape.GetNormalOffsetsAttr(), M, "normalOffsets", file, target)
        inbetweens = []
        for ib in shape.GetInbetweens():
            ok_w = ib.GetWeight()
            if ok_w is None:
                continue
            weight = float(ok_w)
            name = str(ib.GetAttr().GetName())
            if abs(weight) < _EPS_INBETWEEN or abs(weight - 1.0) < _EPS_INBETWEEN or not np.isfinite(weight):
                continue  # UsdSkel skips these too (with a warning)
            off = _read_offsets(ib.GetAttr(), M, name, file, target)
            if off is None:
                off = np.zeros((M, 3), np.float32)
            noff = _read_offsets(ib.GetNormalOffsetsAttr(), M, f"{name}:normalOffsets", file, target) \
                if ib.GetNormalOffsetsAttr() else None
            short = name.split(":", 1)[1]
            ib_attrs = _read_attribute_offsets(prim, f"facerender:inbetweens:{short}:offsets:", declared, M,
                                               file, target, path)
            inbetweens.append(InbetweenShape(name=name, weight=weight, offsets=off, normal_offsets=noff,
                                             attribute_offsets=ib_attrs))
        inbetweens.sort(key=lambda b: b.weight)
        attrs = _read_attribute_offsets(prim, "facerender:offsets:", declared, M, file, target, path)
        shapes.append(BlendShape(path=target, channel=channel, point_indices=pidx, offsets=offsets,
                                 normal_offsets=normal_offsets, inbetweens=tuple(inbetweens),
                                 attribute_offsets=attrs))
    return tuple(shapes)


def _curves_topology(prim, file) -> MeshTopology:
    """A skinned BasisCurves prim as a faceless "mesh" of its control points (mesh-local rest
    space, stage units), so the rig skins them as it skins a mesh's points; the renderer
    takes them from there (``pipeline/scene/hair.py``). Non-finite points are a RigError."""
    from pxr import Usd, UsdGeom

    points = np.asarray(_get(UsdGeom.BasisCurves(prim).GetPointsAttr()) or [], np.float32).reshape(-1, 3)
    bad = ~np.isfinite(points).all(axis=1)
    if bad.any():
        k = int(np.flatnonzero(bad)[0])
        raise RigError(f"points[{k}] = {points[k].tolist()} is not finite", file=file, prim=str(prim.GetPath()))
    world = from_usd_matrix(UsdGeom.Xformable(prim).ComputeLocalToWorldTransform(Usd.TimeCode.Default()))
    return MeshTopology(path=str(prim.GetPath()), face_vertex_counts=np.zeros(0, np.int32),
                        face_vertex_indices=np.zeros(0, np.int32), rest_points=points, rest_normals=None,
                        normals_interpolation=None, st=None, st_indices=None, st_interpolation=None, subsets={},
                        subset_materials={}, material=None, world_from_mesh=world, subdivision_scheme="none")


def _has_no_faces(prim) -> bool:
    """An empty mesh (a placeholder, a stripped LOD): nothing to skin, render or bake.
    Points without faces count as empty too; faces without points are an error
    (:func:`_read_topology`: their indices are out of range)."""
    from pxr import UsdGeom

    mesh = UsdGeom.Mesh(prim)
    return not _get(mesh.GetFaceVertexCountsAttr()) and not _get(mesh.GetFaceVertexIndicesAttr())


def _check_animation_joints(animation: Animation, skeleton: Skeleton, file) -> None:
    """A joint listed twice is ambiguous (error); joints the skeleton lacks are
    ignored, as UsdSkel's name mapping does, but said (warning)."""
    seen: dict[str, int] = {}
    for i, j in enumerate(animation.joints):
        if j in seen:
            raise RigError(f"joints lists {j!r} twice (indices {seen[j]} and {i})", file=file, prim=animation.path)
        seen[j] = i
    known = set(skeleton.joints)
    unknown = [j for j in animation.joints if j not in known]
    if unknown:
        shown = ", ".join(repr(j) for j in unknown[:8]) + (f" (and {len(unknown) - 8} more)" if len(unknown) > 8 else "")
        warnings.warn(f"{file}: <{animation.path}>: {len(unknown)} of the animation's {len(animation.joints)} "
                      f"joints are not in skeleton <{skeleton.path}> and are ignored: {shown}", stacklevel=3)


@contextlib.contextmanager
def _reading(file, prim):
    """Any other failure while reading ``prim`` (a value of a shape no check above
    foresaw) is still a RigError naming the file and the prim, never a traceback."""
    try:
        yield
    except RigError:
        raise
    except (TypeError, ValueError, IndexError) as exc:
        raise RigError(f"cannot read this prim: {type(exc).__name__}: {exc}", file=file, prim=prim) from exc


# ----------------------------------------------------------------------------
# animated transforms
# ----------------------------------------------------------------------------

def _animated_transforms(prims) -> tuple[str, ...]:
    """The prims among ``prims`` and their ancestors whose own transform might be
    time-varying (sorted paths); () when every local-to-world is static."""
    from pxr import UsdGeom

    found, seen = set(), set()
    for prim in prims:
        while prim and not prim.IsPseudoRoot() and prim.GetPath() not in seen:
            seen.add(prim.GetPath())
            xf = UsdGeom.Xformable(prim)
            if xf and xf.TransformMightBeTimeVarying():
                found.add(str(prim.GetPath()))
            prim = prim.GetParent()
    return tuple(sorted(found))


def _bad_matrix(m: np.ndarray) -> str | None:
    """Why the column-vector affine ``m`` cannot be a rig transform, or None."""
    if not np.all(np.isfinite(m)):
        return "is not finite (NaN or inf)"
    if np.abs(m).max() > _FLOAT32_MAX:
        return "has a value beyond float32's range"
    lin = m[:3, :3]
    scale = max(float(np.abs(lin).max()), 1e-300)
    # Relative to the matrix's size: a tiny uniform scale is fine, a collapsed axis is not.
    if abs(float(np.linalg.det(lin))) <= 1e-12 * scale ** 3:
        return "is singular (its 3×3 part has no inverse: normals and mesh space would break)"
    return None


def sample_world_transforms(stage, character: Character, times, file: str | None = None) -> WorldTransforms:
    """``world_from_skel`` and every mesh's ``world_from_mesh`` at ``times`` ((T,) time
    codes): one ``UsdGeom.XformCache`` per time code, reused across the prims. A
    non-finite or singular result is a RigError naming the prim whose own transform
    causes it (the topmost such ancestor) and the time."""
    return _world_transforms(stage, character.skeleton.path, [m.path for m in character.meshes],
                             character.animated_transforms, file or character.source, times)


def _world_transforms(stage, skel_path, mesh_paths, animated, file, times) -> WorldTransforms:
    from pxr import UsdGeom

    t = np.atleast_1d(np.asarray(times, np.float64))
    paths = [skel_path] + list(mesh_paths)
    prims = [stage.GetPrimAtPath(p) for p in paths]
    out = np.empty((len(paths), t.size, 4, 4))
    for i, time in enumerate(t):
        cache = UsdGeom.XformCache(float(time))
        for k, prim in enumerate(prims):
            out[k, i] = from_usd_matrix(cache.GetLocalToWorldTransform(prim))
            why = _bad_matrix(out[k, i])
            if why is not None:
                culprit = _bad_ancestor(cache, prim) or paths[k]
                raise RigError(f"the local-to-world transform of <{paths[k]}> {why} at time code {time:g} "
                               f"(animated transforms: {', '.join(animated) or 'none'})",
                               file=file, prim=culprit)
    return WorldTransforms(times=t, world_from_skel=out[0],
                           world_from_mesh={p: out[k + 1] for k, p in enumerate(paths[1:])})


def _bad_ancestor(cache, prim) -> str | None:
    """The topmost prim from the root down to ``prim`` whose own (local) transform is bad."""
    chain = []
    while prim and not prim.IsPseudoRoot():
        chain.append(prim)
        prim = prim.GetParent()
    for p in reversed(chain):
        local, _resets = cache.GetLocalTransformation(p)
        if _bad_matrix(from_usd_matrix(local)) is not None:
            return str(p.GetPath())
    return None


# ----------------------------------------------------------------------------
# entry point
# ----------------------------------------------------------------------------

def load_character(source, skel_root: str | None = None) -> Character:
    """Resolve one UsdSkel character into arrays.

    source: a path to a USD file (str or Path) or an open ``Usd.Stage``.
    skel_root: the SkelRoot prim path; optional when the stage has exactly one.
    Returns a :class:`rig.character.Character` (numpy only, no pxr objects).
    Raises :class:`RigError` naming the file, the prim and the value.
    """
    from pxr import Usd, UsdGeom, UsdSkel

    stage, file = open_stage(source)
    root = _find_skel_root(stage, file, skel_root)
    root_path = str(root.GetPrim().GetPath())
    pred = Usd.TraverseInstanceProxies()
    # Before UsdSkel reads anything: a wrong-typed attribute would surface as a
    # TypeError deep in a reader (or a UsdSkel warning), not as what it is.
    for prim in Usd.PrimRange(root.GetPrim(), pred):
        _check_attribute_types(prim, file)
    cache = UsdSkel.Cache()
    cache.Populate(root, pred)
    bindings = [b for b in cache.ComputeSkelBindings(root, pred) if b.GetSkeleton()]
    skels = sorted({str(b.GetSkeleton().GetPrim().GetPath()) for b in bindings})
    if not bindings:
        raise RigError("SkelRoot binds no skinned meshes to a skeleton (check skel:skeleton and "
                       "primvars:skel:jointIndices / skel:blendShapes)", file=file, prim=root_path)
    if len(skels) > 1:
        raise RigError(f"SkelRoot binds {len(skels)} skeletons ({', '.join(skels)}); one per character",
                       file=file, prim=root_path)
    skel_prim = bindings[0].GetSkeleton()
    joints = tuple(str(j) for j in (_get(skel_prim.GetJointsAttr()) or ()))
    ok, reason = validate_joint_paths(joints)
    if not ok:  # said precisely, before UsdSkel refuses the skeleton with a warning
        raise RigError(f"invalid skeleton topology: {reason}", file=file, prim=skels[0])
    skel_query = cache.GetSkelQuery(skel_prim)
    if not skel_query:
        raise RigError("UsdSkel cannot resolve this skeleton (see the USD warnings above)",
                       file=file, prim=skels[0])
    _check_attribute_types(skel_prim.GetPrim(), file)  # (it may live outside the SkelRoot)
    with _reading(file, skels[0]):
        skeleton = _read_skeleton(skel_query, file)

    anim_query = skel_query.GetAnimQuery()
    anim_prim = anim_query.GetPrim() if anim_query else None
    if anim_prim:
        _check_attribute_types(anim_prim, file)
    with _reading(file, str(anim_prim.GetPath()) if anim_prim else skels[0]):
        animation = _read_animation(anim_prim, stage, file)
    if animation is not None:
        _check_animation_joints(animation, skeleton, file)

    meshes, seen, empty = [], set(), []
    for b in bindings:
        for sq in b.GetSkinningTargets():
            prim = sq.GetPrim()
            curves = prim.IsA(UsdGeom.BasisCurves)  # strands with their own influences: skinned as points
            if not prim.IsA(UsdGeom.Mesh) and not curves:
                continue  # other skinnable prims (points) are not rendered here
            seen.add(str(prim.GetPath()))
            if not curves and _has_no_faces(prim):
                empty.append(str(prim.GetPath()))
                continue
            with _reading(file, str(prim.GetPath())):
                topo = _curves_topology(prim, file) if curves else _read_topology(prim, file)
                idx, w, rigid, skinned, skin_joints = _read_influences(sq, topo, skeleton, file)
                method = _read_skinning_method(sq, file) if skinned else "lbs"
                attributes = _read_mesh_attributes(prim, topo, file)
                shapes = _read_blend_shapes(sq, topo, stage, file, {a.name for a in attributes})
                gbt = _finite(from_usd_matrix(sq.GetGeomBindTransform(_earliest())),
                              "skel:geomBindTransform", file, topo.path)
            meshes.append(SkinnedMesh(topology=topo, skel_from_mesh_bind=gbt, joint_indices=idx,
                                      joint_weights=w, rigid=rigid, blend_shapes=shapes, skinned=skinned,
                                      attributes=attributes, skinning_method=method,
                                      skinning_joints=skin_joints))
    for path in sorted(empty):
        warnings.warn(f"{file}: <{path}>: mesh has no faces (faceVertexCounts and faceVertexIndices are "
                      "empty); skipped", stacklevel=2)
    # Meshes that carry influences but that UsdSkel refused as skinning targets.
    for prim in Usd.PrimRange(root.GetPrim(), pred):
        if prim.IsA(UsdGeom.Mesh) and str(prim.GetPath()) not in seen:
            api = UsdSkel.BindingAPI(prim)
            ji, jw = api.GetJointIndicesPrimvar(), api.GetJointWeightsPrimvar()
            if ji and ji.HasAuthoredValue():
                detail = (f"jointIndices elementSize {ji.GetElementSize()} / interpolation "
                          f"{ji.GetInterpolation()}, jointWeights elementSize "
                          f"{jw.GetElementSize() if jw else None} / interpolation "
                          f"{jw.GetInterpolation() if jw else None}")
                raise RigError(f"mesh has joint influences but UsdSkel does not accept its binding ({detail}; "
                               "they must match, with constant or vertex interpolation, and a skel:skeleton "
                               "must be bound)", file=file, prim=str(prim.GetPath()))
    if not meshes:
        why = f" (skipped for having no faces: {', '.join(sorted(empty))})" if empty else ""
        raise RigError(f"SkelRoot has no skinned Mesh prims{why}", file=file, prim=root_path)
    meshes.sort(key=lambda m: m.path)
    animated = _animated_transforms([skel_prim.GetPrim()] + [stage.GetPrimAtPath(m.path) for m in meshes])
    character = Character(source=file, skel_root=root_path, skeleton=skeleton, meshes=tuple(meshes),
                          animation=animation, meters_per_unit=float(UsdGeom.GetStageMetersPerUnit(stage)),
                          time_codes_per_second=float(stage.GetTimeCodesPerSecond()),
                          frames_per_second=float(stage.GetFramesPerSecond()), animated_transforms=animated)
    if animated:
        # A static character has no hook (and keeps no reference to the stage).
        paths = (skeleton.path, tuple(m.path for m in meshes))
        character = replace(character, sample_transforms=lambda times: _world_transforms(
            stage, *paths, animated, file, times))
    return character


__all__ = ["load_character", "open_stage", "sample_world_transforms", "find_skel_roots", "read_mesh_topology",
           "check_attribute_types"]
