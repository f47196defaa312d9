"""Strands that ride the skin: each root on a (triangle, barycentric) point of a deformed mesh,
the strand carried by that triangle's tangent frame.

Resolve once (:meth:`StrandBinding.at_rest`): from the rest mesh and the strands' rest
points, each point's coordinates in its root triangle's rest frame. Per frame
(:meth:`StrandBinding.carry`, Dr.Jit): the root at the same barycentric point of the
deformed triangle, and every point of the strand at the same frame coordinates of the
deformed frame; so a strand turns with its patch of skin and keeps its length when the
skin stretches (hair does not stretch).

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
    in its root frame (t, b, n coordinates, stage units). Arrays are Dr.Jit, per point
    (a strand's root data repeated along it) so a frame is one gather pass."""

    corners: tuple
    barycentric: tuple
    local: tuple
    num_points: int

    @classmethod
    def at_rest(cls, rest_points: np.ndarray, corners: np.ndarray, barycentric: np.ndarray,
                strand_points: np.ndarray, counts: np.ndarray) -> StrandBinding:
        """The binding of strands ``counts`` (C,) points each, ``strand_points`` (P, 3) at the
        rest pose, rooted at ``barycentric`` (C, 2) of the triangles ``corners`` (C, 3) of a
        mesh whose rest points are ``rest_points`` (N, 3), all in one space."""
        corners = np.asarray(corners, np.int64)
        frames = tangent_frames(*(rest_points[corners[:, i]].astype(np.float64) for i in range(3)))
        roots = root_points(rest_points, corners, np.asarray(barycentric, np.float64))
        strand = np.repeat(np.arange(len(counts)), counts)
        local = np.einsum("pij,pj->pi", frames[strand], strand_points.astype(np.float64) - roots[strand])
        per_point = corners[strand]
        bary = np.asarray(barycentric, np.float64)[strand]
        return cls(tuple(backend.UInt32(per_point[:, i].astype(np.uint32)) for i in range(3)),
                   tuple(backend.Float(bary[:, i].astype(np.float32)) for i in range(2)),
                   tuple(backend.Float(local[:, i].astype(np.float32)) for i in range(3)),
                   len(rest_points))

    def carry(self, points, offset) -> backend.Array3f:
        """(P,) Array3f strand points on the deformed mesh ``points`` (flat Float of F·N·3,
        the rig's (F, N, 3) world points), at frame ``offset`` · N (an opaque UInt32 frame
        index: a Python int would compile a kernel per frame)."""
        base = offset * self.num_points
        v0, v1, v2 = (dr.gather(backend.Array3f, points, c + base) for c in self.corners)
        e1, e2 = v1 - v0, v2 - v0
        t = dr.normalize(e1)
        n = dr.normalize(dr.cross(e1, e2))
        b = dr.cross(n, t)
        root = v0 + self.barycentric[0] * e1 + self.barycentric[1] * e2
        return root + self.local[0] * t + self.local[1] * b + self.local[2] * n


__all__ = ["StrandBinding", "tangent_frames", "root_points"]
