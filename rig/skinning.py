"""Skinning kernels: linear blend skinning of points and normals (drjit).

LBS, as ``UsdSkelSkinPointsLBS`` / ``UsdSkelSkinNormalsLBS`` compute it::

    p_skel = Σ_i w_i · M_{j_i}(t) · p        M_j = skel_from_joint(t) · joint_from_skel_bind · G
    n_skel = normalize(Σ_i w_i · N_{j_i}(t) · n)   N_j = inverse-transpose of M_j's 3×3

``p`` is the (blend-shaped) point in mesh rest space and ``G`` the mesh's
``geomBindTransform`` (folded into M_j, see :mod:`rig.skeleton`). The weights
are used as authored: UsdSkel's skinning does **not** renormalise them (a
point whose weights sum to 0.5 is pulled halfway to the skeleton origin; we
checked this against pxr, see tests/test_rig_vs_usdskel.py). Influences with
weight 0 contribute nothing; the rig stores each point's non-zero ones first
(:func:`nonzero_first_np`) and passes ``count`` to :func:`lbs`, which then
sums only those in a loop (a SIMD packet of single-influence points gathers
one transform per frame, not E). On the ICT head (E = 2, 96 % of the points
with one non-zero weight) that took the F = 240 bench kernel from 67 to 40 ms;
masking the gathers of zero-weight influences instead gained nothing.

Interchangeable methods by name: ``SKINNING = {"lbs": lbs}``; look one up with
:func:`skinning_method`, which names the known ones on a typo.
"""

from __future__ import annotations

import numpy as np

from .backend import Float, UInt32, dr, jit
from .errors import RigError


def _inverse_transpose_times(r0, r1, r2, n):
    """``inverse(A)ᵀ · n`` for the 3×3 A of rows r0..r2, by cofactors
    (``inverse(A)ᵀ = cof(A) / det(A)``): a few FMAs instead of gathering a
    precomputed matrix."""
    a00, a01, a02 = r0[0], r0[1], r0[2]
    a10, a11, a12 = r1[0], r1[1], r1[2]
    a20, a21, a22 = r2[0], r2[1], r2[2]
    c00 = dr.fma(a11, a22, -a12 * a21)
    c01 = dr.fma(a12, a20, -a10 * a22)
    c02 = dr.fma(a10, a21, -a11 * a20)
    c10 = dr.fma(a02, a21, -a01 * a22)
    c11 = dr.fma(a00, a22, -a02 * a20)
    c12 = dr.fma(a01, a20, -a00 * a21)
    c20 = dr.fma(a01, a12, -a02 * a11)
    c21 = dr.fma(a02, a10, -a00 * a12)
    c22 = dr.fma(a00, a11, -a01 * a10)
    inv_det = dr.rcp(dr.fma(a00, c00, dr.fma(a01, c01, a02 * c02)))
    return jit.Array3f(dr.fma(c00, n[0], dr.fma(c01, n[1], c02 * n[2])) * inv_det,
                       dr.fma(c10, n[0], dr.fma(c11, n[1], c12 * n[2])) * inv_det,
                       dr.fma(c20, n[0], dr.fma(c21, n[1], c22 * n[2])) * inv_det)


def influences_of(point, influences: int, joint_indices, joint_weights):
    """Gather a point's E (joint, weight) pairs once: ([UInt32]*E, [Float]*E).
    Pass the result as ``joint_indices`` / ``joint_weights`` to :func:`lbs`
    (with ``point=None``) to keep the gathers out of a per-frame loop."""
    js = [dr.gather(UInt32, joint_indices, point * influences + e) for e in range(influences)]
    ws = [dr.gather(Float, joint_weights, point * influences + e) for e in range(influences)]
    return js, ws


def nonzero_first_np(joint_indices: np.ndarray, joint_weights: np.ndarray):
    """Influences reordered per point so that those of non-zero weight come first
    (in their authored order), and how many there are.

    joint_indices: (N, E) int; joint_weights: (N, E) float32. Returns
    (indices (N, E) uint32, weights (N, E) float32, count (N,) uint32). Skipping
    the zero-weight tail changes no sum: each skipped term is exactly 0."""
    w = np.asarray(joint_weights, np.float32)
    order = np.argsort(w == 0.0, axis=1, kind="stable")
    idx = np.take_along_axis(np.asarray(joint_indices), order, axis=1).astype(np.uint32)
    return (np.ascontiguousarray(idx), np.ascontiguousarray(np.take_along_axis(w, order, axis=1)),
            np.count_nonzero(w, axis=1).astype(np.uint32))


