"""Skeleton kernels: joint-local TRS -> skeleton space -> skinning transforms (drjit).

Spaces: ``parent_from_joint`` (joint-local, what the animation drives),
``skel_from_joint`` (skeleton space), ``skel_from_joint_bind`` (the skeleton's
``bindTransforms``). The LBS transform of joint j is
``skel_from_joint(t) · inverse(skel_from_joint_bind)`` (UsdSkel's "skinning
transform": bind-pose skeleton space -> posed skeleton space); a mesh's
``geomBindTransform`` is folded in on the right.

Batching: one lane per (joint, frame), ``lane = j·F + f``. Forward kinematics
is a level-free gather: each lane walks its joint's ancestor chain from the
root (a static table, parents before children), composing
``skel_from_joint = L_root · … · L_parent · L_j`` — at most depth+1 matrix
products per lane, all in one kernel, no scatters, nothing per joint in Python.
:func:`forward_kinematics_lists` is the plain one-loop-over-joints version
(kept as the readable reference and used by the tests).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .backend import UInt32, dr, jit
from .transforms import compose_trs_dr, matrix_dr

Matrix4f = jit.Matrix4f


@dataclass(frozen=True)
class ChainTable:
    """Ancestor chains of a skeleton, for lane-parallel forward kinematics.

    depth: D+1 = the longest chain length. chain: (J, D+1) int32, chain[j, s]
    is the ancestor of j at depth s (chain[j, depth(j)] == j), -1 past the end.
    """

    num_joints: int
    length: int
    chain: np.ndarray

    @classmethod
    def from_parents(cls, parents) -> "ChainTable":
        parents = np.asarray(parents, np.int64)
        J = len(parents)
        chains = []
        for j in range(J):
            c = [j]
            while parents[c[-1]] >= 0:
                c.append(int(parents[c[-1]]))
            chains.append(c[::-1])
        D = max((len(c) for c in chains), default=1)
        table = np.full((J, D), -1, np.int32)
        for j, c in enumerate(chains):
            table[j, :len(c)] = c
        return cls(num_joints=J, length=D, chain=table)

    def to_device(self):
        """(chain UInt32 flat (J·D) with J as "none", D)."""
        t = np.where(self.chain < 0, self.num_joints, self.chain).astype(np.uint32)
        return UInt32(t.reshape(-1))


def _local(translations, rotations, scales, idx):
    t = dr.gather(jit.Array3f, translations, idx)
    q = dr.gather(jit.Array4f, rotations, idx)
    s = dr.gather(jit.Array3f, scales, idx)
    return compose_trs_dr(t, q, s)


def skinning_rows(translations, rotations, scales, num_frames: int, chains: ChainTable, chain_dev,
                  joint_from_mesh_bind):
    """Skinning transforms of every (frame, joint), as 12 arrays for gathers.

    translations (F·J·3), rotations (F·J·4, real first), scales (F·J·3): flat
    Float (the ``.array`` of the Pose tensors), joint-local.
    chains / chain_dev: :class:`ChainTable` and its device copy.
    joint_from_mesh_bind: Float (J·16), row-major per joint,
    ``inverse(skel_from_joint_bind) · skel_from_mesh_bind`` (see :func:`bind_table`).
    Returns a list of 12 Float arrays (J·F): entry (r, c) of the 3×4 affine part
    of the matrix (mesh rest space -> skeleton space) of joint j at frame f is
    ``rows[4·r + c][j·F + f]`` — joint-major, so lanes of neighbouring frames
    read neighbouring memory.
    """
    F, J, D = num_frames, chains.num_joints, chains.length
    lane = dr.arange(UInt32, F * J)
    j = lane // F
    f = lane - j * F
    world = dr.identity(Matrix4f, F * J)
    for s in range(D):
        a = dr.gather(UInt32, chain_dev, j * D + s)
        valid = a < J
        local = _local(translations, rotations, scales, f * J + dr.select(valid, a, 0))
        world = dr.select(valid, world @ local, world)
    b = jit.Matrix4f(dr.gather(jit.Array4f, joint_from_mesh_bind, j * 4),
                     dr.gather(jit.Array4f, joint_from_mesh_bind, j * 4 + 1),
                     dr.gather(jit.Array4f, joint_from_mesh_bind, j * 4 + 2),
                     dr.gather(jit.Array4f, joint_from_mesh_bind, j * 4 + 3))
    m = world @ b
    return [m[r][c] for r in range(3) for c in range(4)]


def skinning_rows_np(translations, rotations, scales, parents, joint_from_mesh_bind: np.ndarray) -> np.ndarray:
    """numpy twin of :func:`skinning_rows` (float64 maths, float32 out), used when
    the Pose carries no derivatives. translations (F, J, 3), rotations (F, J, 4),
    scales (F, J, 3); joint_from_mesh_bind (J, 4, 4).
    Returns (12, J·F) float32: ``out[4·r + c, j·F + f]``."""
    m = skinning_transforms_np(translations, rotations, scales, parents, joint_from_mesh_bind)
    F, J = m.shape[:2]
    return np.ascontiguousarray(m[..., :3, :].reshape(F, J, 12).transpose(2, 1, 0).reshape(12, J * F)
                                .astype(np.float32))


ROW_STRIDE = 16  # floats per (joint, frame) record of skinning_rows_packed_np: 3×4 + 4 padding


def skinning_rows_packed_np(translations, rotations, scales, parents, joint_from_mesh_bind: np.ndarray) -> np.ndarray:
    """:func:`skinning_rows_np` as one array of records (float32, flat J·F·16):
    entry (r, c) of joint j at frame f at ``out[16·(j·F + f) + 4·r + c]``, the
    last 4 floats of a record 0. A 64-byte record is one cache line, and the
    kernel loads it with a single packet gather (``dr.gather(Matrix4f, ...)``)
    instead of 12 scalar gathers (3× faster on the bench's F = 240 rows)."""
    m = skinning_transforms_np(translations, rotations, scales, parents, joint_from_mesh_bind)
    F, J = m.shape[:2]
    out = np.zeros((J, F, ROW_STRIDE), np.float32)
    out[:, :, :12] = m[..., :3, :].reshape(F, J, 12).transpose(1, 0, 2)
    return out.reshape(-1)


def skinning_transforms_np(translations, rotations, scales, parents, joint_from_bind: np.ndarray) -> np.ndarray:
    """``skel_from_joint(t) · joint_from_bind[j]`` per (frame, joint): (F, J, 4, 4) float64,
    column-vector. Inputs as :func:`skinning_rows_np`; joint_from_bind (J, 4, 4) is
    :func:`bind_table` (with or without a geomBindTransform folded in)."""
    from .transforms import compose_trs

    world = forward_kinematics_np(parents, compose_trs(translations, rotations, scales))
    return world @ np.asarray(joint_from_bind, np.float64)


def bind_table(skel_from_joint_bind: np.ndarray, skel_from_mesh_bind: np.ndarray) -> np.ndarray:
    """``inverse(skel_from_joint_bind[j]) · skel_from_mesh_bind`` per joint, computed in
    float64. skel_from_joint_bind: (J, 4, 4); skel_from_mesh_bind: (4, 4).
    Returns (J, 4, 4) float64 (column-vector)."""
    inv = np.linalg.inv(np.asarray(skel_from_joint_bind, np.float64))
    return inv @ np.asarray(skel_from_mesh_bind, np.float64)


# ----------------------------------------------------------------------------
# readable references (one Python loop over joints; width-F matrices)
# ----------------------------------------------------------------------------

def joint_local_transforms(translations, rotations, scales, num_frames: int, num_joints: int):
    """``parent_from_joint`` per joint: a list of J Matrix4f of width F.
    Inputs as in :func:`skinning_rows`."""
    F, J = num_frames, num_joints
    frame = dr.arange(UInt32, F)
    return [_local(translations, rotations, scales, frame * J + j) for j in range(J)]


def forward_kinematics_lists(parents, parent_from_joint):
    """``skel_from_joint`` per joint: W_j = W_parent(j) · L_j, roots W_j = L_j.
    parents: (J,), parents before children. parent_from_joint: list of J
    Matrix4f (width F). Returns a list of J Matrix4f, skeleton space."""
    world = []
    for j, p in enumerate(np.asarray(parents)):
        local = parent_from_joint[j]
        world.append(local if p < 0 else world[int(p)] @ local)
    return world


def forward_kinematics_np(parents, parent_from_joint: np.ndarray) -> np.ndarray:
    """numpy FK: parent_from_joint (..., J, 4, 4) -> skel_from_joint (..., J, 4, 4) float64."""
    local = np.asarray(parent_from_joint, np.float64)
    world = np.empty_like(local)
    for j, p in enumerate(np.asarray(parents)):
        world[..., j, :, :] = local[..., j, :, :] if p < 0 else world[..., p, :, :] @ local[..., j, :, :]
    return world


def matrices_from_rows(rows, num_frames: int, num_joints: int) -> np.ndarray:
    """Unpack :func:`skinning_rows` output (12 arrays or a (12, J·F) array) to
    numpy (F, J, 4, 4) with the last row (0, 0, 0, 1)."""
    F, J = num_frames, num_joints
    a = np.stack([np.array(r, dtype=np.float32) for r in rows]).reshape(3, 4, J, F)
    out = np.zeros((F, J, 4, 4), np.float32)
    out[:, :, :3, :] = a.transpose(3, 2, 0, 1)
    out[:, :, 3, 3] = 1.0
    return out


__all__ = ["ChainTable", "skinning_rows", "skinning_rows_np", "skinning_rows_packed_np", "ROW_STRIDE", "skinning_transforms_np", "bind_table", "joint_local_transforms",
           "forward_kinematics_lists", "forward_kinematics_np", "matrices_from_rows", "matrix_dr"]
