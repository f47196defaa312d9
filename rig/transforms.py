"""Transforms: the one place USD row-vector matrices become column-vector ones.

Conventions (the whole project):

* USD (Gf) matrices are **row-vector**: ``p' = p · M``, translation in the
  last row, and ``A · B`` applies A first.
* Ours (like Mitsuba and pbrt) are **column-vector** 4×4: ``p' = M · p``,
  translation in the last column, ``a_from_c = a_from_b @ b_from_c``.
  Transforms are named ``a_from_b`` (e.g. ``skel_from_joint``).
* The conversion between the two is a transpose and happens **only** in
  :func:`from_usd_matrix` / :func:`to_usd_matrix`.
* Quaternions are USD GfQuat order: ``(real, i, j, k)``.
* TRS composition follows UsdSkel (``UsdSkelMakeTransform``): scale first,
  then rotate, then translate, i.e. ``parent_from_joint = T · R · S``.

numpy functions take any leading batch shape ``(...)``; the drjit functions
work on flat drjit arrays (one lane per (frame, joint) or per frame).
"""

from __future__ import annotations

import numpy as np

from . import backend
from .backend import dr, jit

Float = backend.Float


# ----------------------------------------------------------------------------
# USD <-> ours
# ----------------------------------------------------------------------------

def from_usd_matrix(m) -> np.ndarray:
    """USD row-vector matrix (Gf.Matrix4d/4f, VtMatrix4dArray, nested lists or
    an array of shape (..., 4, 4)) -> column-vector float64 array (..., 4, 4).

    ``from_usd_matrix(Gf.Matrix4d().SetTranslate((1, 2, 3)))[:3, 3] == [1, 2, 3]``.
    """
    a = np.array(m, dtype=np.float64)
    if a.shape[-2:] != (4, 4):
        raise ValueError(f"from_usd_matrix: expected (..., 4, 4), got shape {a.shape}")
    return np.ascontiguousarray(np.swapaxes(a, -1, -2))


def to_usd_matrix(m: np.ndarray, gf: bool = True):
    """Column-vector matrix (4, 4) or batch (J, 4, 4) -> USD row-vector.

    gf=True: a ``Gf.Matrix4d`` for (4, 4), a ``Vt.Matrix4dArray`` for (J, 4, 4).
    gf=False: the row-vector numpy array (..., 4, 4) float64.
    """
    a = np.swapaxes(np.asarray(m, dtype=np.float64), -1, -2)
    if a.shape[-2:] != (4, 4):
        raise ValueError(f"to_usd_matrix: expected (..., 4, 4), got shape {a.shape}")
    if not gf:
        return np.ascontiguousarray(a)
    from pxr import Gf, Vt  # noqa: PLC0415 (pxr only where asked for)

    if a.ndim == 2:
        return Gf.Matrix4d(a.tolist())
    if a.ndim == 3:
        return Vt.Matrix4dArray([Gf.Matrix4d(x.tolist()) for x in a])
    raise ValueError(f"to_usd_matrix: expected (4, 4) or (J, 4, 4), got shape {a.shape}")


# ----------------------------------------------------------------------------
# numpy kernels
# ----------------------------------------------------------------------------

# quat_to_matrix's entries as sums of two doubled products 2·q_a·q_b of (w, x, y, z):
# entry k = P[_ROT_A[k]] + _ROT_SIGN[k] · P[_ROT_B[k]] (P flat, a·4 + b), the diagonal 1 − that.
_ROT_A = np.array([10, 6, 13, 6, 15, 11, 13, 11, 10])    # yy xy zx | xy zz yz | zx yz yy
_ROT_B = np.array([15, 12, 8, 12, 5, 4, 8, 4, 5])        # zz zw yw | zw xx xw | yw xw xx
_ROT_SIGN = np.array([1.0, -1.0, 1.0, 1.0, 1.0, -1.0, -1.0, 1.0, 1.0])
_ROT_DIAGONAL = [0, 4, 8]


def quat_to_matrix(q: np.ndarray) -> np.ndarray:
    """Rotation matrices from quaternions.

    q: (..., 4) (real, i, j, k); used as given (not normalised), as
    ``GfMatrix3d::SetRotate(GfQuatd)`` does. Returns (..., 3, 3) float64,
    column-vector (``v' = R · v``): ``r00 = 1 − 2(y² + z²)``, ``r01 = 2(xy − zw)``, …
    """
    q = np.asarray(q, dtype=np.float64)
    # One outer product and two gathers instead of ~40 small ufunc calls (the pose of a
    # one-frame call is a few joints: numpy's per-call overhead is all of its cost). The
    # doubling is exact, so 2a ± 2b rounds as 2(a ± b): the same bits as the formulas.
    prod = q[..., :, None] * q[..., None, :]
    prod = (prod + prod).reshape(q.shape[:-1] + (16,))
    r = prod[..., _ROT_A] + _ROT_SIGN * prod[..., _ROT_B]
    r[..., _ROT_DIAGONAL] = 1.0 - r[..., _ROT_DIAGONAL]
    return r.reshape(q.shape[:-1] + (3, 3))