def lbs(point, frame, num_frames, influences: int, joint_indices, joint_weights, rows, p, n=None,
        count=None):
    """Inside a kernel: LBS of one (frame, point) lane.

    point, frame: UInt32 lanes. num_frames: F (int or opaque UInt32).
    joint_indices: UInt32 (N·E) skeleton joint indices and joint_weights:
    Float (N·E), E = ``influences`` — or the lists from :func:`influences_of`
    (then ``point`` is unused). rows: the 12 arrays of
    :func:`rig.skeleton.skinning_rows` (entry (r, c) of joint j at frame f at
    ``rows[4r + c][j·F + f]``). p: Array3f, mesh rest space (or None: normals
    only); n: Array3f or None, skinned with the inverse-transpose of each 3×3
    formed in-kernel by cofactors. count: None (all E influences are summed)
    or UInt32 lanes, the number of leading influences to sum (the rest have
    weight 0, see :func:`nonzero_first_np`): then a loop runs ``count``
    steps, so that a SIMD packet of single-influence points loads one
    transform per frame instead of E. Returns (p, n) in skeleton space, n not
    yet normalised (the caller normalises after its last transform).
    """
    E = influences
    acc_p = jit.Array3f(0.0) if p is not None else None
    acc_n = jit.Array3f(0.0) if n is not None else None
    if isinstance(joint_indices, list):
        js, ws = joint_indices, joint_weights
    else:
        js, ws = influences_of(point, E, joint_indices, joint_weights)
    if count is not None and E > 1:
        def body(e, acc_p, acc_n):
            j, w = js[0], ws[0]
            for k in range(1, E):
                j = dr.select(e == k, js[k], j)
                w = dr.select(e == k, ws[k], w)
            acc_p, acc_n = _add_influence(j * num_frames + frame, w, rows, p, n, acc_p, acc_n)
            return e + 1, acc_p, acc_n

        state = (dr.zeros(UInt32, dr.width(count)), acc_p if p is not None else [],
                 acc_n if n is not None else [])
        _e, acc_p, acc_n = dr.while_loop(state, lambda e, a, b: e < count, body,
                                         labels=("e", "acc_p", "acc_n"), label="influences")
        return (acc_p if p is not None else None), (acc_n if n is not None else None)
    for e in range(E):
        acc_p, acc_n = _add_influence(js[e] * num_frames + frame, ws[e], rows, p, n, acc_p, acc_n)
    return acc_p, acc_n


def _add_influence(at, w, rows, p, n, acc_p, acc_n):
    """acc += w · (M p) and w · (invT(M) n), M the 3×4 rows at index ``at``."""
    a = [dr.gather(Float, rows[k], at) for k in range(12)]
    r0, r1, r2 = a[0:4], a[4:8], a[8:12]
    if p is not None:
        q = jit.Array3f(
            dr.fma(r0[0], p[0], dr.fma(r0[1], p[1], dr.fma(r0[2], p[2], r0[3]))),
            dr.fma(r1[0], p[0], dr.fma(r1[1], p[1], dr.fma(r1[2], p[2], r1[3]))),
            dr.fma(r2[0], p[0], dr.fma(r2[1], p[1], dr.fma(r2[2], p[2], r2[3]))),
        )
        acc_p = dr.fma(q, w, acc_p)
    if n is not None:
        acc_n = dr.fma(_inverse_transpose_times(r0, r1, r2, n), w, acc_n)
    return acc_p, acc_n


SKINNING = {"lbs": lbs}


def skinning_method(name: str):
    """The skinning kernel called ``name`` (see ``SKINNING``); a RigError names the known ones."""
    try:
        return SKINNING[name]
    except KeyError:
        raise RigError(f"unknown skinning method {name!r}; known: {', '.join(sorted(SKINNING))}") from None


def lbs_np(points: np.ndarray, joint_indices: np.ndarray, joint_weights: np.ndarray,
           transforms: np.ndarray) -> np.ndarray:
    """numpy reference LBS for one frame.

    points: (N, 3) bind space; joint_indices (N, E) int; joint_weights (N, E);
    transforms: (J, 4, 4) column-vector bind -> skeleton space.
    Returns (N, 3) float64, skeleton space."""
    p = np.concatenate([np.asarray(points, np.float64), np.ones((len(points), 1))], axis=1)
    m = transforms[joint_indices]  # (N, E, 4, 4)
    q = np.einsum("neij,nj->nei", m, p)[..., :3]
    return np.einsum("nei,ne->ni", q, np.asarray(joint_weights, np.float64))


__all__ = ["SKINNING", "lbs", "lbs_np", "skinning_method", "influences_of", "nonzero_first_np"]
