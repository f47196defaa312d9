"""ICT identity coefficients by regularised least squares.

The basis (``identities_000-049.npz``: (K, N, 3) float32 deltas from the neutral, cm,
PCA-ordered) is a sample of plausible heads, each delta one standard deviation of its
component; a coefficient of 0 is the generic head. The fit minimises

    sum_i w_i |neutral_i + sum_k c_k D_ki - y_i|^2  +  prior * sum_k c_k^2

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


def fit_identity(neutral: np.ndarray, basis: np.ndarray, vertices: np.ndarray, targets: np.ndarray,
                 weights: np.ndarray, prior: float) -> np.ndarray:
    """(K,) coefficients.

    neutral: (N, 3) cm; basis: (K, N, 3) cm; vertices: (M,) int indices with a target;
    targets: (M, 3) cm, same space as ``neutral``; weights: (M,) >= 0; prior: cm^2 >= 0.
    """
    k = len(basis)
    a = basis[:, vertices, :].reshape(k, -1).T          # (3M, K)
    b = (targets - neutral[vertices]).reshape(-1)       # (3M,)
    w = np.repeat(weights, 3)
    lhs = (a * w[:, None]).T @ a + prior * np.eye(k)
    rhs = (a * w[:, None]).T @ b
    return np.linalg.solve(lhs, rhs)
