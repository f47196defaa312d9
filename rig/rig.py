"""The rig: a UsdSkel character resolved once, evaluated for F frames at a time in drjit.

Glossary of spaces (after UsdSkel's; every kernel docstring uses these names)

* **mesh rest space** — where a mesh's ``points``, ``normals`` and the blend
  shapes' ``offsets`` / ``normalOffsets`` are authored.
* **bind space** — rest points taken through ``skel:geomBindTransform``
  (``skel_from_mesh_bind``): the mesh as it sat on the skeleton at bind time,
  in skeleton space.
* **joint space** — a joint's local frame. ``parent_from_joint`` is what the
  animation (or ``restTransforms``) supplies: ``T · R · S``.
* **skeleton space** — the Skeleton prim's local space: ``skel_from_joint`` is
  the chain ``skel_from_parent · parent_from_joint`` (parents first);
  ``skel_from_joint_bind`` are the ``bindTransforms``.
* **world** — ``world_from_skel`` / ``world_from_mesh``: the prims'
  local-to-world transforms at the default time; per time code ``t``
  (``world_from_skel(t)``, ``world_from_mesh(t)``) where the character's
  transforms animate (``Character.animated_transforms``).

Order of operations (per frame; all frames of a batch in the same kernels)

1. Pose: joint-local translations / rotations / scales for every skeleton
   joint (joints the animation does not drive keep their ``restTransforms``)
   and blend-shape weights per channel (:meth:`Rig.sample_pose`).
2. Skeleton: ``skel_from_joint(t)`` by forward kinematics; skinning transforms
   ``M_j = skel_from_joint(t) · inverse(skel_from_joint_bind) · skel_from_mesh_bind``.
3. Blend shapes, in mesh rest space: ``p' = p + Σ w_k Δ_k`` and
   ``n' = n + Σ w_k Δn_k`` over sub-shapes (primaries and in-betweens, with
   UsdSkel's in-between weight rule, :mod:`rig.morph`). Blend shapes precede
   skinning, as in UsdSkel. The shading attributes a mesh declares (blush,
   wrinkle) blend with the same sub-shape weights and are clamped to [0, 1]
   (:mod:`rig.attributes`, a kernel of their own).
4. Skinning (:mod:`rig.skinning`), by the mesh's ``primvars:skel:skinningMethod``:
   LBS ``p_skel = Σ w_i M_{j_i} p'`` (weights as authored) and
   ``n_skel = Σ w_i invT(M_{j_i}) n'``; or DQS (``dualQuaternion``): the
   scale/shear part of each transform blended linearly, then the blended,
   normalised unit dual quaternion of the rigid part (its tables are
   computed in numpy per frame and joint, :func:`rig.skinning.dqs_tables_np`):
   skeleton space.
5. Output space: ``space="mesh"`` — the space ``UsdSkel.BakeSkinning``
   writes: ``mesh_from_skel = inverse(world_from_mesh) · world_from_skel``;
   ``space="world"`` — ``world_from_skel``. Normals go through the
   inverse-transpose of the 3×3 part and are renormalised. Animated
   transforms: the same with ``world_from_skel(t)`` / ``world_from_mesh(t)``,
   sampled once per batch of times through the Character's hook
   (:meth:`Rig.prepare_transforms`; cached, so the frame loop that prepared
   them never reaches pxr) and read per frame in the kernel (F × 21 floats:
   the affine rows and the normals' inverse-transpose). A static character
   keeps the constant matrices: the same kernel as before.

A mesh bound to the skeleton with blend shapes but no joint influences is
not skinned (UsdSkel leaves it in mesh space): steps 2 and 4 are skipped and
``space="world"`` applies ``world_from_mesh``.

faceVarying normals: each face-vertex normal is deformed with the influences
and blend-shape normal offsets of the point it belongs to
(``face_vertex_indices``). (UsdSkel's own skinning leaves faceVarying
normals alone.)

Everything pxr happens in :func:`rig.usd_import.load_character`; this module
and the kernels below it never touch pxr.

Kernels per mesh and call: the skinning transforms (F·J) and the sub-shape
weights (F·K) — computed in numpy (float64 FK) when the Pose carries no
derivatives, as small drjit kernels when it does — then one fused drjit
kernel: each lane owns one point and B ≤ 16 frames (rig.morph.frame_blocking),
walks the point's stored blend-shape offsets (a CSR row, rig.morph.JaggedLayout
with sort=False) once for its B frames, then skins, transforms and writes each
frame.

On the numpy route (no derivatives) three things keep the work down:

* Active sub-shapes only: weights with |w| < 1e-6 are zeroed (UsdSkel's
  ``UsdSkelApplyBlendShape`` skips them) and the kernel walks a CSR table
  restricted to the sub-shapes with a weight in some frame of the batch
  (rig.morph.restrict_layout; built on first use per active set, a few kept
  per mesh). Same terms in the same order: bit-for-bit the full table's sums.
* Influences of weight 0 are not summed (rig.skinning.nonzero_first_np; a
  per-point loop count), which on the ICT head (25,627 of 26,719 points have
  one non-zero weight of two) halves the transform gathers.
* The kernel is traced inside a drjit frozen function (:data:`FREEZE`), replayed
  without Python tracing for later calls with the same F, space and active-set
  layout (a new active set or F records once more).
* Packet gathers (:data:`PACKET_GATHERS`; drjit's ``PacketOps``): the skinning
  transforms are one 16-float record per (joint, frame)
  (:func:`rig.skeleton.skinning_rows_packed_np`), a lane's B sub-shape weights
  are adjacent (:func:`rig.morph.interleave_frames_np`) and each stored offset
  is a 4-float record (plus one for its normal offset), so each is one vector
  load and a transpose instead of 12, B and 7 scalar gathers. Same numbers in,
  same sums: bit-for-bit the scalar-gather kernel (tests/test_rig_packets.py).
  :meth:`Rig.evaluate` samples the pose straight into numpy (no Pose tensors to
  build and free on the device) and F, Fb are opaque arrays made once.

* Paired output stores (:data:`PAIRED_STORES`, :func:`_scatter_vec3`): the CPU has
  AVX2 and no AVX-512, so LLVM writes every scatter lane by lane, and the 6 scalar
  stores per point and frame were 54 % of the F = 240 kernel's CPU time (117 → 54 ms
  without them, the compute kept: an ablation, load 5). Where F·N is even, each
  point's 3 floats are one 2-float packet store and one scalar store: same bits,
  F = 240 0.514 → 0.440 ms/frame of CPU time (bench stage, A/B in one process, load 5);
  ``python -m pipeline.bench.bench_rig_switch PAIRED_STORES`` (load 3-6, 21 samples):
  kernel time 2.012 → 1.938 ms/frame at F = 240, 1.824 → 1.438 at F = 16, wall 0.96×
  and 0.99×: a gain smaller than this shared machine's noise in single runs.

The kernel is launched in blocks of :data:`BLOCK_SIZE` lanes (drjit's default is
16,384): at F = 1 the ICT head's 26,719 lanes were two blocks, and on a busy
machine the call waited for the later of two pool threads.

Measured on the ICT head (bench: 12 of 57 shapes driven, 2 cores, Zen 4,
kernel time): F = 240 81 → 40 ms (active set 81 → 67, influences 67 → 40);
F = 1 2.8 → 0.34 ms, whole call ~3.8 → ~0.7 ms (freeze saves ~0.2 ms of it).
Packet gathers (issue 19; kernel time, min of runs, machine under load ~8,
each change A/B in one process): the skinning records F = 240 296 → 222 ms,
F = 1 1.48 → 1.19 ms; the weights and offset records on top of them 315 →
194 ms and 0.70 → 0.48 ms.
Tried and dropped: masked gathers for zero-weight influences (no gain),
unrolling the B frames in Python instead of the local-memory loop (2× slower),
frame-major lanes (1.7× slower), UNROLL 1 or 3 in the morph loop (no change);
issue 19's second round (load 5-14, A/B in one process): one lane per point looping
over its Fb blocks, so that a SIMD packet's output stores are neighbouring points of
one frame (same bits; 340 → 374 ms per 240-frame call, kernel 303 → 431 ms: slower);
blocks of 1024-4096 lanes at F = 240 (level, within noise). Where F = 240's kernel
time goes (kernel time, load 14, min of 7): all of it 314 ms, without the normals 220,
without the blend shapes 284: the per-frame skinning, its transform records and the
output stores are ~90 % of it, the blend-shape walk ~10 %.

A Pose with AD enabled uses B = 1 (drjit local memory is not differentiable),
the full CSR table, all E influences (no influence loop) and no frozen
function; reverse-mode AD through the symbolic morph loop is not exercised yet.
"""

