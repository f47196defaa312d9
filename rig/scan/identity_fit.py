"""ICT identity coefficients by regularised least squares.

The basis (``identities_000-049.npz``: (K, N, 3) float32 deltas from the neutral, cm,
PCA-ordered) is a sample of plausible heads, each delta taken as one standard deviation
of its component; a coefficient of 0 is the generic head. The fit minimises

    sum_i w_i |neutral_i + sum_k c_k D_ki (+ a small motion) - y_i|^2  +  prior * sum_k c_k^2

over the vertices i with a target y_i (cm). ``prior`` (cm^2) is the variance of the
targets' noise per coordinate: with it the coefficients of a head the data do not
determine stay near 0 (MAP under a unit Gaussian prior).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from .errors import ScanFitError


def load_identity_basis(path: str | Path, vertex_count: int) -> np.ndarray:
    """(K, N, 3) float64 deltas, cm, from the npz's ``deltas``; ScanFitError naming the file
    for a missing file, a missing array or a vertex count other than ``vertex_count``."""
    path = Path(path)
    if not path.is_file():
        raise ScanFitError("identity basis not found", file=path)
    try:
        with np.load(path) as data:
            deltas = np.asarray(data["deltas"], dtype=np.float64)
    except (KeyError, ValueError, OSError) as err:
        raise ScanFitError(f"cannot read the identity basis ('deltas' array): {err}", file=path) from None
    if deltas.ndim != 3 or deltas.shape[1:] != (vertex_count, 3):
        raise ScanFitError(f"deltas have shape {deltas.shape}, want (K, {vertex_count}, 3)", file=path)
    if not np.isfinite(deltas).all():
        raise ScanFitError("deltas hold non-finite values", file=path)
    return deltas


def fit_identity_and_motion(neutral: np.ndarray, basis: np.ndarray, coeffs0: np.ndarray, vertices: np.ndarray,
                            targets: np.ndarray, weights: np.ndarray, prior: float,
                            free_scale: bool) -> tuple[np.ndarray, np.ndarray, float, np.ndarray, np.ndarray]:
    """Identity coefficients and a small motion of the head solved together (one
    Gauss-Newton step, linearised about ``coeffs0``): alternating the two instead lets the
    identity absorb part of a pose error and stall (a 5-degree tilt stayed in a test).

    The model is  x(c) + w x (x0 - centre) + s (x0 - centre) + t  with x0 = x(coeffs0);
    w (3,) a small rotation vector (radians), s a relative scale change (0 unless
    ``free_scale``), t (3,) cm; only c has a prior. Returns (c (K,), w, s, t, centre).
    """
    k = len(basis)
    x0 = neutral[vertices] + np.tensordot(coeffs0, basis[:, vertices, :], 1)
    centre = (weights[:, None] * x0).sum(0) / max(weights.sum(), 1e-12)
    r = x0 - centre
    m = len(vertices)
    # columns: K identity, 3 rotation, 1 scale, 3 translation; rows: x, y, z of each vertex
    a = np.zeros((m, 3, k + 7))
    a[:, :, :k] = np.moveaxis(basis[:, vertices, :], 0, -1)
    a[:, 0, k + 1], a[:, 0, k + 2] = r[:, 2], -r[:, 1]    # w x r, x row: w_y r_z - w_z r_y
    a[:, 1, k + 0], a[:, 1, k + 2] = -r[:, 2], r[:, 0]
    a[:, 2, k + 0], a[:, 2, k + 1] = r[:, 1], -r[:, 0]
    a[:, :, k + 3] = r if free_scale else 0.0
    a[:, :, k + 4:] = np.eye(3)
    a = a.reshape(3 * m, k + 7)
    b = (targets - neutral[vertices]).reshape(-1)
    w = np.repeat(weights, 3)
    reg = np.zeros(k + 7)
    reg[:k] = prior
    if not free_scale:
        reg[k + 3] = 1.0  # the scale column is zero: keep the system definite
    lhs = (a * w[:, None]).T @ a + np.diag(reg)
    # the motion is about x0, so the right side is the residual left by x0's motion-free part
    sol = np.linalg.solve(lhs, (a * w[:, None]).T @ b)
    return sol[:k], sol[k:k + 3], float(sol[k + 3]), sol[k + 4:], centre
