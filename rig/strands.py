"""Strands that ride the skin: each root on a (triangle, barycentric) point of a deformed mesh,
the strand carried by that triangle's tangent frame.

Resolve once (:meth:`StrandBinding.at_rest`): from the rest mesh and the strands' rest
points, each point's coordinates in its root triangle's rest frame. Per frame
(:meth:`StrandBinding.carry`, Dr.Jit): the root at the same barycentric point of the
deformed triangle, and every point of the strand at the same frame coordinates of the
deformed frame; so a strand turns with its patch of skin and keeps its length when the
skin stretches (hair does not stretch).

A lift (:meth:`StrandBinding.carry` ``lift``, the ``hair`` DOF ``lift``) turns each strand
rigidly about its root, in its root frame, toward the root's normal: about the axis
d × n (d the strand's rest root-to-tip direction in that frame) by lift · θ, θ = the rest
angle between d and n; so lift 0 is the groom, lift 1 stands every strand straight out
along its normal, and its shape (curl, length) is kept.

The tangent frame of a triangle (v0, v1, v2): t = (v1 − v0) / |v1 − v0|, n = the unit
normal (v1 − v0) × (v2 − v0), b = n × t (right-handed, orthonormal).

Spaces and units: rest and deformed mesh points and the strands' points are in one space
(the renderer passes world space), stage units; frame coordinates are in the same units.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from rig import backend
from rig.backend import dr


def tangent_frames(v0: np.ndarray, v1: np.ndarray, v2: np.ndarray) -> np.ndarray:
    """(S, 3, 3) float64 rows t, b, n of the triangles (v0, v1, v2), each (S, 3) (the
    NumPy form of the per-frame kernel; a degenerate triangle gives a zero frame)."""
    e1, e2 = v1 - v0, v2 - v0
    t = e1 / np.maximum(np.linalg.norm(e1, axis=1, keepdims=True), 1e-30)
    n = np.cross(e1, e2)
    n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-30)
    return np.stack([t, np.cross(n, t), n], axis=1)


def root_points(points: np.ndarray, corners: np.ndarray, barycentric: np.ndarray) -> np.ndarray:
    """(S, 3) the points at ``barycentric`` (S, 2) (weights of corners 1 and 2) of the
    triangles ``corners`` (S, 3) indices into ``points`` (N, 3)."""
    v0, v1, v2 = (points[corners[:, i]].astype(np.float64) for i in range(3))
    return v0 + barycentric[:, :1] * (v1 - v0) + barycentric[:, 1:2] * (v2 - v0)


@dataclass(frozen=True)
class StrandBinding:
    """P strand points bound to a mesh of N points.

    corners: (P, 3) UInt32 the root triangle's point indices of each strand point;
    barycentric: (P, 2) the root's weights of corners 1 and 2; local: (P, 3) the point
    in its root frame (t, b, n coordinates, stage units); lift_axis: (P, 2) the unit lift
    axis d × n / |d × n| of its strand in that frame (its n component is 0), lift_angle: (P,)
    the strand's θ, radians. Arrays are Dr.Jit, per point (a strand's root data repeated
    along it) so a frame is one gather pass."""

    corners: tuple
    barycentric: tuple
    local: tuple
    num_points: int
    lift_axis: tuple = ()
    lift_angle: object = None

    @classmethod
    def at_rest(cls, rest_points: np.ndarray, corners: np.ndarray, barycentric: np.ndarray,
                strand_points: np.ndarray, counts: np.ndarray, root_offsets=None) -> StrandBinding:
        """The binding of strands ``counts`` (C,) points each, ``strand_points`` (P, 3) at the
        rest pose, rooted at ``barycentric`` (C, 2) of the triangles ``corners`` (C, 3) of a
        mesh whose rest points are ``rest_points`` (N, 3), all in one space. root_offsets:
        None, or (C,) distances (stage units) each strand is moved along its root normal, so
        that it stands on a surface off the mesh (the subdivided one it renders as)."""
        corners = np.asarray(corners, np.int64)
        frames = tangent_frames(*(rest_points[corners[:, i]].astype(np.float64) for i in range(3)))
        roots = root_points(rest_points, corners, np.asarray(barycentric, np.float64))
        strand = np.repeat(np.arange(len(counts)), counts)
        local = np.einsum("pij,pj->pi", frames[strand], strand_points.astype(np.float64) - roots[strand])
        if root_offsets is not None:
            local[:, 2] += np.asarray(root_offsets, np.float64)[strand]
        per_point = corners[strand]
        bary = np.asarray(barycentric, np.float64)[strand]
        axis, angle = lift_axes(local, np.asarray(counts, np.int64))
        return cls(tuple(backend.UInt32(per_point[:, i].astype(np.uint32)) for i in range(3)),
                   tuple(backend.Float(bary[:, i].astype(np.float32)) for i in range(2)),
                   tuple(backend.Float(local[:, i].astype(np.float32)) for i in range(3)),
                   len(rest_points),
                   tuple(backend.Float(axis[:, i].astype(np.float32)) for i in range(2)),
                   backend.Float(angle.astype(np.float32)))

    def carry(self, points, offset, lift=None) -> backend.Array3f:
        """(P,) Array3f strand points on the deformed mesh ``points`` (flat Float of F·N·3,
        the rig's (F, N, 3) world points), at frame ``offset`` · N (an opaque UInt32 frame
        index: a Python int would compile a kernel per frame); ``lift``: None, or an opaque
        Float in [0, 1] turning the strands toward their normals (module docstring)."""
        base = offset * self.num_points
        v0, v1, v2 = (dr.gather(backend.Array3f, points, c + base) for c in self.corners)
        e1, e2 = v1 - v0, v2 - v0
        t = dr.normalize(e1)
        n = dr.normalize(dr.cross(e1, e2))
        b = dr.cross(n, t)
        root = v0 + self.barycentric[0] * e1 + self.barycentric[1] * e2
        l0, l1, l2 = self.local if lift is None else self._lifted(lift)
        return root + l0 * t + l1 * b + l2 * n

    def _lifted(self, lift) -> tuple:
        """The local coordinates turned by lift · θ about the lift axis (Rodrigues' formula)."""
        ax, ay = self.lift_axis
        x, y, z = self.local
        s, c = dr.sincos(lift * self.lift_angle)
        along = (ax * x + ay * y) * (1.0 - c)  # (a · v)(1 − cos φ); a × v = (ay z, −ax z, ax y − ay x)
        return (x * c + ay * z * s + ax * along, y * c - ax * z * s + ay * along, z * c + (ax * y - ay * x) * s)


def lift_axes(local: np.ndarray, counts: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """((P, 2) the unit lift axis (x, y; z is 0), (P,) θ radians) of each point's strand, from
    ``local`` (P, 3) root-frame points of strands of ``counts`` (C,) points: d = the strand's
    last point's direction from the root (n = +z); a strand along n (or of zero length) gets θ 0."""
    ends = np.cumsum(counts) - 1
    d = local[ends]
    length = np.linalg.norm(d, axis=1)
    d = d / np.maximum(length, 1e-30)[:, None]
    angle = np.where(length > 0, np.arccos(np.clip(d[:, 2], -1.0, 1.0)), 0.0)
    axis = np.column_stack([d[:, 1], -d[:, 0]])  # d × (0, 0, 1)
    norm = np.linalg.norm(axis, axis=1)
    axis = np.where(norm[:, None] > 1e-9, axis / np.maximum(norm, 1e-30)[:, None], [1.0, 0.0])
    angle = np.where(norm > 1e-9, angle, 0.0)
    strand = np.repeat(np.arange(len(counts)), counts)
    return axis[strand], angle[strand]


__all__ = ["StrandBinding", "tangent_frames", "root_points", "lift_axes"]