def quat_multiply(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Hamilton product a ⊗ b of (..., 4) quaternions (real, i, j, k): R(a ⊗ b) = R(a) · R(b)."""
    aw, ax, ay, az = np.moveaxis(a, -1, 0)
    bw, bx, by, bz = np.moveaxis(b, -1, 0)
    return np.stack([aw * bw - ax * bx - ay * by - az * bz,
                     aw * bx + ax * bw + ay * bz - az * by,
                     aw * by - ax * bz + ay * bw + az * bx,
                     aw * bz + ax * by - ay * bx + az * bw], axis=-1)


def matrix_to_quat(r: np.ndarray) -> np.ndarray:
    """Unit quaternions (..., 4) (real, i, j, k), real part >= 0, from rotation
    matrices (..., 3, 3) column-vector. Inverse of :func:`quat_to_matrix` for
    unit quaternions (up to sign)."""
    r = np.asarray(r, dtype=np.float64)
    m00, m11, m22 = r[..., 0, 0], r[..., 1, 1], r[..., 2, 2]
    # Four candidate magnitudes; pick the largest per element for stability.
    cand = np.stack([1 + m00 + m11 + m22, 1 + m00 - m11 - m22,
                     1 - m00 + m11 - m22, 1 - m00 - m11 + m22], axis=-1)
    k = np.argmax(cand, axis=-1)
    s = np.sqrt(np.maximum(np.take_along_axis(cand, k[..., None], -1)[..., 0], 1e-300)) * 2.0
    q = np.empty(r.shape[:-2] + (4,), dtype=np.float64)
    a = (r[..., 2, 1] - r[..., 1, 2], r[..., 0, 2] - r[..., 2, 0], r[..., 1, 0] - r[..., 0, 1])
    b = (r[..., 0, 1] + r[..., 1, 0], r[..., 0, 2] + r[..., 2, 0], r[..., 1, 2] + r[..., 2, 1])
    sel = [
        (0.25 * s, a[0] / s, a[1] / s, a[2] / s),
        (a[0] / s, 0.25 * s, b[0] / s, b[1] / s),
        (a[1] / s, b[0] / s, 0.25 * s, b[2] / s),
        (a[2] / s, b[1] / s, b[2] / s, 0.25 * s),
    ]
    for c in range(4):
        q[..., c] = np.choose(k, [sel[i][c] for i in range(4)])
    q *= np.where(q[..., :1] < 0, -1.0, 1.0)
    return q


def compose_trs(translations: np.ndarray, rotations: np.ndarray, scales: np.ndarray) -> np.ndarray:
    """``parent_from_joint = T · R · S`` (UsdSkelMakeTransform's order).

    translations: (..., 3); rotations: (..., 4) quats (real first); scales:
    (..., 3). Returns (..., 4, 4) float64 column-vector.
    """
    t = np.asarray(translations, dtype=np.float64)
    s = np.asarray(scales, dtype=np.float64)
    r = quat_to_matrix(rotations)
    m = np.zeros(r.shape[:-2] + (4, 4), dtype=np.float64)
    m[..., :3, :3] = r * s[..., None, :]  # R · diag(s): column c scaled by s_c
    m[..., :3, 3] = t
    m[..., 3, 3] = 1.0
    return m


def invert_affine(m: np.ndarray) -> np.ndarray:
    """Inverse of (..., 4, 4) affine column-vector matrices (float64)."""
    return np.linalg.inv(np.asarray(m, dtype=np.float64))


# ----------------------------------------------------------------------------
# drjit kernels (flat arrays, one lane per element of the batch)
# ----------------------------------------------------------------------------

def quat_to_matrix_dr(w, x, y, z) -> "jit.Matrix3f":
    """drjit version of :func:`quat_to_matrix`. w, x, y, z: Float (real, i, j, k)
    of equal width B. Returns Matrix3f of width B, column-vector."""
    xx, yy, zz = x * x, y * y, z * z
    xy, zx, yz = x * y, z * x, y * z
    xw, yw, zw = x * w, y * w, z * w
    return jit.Matrix3f(
        1.0 - 2.0 * (yy + zz), 2.0 * (xy - zw), 2.0 * (zx + yw),
        2.0 * (xy + zw), 1.0 - 2.0 * (zz + xx), 2.0 * (yz - xw),
        2.0 * (zx - yw), 2.0 * (yz + xw), 1.0 - 2.0 * (yy + xx),
    )


def compose_trs_dr(t: "jit.Array3f", q: "jit.Array4f", s: "jit.Array3f") -> "jit.Matrix4f":
    """drjit version of :func:`compose_trs`: ``T · R · S``.

    t: Array3f, q: Array4f with q[0] the real part (USD order), s: Array3f,
    all of width B. Returns Matrix4f of width B, column-vector.
    """
    r = quat_to_matrix_dr(q[0], q[1], q[2], q[3])
    return jit.Matrix4f(
        r[0][0] * s[0], r[0][1] * s[1], r[0][2] * s[2], t[0],
        r[1][0] * s[0], r[1][1] * s[1], r[1][2] * s[2], t[1],
        r[2][0] * s[0], r[2][1] * s[1], r[2][2] * s[2], t[2],
        0.0, 0.0, 0.0, 1.0,
    )


def matrix_dr(m: np.ndarray) -> "jit.Matrix4f":
    """A constant (4, 4) numpy column-vector matrix as a width-1 Matrix4f
    (float32). Entries are opaque (evaluated) variables, not literals, so a
    kernel using them is compiled once and reused for any values."""
    m = np.asarray(m, dtype=np.float32)
    return jit.Matrix4f(*[dr.opaque(Float, float(v), 1) for v in m.reshape(-1)])


__all__ = [
    "from_usd_matrix", "to_usd_matrix", "quat_to_matrix", "matrix_to_quat", "compose_trs",
    "invert_affine", "quat_to_matrix_dr", "compose_trs_dr", "matrix_dr",
]
