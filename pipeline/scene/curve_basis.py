"""USD curve bases as the control points Mitsuba's curve shapes take.

Mitsuba 3.9 has two curve shapes: ``linearcurve`` (polylines) and ``bsplinecurve``
(uniform cubic B-splines); each curve of a shape is a run of control points (x, y, z,
radius), at least 2 for a polyline and 4 for a B-spline. USD's other cubic bases are
turned into B-splines here, exactly: a cubic segment is p(t) = T · M_basis · G
(T = [t³, t², t, 1], G its 4 control points), so the B-spline control points of the
same polynomial are M_bspline⁻¹ · M_basis · G. Catmull-Rom and Bézier curves are only
C¹ at their joins, so each segment becomes its own 4-point B-spline curve; a B-spline
stays one curve (pinned: a phantom point 2·P₀ − P₁ at each end, USD's rule; periodic:
its first three points repeated at the end).

A :class:`Stencil` says how each Mitsuba control point is made from the authored
points: a weighted sum of up to K of them (radius too: widths follow the same cubic).
It is applied every frame to the strands' moved points (:mod:`rig.strands`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

_BSPLINE = np.array([[-1, 3, -3, 1], [3, -6, 3, 0], [-3, 0, 3, 0], [1, 4, 1, 0]], np.float64) / 6
_MATRICES = {
    "catmullRom": np.array([[-1, 3, -3, 1], [2, -5, 4, -1], [-1, 0, 1, 0], [0, 2, 0, 0]], np.float64) / 2,
    "bezier": np.array([[-1, 3, -3, 1], [3, -6, 3, 0], [-3, 3, 0, 0], [1, 0, 0, 0]], np.float64),
}
# The B-spline control points of one segment of each basis, from the segment's 4 points.
TO_BSPLINE = {name: np.linalg.solve(_BSPLINE, m) for name, m in _MATRICES.items()}


@dataclass(frozen=True)
class Stencil:
    """Mitsuba control points (M of them) as weighted sums of the authored points.

    shape: ``linearcurve`` or ``bsplinecurve``. index, weight: (M, K) int64 / float64
    (unused taps have weight 0 and index 0). lengths: (R,) control points of each Mitsuba
    curve, in order (they sum to M)."""

    shape: str
    index: np.ndarray
    weight: np.ndarray
    lengths: np.ndarray

    def apply(self, values: np.ndarray) -> np.ndarray:
        """(M, ...) the stencil over ``values`` (N, ...) float64 authored per point."""
        return np.einsum("mk,mk...->m...", self.weight, values[self.index])


def stencil(counts: np.ndarray, curve_type: str, basis: str, wrap: str) -> Stencil:
    """The :class:`Stencil` of curves of ``counts`` (C,) points each, of USD ``curve_type``,
    ``basis`` and ``wrap`` (checked by :mod:`pipeline.shot.curves`)."""
    rows: list[list[tuple[int, float]]] = []
    lengths: list[int] = []
    start = 0
    for n in np.asarray(counts, np.int64):
        own = [[(start + i, 1.0)] for i in range(n)]
        start += n
        if curve_type == "linear":
            curve = own + own[:1] if wrap == "periodic" else own
            rows += curve
            lengths.append(len(curve))
            continue
        if basis == "bspline" or (basis == "catmullRom" and wrap == "pinned"):
            own = _extended(own, wrap, basis)
        if basis == "bspline":
            rows += own
            lengths.append(len(own))
            continue
        for window in _windows(len(own), basis, wrap):
            for out in TO_BSPLINE[basis]:  # one B-spline control point per row
                rows.append(_combine([(w, own[j]) for w, j in zip(out, window)]))
            lengths.append(4)
    k = max(len(r) for r in rows)
    index = np.zeros((len(rows), k), np.int64)
    weight = np.zeros((len(rows), k), np.float64)
    for m, row in enumerate(rows):
        for t, (i, w) in enumerate(row):
            index[m, t], weight[m, t] = i, w
    return Stencil("linearcurve" if curve_type == "linear" else "bsplinecurve", index, weight,
                   np.asarray(lengths, np.int64))


def _extended(own: list, wrap: str, basis: str) -> list:
    """A B-spline's (or pinned Catmull-Rom's) points with USD's phantom or periodic points added."""
    if wrap == "pinned":
        head = _combine([(2.0, own[0]), (-1.0, own[1])])
        tail = _combine([(2.0, own[-1]), (-1.0, own[-2])])
        return [head] + own + [tail]
    if wrap == "periodic" and basis == "bspline":
        return own + own[:3]
    return own


def _windows(n: int, basis: str, wrap: str) -> list[list[int]]:
    """The 4 point indices of each segment of a Catmull-Rom or Bézier curve of n points."""
    if basis == "bezier":
        if wrap == "periodic":
            return [[(3 * s + j) % n for j in range(4)] for s in range(n // 3)]
        return [[3 * s + j for j in range(4)] for s in range((n - 1) // 3)]
    if wrap == "periodic":
        return [[(s + j - 1) % n for j in range(4)] for s in range(n)]
    return [[s + j for j in range(4)] for s in range(n - 3)]


def _combine(terms) -> list[tuple[int, float]]:
    """Σ w · row over (w, row) terms, each row a list of (index, weight), merged by index."""
    acc: dict[int, float] = {}
    for w, row in terms:
        for i, v in row:
            acc[i] = acc.get(i, 0.0) + float(w) * v
    return [(i, v) for i, v in acc.items() if v != 0.0] or [(0, 0.0)]


__all__ = ["Stencil", "stencil", "TO_BSPLINE"]
