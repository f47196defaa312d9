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
translation the gradients cannot see, and the caller anchors what must not drift (a
deformation-gradient fit alone spreads a shape's motion, in small amounts, far beyond the
region the source moved). The normal equations of the free part are factorised per anchor
set and back-solved (3 right-hand sides).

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


def deformation_gradients(rest: np.ndarray, deformed: np.ndarray, triangles: np.ndarray,
                          rest_inverse: np.ndarray | None = None) -> np.ndarray:
    """(T, 3, 3) per-triangle gradients ``Q = V~ V^-1`` taking ``rest`` onto ``deformed``;
    the identity where the rest triangle is degenerate (no direction to measure).
    rest_inverse: :func:`rest_inverses` of ``rest``, when the caller keeps it."""
    inv = rest_inverses(rest, triangles) if rest_inverse is None else rest_inverse
    v_def, _ = triangle_frames(deformed, triangles)
    out = v_def @ inv
    degenerate = ~inv.any(axis=(1, 2))
    out[degenerate] = np.eye(3)
    return out


def rest_inverses(rest: np.ndarray, triangles: np.ndarray) -> np.ndarray:
    """(T, 3, 3) inverse frames ``V^-1`` of ``rest``; zero for a degenerate triangle."""
    v, area = triangle_frames(rest, triangles)
    ok = area > DEGENERATE_AREA_RATIO * max(np.median(area), 1e-300)
    inv = np.zeros_like(v)
    inv[ok] = np.linalg.inv(v[ok])
    return inv


class DeformationTransfer:
    """The target's least-squares system (module docstring) for one target rest shape.

    target_rest: (N, 3); triangles: (T, 3) int into it. :meth:`transfer` takes the anchored
    vertices per call; only the triangles touching a free vertex enter the solve (a shape
    that moves a small region solves a small system), and the factorisation is kept for
    the last anchor set, so shapes sharing anchors cost one back-solve each.
    """

    def __init__(self, target_rest: np.ndarray, triangles: np.ndarray):
        import scipy.sparse as sp

        self.points = np.asarray(target_rest, np.float64)
        self.triangles = np.asarray(triangles, np.int64)
        n, t = len(self.points), len(self.triangles)
        frames, area = triangle_frames(self.points, self.triangles)
        self.used = area > DEGENERATE_AREA_RATIO * max(np.median(area), 1e-300)
        inv = np.zeros_like(frames)
        inv[self.used] = np.linalg.inv(frames[self.used])
        self._weight = np.sqrt(np.where(self.used, area, 0.0))
        # row (j, k) of T_j: sum_m E[:, m] inv[m, k], E's columns x2-x1, x3-x1, x4-x1
        cols = np.concatenate([self.triangles, n + np.arange(t)[:, None]], axis=1)  # (T, 4)
        coef = np.empty((t, 3, 4))                                               # (T, k, vertex)
        coef[:, :, 1:] = np.transpose(inv, (0, 2, 1))
        coef[:, :, 0] = -inv.sum(1)
        coef *= self._weight[:, None, None]
        rows = np.repeat(np.arange(3 * t), 4)
        self._a = sp.csr_matrix((coef.ravel(), (rows, np.repeat(cols, 3, axis=0).ravel())), shape=(3 * t, n + t))
        self._mu = REGULARISE * float(np.median(area))
        self._system = None  # (anchor key, rows, free, A_free, A_fixed, LU) of the last anchor set
        self._source = None  # (source rest, its inverse frames) of the last call

    def _factorised(self, anchors: np.ndarray):
        """The system for ``anchors`` (sorted unique (K,) int): built and factorised unless
        it is the last one's."""
        import scipy.sparse as sp
        from scipy.sparse.linalg import splu

        key = anchors.tobytes()
        if self._system is not None and self._system[0] == key:
            return self._system
        n, t = len(self.points), len(self.triangles)
        fixed = np.zeros(n, bool)
        fixed[anchors] = True
        tris = np.flatnonzero(~fixed[self.triangles].all(1))                      # touching a free vertex
        rows = (3 * tris[:, None] + np.arange(3)).ravel()
        free = np.concatenate([np.flatnonzero(~fixed), n + tris])
        a_rows = self._a[rows]
        a_free, a_fixed = a_rows[:, free].tocsc(), a_rows[:, anchors].tocsc()
        lhs = (a_free.T @ a_free + self._mu * sp.identity(len(free))).tocsc()
        # the normal matrix is symmetric: a minimum-degree order on A^T + A fills in ~3x less than COLAMD
        lu = splu(lhs, permc_spec="MMD_AT_PLUS_A", options={"SymmetricMode": True}) if len(free) else None
        self._system = (key, rows, free, a_free, a_fixed, lu)
        return self._system

    def transfer(self, source_rest: np.ndarray, source_deformed: np.ndarray, anchors: np.ndarray,
                 anchor_points: np.ndarray, guess: np.ndarray | None = None) -> np.ndarray:
        """The target's deformed points (N, 3) for one source shape.

        source_rest, source_deformed: (N, 3), the source's rest and deformed shapes;
        anchors: (K,) vertex indices held at anchor_points (K, 3) (K >= 1: the gradients
        cannot see a translation); guess: (N, 3) that the regularisation leans to (default:
        the target's rest plus the source's displacement, the additive delta).
        """
        n, t = len(self.points), len(self.triangles)
        anchors = np.asarray(anchors, np.int64)
        if not len(anchors):
            raise ValueError("deformation transfer needs at least one anchored vertex")
        order = np.argsort(anchors, kind="stable")
        anchors, anchor_points = anchors[order], np.asarray(anchor_points, np.float64)[order]
        if len(np.unique(anchors)) != len(anchors):
            raise ValueError("deformation transfer: an anchored vertex is listed twice")
        _, rows, free, a_free, a_fixed, lu = self._factorised(anchors)
        x = np.empty((n + t, 3))
        x[anchors] = anchor_points
        if lu is not None:
            if self._source is None or not np.array_equal(self._source[0], source_rest):
                self._source = (np.array(source_rest), rest_inverses(source_rest, self.triangles))
            s = deformation_gradients(source_rest, source_deformed, self.triangles, self._source[1])  # (T, coord, k)
            rhs = (np.transpose(s, (0, 2, 1)) * self._weight[:, None, None]).reshape(3 * t, 3)[rows]
            rhs = rhs - a_fixed @ anchor_points
            if guess is None:
                guess = self.points + (source_deformed - source_rest)
            prior = np.concatenate([guess, self._fourth_vertices(guess)])[free]
            # one shape at a time: SuperLU solves 3 columns in ~0.05 s, many shapes' at once slower per column
            x[free] = lu.solve(np.asfortranarray(a_free.T @ rhs + self._mu * prior))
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