from __future__ import annotations

import gc
from dataclasses import dataclass, field, replace

import numpy as np

from . import animation as anim_mod
from .attributes import AttributeLayout, blend_attributes, check_dof_values
from .strain import StrainLayout, vertex_strain
from .backend import Float, TensorXf, UInt32, dr, jit, llvm_block_size
from .character import Character, MeshTopology, SkinnedMesh
from .errors import RigError
from .morph import (MorphLayout, SubShapeTables, accumulate_blocked, build_layout, csr_table, drop_inactive,
                    frame_blocking, interleave_frames_np, JaggedLayout, restrict_layout, sub_shape_weights,
                    sub_shape_weights_blocked_np)
from .skeleton import (ChainTable, bind_table, skinning_rows, skinning_rows_np, skinning_rows_packed_np,
                       skinning_transforms_np)
from .skinning import dqs_tables_np, influences_of, nonzero_first_np, pivot_joints_np, skinning_method
from .transforms import matrix_dr, matrix_to_quat

SPACES = ("mesh", "world")
# Replay the deformation kernel of a Pose without derivatives through a drjit
# frozen function (no Python tracing per call). False: trace every call.
FREEZE = True
# The numpy route's kernel loads its per-call tables with packet gathers: the
# skinning transforms as one 16-float record per (joint, frame), a lane's B
# sub-shape weights adjacent, each stored offset as one or two 4-float records.
# False: 12 row arrays, frame-blocked weights, one gather per float (the same
# sums, bit for bit; kept as the reference the tests compare against).
PACKET_GATHERS = True
# Lanes per block of the deformation kernel's launch (LLVM; drjit's default 16,384):
# F = 1 on the ICT head is 26,719 lanes, 2 default blocks, so the call waits for
# the later of two threads; on the shared 2-core machine (load 5-7) 4096 took
# F = 1 from 5.5 to 3.8-4.5 ms/frame and left F = 240 level (bench_rig A/B, one process).
BLOCK_SIZE = 4096
# The numpy route writes each output point / normal as one 2-float packet store and one
# scalar store (:func:`_scatter_vec3`) where the flat output's size is even (F·N even),
# instead of three scalar stores: AVX2 has no vector scatter, so LLVM writes a scatter
# lane by lane, and those stores were half of the F = 240 kernel's CPU time.
# False: three scalar stores (the same bits; the reference the tests compare against).
PAIRED_STORES = True


# ----------------------------------------------------------------------------
# Pose and results
# ----------------------------------------------------------------------------

def _as_tensor(x, shape_tail, name):
    if isinstance(x, TensorXf):
        t = x
    elif dr.is_array_v(x) and not dr.is_tensor_v(x):
        raise RigError(f"Pose.{name}: pass a TensorXf or a numpy array, not {type(x).__name__}")
    else:
        a = np.asarray(x, dtype=np.float32)
        if a.ndim == len(shape_tail):  # a single frame
            a = a[None]
        t = TensorXf(np.ascontiguousarray(a))
    if t.ndim != len(shape_tail) + 1 or any(s is not None and t.shape[i + 1] != s
                                            for i, s in enumerate(shape_tail)):
        raise RigError(f"Pose.{name} has shape {tuple(t.shape)}; expected (F, "
                       + ", ".join("·" if s is None else str(s) for s in shape_tail) + ")")
    return t


@dataclass
class Pose:
    """What the rig is driven by, for F frames (skeleton joint order, rig channel order).

    translations: (F, J, 3) joint-local, stage units. rotations: (F, J, 4)
    joint-local quaternions (real, i, j, k). scales: (F, J, 3).
    blend_shape_weights: (F, S) in :attr:`Rig.blend_shape_names` order.
    Fields are ``TensorXf`` (drjit; may carry AD); numpy arrays are accepted
    and converted on construction. ``Pose.numpy()`` gives numpy copies.
    """

    translations: TensorXf
    rotations: TensorXf
    scales: TensorXf
    blend_shape_weights: TensorXf

    def __post_init__(self):
        fields = ("translations", "rotations", "scales", "blend_shape_weights")
        from_host = all(isinstance(getattr(self, k), np.ndarray) for k in fields)
        host = {k: np.ascontiguousarray(getattr(self, k), np.float32) for k in fields} if from_host else None
        self.translations = _as_tensor(self.translations, (None, 3), "translations")
        self.rotations = _as_tensor(self.rotations, (None, 4), "rotations")
        self.scales = _as_tensor(self.scales, (None, 3), "scales")
        self.blend_shape_weights = _as_tensor(self.blend_shape_weights, (None,), "blend_shape_weights")
        F = self.translations.shape[0]
        J = self.translations.shape[1]
        for name in ("rotations", "scales", "blend_shape_weights"):
            t = getattr(self, name)
            if t.shape[0] != F:
                raise RigError(f"Pose.{name} has {t.shape[0]} frames, translations has {F}")
            if name != "blend_shape_weights" and t.shape[1] != J:
                raise RigError(f"Pose.{name} has {t.shape[1]} joints, translations has {J}")
        # A host copy when built from numpy, so the rig need not read it back.
        object.__setattr__(self, "_host", host)

    def __setattr__(self, name, value):
        object.__setattr__(self, name, value)
        if name in ("translations", "rotations", "scales", "blend_shape_weights"):
            object.__setattr__(self, "_host", None)

    @property
    def num_frames(self) -> int:
        return int(self.translations.shape[0])

    def numpy(self) -> dict[str, np.ndarray]:
        """Copies as numpy: translations (F, J, 3), rotations (F, J, 4), scales
        (F, J, 3), blend_shape_weights (F, S), float32."""
        host = getattr(self, "_host", None)
        if host is not None and all(h.ndim == len(getattr(self, k).shape) for k, h in host.items()):
            return {k: v.copy() for k, v in host.items()}
        return {k: np.array(getattr(self, k)) for k in
                ("translations", "rotations", "scales", "blend_shape_weights")}


