"""A slow, obviously correct NumPy rig: the benchmark's "numpy" peer and a test oracle.

Independent of the Dr.Jit rig (it imports none of ``rig.skeleton``,
``rig.morph``, ``rig.skinning``, ``rig.transforms``): the inputs are arrays read
directly with ``pxr`` (``UsdSkel.Cache`` / ``SkeletonQuery`` /
``SkinningQuery`` / ``BlendShape``), the maths is plain vectorised NumPy that
follows the UsdSkel documentation step by step.

Convention: this module works in **USD's row-vector convention** throughout
(p' = p · M, translation in the last row), exactly as the arrays come out of
``pxr``; nothing here is converted to the project's column-vector matrices.
It is an independent check, so it does not share ``rig.transforms``.

Spaces (the UsdSkel glossary):

- *mesh space*: the skinned prim's local space (its ``points`` attribute).
- *bind space*: mesh space · geomBindTransform; where the skeleton was bound.
- *skel space*: the Skeleton prim's local space; joints' ``skel_from_joint``.
- ``UsdSkel.BakeSkinning`` writes skinned points back in mesh space:
  p_mesh = p_skel · skelLocalToWorld · inverse(meshLocalToWorld).

Order of operations per frame (as UsdSkel bakes): blend shapes (mesh space)
then skinning (bind space → skel space: linear blend, or dual-quaternion for a
mesh whose ``primvars:skel:skinningMethod`` is ``dualQuaternion``,
:func:`skin_points_dqs`) then skel → mesh space.

    p'   = p_rest + Σ_s Σ_sub c_sub(w_s) · offset_sub          (blend shapes)
    n*   = normalize(n_rest + Σ ... normal_offset_sub)
    p''  = Σ_i w_i · (p' · G) · S_j(i)         S_j = inverse(bind_j) · skel_from_joint_j
    n''  = normalize(Σ_i w_i · (n* · G⁻ᵀ) · S_j(i)⁻ᵀ)   (upper 3×3 blocks)
    p_mesh = p'' · skel_to_mesh ;  n_mesh = n'' · skel_to_mesh⁻ᵀ (not renormalised)

Units are whatever the asset uses (the ICT face: cm).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from rig.errors import RigError

__all__ = [
    "ReferenceShape", "ReferenceMesh", "ReferenceRig", "ReferencePose",
    "UsdReader", "read_reference_rig",
    "forward_kinematics", "skinning_transforms", "sub_shape_coefficients",
"dense_sub_shapes", "sub_shape_weights", "joint_weight_matrix",
    "apply_blend_shapes", "skin_points_lbs", "skin_normals_lbs", "skin_points_dqs", "skin_normals_dqs",
    "evaluate",
]

# UsdSkel skips in-betweens whose weight is this close to 0 or 1.
_INBETWEEN_EPS = 1e-6
# Frames per chunk: bounds the float64 temporaries (32 frames × 26,719 points
# × 12 × 8 bytes ≈ 80 MB for the blended skinning matrices).
_LBS_CHUNK_FRAMES = 32


# --------------------------------------------------------------------------
# Plain data (everything needed to deform, no pxr objects)
# --------------------------------------------------------------------------

@dataclass(frozen=True)
class ReferenceShape:
    """One blend shape target as authored, in mesh space.

    name: the token from the mesh's ``skel:blendShapes``.
    point_indices: (K,) int64, or None when the shape is dense (K = N).
    sub_weights: (B,) float64, ascending: the in-between weights, 0 (the
        implicit null shape, exactly 0), 1 (the primary shape), e.g. [-0.5, 0, 0.4, 1, 1.5].
    sub_offsets: (B, K, 3) float32, position offsets per sub-shape (zeros for the null shape).
    sub_normal_offsets: (B, K, 3) float32, or None when no normal offsets are authored.
    """

    name: str
    point_indices: np.ndarray | None
    sub_weights: np.ndarray
    sub_offsets: np.ndarray
    sub_normal_offsets: np.ndarray | None


@dataclass(frozen=True)
class ReferenceMesh:
    """A skinned mesh as plain arrays.

    path: the mesh prim path.
    rest_points: (N, 3) float32, mesh space.
    rest_normals: (N, 3) float32, mesh space (vertex/varying normals only), or None.
    shapes: blend shapes, in the mesh's ``skel:blendShapes`` order.
    shape_weight_index: (S,) int64, index of each shape's weight in the
        animation's ``blendShapes`` order; -1 where the animation has no such weight (weight 0).
    joint_indices: (N, E) int64, indices into the *skeleton's* joint order
        (the mesh's ``skel:joints`` already mapped); J (one past the last
        joint) stands for a joint the skeleton lacks (identity transform).
    joint_weights: (N, E) float32, as authored (not renormalised; UsdSkel does not either).
    weight_matrix: (N, J + 1) float64, the same influences as a dense matrix
        (column J = the identity joint); built by :func:`joint_weight_matrix`.
    geom_bind: (4, 4) float64, row-vector, bind_from_mesh.
    has_skinning: False for a mesh with blend shapes but no joint influences.
    skinning_method: ``classicLinear`` or ``dualQuaternion``.
    mesh_joints: (K,) int64 skeleton indices of the mesh's joint order (all joints
        without ``skel:joints``): the joints whose scale DQS checks per frame.
    sub_deltas: (B, N, 3) float64, every non-null sub-shape's position offsets
        scattered densely over all points (duplicate point indices summed), the
        shapes' sub-shapes concatenated in order; ``sub_normal_deltas`` the same
        for normal offsets, or None. Built by :func:`dense_sub_shapes`.
    """

    path: str
    rest_points: np.ndarray
    rest_normals: np.ndarray | None
    shapes: tuple[ReferenceShape, ...]
    shape_weight_index: np.ndarray
    joint_indices: np.ndarray
    joint_weights: np.ndarray
    geom_bind: np.ndarray
    has_skinning: bool
    weight_matrix: np.ndarray
    sub_deltas: np.ndarray
    sub_normal_deltas: np.ndarray | None
    skinning_method: str = "classicLinear"
    mesh_joints: np.ndarray | None = None


@dataclass(frozen=True)
class ReferenceRig:
    """The static part of one skeleton binding.

    file: the stage's root layer identifier (for messages).
    skeleton_path: the Skeleton prim path.
    joint_names: (J,) joint paths, skeleton order.
    parent_indices: (J,) int64, -1 for roots; parents precede children.
    bind_transforms: (J, 4, 4) float64, row-vector, skel_from_joint at bind time.
    blend_shape_order: the animation's ``blendShapes`` tokens (weights come in this order).
    meshes: the skinned meshes bound to this skeleton.
    """

    file: str
    skeleton_path: str
    joint_names: tuple[str, ...]
    parent_indices: np.ndarray
    bind_transforms: np.ndarray
    blend_shape_order: tuple[str, ...]
    meshes: tuple[ReferenceMesh, ...]


@dataclass(frozen=True)
class ReferencePose:
    """Per-frame inputs sampled from the stage.

    times: (F,) float64, time codes.
    joint_local: (F, J, 4, 4) float64, row-vector, parent_from_joint
        (rest transforms where the animation does not cover a joint).
    blend_shape_weights: (F, S_anim) float32, animation order.
    skel_to_mesh: (F, M, 4, 4) float64, row-vector, per mesh:
        skelLocalToWorld · inverse(meshLocalToWorld).
    """

    times: np.ndarray
    joint_local: np.ndarray
    blend_shape_weights: np.ndarray
    skel_to_mesh: np.ndarray


# --------------------------------------------------------------------------
# Reading with pxr
# --------------------------------------------------------------------------

def _np(value, dtype, shape_tail=None) -> np.ndarray:
    arr = np.asarray(value, dtype=dtype)
    if shape_tail is not None:
        arr = arr.reshape((-1,) + tuple(shape_tail))
    return arr


class UsdReader:
    """Resolves one SkelRoot's skeleton binding with ``pxr.UsdSkel`` once; samples poses.

    stage: a ``Usd.Stage`` or a path to open.
    skel_root: the SkelRoot prim path; None = the only SkelRoot on the stage.
    ``reader.rig`` holds the static arrays; ``reader.sample(times)`` the per-frame ones.
    Only one skeleton binding is supported (the first one that has skinning targets).
    """

    def __init__(self, stage, skel_root: str | None = None):
        from pxr import Usd, UsdSkel

        from rig.usd_import import open_stage

        stage, _ = open_stage(stage)
        self.stage = stage
        self.file = stage.GetRootLayer().identifier

        root_prim = self._find_root(skel_root)
        self._cache = UsdSkel.Cache()
        root = UsdSkel.Root(root_prim)
        self._cache.Populate(root, Usd.PrimDefaultPredicate)
        bindings = [b for b in self._cache.ComputeSkelBindings(root, Usd.PrimDefaultPredicate)
                    if b.GetSkinningTargets()]
        if not bindings:
            raise RigError("SkelRoot has no skinned prims (no skel:skeleton binding "
                           "with joint influences or blend shapes)",
                           file=self.file, prim=str(root_prim.GetPath()))
        binding = bindings[0]
        self._skel_query = self._cache.GetSkelQuery(binding.GetSkeleton())
        if not self._skel_query:
            raise RigError("invalid Skeleton (UsdSkel.SkeletonQuery failed: check joints "
                           "and bind/rest transforms)",
                           file=self.file, prim=str(binding.GetSkeleton().GetPath()))
        self._skel_prim = self._skel_query.GetPrim()
        self._anim_query = self._skel_query.GetAnimQuery()
        self._mesh_prims = []
        meshes = []
        blend_order = tuple(str(t) for t in self._anim_query.GetBlendShapeOrder()) \
            if self._anim_query else ()
        joint_order = tuple(str(j) for j in self._skel_query.GetJointOrder())
        for sq in binding.GetSkinningTargets():
            meshes.append(self._read_mesh(sq, joint_order, blend_order))
            self._mesh_prims.append(sq.GetPrim())
        parents = np.asarray(self._skel_query.GetTopology().GetParentIndices(), dtype=np.int64)
        bind = _np(self._skel_query.GetJointWorldBindTransforms(), np.float64, (4, 4))
        if bind.shape[0] != len(joint_order):
            raise RigError(f"{bind.shape[0]} bindTransforms for {len(joint_order)} joints",
                           file=self.file, prim=str(self._skel_prim.GetPath()))
        self.rig = ReferenceRig(
            file=self.file, skeleton_path=str(self._skel_prim.GetPath()),
            joint_names=joint_order, parent_indices=parents, bind_transforms=bind,
            blend_shape_order=blend_order, meshes=tuple(meshes))

    def _find_root(self, skel_root):
        from pxr import UsdSkel

        if skel_root is not None:
            prim = self.stage.GetPrimAtPath(skel_root)
            if not prim or not prim.IsA(UsdSkel.Root):
                raise RigError("not a SkelRoot prim", file=self.file, prim=skel_root)
            return prim
        roots = [p for p in self.stage.Traverse() if p.IsA(UsdSkel.Root)]
        if len(roots) != 1:
            found = ", ".join(str(p.GetPath()) for p in roots) or "none"
            raise RigError(f"expected exactly one SkelRoot, found {found}; "
                           "pass skel_root=", file=self.file)
        return roots[0]

    def _read_mesh(self, sq, joint_order, blend_order) -> ReferenceMesh:
        from pxr import UsdGeom, UsdSkel

        prim = sq.GetPrim()
        where = dict(file=self.file, prim=str(prim.GetPath()))
        if not prim.IsA(UsdGeom.Mesh):
            raise RigError(f"skinned prim of type {prim.GetTypeName()!r} "
                           "(the reference handles Mesh prims only)", **where)
        mesh = UsdGeom.Mesh(prim)
        points = mesh.GetPointsAttr().Get()
        if points is None:
            raise RigError("mesh has no points", **where)
        rest_points = _np(points, np.float32, (3,))
        n = rest_points.shape[0]
        rest_normals = None
        normals_attr = mesh.GetNormalsAttr()
        if normals_attr.HasAuthoredValue() and \
                mesh.GetNormalsInterpolation() in (UsdGeom.Tokens.vertex, UsdGeom.Tokens.varying):
            rest_normals = _np(normals_attr.Get(), np.float32, (3,))
            if rest_normals.shape[0] != n:
                raise RigError(f"{rest_normals.shape[0]} vertex normals for {n} points", **where)

        # Joint influences.
        has_skinning = bool(sq.HasJointInfluences())
        if has_skinning:
            method = str(sq.GetSkinningMethod())
            if method not in (UsdSkel.Tokens.classicLinear, UsdSkel.Tokens.dualQuaternion):
                raise RigError(f"primvars:skel:skinningMethod = {method!r}; "
                               "the NumPy reference implements classicLinear and dualQuaternion", **where)
            # A rigid (constant) binding is skinned as every point having the
            # prim's influences: the same world-space result as BakeSkinning's
            # baked xformOp:transform, expressed as mesh-space points.
            influences = sq.ComputeVaryingJointInfluences(n) if sq.IsRigidlyDeformed() \
                else sq.ComputeJointInfluences()
            if not influences:
                raise RigError("UsdSkel could not compute joint influences "
                               "(check primvars:skel:jointIndices/jointWeights and elementSize)", **where)
            idx, wts = influences
            e = int(sq.GetNumInfluencesPerComponent())
            ji = np.asarray(idx, dtype=np.int64).reshape(n, e)
            jw = np.asarray(wts, dtype=np.float32).reshape(n, e)
            local_order = sq.GetJointOrder()
            if local_order:  # skel:joints on the mesh: map into skeleton order
                lut = {name: k for k, name in enumerate(joint_order)}
                remap = np.array([lut.get(str(name), len(joint_order)) for name in local_order],
                                 dtype=np.int64)
                if ji.size and (ji.min() < 0 or ji.max() >= len(remap)):
                    raise RigError(f"joint index out of range [0, {len(remap)}) "
                                   f"(min {ji.min()}, max {ji.max()})", **where)
                ji = remap[ji]
                mesh_joints = remap
            elif ji.size and (ji.min() < 0 or ji.max() >= len(joint_order)):
                raise RigError(f"joint index out of range [0, {len(joint_order)}) "
                               f"(min {ji.min()}, max {ji.max()})", **where)
            if not local_order:
                mesh_joints = np.arange(len(joint_order))
            geom_bind = np.asarray(sq.GetGeomBindTransform(), dtype=np.float64).reshape(4, 4)
        else:
            method = str(UsdSkel.Tokens.classicLinear)
            mesh_joints = np.zeros(0, np.int64)
            ji = np.zeros((n, 0), np.int64)
            jw = np.zeros((n, 0), np.float32)
            geom_bind = np.eye(4)

        # Blend shapes, read straight from the BlendShape prims.
        shapes = []
        if sq.HasBlendShapes():
            binding = UsdSkel.BindingAPI(prim)
            names = [str(t) for t in (binding.GetBlendShapesAttr().Get() or [])]
            targets = binding.GetBlendShapeTargetsRel().GetTargets()
            if len(names) != len(targets):
                raise RigError(f"skel:blendShapes has {len(names)} names but "
                               f"skel:blendShapeTargets has {len(targets)} targets", **where)
            for name, target in zip(names, targets):
                shapes.append(self._read_shape(name, target, n, rest_normals is not None))
        lut = {name: k for k, name in enumerate(blend_order)}
        weight_index = np.array([lut.get(s.name, -1) for s in shapes], dtype=np.int64)
        has_normal_offsets = any(s.sub_normal_offsets is not None for s in shapes)
        return ReferenceMesh(
            path=str(prim.GetPath()), rest_points=rest_points, rest_normals=rest_normals,
            shapes=tuple(shapes), shape_weight_index=weight_index,
            joint_indices=ji, joint_weights=jw, geom_bind=geom_bind, has_skinning=has_skinning,
            skinning_method=method, mesh_joints=mesh_joints,
            weight_matrix=joint_weight_matrix(ji, jw, len(joint_order)),
            sub_deltas=dense_sub_shapes(shapes, n),
            sub_normal_deltas=dense_sub_shapes(shapes, n, normals=True)
            if has_normal_offsets else None)

    def _read_shape(self, name, target, n, want_normals) -> ReferenceShape:
        from pxr import UsdSkel

        shape = UsdSkel.BlendShape.Get(self.stage, target)
        where = dict(file=self.file, prim=str(target))
        if not shape:
            raise RigError(f"blend shape target {name!r} is not a BlendShape prim", **where)
        indices = shape.GetPointIndicesAttr().Get()
        indices = None if indices is None or len(indices) == 0 else \
            np.asarray(indices, dtype=np.int64)
        k = n if indices is None else len(indices)
        if indices is not None and (indices.min() < 0 or indices.max() >= n):
            raise RigError(f"pointIndices out of range [0, {n}) "
                           f"(min {indices.min()}, max {indices.max()})", **where)

        def offsets_of(value, what):
            if value is None or len(value) == 0:
                return None
            arr = _np(value, np.float32, (3,))
            if arr.shape[0] != k:
                raise RigError(f"{what} has {arr.shape[0]} entries, expected {k}", **where)
            return arr

        subs = [(0.0, np.zeros((k, 3), np.float32), None)]  # the null shape
        for ib in shape.GetInbetweens():
            w = ib.GetWeight()
            if w is None or abs(w) < _INBETWEEN_EPS or abs(w - 1.0) < _INBETWEEN_EPS:
                continue  # UsdSkel skips these too
            subs.append((float(w), offsets_of(ib.GetOffsets(), f"inbetween {ib.GetAttr().GetName()}"),
                         offsets_of(ib.GetNormalOffsets(), "inbetween normal offsets")))
        subs.append((1.0, offsets_of(shape.GetOffsetsAttr().Get(), "offsets"),
                     offsets_of(shape.GetNormalOffsetsAttr().Get(), "normalOffsets")))
        subs.sort(key=lambda s: s[0])
        zeros = np.zeros((k, 3), np.float32)
        sub_offsets = np.stack([zeros if s[1] is None else s[1] for s in subs])
        has_normals = want_normals and any(s[2] is not None for s in subs[1:])
        sub_normal = np.stack([zeros if s[2] is None else s[2] for s in subs]) if has_normals else None
        return ReferenceShape(name=name, point_indices=indices,
                              sub_weights=np.array([s[0] for s in subs]),
                              sub_offsets=sub_offsets, sub_normal_offsets=sub_normal)

    def sample(self, times) -> ReferencePose:
        """Sample the per-frame inputs at ``times`` ((F,) time codes) with pxr."""
        from pxr import UsdGeom

        times = np.asarray(times, dtype=np.float64).reshape(-1)
        j = len(self.rig.joint_names)
        local = np.empty((len(times), j, 4, 4))
        weights = np.zeros((len(times), len(self.rig.blend_shape_order)), np.float32)
        skel_to_mesh = np.empty((len(times), len(self._mesh_prims), 4, 4))
        xf = UsdGeom.XformCache()
        for f, t in enumerate(times):
            lt = self._skel_query.ComputeJointLocalTransforms(float(t))
            local[f] = _np(lt, np.float64, (4, 4))
            if self._anim_query and len(self.rig.blend_shape_order):
                w = self._anim_query.ComputeBlendShapeWeights(float(t))
                if w is not None and len(w):
                    weights[f] = np.asarray(w, np.float32)
            xf.SetTime(float(t))
            skel_world = np.asarray(xf.GetLocalToWorldTransform(self._skel_prim), np.float64)
            for m, prim in enumerate(self._mesh_prims):
                mesh_world = np.asarray(xf.GetLocalToWorldTransform(prim), np.float64)
                skel_to_mesh[f, m] = skel_world @ np.linalg.inv(mesh_world)
        return ReferencePose(times=times, joint_local=local, blend_shape_weights=weights,
                             skel_to_mesh=skel_to_mesh)


def read_reference_rig(stage, times, skel_root: str | None = None):
    """Convenience: ``(ReferenceRig, ReferencePose)`` for ``times`` ((F,) time codes)."""
    reader = UsdReader(stage, skel_root)
    return reader.rig, reader.sample(times)


# --------------------------------------------------------------------------
# Kernels (pure NumPy, row-vector convention)
# --------------------------------------------------------------------------

def forward_kinematics(parent_indices: np.ndarray, joint_local: np.ndarray) -> np.ndarray:
    """skel_from_joint (F, J, 4, 4) from parent_from_joint (F, J, 4, 4), row-vector.

    One loop over joints, parents before children:
    skel_from_joint[j] = joint_local[j] · skel_from_joint[parent[j]].
    """
    out = np.empty_like(joint_local)
    for j, p in enumerate(parent_indices):
        if p < 0:
            out[:, j] = joint_local[:, j]
        else:
            if p >= j:
                raise RigError(f"joint {j} has parent {p}: parents must precede children")
            out[:, j] = joint_local[:, j] @ out[:, p]
    return out


def skinning_transforms(skel_from_joint: np.ndarray, bind_transforms: np.ndarray) -> np.ndarray:
    """(F, J, 4, 4) row-vector skinning transforms: inverse(bind_j) · skel_from_joint_j."""
    return np.linalg.inv(bind_transforms)[None] @ skel_from_joint


def sub_shape_coefficients(sub_weights: np.ndarray, w: np.ndarray) -> np.ndarray:
    """(F, B) coefficient of each sub-shape for shape weights w (F,).

    Piecewise-linear between the two bracketing sub-shapes (sub_weights sorted,
    0 = null shape, 1 = primary), extrapolating with the outermost pair, as
    UsdSkelBlendShapeQuery::ComputeSubShapeWeights. With no in-betweens this is
    simply [1 - w, w] (the null shape's coefficient multiplies zeros).
    """
    b = len(sub_weights)
    it = np.searchsorted(sub_weights, w, side="right")  # upper_bound
    lower = np.where(it >= b, b - 2, np.where(it > 0, it - 1, 0))
    upper = lower + 1
    alpha = (w - sub_weights[lower]) / (sub_weights[upper] - sub_weights[lower])
    coeff = np.zeros((len(w), b))
    rows = np.arange(len(w))
    coeff[rows, lower] += 1.0 - alpha
    coeff[rows, upper] += alpha
    return coeff


def dense_sub_shapes(shapes, num_points: int, *, normals: bool = False) -> np.ndarray:
    """(B, N, 3) float64: the non-null sub-shapes of ``shapes`` as dense offset fields.

    B = Σ_s (number of sub-shapes of s − 1); order: shape by shape, sub-shapes
    ascending by weight, the null shape (weight exactly 0, all zeros) left out
    wherever it falls (in-betweens may have negative weights).
    Duplicate point indices within a shape add up (np.add.at), as
    ``UsdSkelApplyBlendShape`` adds each entry.
    """
    blocks = []
    for shape in shapes:
        offsets = shape.sub_normal_offsets if normals else shape.sub_offsets
        for b in np.flatnonzero(shape.sub_weights != 0.0):  # all but the null shape
            dense = np.zeros((num_points, 3))
            if offsets is not None:
                if shape.point_indices is None:
                    dense += offsets[b]
                else:
                    np.add.at(dense, shape.point_indices, offsets[b])
            blocks.append(dense)
    return np.stack(blocks) if blocks else np.zeros((0, num_points, 3))


def sub_shape_weights(shapes, weights: np.ndarray) -> np.ndarray:
    """(F, B) coefficients of the non-null sub-shapes (the order of :func:`dense_sub_shapes`).

    weights: (F, S) shape weights in the order of ``shapes``.
    """
    cols = [sub_shape_coefficients(shape.sub_weights, weights[:, s].astype(np.float64))
            [:, shape.sub_weights != 0.0] for s, shape in enumerate(shapes)]
    return np.concatenate(cols, axis=1) if cols else np.zeros((weights.shape[0], 0))


def apply_blend_shapes(rest: np.ndarray, sub_deltas: np.ndarray, coefficients: np.ndarray, *,
                       normals: bool = False) -> np.ndarray:
    """Blend-shaped points (F, N, 3) float64, mesh space.

    rest: (N, 3); sub_deltas: (B, N, 3) dense sub-shape offsets; coefficients:
    (F, B) from :func:`sub_shape_weights`. p' = rest + Σ_b c_b · delta_b as one
    matrix product. normals=True renormalises the result (as
    ``BlendShapeQuery::ComputeDeformedNormals`` does after adding normal offsets).
    """
    f = coefficients.shape[0]
    n = rest.shape[0]
    out = coefficients @ sub_deltas.reshape(sub_deltas.shape[0], n * 3)
    out = out.reshape(f, n, 3) + rest.astype(np.float64)[None]
    if normals:
        out /= _norm(out)
    return out


def _norm(v: np.ndarray) -> np.ndarray:
    return np.sqrt(v[..., 0:1] ** 2 + v[..., 1:2] ** 2 + v[..., 2:3] ** 2)


def joint_weight_matrix(joint_indices, joint_weights, num_joints: int) -> np.ndarray:
    """(N, J + 1) float64: W[n, j] = Σ_i w_ni [j(n, i) = j]; column J is the identity joint.

    joint_indices: (N, E) int (values in [0, J]); joint_weights: (N, E).
    Influences of weight 0 contribute nothing, as in ``UsdSkelSkinPointsLBS``.
    """
    n = joint_indices.shape[0]
    dense = np.zeros((n, num_joints + 1))
    np.add.at(dense, (np.arange(n)[:, None], joint_indices), joint_weights.astype(np.float64))
    return dense


def _blend_matrices(weight_matrix, mats) -> np.ndarray:
    """(F, N, k, c): Σ_j W[n, j] · mats[f, j] (mats (F, J, k, c); column J of W = identity)."""
    f, j, k, c = mats.shape
    n = weight_matrix.shape[0]
    full = np.concatenate([mats, np.broadcast_to(np.eye(k, c), (f, 1, k, c))], axis=1)
    return (weight_matrix[None] @ full.reshape(f, j + 1, k * c)).reshape(f, n, k, c)


def _row_times(v: np.ndarray, m: np.ndarray) -> np.ndarray:
    """Row vectors v (F, N, k) times per-point matrices m (F, N, k, l) → (F, N, l)."""
    out = v[..., 0:1] * m[..., 0, :]
    for c in range(1, v.shape[-1]):
        out += v[..., c:c + 1] * m[..., c, :]
    return out


def skin_points_lbs(points, geom_bind, skinning, weight_matrix) -> np.ndarray:
    """LBS: points (F, N, 3) mesh space → (F, N, 3) float64 skel space.

    geom_bind (4, 4), skinning (F, J, 4, 4) row-vector; weight_matrix (N, J + 1)
    from :func:`joint_weight_matrix`.
    p'' = Σ_i w_i · (p · G) · S_j(i), evaluated as (p · G) · (Σ_i w_i S_j(i)).
    """
    f, n, _ = points.shape
    # geom_bind and skinning transforms are affine (last column 0, 0, 0, 1), so
    # p · M = p · M[:3, :3] + M[3, :3] for the homogeneous row (p, 1).
    bound = points @ geom_bind[:3, :3] + geom_bind[3, :3]
    out = np.empty((f, n, 3))
    for a in range(0, f, _LBS_CHUNK_FRAMES):
        b = min(f, a + _LBS_CHUNK_FRAMES)
        blended = _blend_matrices(weight_matrix, skinning[a:b, :, :, :3])
        out[a:b] = _row_times(bound[a:b], blended[..., :3, :]) + blended[..., 3, :]
    return out


def _inv_transpose3(m: np.ndarray) -> np.ndarray:
    """Inverse transpose of the upper 3×3 block(s) of (…, 4, 4) matrices."""
    return np.swapaxes(np.linalg.inv(m[..., :3, :3]), -1, -2)


def skin_normals_lbs(normals, geom_bind, skinning, weight_matrix) -> np.ndarray:
    """LBS for normals: (F, N, 3) mesh space → (F, N, 3) float64 skel space, unit length.

    geom_bind (4, 4), skinning (F, J, 4, 4) row-vector; weight_matrix (N, J + 1).

    As directions through the inverse transposes of the upper 3×3 blocks:
    n'' = normalize(Σ_i w_i · (n · G⁻ᵀ) · S_j(i)⁻ᵀ).
    """
    f = normals.shape[0]
    nb = normals @ _inv_transpose3(geom_bind)
    mats = _inv_transpose3(skinning)
    out = np.empty(normals.shape)
    for a in range(0, f, _LBS_CHUNK_FRAMES):
        b = min(f, a + _LBS_CHUNK_FRAMES)
        out[a:b] = _row_times(nb[a:b], _blend_matrices(weight_matrix, mats[a:b]))
    return out / _norm(out)


# ---- dual-quaternion skinning (UsdSkelSkinPointsDQS / UsdSkelSkinNormalsDQS), row-vector.
# Written apart from rig.skinning on purpose (an independent oracle), from the UsdSkel
# documentation and utils.cpp's description: per joint A = Sc · R (scale/shear, then the
# rotation of the polar decomposition; a mirror keeps R proper), blended as
# p'' = rot(normalize(Σ ±w q_j)) (Σ w (p·G)·Sc_j) + translation of the blended dual
# quaternion; ± puts each q on the pivot's (largest weight) hemisphere; the scale sum is
# used only if some joint of the mesh scales (|Sc − I| > 1e-6) that frame, else p·G.

def _qmul(a, b):
    """Hamilton product of (..., 4) quaternions (w, x, y, z)."""
    return np.stack([a[..., 0] * b[..., 0] - np.sum(a[..., 1:] * b[..., 1:], -1),
                     *np.moveaxis(a[..., :1] * b[..., 1:] + b[..., :1] * a[..., 1:]
                                  + np.cross(a[..., 1:], b[..., 1:]), -1, 0)], axis=-1)


def _quat_of_row_rotation(r):
    """Unit quaternion (w, x, y, z) of a row-vector rotation r (p' = p · r), via the
    4×4 symmetric matrix whose top eigenvector it is (Bar-Itzhack): slow, sign-free."""
    c = np.swapaxes(r, -1, -2)  # the column-vector rotation
    xx, yy, zz = c[..., 0, 0], c[..., 1, 1], c[..., 2, 2]
    k = np.stack([
        np.stack([xx + yy + zz, c[..., 2, 1] - c[..., 1, 2], c[..., 0, 2] - c[..., 2, 0], c[..., 1, 0] - c[..., 0, 1]], -1),
        np.stack([c[..., 2, 1] - c[..., 1, 2], xx - yy - zz, c[..., 0, 1] + c[..., 1, 0], c[..., 0, 2] + c[..., 2, 0]], -1),
        np.stack([c[..., 0, 2] - c[..., 2, 0], c[..., 0, 1] + c[..., 1, 0], yy - xx - zz, c[..., 1, 2] + c[..., 2, 1]], -1),
        np.stack([c[..., 1, 0] - c[..., 0, 1], c[..., 0, 2] + c[..., 2, 0], c[..., 1, 2] + c[..., 2, 1], zz - xx - yy], -1),
    ], -2) / 3.0
    _vals, vecs = np.linalg.eigh(k)
    return vecs[..., :, -1]


def _rotate_rows(q, v):
    """Row vectors v (..., 3) rotated by unit quaternions q (..., 4): q v q*."""
    qv = np.concatenate([np.zeros(v.shape[:-1] + (1,)), v], -1)
    conj = q * np.array([1.0, -1.0, -1.0, -1.0])
    return _qmul(_qmul(q, qv), conj)[..., 1:]


def _gf_orthonormal_rows(m):
    """GfMatrix3d::GetOrthonormalized (rows): GfOrthogonalizeBasis' iteration, each row
    minus its projections on the other two, halfway, renormalised, until it moves < 1e-6."""
    t = m / np.linalg.norm(m, axis=-1, keepdims=True)
    going = np.ones(m.shape[:-2], bool)
    for _ in range(20):
        nxt = np.empty_like(t)
        for i, (a, b) in enumerate(((1, 2), (0, 2), (0, 1))):
            v = t[..., i, :]
            v = v - np.sum(t[..., a, :] * v, -1, keepdims=True) * t[..., a, :]
            v = v - np.sum(t[..., b, :] * v, -1, keepdims=True) * t[..., b, :]
            nxt[..., i, :] = v
        c = 0.5 * (t + nxt)
        c /= np.linalg.norm(c, axis=-1, keepdims=True)
        going &= np.sum((t - c) ** 2, axis=(-1, -2)) >= 1e-12
        t = np.where(going[..., None, None], c, t)
    return t


def _with_identity_joint(mats):
    """(F, J + 1, ...) with joint J (a joint the skeleton lacks) the identity."""
    f = mats.shape[0]
    eye = np.broadcast_to(np.eye(mats.shape[-1]), (f, 1) + mats.shape[-2:])
    return np.concatenate([mats, eye], axis=1)


def _identity_quat_joint(q, real=1.0):
    """(F, J + 1, 4): joint J (a joint the skeleton lacks) gets (real, 0, 0, 0)."""
    extra = np.zeros((q.shape[0], 1, 4))
    extra[..., 0] = real
    return np.concatenate([q, extra], axis=1)


def _dqs_blend(vecs, quats, scales, ji, jw, mesh_joints):
    """The shared DQS blend: vecs (F, N, 3) in bind space; quats (F, J+1, 4); scales
    (F, J+1, 3, 3) row-vector; returns (rotated scaled vecs (F, N, 3), blended
    quaternions (F, N, 4) unnormalised, and the sign-weighted weights (F, N, E))."""
    w = np.asarray(jw, np.float64)
    pivot = np.take_along_axis(ji, np.argmax(jw, axis=1)[:, None], axis=1)[:, 0]
    q = quats[:, ji]                                   # (F, N, E, 4)
    sign = np.where(np.sum(q * quats[:, pivot][:, :, None], -1) < 0.0, -1.0, 1.0)
    sw = sign * w[None]
    blended = np.sum(sw[..., None] * q, axis=2)
    scaled_frames = np.abs(scales[:, mesh_joints] - np.eye(3)).max(axis=(1, 2, 3), initial=0.0) > 1e-6
    scaled = np.einsum("fni,fneij,ne->fnj", vecs, scales[:, ji], w)
    scaled = np.where(scaled_frames[:, None, None], scaled, vecs)
    unit = blended / np.linalg.norm(blended, axis=-1, keepdims=True)
    return _rotate_rows(unit, scaled), blended, sw


def skin_points_dqs(points, geom_bind, skinning, joint_indices, joint_weights, mesh_joints) -> np.ndarray:
    """DQS: points (F, N, 3) mesh space → (F, N, 3) float64 skel space.

    geom_bind (4, 4), skinning (F, J, 4, 4) row-vector; joint_indices (N, E) into
    the skeleton's order (J = a joint it lacks), joint_weights (N, E) as authored;
    mesh_joints (K,) the joints whose scale is checked."""
    a = skinning[..., :3, :3]
    u, _s, vt = np.linalg.svd(a)
    rot = u @ vt
    rot *= np.sign(np.linalg.det(rot))[..., None, None]
    scales = a @ np.swapaxes(rot, -1, -2)            # A = Sc · R  →  Sc = A · Rᵀ
    q = _quat_of_row_rotation(rot)
    t = skinning[..., 3, :3]
    dual = 0.5 * _qmul(np.concatenate([np.zeros(t.shape[:-1] + (1,)), t], -1), q)
    q, dual, scales = _identity_quat_joint(q), _identity_quat_joint(dual, real=0.0), _with_identity_joint(scales)
    bound = points @ geom_bind[:3, :3] + geom_bind[3, :3]
    moved, real, sw = _dqs_blend(bound, q, scales, joint_indices, joint_weights, mesh_joints)
    d = np.sum(sw[..., None] * dual[:, joint_indices], axis=2)
    trans = 2.0 * _qmul(d, real * np.array([1.0, -1.0, -1.0, -1.0]))[..., 1:]
    return moved + trans / np.sum(real * real, -1, keepdims=True)


def skin_normals_dqs(normals, geom_bind, skinning, joint_indices, joint_weights, mesh_joints) -> np.ndarray:
    """DQS for normals: (F, N, 3) mesh space → (F, N, 3) float64 skel space, unit length.
    The rotation of each normal matrix N_j = A_j⁻ᵀ is GfMatrix3d's orthonormalisation
    of it (as UsdSkel), the rest Sn_j = N_j · Rn_j⁻¹."""
    nm = _inv_transpose3(skinning)
    rot = _gf_orthonormal_rows(nm)
    scales = _with_identity_joint(nm @ np.linalg.inv(rot))
    q = _identity_quat_joint(_quat_of_row_rotation(rot))
    bound = normals @ _inv_transpose3(geom_bind)
    moved, _real, _sw = _dqs_blend(bound, q, scales, joint_indices, joint_weights, mesh_joints)
    return moved / _norm(moved)


def evaluate(rig: ReferenceRig, pose: ReferencePose, *, chunk_frames: int = _LBS_CHUNK_FRAMES
             ) -> list[tuple[np.ndarray, np.ndarray | None]]:
    """Deform every mesh at every frame of ``pose``.

    Returns per mesh (points (F, N, 3) float32, normals (F, N, 3) float32 | None),
    in mesh space, i.e. what ``UsdSkel.BakeSkinning`` writes. Frames are
    processed ``chunk_frames`` at a time (float64 temporaries stay bounded).
    """
    f = len(pose.times)
    out = [(np.empty((f,) + m.rest_points.shape, np.float32),
            None if m.rest_normals is None else np.empty((f,) + m.rest_normals.shape, np.float32))
           for m in rig.meshes]
    for a in range(0, f, chunk_frames):
        b = min(f, a + chunk_frames)
        part = ReferencePose(times=pose.times[a:b], joint_local=pose.joint_local[a:b],
                             blend_shape_weights=pose.blend_shape_weights[a:b],
                             skel_to_mesh=pose.skel_to_mesh[a:b])
        for (points, normals), (p, n) in zip(out, _evaluate_chunk(rig, part)):
            points[a:b] = p
            if normals is not None:
                normals[a:b] = n
    return out


def _evaluate_chunk(rig: ReferenceRig, pose: ReferencePose):
    """:func:`evaluate` for one chunk of frames; float64 results."""
    skel_from_joint = forward_kinematics(rig.parent_indices, pose.joint_local)
    skin = skinning_transforms(skel_from_joint, rig.bind_transforms)
    f = len(pose.times)
    out = []
    for m, mesh in enumerate(rig.meshes):
        idx = mesh.shape_weight_index
        weights = np.where(idx[None] >= 0, pose.blend_shape_weights[:, np.maximum(idx, 0)], 0.0) \
            if len(idx) else np.zeros((f, 0))
        coeff = sub_shape_weights(mesh.shapes, weights)
        points = apply_blend_shapes(mesh.rest_points, mesh.sub_deltas, coeff)
        normals = None
        if mesh.rest_normals is not None:
            if mesh.sub_normal_deltas is None:
                normals = np.broadcast_to(mesh.rest_normals.astype(np.float64),
                                          (f,) + mesh.rest_normals.shape)
            else:
                normals = apply_blend_shapes(mesh.rest_normals, mesh.sub_normal_deltas, coeff,
                                             normals=True)
        if mesh.has_skinning:
            to_mesh = pose.skel_to_mesh[:, m]  # (F, 4, 4)
            dqs = mesh.skinning_method == "dualQuaternion"
            if dqs:
                points = skin_points_dqs(points, mesh.geom_bind, skin, mesh.joint_indices, mesh.joint_weights,
                                         mesh.mesh_joints)
            else:
                points = skin_points_lbs(points, mesh.geom_bind, skin, mesh.weight_matrix)
            points = points @ to_mesh[:, :3, :3] + to_mesh[:, None, 3, :3]
            if normals is not None:
                if dqs:
                    normals = skin_normals_dqs(normals, mesh.geom_bind, skin, mesh.joint_indices,
                                               mesh.joint_weights, mesh.mesh_joints)
                else:
                    normals = skin_normals_lbs(normals, mesh.geom_bind, skin, mesh.weight_matrix)
                normals = normals @ _inv_transpose3(to_mesh)
        out.append((points, normals))
    return out
