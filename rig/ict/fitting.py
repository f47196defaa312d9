"""Rigid and sphere fits on (M, 3) float64 point sets in cm: least-squares spheres, Kabsch
rotations, the screw axis of a rigid motion, and rotation matrices as quaternions and angles.

Rotations are column-vector matrices (``q = R p + t``), as numpy multiplies them.
"""

from __future__ import annotations

import numpy as np


def fit_sphere(points: np.ndarray) -> tuple[np.ndarray, float, float]:
    """Linear least-squares sphere |p - c|^2 = r^2.

    points: (M, 3) float64, cm. Returns centre (3,), radius, rms radial residual (cm).
    """
    a = np.c_[2.0 * points, np.ones(len(points))]
    b = (points * points).sum(1)
    x, *_ = np.linalg.lstsq(a, b, rcond=None)
    centre = x[:3]
    radius = float(np.sqrt(x[3] + centre @ centre))
    rms = float(np.sqrt(np.mean((np.linalg.norm(points - centre, axis=1) - radius) ** 2)))
    return centre, radius, rms


def kabsch(p: np.ndarray, q: np.ndarray, centre: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray, float]:
    """Rigid fit q ~ R p + t (column vectors); with ``centre``, a pure rotation about it.

    p, q: (M, 3) float64, cm. Returns R (3, 3), t (3,), max residual (cm).
    """
    if centre is None:
        pc, qc = p.mean(0), q.mean(0)
    else:
        pc = qc = np.asarray(centre, dtype=np.float64)
    h = (p - pc).T @ (q - qc)
    u, _, vt = np.linalg.svd(h)
    d = np.sign(np.linalg.det(vt.T @ u.T)) or 1.0
    r = vt.T @ np.diag([1.0, 1.0, d]) @ u.T
    t = qc - r @ pc
    res = float(np.linalg.norm(p @ r.T + t - q, axis=1).max()) if len(p) else 0.0
    return r, t, res


def rotation_quat(r: np.ndarray) -> tuple[float, float, float, float]:
    """Unit quaternion (w, x, y, z), w >= 0, of a column-vector rotation matrix (Shepperd)."""
    m = r
    tr = m[0, 0] + m[1, 1] + m[2, 2]
    k = int(np.argmax([tr, m[0, 0], m[1, 1], m[2, 2]]))
    if k == 0:
        q = np.array([1.0 + tr, m[2, 1] - m[1, 2], m[0, 2] - m[2, 0], m[1, 0] - m[0, 1]])
    elif k == 1:
        q = np.array([m[2, 1] - m[1, 2], 1.0 + m[0, 0] - m[1, 1] - m[2, 2], m[0, 1] + m[1, 0], m[0, 2] + m[2, 0]])
    elif k == 2:
        q = np.array([m[0, 2] - m[2, 0], m[0, 1] + m[1, 0], 1.0 - m[0, 0] + m[1, 1] - m[2, 2], m[1, 2] + m[2, 1]])
    else:
        q = np.array([m[1, 0] - m[0, 1], m[0, 2] + m[2, 0], m[1, 2] + m[2, 1], 1.0 - m[0, 0] - m[1, 1] + m[2, 2]])
    q /= np.linalg.norm(q)
    if q[0] < 0:
        q = -q
    return tuple(float(v) for v in q)


def rotation_degrees(r: np.ndarray) -> float:
    """Angle (degrees, 0..180) of a rotation matrix."""
    return float(np.degrees(np.arccos(np.clip((np.trace(r) - 1.0) / 2.0, -1.0, 1.0))))


def screw_axis_point(r: np.ndarray, t: np.ndarray, near: np.ndarray) -> np.ndarray:
    """Point of the rigid motion x -> R x + t's screw axis closest to ``near`` (cm)."""
    w, v = np.linalg.eig(r)
    axis = np.real(v[:, np.argmin(np.abs(w - 1.0))])
    axis /= np.linalg.norm(axis)
    # points x on the axis satisfy (I - R) x = t - (t . a) a
    x0, *_ = np.linalg.lstsq(np.eye(3) - r, t - (t @ axis) * axis, rcond=None)
    return x0 + ((near - x0) @ axis) * axis
