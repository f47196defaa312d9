"""Deformation transfer (Sumner & Popovic 2004, "Deformation transfer for triangle
meshes") between two meshes of one topology: the source's rest and deformed shapes give
each triangle a deformation gradient; the target's deformed vertices are the least-squares
fit of those gradients on the target's own rest shape.

The correspondence is the identity map (ICT's neutral and a fitted identity share ICT's
triangles), so the paper's correspondence step is not needed. Each triangle is framed by
its two edges and a fourth vertex off its plane, ``v4 = v1 + n / sqrt(|n|)`` with ``n``
the edges' cross product (the paper's choice: the normal's length scales with the edges).
The target's deformed fourth vertices are unknowns too, as in the paper.

The energy, per coordinate, is ``sum_j a_j |T_j(x) - S_j|_F^2`` with ``a_j`` the target
triangle's rest area (the paper weights triangles equally; the area weight makes the sum a
surface integral, so dense and sparse parts of the mesh count by their size) and ``S_j``
the source's gradient. Anchored vertices are held at given points: that removes the
translation the gradients cannot see. The normal equations are factorised once for the
target rest shape and back-solved for every shape (3 right-hand sides each).

Degenerate triangles (rest area at or below :data:`DEGENERATE_AREA_RATIO` times the
median) are left out of the energy, and a tiny pull (:data:`REGULARISE`) towards a
caller-given guess keeps the system definite where that leaves a vertex free: no NaN.

Points (N, 3) float64 in any one space and unit (the fit uses cm, ICT skin space).
"""

from __future__ import annotations

import numpy as np

#: A triangle whose rest area is at most this times the median area carries no gradient.
DEGENERATE_AREA_RATIO = 1e-8
#: Weight of the pull towards the guess, relative to the median triangle's weight.
REGULARISE = 1e-9