@dataclass(frozen=True)
class MeshFrames:
    """Deformed geometry of one mesh for F frames.

    path: the Mesh prim path. points: TensorXf (F, N, 3) in the requested
    space, stage units. normals: TensorXf (F, N, 3) unit length (or
    (F, sum(faceVertexCounts), 3) for faceVarying normals), or None when the
    mesh has no authored normals. space: "mesh" or "world".
    attributes: shading attribute name -> TensorXf (F, N) in [0, 1]
    (:mod:`rig.attributes`); empty when the mesh declares none or they were
    not asked for.
    """

    path: str
    points: TensorXf
    normals: TensorXf | None
    space: str = "mesh"
    attributes: dict = field(default_factory=dict)
    # TensorXf (F, N, 3) per-vertex (Cuu, Cuv, Cvv) against the rest shape (rig/strain.py),
    # or None: only for meshes with UVs, when the rig's ``strain_outputs`` is set
    strain: TensorXf | None = None

    def numpy(self) -> tuple[np.ndarray, np.ndarray | None]:
        """(points (F, N, 3) float32, normals (F, N, 3) float32 or None)."""
        p = np.array(self.points, dtype=np.float32)
        n = None if self.normals is None else np.array(self.normals, dtype=np.float32)
        return p, n


# ----------------------------------------------------------------------------
# precomputed per-mesh data
# ----------------------------------------------------------------------------

def _decompose_rest(rest: np.ndarray, file, skel_path, joints):
    """(J, 4, 4) parent_from_joint -> translations (J, 3), quats (J, 4), scales (J, 3)."""
    t = rest[:, :3, 3].copy()
    a = rest[:, :3, :3]
    s = np.linalg.norm(a, axis=1)  # column norms
    neg = np.linalg.det(a) < 0
    s[neg, 0] *= -1.0
    with np.errstate(divide="ignore", invalid="ignore"):
        r = a / s[:, None, :]
    q = matrix_to_quat(r)
    from .transforms import compose_trs
    back = compose_trs(t, q, s)
    err = np.abs(back - rest).max(axis=(1, 2))
    scale = np.maximum(1.0, np.abs(rest).max(axis=(1, 2)))
    bad = np.nonzero(~(err <= 1e-5 * scale))[0]
    if bad.size:
        j = int(bad[0])
        raise RigError(f"restTransforms of joint {joints[j]!r} is not a translate/rotate/scale "
                       f"(shear or degenerate scale): {rest[j].tolist()}", file=file, prim=skel_path)
    return t.astype(np.float32), q.astype(np.float32), s.astype(np.float32)


def _to_device(a: np.ndarray):
    """A flat float32 numpy array as a drjit Float (which maps the memory), from
    a fresh 64-byte-aligned copy: the caller may reuse ``a``, and a frozen
    function sees the same alignment on every call (a change would retrace)."""
    buf = np.empty(a.size + 16, np.float32)
    off = (-buf.ctypes.data % 64) // 4
    view = buf[off:off + a.size]
    view[...] = a.reshape(-1)
    return Float(view)


def _affine_dr(m: np.ndarray):
    """(4, 4) -> width-1 Matrix4f, plus the inverse-transpose of its 3×3 (Matrix3f)."""
    it = np.linalg.inv(m[:3, :3]).T
    m3 = jit.Matrix3f(*[dr.opaque(Float, float(v), 1) for v in it.reshape(-1)])
    return matrix_dr(m), m3


class _MeshPlan:
    """Everything frame-independent that the kernels of one mesh need (drjit arrays)."""

    def __init__(self, mesh: SkinnedMesh, skeleton, channel_index: dict[str, int], method: str = "lbs"):
        topo = mesh.topology
        self.method = method
        self.skin = skinning_method(method)
        self.mesh = mesh
        self.path = topo.path
        self.N = topo.num_points
        self.skinned = mesh.skinned
        self.E = mesh.influences_per_point
        self.rest = Float(np.ascontiguousarray(topo.rest_points, np.float32).reshape(-1))
        self.normals_interp = topo.normals_interpolation
        self.rest_n = None
        self.fv_map = None
        if topo.rest_normals is not None:
            self.rest_n = Float(np.ascontiguousarray(topo.rest_normals, np.float32).reshape(-1))
            if topo.normals_interpolation == "faceVarying":
                self.fv_map = UInt32(topo.face_vertex_indices.astype(np.uint32))
        self.num_normals = 0 if topo.rest_normals is None else int(topo.rest_normals.shape[0])

        # Blend shapes: vertex-major CSR, packed entries, sub-shape -> rig channel tables.
        self.layout: MorphLayout = build_layout(mesh.blend_shapes, self.N)
        self.K = self.layout.num_sub
        self.morph_normals = self.layout.dnrm is not None and self.rest_n is not None
        if self.K:
            chan = np.array([channel_index[bs.channel] for bs in mesh.blend_shapes], np.int64)
            self.tables_np = SubShapeTables.build(self.layout, chan)
            self.tables = self.tables_np.to_device()
            # CSR in point order: on the ICT head it beat jagged diagonals at
            # F = 240 (84 vs 111 ms kernel) and matched them at F = 1 and 16.
            self.csr = csr_table(self.layout, self.morph_normals)
            # The host layout (kept for the restricted tables, table_for) reads its offsets
            # and sub-shape indices from the records the device maps: one copy of them.
            self.layout = replace(self.layout, sub=None)
        self._active_tables: dict = {}  # active sub-shape mask -> restricted CSR (device)
        self.attrs = AttributeLayout.build(mesh)
        if self.attrs is not None:
            assert np.array_equal(self.attrs.sub_channel, self.layout.sub_channel), "sub-shape order drifted"
            self.attrs_dev = self.attrs.to_device()

        # Influences (skeleton joint order) and bind transforms (geomBindTransform folded in).
        if self.skinned:
            # Non-zero weights first per point, so the kernel sums only those.
            idx, w, count = nonzero_first_np(mesh.joint_indices, mesh.joint_weights)
            self.jidx = UInt32(idx.reshape(-1))
            self.jw = Float(w.reshape(-1))
            self.jcount = UInt32(count)
            self.bind_np = bind_table(skeleton.skel_from_joint_bind, mesh.skel_from_mesh_bind)
            self.bind = Float(self.bind_np.astype(np.float32).reshape(-1))
            if method == "dqs":
                # DQS takes the geomBindTransform to bind space first; the joints'
                # transforms (decomposed per frame) are bind -> posed skeleton space.
                self.joint_bind_np = bind_table(skeleton.skel_from_joint_bind, np.eye(4))
                self.pivot = UInt32(pivot_joints_np(mesh.joint_indices, mesh.joint_weights))
                g4, _unused = _affine_dr(mesh.skel_from_mesh_bind)
                g3n = np.linalg.inv(mesh.skel_from_mesh_bind[:3, :3]).T
                self.gbind = (g4, jit.Matrix3f(*[dr.opaque(Float, float(v), 1) for v in g3n.reshape(-1)]))
                self.skin_joints = mesh.skinning_joints

        # Output spaces.
        world_from_skel = skeleton.world_from_skel
        world_from_mesh = topo.world_from_mesh
        if self.skinned:
            mats = {"mesh": np.linalg.inv(world_from_mesh) @ world_from_skel, "world": world_from_skel}
        else:
            mats = {"mesh": np.eye(4), "world": world_from_mesh}
        self.identity = {k: bool(np.allclose(v, np.eye(4), rtol=0, atol=1e-12)) for k, v in mats.items()}
        # The spaces that follow animated transforms ("mesh" of an unskinned mesh never moves).
        self.per_frame = {"mesh": self.skinned, "world": True}
        self.space = {k: _affine_dr(v) for k, v in mats.items()}
        self.space_np = mats

    def arrays(self, space: str) -> dict:
        """The drjit arrays the deformation kernel reads (None where absent)."""
        return {"rest": self.rest, "rest_n": self.rest_n, "fv_map": self.fv_map,
                "jidx": getattr(self, "jidx", None), "jw": getattr(self, "jw", None),
                "jcount": getattr(self, "jcount", None),
                # (fewer inputs, a cheaper frozen-function replay: the identity is not applied)
                "space": None if self.identity[space] else self.space[space],
                "pivot": getattr(self, "pivot", None), "gbind": getattr(self, "gbind", None)}

    def table_for(self, active: np.ndarray):
        """The CSR table (device) restricted to the sub-shapes in ``active`` ((K,)
        bool); None when none is active. Built on first use, a few kept."""
        if active.all():
            return self.csr
        if not active.any():
            return None
        key = active.tobytes()
        hit = self._active_tables.get(key)
        if hit is None:
            hit = JaggedLayout.build(restrict_layout(self.layout, active), self.morph_normals,
                                     sort=False).to_device()
            if len(self._active_tables) >= 8:
                self._active_tables.pop(next(iter(self._active_tables)))
            self._active_tables[key] = hit
        return hit


