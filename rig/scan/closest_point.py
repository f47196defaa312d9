"""Closest points on a triangle mesh: a KD-tree over the vertices proposes candidate
triangles, an exact point-triangle projection picks the nearest.

All positions in one space and unit (the caller's); the result is exact as long as the
nearest triangle touches one of the ``k`` nearest vertices, which holds on a mesh whose
triangles are not much larger than the distances asked about (a scan's, an ICT head's).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


def closest_on_triangles(p: np.ndarray, a: np.ndarray, b: np.ndarray, c: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Closest point on triangle (a, b, c) to p, row by row (Ericson's region test).

    p, a, b, c: (M, 3) float64. Returns points (M, 3) and barycentrics (M, 3).
    """
    ab, ac, ap = b - a, c - a, p - a
    d1, d2 = (ab * ap).sum(1), (ac * ap).sum(1)
    bp = p - b
    d3, d4 = (ab * bp).sum(1), (ac * bp).sum(1)
    cp = p - c
    d5, d6 = (ab * cp).sum(1), (ac * cp).sum(1)
    va, vb, vc = d3 * d6 - d5 * d4, d5 * d2 - d1 * d6, d1 * d4 - d3 * d2
    denom = va + vb + vc
    with np.errstate(divide="ignore", invalid="ignore"):
        v = np.where(denom != 0, vb / denom, 0.0)
        w = np.where(denom != 0, vc / denom, 0.0)
        bary = np.stack([1.0 - v - w, v, w], 1)
        # the vertex regions win over the edge regions, which win over the face region
        regions = [
            ((d1 <= 0) & (d2 <= 0), (1.0, 0.0, 0.0)),
            ((d3 >= 0) & (d4 <= d3), (0.0, 1.0, 0.0)),
            ((d6 >= 0) & (d5 <= d6), (0.0, 0.0, 1.0)),
        ]
        t_ab = d1 / (d1 - d3)
        t_ac = d2 / (d2 - d6)
        t_bc = (d4 - d3) / ((d4 - d3) + (d5 - d6))
        edge_ab = (vc <= 0) & (d1 >= 0) & (d3 <= 0)
        edge_ac = (vb <= 0) & (d2 >= 0) & (d6 <= 0)
        edge_bc = (va <= 0) & ((d4 - d3) >= 0) & ((d5 - d6) >= 0)
    bary[edge_bc] = np.stack([np.zeros(edge_bc.sum()), 1 - t_bc[edge_bc], t_bc[edge_bc]], 1)
    bary[edge_ac] = np.stack([1 - t_ac[edge_ac], np.zeros(edge_ac.sum()), t_ac[edge_ac]], 1)
    bary[edge_ab] = np.stack([1 - t_ab[edge_ab], t_ab[edge_ab], np.zeros(edge_ab.sum())], 1)
    for mask, value in reversed(regions):
        bary[mask] = value
    bary = np.nan_to_num(bary)
    return bary[:, :1] * a + bary[:, 1:2] * b + bary[:, 2:] * c, bary


@dataclass
class SurfaceQuery:
    """Closest-point queries on one triangle mesh.

    points: (V, 3) float64; triangles: (M, 3) int64. ``k`` nearest vertices give the
    candidate triangles (every triangle touching one of them).
    """

    points: np.ndarray
    triangles: np.ndarray
    k: int = 8

    def __post_init__(self):
        from scipy.spatial import cKDTree

        # only vertices some triangle uses are candidates (a part without triangles has none)
        self._used = np.unique(self.triangles)
        self._tree = cKDTree(self.points[self._used])
        # vertex -> incident triangles as a padded table (-1 = none)
        order = np.argsort(self.triangles.ravel(), kind="stable")
        vert_of = self.triangles.ravel()[order]
        counts = np.bincount(vert_of, minlength=len(self.points))
        table = np.full((len(self.points), max(int(counts.max()), 1)), -1, np.int64)
        starts = np.concatenate([[0], np.cumsum(counts)[:-1]])
        slot = np.arange(len(order)) - starts[vert_of]
        table[vert_of, slot] = order // 3
        self._incident = table
        self.normals = _face_normals(self.points, self.triangles)

    def closest(self, queries: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """For (Q, 3) queries: closest points (Q, 3), distances (Q,), triangle (Q,) and
        barycentrics (Q, 3)."""
        k = min(self.k, len(self._used))
        _, near = self._tree.query(queries, k=k)
        near = self._used[near.reshape(len(queries), k)]
        cand = self._incident[near].reshape(len(queries), -1)  # (Q, k * valence)
        q_rep = np.repeat(np.arange(len(queries)), cand.shape[1])
        tri = cand.ravel()
        valid = tri >= 0
        tri_safe = np.where(valid, tri, 0)
        t = self.triangles[tri_safe]
        pts, bary = closest_on_triangles(queries[q_rep], self.points[t[:, 0]], self.points[t[:, 1]],
                                         self.points[t[:, 2]])
        d2 = ((pts - queries[q_rep]) ** 2).sum(1)
        d2[~valid] = np.inf
        best = np.argmin(d2.reshape(len(queries), -1), axis=1)
        pick = np.arange(len(queries)) * cand.shape[1] + best
        return pts[pick], np.sqrt(d2[pick]), tri_safe[pick], bary[pick]


def _face_normals(points: np.ndarray, triangles: np.ndarray) -> np.ndarray:
    """(M, 3) unit normals of the triangles (counter-clockwise front); zero for degenerate ones."""
    n = np.cross(points[triangles[:, 1]] - points[triangles[:, 0]], points[triangles[:, 2]] - points[triangles[:, 0]])
    length = np.linalg.norm(n, axis=1, keepdims=True)
    return np.divide(n, length, out=np.zeros_like(n), where=length > 0)
