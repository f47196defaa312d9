"""Similarity transforms (rotation, uniform scale, translation) between point sets: Umeyama's
closed form, weighted.

Column vectors: ``q = s R p + t``. Units are the caller's (the scan's on one side, cm on
the other: ``s`` carries the unit change).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Similarity:
    """q = scale * rotation @ p + translation. rotation (3, 3), scale > 0, translation (3,)."""

    rotation: np.ndarray
    scale: float
    translation: np.ndarray

    def apply(self, p: np.ndarray) -> np.ndarray:
        """(N, 3) points -> (N, 3) transformed points."""
        return self.scale * p @ self.rotation.T + self.translation

    def inverse(self) -> "Similarity":
        """x -> p with self.apply(p) = x."""
        rt = self.rotation.T
        return Similarity(rt, 1.0 / self.scale, -(rt @ self.translation) / self.scale)

    def then(self, other: "Similarity") -> "Similarity":
        """``other`` after ``self``: x -> other(self(x))."""
        return Similarity(other.rotation @ self.rotation, other.scale * self.scale,
                          other.scale * other.rotation @ self.translation + other.translation)


def umeyama(p: np.ndarray, q: np.ndarray, weights: np.ndarray | None = None,
            scale: float | None = None) -> Similarity:
    """Least-squares similarity with q ~ s R p + t (Umeyama 1991), optionally weighted;
    with ``scale`` given, s is that and only R and t are fitted.

    p, q: (M, 3) float64, M >= 3 not collinear; weights: (M,) >= 0.
    """
    w = np.ones(len(p)) if weights is None else np.asarray(weights, np.float64)
    w = w / w.sum()
    pc, qc = w @ p, w @ q
    dp, dq = p - pc, q - qc
    cov = (dq * w[:, None]).T @ dp
    u, sig, vt = np.linalg.svd(cov)
    d = np.ones(3)
    if np.linalg.det(u) * np.linalg.det(vt) < 0:
        d[2] = -1.0
    r = u @ np.diag(d) @ vt
    var_p = float(w @ (dp * dp).sum(1))
    s = float((sig * d).sum() / var_p) if scale is None else float(scale)
    return Similarity(r, s, qc - s * r @ pc)