def _space_rows(world_from_skel: np.ndarray, world_from_mesh: np.ndarray, skinned: bool, space: str):
    """(F, 21) float32 per-frame output-space transforms: the 3×4 affine rows, then
    the 3×3 inverse-transpose for normals (what :func:`_affine_dr` gives for one)."""
    if not skinned:
        m = world_from_mesh
    elif space == "world":
        m = world_from_skel
    else:
        m = np.linalg.inv(world_from_mesh) @ world_from_skel  # mesh_from_skel(t)
    it = np.transpose(np.linalg.inv(m[:, :3, :3]), (0, 2, 1))
    return np.concatenate([m[:, :3, :].reshape(-1, 12), it.reshape(-1, 9)], axis=1).astype(np.float32)


def _gather_space(xf, f):
    """Frame ``f``'s (m4 rows, m3) from :func:`_space_rows` on the device."""
    base = f * 21
    v = [dr.gather(Float, xf, base + k) for k in range(21)]
    return [v[0:4], v[4:8], v[8:12]], [v[12:15], v[15:18], v[18:21]]


def _scatter_vec3(out, v, item, active, paired: bool):
    """Inside a kernel: floats ``3·item … 3·item + 2`` of the flat Float ``out`` = the
    Array3f ``v`` (masked by ``active``). paired (``out``'s size even): the two of them
    that start at an even float as one 2-float packet store (drjit's packet scatter:
    a SIMD packet's pairs are transposed and written 8 bytes a lane) and the third as a
    scalar store, instead of three scalar stores; the same floats land in the same place."""
    if not paired:
        dr.scatter(out, v, item, active)
        return
    odd = (item & 1) == 1  # 3·item odd: x alone, then (y, z) from an even float
    first = 3 * item
    pair = jit.Array2f(dr.select(odd, v[1], v[0]), dr.select(odd, v[2], v[1]))
    dr.scatter(out, pair, (first + 1) >> 1, active)
    dr.scatter(out, dr.select(odd, v[0], v[2]), dr.select(odd, first, first + 2), active)


def _apply_affine(m, p):
    return jit.Array3f(
        dr.fma(m[0][0], p[0], dr.fma(m[0][1], p[1], dr.fma(m[0][2], p[2], m[0][3]))),
        dr.fma(m[1][0], p[0], dr.fma(m[1][1], p[1], dr.fma(m[1][2], p[2], m[1][3]))),
        dr.fma(m[2][0], p[0], dr.fma(m[2][1], p[1], dr.fma(m[2][2], p[2], m[2][3]))),
    )


def _apply_linear(m3, n):
    return jit.Array3f(
        dr.fma(m3[0][0], n[0], dr.fma(m3[0][1], n[1], m3[0][2] * n[2])),
        dr.fma(m3[1][0], n[0], dr.fma(m3[1][1], n[1], m3[1][2] * n[2])),
        dr.fma(m3[2][0], n[0], dr.fma(m3[2][1], n[1], m3[2][2] * n[2])),
    )


# ----------------------------------------------------------------------------
# the rig
# ----------------------------------------------------------------------------

