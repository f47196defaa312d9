"""Smoothness-regularised non-rigid refinement: the skin pulled onto the scan's closest
points while a Laplacian term keeps its local shape (the shape of the identity fit).

Each step solves, per coordinate, the sparse normal equations of

    sum_i w_i |x_i - y_i|^2 + stiffness * |L (x - x0)|^2

on the skin vertices (L: the uniform graph Laplacian of the skin's edges, x0 the rest
positions, cm). Vertices without data follow through L; the stiffness falls from stiff to
soft over the schedule, as in optimal-step non-rigid ICP (Amberg et al. 2007), with the
affine-per-vertex stiffness replaced by a Laplacian one (cheaper, and enough for a
shape already close after the identity fit).
"""

from __future__ import annotations

import numpy as np


def uniform_laplacian(vertex_count: int, edges: np.ndarray):
    """(N, N) scipy CSR matrix L = I - D^-1 A of the undirected ``edges`` (E, 2) int."""
    import scipy.sparse as sp

    i = np.concatenate([edges[:, 0], edges[:, 1]])
    j = np.concatenate([edges[:, 1], edges[:, 0]])
    adj = sp.csr_matrix((np.ones(len(i)), (i, j)), shape=(vertex_count, vertex_count))
    adj.data[:] = 1.0  # duplicate edges count once
    deg = np.asarray(adj.sum(1)).ravel()
    inv = np.divide(1.0, deg, out=np.zeros_like(deg), where=deg > 0)
    return sp.identity(vertex_count, format="csr") - sp.diags(inv) @ adj


def laplacian_step(rest: np.ndarray, laplacian, targets: np.ndarray, weights: np.ndarray,
                   stiffness: float) -> np.ndarray:
    """One refinement solve.

    rest: (N, 3) cm, the shape kept; laplacian: (N, N) sparse; targets: (N, 3) cm (any
    value where the weight is 0); weights: (N,) >= 0; stiffness > 0. Returns (N, 3) cm.
    """
    import scipy.sparse as sp
    from scipy.sparse.linalg import splu

    ltl = (laplacian.T @ laplacian).tocsc()
    # a tiny pull to the rest shape keeps the system definite where a skin island has no data
    lhs = sp.diags(weights + 1e-6) + stiffness * ltl
    rhs = weights[:, None] * targets + 1e-6 * rest + stiffness * (ltl @ rest)
    return splu(lhs.tocsc()).solve(rhs)