def triangle_frames(points: np.ndarray, triangles: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(T, 3, 3) frames with columns ``v2 - v1, v3 - v1, v4 - v1`` and (T,) areas."""
    a, b, c = (points[triangles[:, k]] for k in range(3))
    e1, e2 = b - a, c - a
    n = np.cross(e1, e2)
    length = np.linalg.norm(n, axis=1)
    e3 = n / np.sqrt(np.maximum(length, 1e-300))[:, None]
    return np.stack([e1, e2, e3], axis=2), 0.5 * length


def deformation_gradients(rest: np.ndarray, deformed: np.ndarray, triangles: np.ndarray) -> np.ndarray:
    """(T, 3, 3) per-triangle gradients ``Q = V~ V^-1`` taking ``rest`` onto ``deformed``;
    the identity where the rest triangle is degenerate (no direction to measure)."""
    v, area = triangle_frames(rest, triangles)
    v_def, _ = triangle_frames(deformed, triangles)
    ok = area > DEGENERATE_AREA_RATIO * max(np.median(area), 1e-300)
    out = np.broadcast_to(np.eye(3), v.shape).copy()
    out[ok] = v_def[ok] @ np.linalg.inv(v[ok])
    return out


class DeformationTransfer:
    """The target's factorised least-squares system (module docstring).

    target_rest: (N, 3); triangles: (T, 3) int into it; anchors: (K,) int vertex indices
    held at given points (K >= 1 for a definite system). Building it factorises once;
    :meth:`transfer` then costs one back-solve per shape.
    """

    def __init__(self, target_rest: np.ndarray, triangles: np.ndarray, anchors: np.ndarray):
        import scipy.sparse as sp
        from scipy.sparse.linalg import splu

        self.points = np.asarray(target_rest, np.float64)
        self.triangles = np.asarray(triangles, np.int64)
        n, t = len(self.points), len(self.triangles)
        self.anchors = np.unique(np.asarray(anchors, np.int64))
        if not len(self.anchors):
            raise ValueError("deformation transfer needs at least one anchored vertex")
        frames, area = triangle_frames(self.points, self.triangles)
        self.used = area > DEGENERATE_AREA_RATIO * max(np.median(area), 1e-300)
        inv = np.zeros_like(frames)
        inv[self.used] = np.linalg.inv(frames[self.used])
        weight = np.sqrt(np.where(self.used, area, 0.0))
        # row (j, k) of T_j: sum_m E[:, m] inv[m, k], E's columns x2-x1, x3-x1, x4-x1
        cols = np.concatenate([self.triangles, n + np.arange(t)[:, None]], axis=1)  # (T, 4)
        coef = np.empty((t, 3, 4))                                               # (T, k, vertex)
        coef[:, :, 1:] = np.transpose(inv, (0, 2, 1))
        coef[:, :, 0] = -inv.sum(1)
        coef *= weight[:, None, None]
        rows = np.repeat(np.arange(3 * t), 4)
        a = sp.csr_matrix((coef.ravel(), (rows, np.repeat(cols, 3, axis=0).ravel())), shape=(3 * t, n + t))
        free = np.ones(n + t, bool)
        free[self.anchors] = False
        self._free = np.flatnonzero(free)
        self._a_free, self._a_fixed = a[:, self._free].tocsc(), a[:, self.anchors].tocsc()
        self._weight = weight
        self._mu = REGULARISE * float(np.median(area))
        lhs = (self._a_free.T @ self._a_free + self._mu * sp.identity(len(self._free))).tocsc()
        self._lu = splu(lhs)

    def transfer(self, source_rest: np.ndarray, source_deformed: np.ndarray, anchor_points: np.ndarray,
                 guess: np.ndarray | None = None) -> np.ndarray:
        """The target's deformed points (N, 3) for one source shape.

        source_rest, source_deformed: (N, 3), the source's rest and deformed shapes;
        anchor_points: (K, 3), where the anchors go; guess: (N, 3) that the regularisation
        leans to (default: the target's rest plus the source's displacement, the additive
        delta). One back-solve per shape: SuperLU solves 3 columns in ~0.05 s, but many
        shapes' columns at once run ~5x slower per column, so shapes go one by one.
        """
        n, t = len(self.points), len(self.triangles)
        s = deformation_gradients(source_rest, source_deformed, self.triangles)   # (T, coord, k)
        rhs = (np.transpose(s, (0, 2, 1)) * self._weight[:, None, None]).reshape(3 * t, 3)
        rhs = rhs - self._a_fixed @ anchor_points
        if guess is None:
            guess = self.points + (source_deformed - source_rest)
        prior = np.concatenate([guess, self._fourth_vertices(guess)])[self._free]
        x = np.empty((n + t, 3))
        x[self._free] = self._lu.solve(np.asfortranarray(self._a_free.T @ rhs + self._mu * prior))
        x[self.anchors] = anchor_points
        return x[:n]

    def _fourth_vertices(self, points: np.ndarray) -> np.ndarray:
        """(T, 3) each triangle's fourth vertex on ``points``."""
        frames, _ = triangle_frames(points, self.triangles)
        return points[self.triangles[:, 0]] + frames[:, :, 2]


def gradient_error(rest: np.ndarray, deformed: np.ndarray, source_rest: np.ndarray,
                   source_deformed: np.ndarray, triangles: np.ndarray) -> np.ndarray:
    """(T,) Frobenius norm of (a shape's gradient on the target) - (the source's), per
    triangle: how far a transferred shape is from the source's local deformation."""
    return np.linalg.norm(deformation_gradients(rest, deformed, triangles)
                          - deformation_gradients(source_rest, source_deformed, triangles), axis=(1, 2))


def flipped_triangles(rest: np.ndarray, deformed: np.ndarray, triangles: np.ndarray) -> np.ndarray:
    """(T,) bool: the triangle's normal points against its rest normal (an inversion)."""
    a0, b0, c0 = (rest[triangles[:, k]] for k in range(3))
    a1, b1, c1 = (deformed[triangles[:, k]] for k in range(3))
    return (np.cross(b0 - a0, c0 - a0) * np.cross(b1 - a1, c1 - a1)).sum(1) < 0