class Rig:
    """A UsdSkel character ready to evaluate: ``Rig.from_usd(path).evaluate(times)``.

    meshes: tuple of :class:`MeshTopology` (the renderer's static data).
    joint_names: skeleton joint paths (the Pose's joint order).
    blend_shape_names: the animation's blend-shape channels in its order,
    followed by any channel a mesh uses that the animation does not drive.
    time_range: (first, last) animation time code, or None if not animated.
    attribute_names: the shading attributes any mesh declares (blush, wrinkle, ...).
    """

    def __init__(self, character: Character, skinning: str | None = None):
        self.character = character
        # None: each mesh as its primvars:skel:skinningMethod says; a SKINNING name: every mesh so.
        self.skinning = skinning
        if skinning is not None:
            skinning_method(skinning)
        skel = character.skeleton
        self.skeleton = skel
        self.joint_names = tuple(skel.joints)
        anim = character.animation
        names = list(anim.blend_shapes) if anim is not None else []
        for m in character.meshes:
            for bs in m.blend_shapes:
                if bs.channel not in names:
                    names.append(bs.channel)
        self.blend_shape_names = tuple(names)
        self._channel_index = {n: i for i, n in reversed(list(enumerate(names)))}  # first wins
        self.meshes: tuple[MeshTopology, ...] = tuple(m.topology for m in character.meshes)
        self.attribute_names = tuple(dict.fromkeys(a.name for m in character.meshes for a in m.attributes))
        self.time_range = None
        if anim is not None:
            self.time_range = anim_mod.time_range(
                [anim.translations, anim.rotations, anim.scales, anim.blend_shape_weights])
        self._rest_t, self._rest_q, self._rest_s = _decompose_rest(
            skel.parent_from_joint_rest, character.source, skel.path, skel.joints)
        for m in character.meshes:
            if m.topology.num_points == 0:
                # drjit aborts the process on zero-width arrays; usd_import skips such meshes.
                raise RigError("mesh has no points; an empty mesh cannot be evaluated",
                               file=character.source, prim=m.path)
        self._lane_cache: dict = {}
        self._frozen: dict = {}
        # Animated transforms: time code -> (world_from_skel, {mesh: world_from_mesh}), sampled once.
        self.animated_transforms = tuple(getattr(character, "animated_transforms", ()))
        self._xforms: dict[float, tuple] = {}
        self._chains = ChainTable.from_parents(skel.parents)
        self._chains_dev = self._chains.to_device()
        self._anim_index = self._animation_index()
        joints = self._anim_index[0]
        self._anim_drives_all_joints = joints is not None and all(
            np.array_equal(ix, np.arange(len(self.joint_names))) for ix in joints)
        self._opaque: dict[int, object] = {}  # int -> opaque UInt32 (no memset kernel per call)
        self._plans = tuple(_MeshPlan(m, skel, self._channel_index, skinning or m.skinning_method)
                            for m in character.meshes)
        # Whether evaluate also returns each mesh's surface strain (MeshFrames.strain; set once,
        # by whoever renders strain-driven skin detail); layouts built on first use.
        self.strain_outputs = False
        self._strain_layouts: dict = {}

    @classmethod
    def from_usd(cls, source, skel_root: str | None = None, skinning: str | None = None) -> "Rig":
        """Resolve ``source`` (path or Usd.Stage) with :func:`rig.usd_import.load_character`.
        skinning: None (each mesh's authored method) or a :data:`rig.skinning.SKINNING` name for all."""
        from .usd_import import load_character

        if skinning is not None:
            skinning_method(skinning)  # fail before reading the stage
        return cls(load_character(source, skel_root), skinning=skinning)

    # ------------------------------------------------------------ transforms
    def prepare_transforms(self, times) -> None:
        """Sample the animated transforms at ``times`` ((F,) time codes) not sampled yet,
        in one call of the Character's hook (pxr, one XformCache per time); a no-op for a
        static character. Raises RigError naming the prim and the time of a NaN/inf or
        singular transform. The render path calls it for all of a job's times up front."""
        if not self.animated_transforms:
            return
        t = np.atleast_1d(np.asarray(times, np.float64))
        todo = sorted({float(x) for x in t} - set(self._xforms))
        if not todo:
            return
        hook = self.character.sample_transforms
        if hook is None:
            raise RigError("the character's transforms animate but it carries no sampler "
                           "(build it with rig.usd_import.load_character)", file=self.character.source,
                           prim=self.animated_transforms[0])
        wt = hook(np.array(todo))
        for i, time in enumerate(todo):
            self._xforms[time] = (wt.world_from_skel[i], {p: m[i] for p, m in wt.world_from_mesh.items()})

    def world_transforms(self, times) -> tuple[np.ndarray, dict[str, np.ndarray]]:
        """(world_from_skel (F, 4, 4), {mesh path: world_from_mesh (F, 4, 4)}) at ``times``:
        the default-time transforms repeated for a static character."""
        t = np.atleast_1d(np.asarray(times, np.float64))
        if not self.animated_transforms:
            F = t.size
            return (np.repeat(self.skeleton.world_from_skel[None], F, axis=0),
                    {m.path: np.repeat(m.world_from_mesh[None], F, axis=0) for m in self.meshes})
        self.prepare_transforms(t)
        hits = [self._xforms[float(x)] for x in t]
        return (np.stack([h[0] for h in hits]),
                {m.path: np.stack([h[1][m.path] for h in hits]) for m in self.meshes})

    # ------------------------------------------------------------------ pose
    @property
    def num_joints(self) -> int:
        return len(self.joint_names)

    def rest_pose(self, num_frames: int = 1) -> Pose:
        """The rest pose (restTransforms, all weights 0) repeated for F frames."""
        F, S = int(num_frames), len(self.blend_shape_names)
        return Pose(np.broadcast_to(self._rest_t, (F,) + self._rest_t.shape),
                    np.broadcast_to(self._rest_q, (F,) + self._rest_q.shape),
                    np.broadcast_to(self._rest_s, (F,) + self._rest_s.shape),
                    np.zeros((F, S), np.float32))

    def sample_pose(self, times) -> Pose:
        """The animation at ``times`` ((F,) stage time codes, fractional allowed),
        interpolated as USD does (:mod:`rig.animation`). Joints the animation
        does not drive (or all joints, if it lacks any of translations /
        rotations / scales, as in UsdSkel) keep their rest transforms; channels it
        does not drive are 0. Returns a :class:`Pose` (TensorXf fields)."""
        return Pose(**self._sample_pose_np(times))

    def _sample_pose_np(self, times) -> dict[str, np.ndarray]:
        """:meth:`sample_pose` as numpy: the dict of :meth:`Pose.numpy` (float32)."""
        t = np.atleast_1d(np.asarray(times, dtype=np.float64))
        if t.ndim != 1 or not np.all(np.isfinite(t)):
            raise RigError(f"sample_pose: times must be a finite (F,) array, got {times!r}",
                           file=self.character.source)
        F, S = t.size, len(self.blend_shape_names)
        anim = self.character.animation
        joints, channels = self._anim_index
        if joints is not None and self._anim_drives_all_joints:
            # Every skeleton joint, in its order: the samples are the pose (no rest
            # copies to overwrite; sample_track returns fresh float32 arrays).
            tr, ro, sc = (anim_mod.sample_track(track, t, kind, anim.held) for track, kind in
                          ((anim.translations, "linear"), (anim.rotations, "quat"), (anim.scales, "half")))
        else:
            tr = np.repeat(self._rest_t[None], F, axis=0)
            ro = np.repeat(self._rest_q[None], F, axis=0)
            sc = np.repeat(self._rest_s[None], F, axis=0)
        if joints is not None and not self._anim_drives_all_joints:
            a_idx, s_idx = joints
            tr[:, s_idx] = anim_mod.sample_track(anim.translations, t, "linear", anim.held)[:, a_idx]
            ro[:, s_idx] = anim_mod.sample_track(anim.rotations, t, "quat", anim.held)[:, a_idx]
            sc[:, s_idx] = anim_mod.sample_track(anim.scales, t, "half", anim.held)[:, a_idx]
        w = np.zeros((F, S), np.float32)
        if channels is not None:
            columns, rig_channels = channels
            w[:, rig_channels] = anim_mod.sample_track(anim.blend_shape_weights, t, "linear", anim.held)[:, columns]
        return {"translations": tr, "rotations": ro, "scales": sc, "blend_shape_weights": w}

    def _animation_index(self):
        """Where the animation's values go, resolved once: ((anim joint indices,
        skeleton joint indices) or None, (A,) rig channel of each animation
        channel or None). None where the animation drives no joint / channel
        (UsdSkel ignores joint tracks unless all of translations, rotations and
        scales are there)."""
        anim = self.character.animation
        if anim is None:
            return None, None
        joints = None
        if anim.translations is not None and anim.rotations is not None and anim.scales is not None \
                and len(anim.joints):
            skel_index = {j: i for i, j in enumerate(self.joint_names)}
            pairs = [(a, skel_index[j]) for a, j in enumerate(anim.joints) if j in skel_index]
            if pairs:
                joints = (np.array([p[0] for p in pairs]), np.array([p[1] for p in pairs]))
        channels = None
        if anim.blend_shape_weights is not None and len(anim.blend_shapes):
            # A channel named twice: the last one written wins (as a per-channel loop would).
            last = {self._channel_index[n]: a for a, n in enumerate(anim.blend_shapes)}
            columns = np.array(sorted(last.values()), np.int64)
            channels = (columns, np.array([self._channel_index[anim.blend_shapes[a]] for a in columns], np.int64))
        return joints, channels

    # -------------------------------------------------------------- evaluate
    def evaluate(self, times, space: str = "mesh", attributes: bool = True) -> list[MeshFrames]:
        """``evaluate_pose(sample_pose(times), space, attributes=attributes, times=times)``."""
        # The numpy route straight from the sampled values: no Pose tensors to
        # build (and free) on the device.
        host = self._sample_pose_np(times)
        return self._evaluate(host["translations"].shape[0], None, host, space, None, attributes, times)

    def evaluate_pose(self, pose: Pose, space: str = "mesh", attribute_dofs: dict | None = None,
                      attributes: bool = True, times=None) -> list[MeshFrames]:
        """Deform every mesh for the F frames of ``pose``.

        pose: :class:`Pose` (J = len(joint_names), S = len(blend_shape_names)).
        space: "mesh" (what UsdSkel.BakeSkinning writes) or "world".
        attribute_dofs: attribute name -> (F,) values of the ``attribute`` DOFs
            (:mod:`rig.attributes`); None: no DOF drives them.
        attributes: False skips the shading attributes (points and normals only).
        times: (F,) the pose's time codes; needed (and only read) when the
            character's transforms animate, to take each frame to its space.
        Returns one :class:`MeshFrames` per mesh, in :attr:`meshes` order.
        """
        if not isinstance(pose, Pose):
            raise RigError(f"evaluate_pose needs a Pose, got {type(pose).__name__}")
        F, J, S = pose.num_frames, self.num_joints, len(self.blend_shape_names)
        if pose.translations.shape[1] != J:
            raise RigError(f"Pose has {pose.translations.shape[1]} joints; the rig has {J} "
                           f"({', '.join(self.joint_names[:4])}{', …' if J > 4 else ''})",
                           file=self.character.source, prim=self.skeleton.path)
        if pose.blend_shape_weights.shape[1] != S:
            raise RigError(f"Pose has {pose.blend_shape_weights.shape[1]} blend-shape weights; the rig has "
                           f"{S} channels", file=self.character.source)
        # A Pose that carries no derivatives takes the numpy route for the small
        # per-(frame, joint) and per-(frame, shape) work (no tracing, float64
        # FK); one with AD stays in drjit end to end.
        differentiable = any(dr.grad_enabled(t) for t in (pose.translations, pose.rotations, pose.scales,
                                                           pose.blend_shape_weights))
        host = None if differentiable else pose.numpy()
        return self._evaluate(F, pose, host, space, attribute_dofs, attributes, times)

    def _evaluate(self, F: int, pose: Pose | None, host: dict | None, space, attribute_dofs, attributes,
                  times) -> list[MeshFrames]:
        """:meth:`evaluate_pose` of a checked pose: ``host`` (its numpy values) for the
        numpy route, else ``pose`` (with derivatives) for the drjit route."""
        S = len(self.blend_shape_names)
        unknown = sorted(set(attribute_dofs or ()) - set(self.attribute_names))
        if unknown:
            raise RigError(f"attribute DOF values for {unknown[0]!r}, which no mesh declares "
                           f"(attributes: {', '.join(self.attribute_names) or 'none'})",
                           file=self.character.source)
        if space not in SPACES:
            raise RigError(f"unknown space {space!r}; known: {', '.join(SPACES)}")
        xforms = None
        if self.animated_transforms:
            if times is None:
                raise RigError("the character's transforms animate "
                               f"({', '.join(self.animated_transforms)}): evaluate_pose needs times= "
                               "(the pose's time codes)", file=self.character.source,
                               prim=self.animated_transforms[0])
            t = np.atleast_1d(np.asarray(times, np.float64))
            if t.shape != (F,):
                raise RigError(f"evaluate_pose: {t.size} times for a Pose of {F} frames",
                               file=self.character.source)
            xforms = self.world_transforms(t)
        B, Fb = frame_blocking(F)
        if host is None:
            # drjit's local memory (used to carry B frames per lane) is not
            # differentiable: one frame per lane on this path.
            B, Fb = 1, F
        dof_values = check_dof_values(self.attribute_names, attribute_dofs, F,
                                      dict(file=self.character.source)) if attributes else None
        out = []
        for plan in self._plans:
            xf = None
            if xforms is not None and plan.per_frame[space]:
                xf = _to_device(_space_rows(xforms[0], xforms[1][plan.path], plan.skinned, space))
            out.append(self._evaluate_mesh(plan, pose, host, F, S, B, Fb, space, dof_values, xf))
        if self.strain_outputs and attributes:
            for i, frames in enumerate(out):
                layout = self._strain_layout(i)
                if layout is not None:
                    out[i] = replace(frames, strain=vertex_strain(layout, frames.points))
        return out

    def _strain_layout(self, i: int):
        if i not in self._strain_layouts:
            self._strain_layouts[i] = StrainLayout.build(self.meshes[i])
        return self._strain_layouts[i]

    def _host_tables(self, plan: _MeshPlan, host: dict, B: int, Fb: int, want_attrs: bool):
        """The numpy route's per-call kernel tables of one mesh: (rows, frame-blocked
        sub-shape weights for the attributes or None, kernel weights, CSR table or
        None, interleaved) from the pose's numpy values ``host``."""
        rows = subw = kernel_w = table = None
        interleaved = False
        if plan.skinned and plan.method == "dqs":
            m = skinning_transforms_np(host["translations"], host["rotations"], host["scales"],
                                       self.skeleton.parents, plan.joint_bind_np)
            dq, flags = dqs_tables_np(m, plan.skin_joints)
            rows = [_to_device(x) for x in dq] + [_to_device(x) for x in flags]
        elif plan.skinned:
            # Normal matrices are formed in the kernel from the rows (cofactors).
            pose_np = (host["translations"], host["rotations"], host["scales"], self.skeleton.parents,
                       plan.bind_np)
            if PACKET_GATHERS:  # one array of 16-float records: one packet gather per influence
                rows = _to_device(skinning_rows_packed_np(*pose_np))
            else:
                rows = [_to_device(x) for x in skinning_rows_np(*pose_np)]
        if plan.K:
            w_np = sub_shape_weights_blocked_np(host["blend_shape_weights"], plan.tables_np, B, Fb)
            # Sub-shapes with |w| < 1e-6 in every frame of the batch are
            # skipped (UsdSkelApplyBlendShape's early out): the kernel walks
            # only the stored offsets of the active ones.
            table = plan.table_for(drop_inactive(w_np, plan.K))
            if table is not None:
                interleaved = PACKET_GATHERS
                if interleaved:
                    # A lane's B weights adjacent (one packet gather per entry), and
                    # only what that walk reads (fewer inputs: a cheaper replay).
                    table = {k: table[k] for k in ("length", "col_ptr", "csr", "entries", "with_normals")}
                    kernel_w = _to_device(interleave_frames_np(w_np, plan.K, B, Fb))
                else:
                    kernel_w = _to_device(w_np)
                # blend_attributes reads the frame-blocked layout.
                if want_attrs:
                    subw = _to_device(w_np)
        return rows, subw, kernel_w, table, interleaved

    def _evaluate_mesh(self, plan: _MeshPlan, pose: Pose, host, F, S, B, Fb, space, dof_values,
                       xf=None) -> MeshFrames:
        """Skinning transforms (F·J), sub-shape weights (K·F), then one fused
        morph + skin + output kernel (one lane per point and B frames)."""
        want_n = plan.rest_n is not None
        # Lane indices first: drjit orders kernel inputs by creation, so making
        # (or fetching) them before this call's rows/weights keeps one kernel
        # text -- one compile -- for first and later calls alike.
        lanes = {plan.N: self._lanes(plan.N, Fb)}
        if want_n and plan.fv_map is not None:
            lanes[plan.num_normals] = self._lanes(plan.num_normals, Fb)
        rows = subw = kernel_w = table = None
        interleaved = False  # kernel_w in interleave_frames_np's layout (the numpy route)
        if host is not None:
            rows, subw, kernel_w, table, interleaved = self._host_tables(
                plan, host, B, Fb, dof_values is not None and plan.attrs is not None)
        else:
            if plan.skinned and plan.method == "dqs":
                # The per-joint polar decompositions are numpy work (dqs_tables_np).
                raise RigError("dual-quaternion skinning of a Pose with derivatives is not supported yet "
                               "(detach the Pose, or skin with skinning='lbs')",
                               file=self.character.source, prim=plan.path)
            if plan.skinned:
                rows = skinning_rows(pose.translations.array, pose.rotations.array, pose.scales.array,
                                     F, self._chains, self._chains_dev, plan.bind)
            if plan.K:
                subw = sub_shape_weights(pose.blend_shape_weights.array, F, S, plan.tables, B, Fb)
                table = plan.csr
            dr.eval(rows, subw)
            kernel_w = subw
        mesh = plan.arrays(space)
        if host is None:
            # AD: all E influences unrolled (no symbolic influence loop for
            # reverse mode to differentiate); zero weights add exact zeros.
            mesh["jcount"] = None
        inputs = {"rows": rows, "subw": kernel_w, "table": table, "lanes": lanes,
                  "F": self._opaque_uint(F), "Fb": self._opaque_uint(Fb), "mesh": mesh}
        if xf is not None:  # (absent for a static character: its inputs, and kernel, as before)
            inputs["xf"] = xf
        with llvm_block_size(BLOCK_SIZE):
            # (not on the AD route: a packet scatter of differentiable values is not exercised)
            paired = PAIRED_STORES and host is not None
            if host is None or not FREEZE:
                p_flat, n_flat = self._deform(plan, plan.skin, inputs, F, B, Fb, space, interleaved, paired)
            else:
                # No garbage collection while a frozen function records or replays:
                # the collector may free another Rig's frozen function then, which
                # drjit 1.5 answers with an abort (seen in the test suite, where
                # tracebacks keep Rigs in reference cycles).
                gc_on = gc.isenabled()
                gc.disable()
                try:
                    p_flat, n_flat = self._frozen_deform(plan, xf is not None)(inputs, F, B, Fb, space,
                                                                               interleaved, paired)
                finally:
                    if gc_on:
                        gc.enable()
            dr.eval(p_flat, n_flat)
        N = plan.N
        points = TensorXf(p_flat, (F, N, 3))
        normals = None if n_flat is None else TensorXf(n_flat, (F, plan.num_normals, 3))
        attrs = {}
        if dof_values is not None and plan.attrs is not None:
            attrs = blend_attributes(plan.attrs_dev, plan.attrs.names, N, subw, B * Fb, F, dof_values)
        return MeshFrames(path=plan.path, points=points, normals=normals, space=space, attributes=attrs)

    def _opaque_uint(self, value: int):
        """An opaque (evaluated) UInt32 of ``value``, made once: kernel inputs that
        keep one compiled kernel for every F, without a memset per call."""
        hit = self._opaque.get(value)
        if hit is None:
            if len(self._opaque) >= 64:
                self._opaque.pop(next(iter(self._opaque)))
            hit = self._opaque[value] = dr.opaque(UInt32, value)
        return hit

    def _frozen_deform(self, plan: _MeshPlan, per_frame: bool = False):
        """:meth:`_deform` of ``plan`` as a drjit frozen function: the kernel is
        traced once per (F, B, space, table layout) and replayed after; one
        function per plan and kind of output space (constant or per frame)."""
        key = (id(plan), per_frame)
        fn = self._frozen.get(key)
        if fn is None:
            # Closes over plan and the skinning kernel, not over self: no
            # reference cycle through the frozen function (freed with the Rig).
            deform, skin = Rig._deform, plan.skin
            fn = dr.freeze(lambda inputs, F, B, Fb, space, inter, paired:
                           deform(plan, skin, inputs, F, B, Fb, space, inter, paired),
                           limit=16, warn_after=32)
            self._frozen[key] = fn
        return fn

    @staticmethod
    def _deform(plan: _MeshPlan, skin, inputs: dict, F, B, Fb, space, interleaved: bool = False,
                paired: bool = False):
        """The fused morph + skin + output kernel of one mesh: flat (F·N·3)
        points and normals (or None). inputs: rows (12 Float, or one Float of
        16-float records) or None, subw Float (frame-blocked, or with
        ``interleaved`` :func:`rig.morph.interleave_frames_np`'s layout) or None, table (CSR dict) or None, lanes ({count: (element, fb)}),
        F and Fb opaque UInt32, mesh (:meth:`_MeshPlan.arrays`), optionally xf (F·21
        Float, :func:`_space_rows`: the per-frame output space). paired: write the outputs
        with :func:`_scatter_vec3`'s paired stores where their size is even. Every drjit
        array it reads comes through ``inputs`` (what a frozen function needs)."""
        rows, subw, table = inputs["rows"], inputs["subw"], inputs["table"]
        F_op, Fb_op = inputs["F"], inputs["Fb"]
        mesh = inputs["mesh"]
        want_n = plan.rest_n is not None
        ident = plan.identity[space]
        m4, m3 = (None, None) if ident else mesh["space"]
        xf = inputs.get("xf")  # per-frame output space (animated transforms), else None

        def finish(point, f, p, n, infl):
            """One frame of one point: skin, output space, normalise."""
            if plan.skinned and plan.method == "dqs":
                p, n = skin(point, f, F_op, plan.E, infl[0], infl[1], rows, p, n, count=infl[2],
                            pivot=infl[3], bind=mesh["gbind"])
            elif plan.skinned:
                p, n = skin(point, f, F_op, plan.E, infl[0], infl[1], rows, p, n, count=infl[2])
            if xf is not None:
                f4, f3 = _gather_space(xf, f)
                p = _apply_affine(f4, p) if p is not None else None
                n = _apply_linear(f3, n) if n is not None else None
            elif not ident:
                p = _apply_affine(m4, p) if p is not None else None
                n = _apply_linear(m3, n) if n is not None else None
            if n is not None:
                n = dr.normalize(n)
            return p, n

        def run(count, point_of, with_p, with_n, n_index, position_of=None):
            """Lanes (element, fb) for ``count`` elements; returns flat (F·count·3) outputs."""
            # Point-major lanes: the Fb lanes of one point are neighbours, so a
            # SIMD packet walks one row of offsets (measured ~3x faster than
            # frame-major lanes on the ICT head). The lane indices and F, Fb
            # enter as evaluated arrays, not literals: one compiled kernel
            # serves every frame count with the same B.
            elem, fb = inputs["lanes"][count]
            point = point_of(elem)  # the mesh point whose offsets / influences apply
            slot = n_index(elem)    # the output element (== point, or a face-vertex)
            p0 = dr.gather(jit.Array3f, mesh["rest"], point) if with_p else None
            n0 = dr.gather(jit.Array3f, mesh["rest_n"], slot) if with_n else None
            P = [p0] * B
            Q = [n0] * B if (with_n and plan.morph_normals) else None
            if table is not None:
                P0 = P if with_p else [jit.Array3f(0.0)] * B
                P, Q = accumulate_blocked(position_of(elem), fb, Fb_op, B, table, subw, P0, Q,
                                          interleaved=interleaved)
            infl = None
            if plan.skinned:  # (joints, weights, how many of them are non-zero[, DQS pivot joint])
                used = None if mesh["jcount"] is None else dr.gather(UInt32, mesh["jcount"], point)
                infl = (*influences_of(point, plan.E, mesh["jidx"], mesh["jw"]), used)
                if plan.method == "dqs":
                    infl += (dr.gather(UInt32, mesh["pivot"], point),)
            out_p = dr.empty(Float, F * count * 3) if with_p else None
            out_n = dr.empty(Float, F * count * 3) if with_n else None
            pair = paired and (F * count) % 2 == 0  # (a packet store needs an even size)
            if B == 1:
                f = fb
                p, n = finish(point, f, P[0] if with_p else None, Q[0] if Q is not None else n0, infl)
                if with_p:
                    _scatter_vec3(out_p, p, f * count + slot, True, pair)
                if with_n:
                    _scatter_vec3(out_n, n, f * count + slot, True, pair)
                return out_p, out_n
            # B frames per lane: park the accumulators in local memory and loop
            # over them, so the output is written by a single scatter site.
            lp = dr.alloc_local(jit.Array3f, B) if with_p else None
            lq = dr.alloc_local(jit.Array3f, B) if Q is not None else None
            for i in range(B):
                if with_p:
                    lp[i] = P[i]
                if lq is not None:
                    lq[i] = Q[i]

            def body(i):
                f = i * Fb_op + fb
                active = f < F_op
                f_safe = dr.minimum(f, F_op - 1)
                p = lp[i] if with_p else None
                n = (lq[i] if lq is not None else n0) if with_n else None
                p, n = finish(point, f_safe, p, n, infl)
                if with_p:
                    _scatter_vec3(out_p, p, f * count + slot, active, pair)
                if with_n:
                    _scatter_vec3(out_n, n, f * count + slot, active, pair)
                return (i + 1,)

            dr.while_loop((UInt32(0),), lambda i: i < B, body, labels=("i",), label="frames")
            return out_p, out_n

        N = plan.N
        vertex_n = want_n and plan.fv_map is None
        p_flat, n_flat = run(N, lambda e: e, True, vertex_n, lambda e: e, lambda e: e)
        if want_n and not vertex_n:
            fv = mesh["fv_map"]
            _unused, n_flat = run(plan.num_normals, lambda e: dr.gather(UInt32, fv, e), False, True,
                                  lambda e: e, lambda e: dr.gather(UInt32, fv, e))
        return p_flat, n_flat

    def _lanes(self, count: int, Fb: int):
        """(element, fb) UInt32 lane indices for ``count`` elements × Fb, cached."""
        key = (count, Fb)
        hit = self._lane_cache.get(key)
        if hit is None:
            lane = np.arange(count * Fb, dtype=np.uint32)
            hit = (UInt32(lane // Fb), UInt32(lane % Fb))
            dr.make_opaque(hit)  # evaluated: a frozen function may capture them
            if len(self._lane_cache) >= 16:
                self._lane_cache.pop(next(iter(self._lane_cache)))
            self._lane_cache[key] = hit
        return hit

    # --------------------------------------------------------------- explain
    def __repr__(self) -> str:
        c = self.character
        lines = [f"Rig({c.source!r}, skel_root={c.skel_root!r}, skinning={self.skinning!r})",
                 f"  skeleton {self.skeleton.path}: {self.num_joints} joints"]
        for j, (name, p) in enumerate(zip(self.joint_names, self.skeleton.parents)):
            if j >= 12:
                lines.append(f"    … {self.num_joints - 12} more")
                break
            lines.append(f"    [{j:3d}] {name}  (parent {int(p)})")
        if self.animated_transforms:
            lines.append(f"  animated transforms: {', '.join(self.animated_transforms)}")
        anim = c.animation
        if anim is None:
            lines.append("  animation: none (rest pose)")
        else:
            tr = "none" if self.time_range is None else f"{self.time_range[0]:g}..{self.time_range[1]:g}"
            lines.append(f"  animation {anim.path}: {len(anim.joints)} joints, {len(anim.blend_shapes)} "
                         f"channels, time codes {tr}{' (held)' if anim.held else ''}")
        shown = ", ".join(self.blend_shape_names[:8]) + (" …" if len(self.blend_shape_names) > 8 else "")
        lines.append(f"  blend-shape channels: {len(self.blend_shape_names)} ({shown})")
        lines.append("  meshes:")
        for plan in self._plans:
            m = plan.mesh
            ib = sum(len(b.inbetweens) for b in m.blend_shapes)
            infl = (f"{plan.E} influences/point{' (rigid)' if m.rigid else ''}, {plan.method}" if plan.skinned
                    else "not skinned")
            nrm = plan.normals_interp or "no normals"
            lines.append(f"    {plan.path}: {plan.N} points, {m.topology.num_faces} faces, {infl}, "
                         f"{len(m.blend_shapes)} blend shapes ({ib} in-betweens, {plan.layout.nnz} "
                         f"stored offsets), normals {nrm}")
            if plan.attrs is not None:
                names = plan.attrs.names
                carrying = {n: sum(1 for b in m.blend_shapes if n in b.attribute_offsets) for n in names}
                lines.append("      shading attributes: " + ", ".join(
                    f"{n} (offsets on {carrying[n]} shapes)" for n in names))
        return "\n".join(lines)


def check_frames(rig, times) -> None:
    """Check that ``rig`` (a :class:`Rig` or a :class:`rig.controls.ControlledRig`) poses
    every one of ``times`` ((F,) stage time codes) with finite values, before any of them
    is evaluated: the DOFs and expressions (ControlledRig's sample_pose refuses NaN/inf,
    naming the DOF and the frame) and the pose itself (a zero quaternion slerps to NaN).
    Cheap: no skinning, (F, J) numbers. Where the character's transforms animate, they are
    sampled here for all of ``times`` (:meth:`Rig.prepare_transforms`: a NaN/inf or singular
    one is a RigError naming the prim and the time), so evaluating these times later does
    not reach pxr. Raises RigError naming the prim and the frame."""
    t = np.atleast_1d(np.asarray(times, np.float64))
    if t.size == 0:
        return
    host = rig.sample_pose(t).numpy()
    character = rig.character
    anim = character.animation
    for name, values in host.items():
        bad = ~np.isfinite(values.reshape(values.shape[0], -1))
        if bad.any():
            f, k = (int(i) for i in np.argwhere(bad)[0])
            prim = anim.path if anim is not None else character.skeleton.path
            raise RigError(f"the pose's {name} is {values.reshape(values.shape[0], -1)[f, k]} at {character.frame_of(t[f])} "
                           "(a NaN or inf pose would break the geometry)", file=character.source, prim=prim)
    prepare = getattr(rig, "prepare_transforms", None)
    if prepare is not None:
        prepare(t)


def check_geometry(meshes, times, file=None) -> None:
    """RigError for a mesh of ``meshes`` (:meth:`Rig.evaluate`'s MeshFrames for ``times``)
    whose points are NaN or inf at some frame: finite inputs can still overflow float32
    (a huge scale of a huge point). One reduction per mesh; the host copy only on failure."""
    t = np.atleast_1d(np.asarray(times, np.float64))
    for m in meshes:
        if dr.all(dr.isfinite(m.points.array)):
            continue
        p = np.array(m.points, dtype=np.float32).reshape(len(t), -1)
        f = int(np.flatnonzero(~np.isfinite(p).all(axis=1))[0])
        raise RigError(f"the evaluated points are not finite at frame {t[f]:g} (a value overflows float32 in "
                       "skinning: check the scales, transforms and offsets)", file=file, prim=m.path)


__all__ = ["Rig", "Pose", "MeshFrames", "SPACES", "check_frames", "check_geometry"]
