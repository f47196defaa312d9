"""Skinning kernels: linear blend and dual-quaternion skinning of points and normals (drjit).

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

DQS, as ``UsdSkelSkinPointsDQS`` / ``UsdSkelSkinNormalsDQS`` compute it
(``primvars:skel:skinningMethod = "dualQuaternion"``)::

    b   = G · p                                   bind space (G is *not* folded in here)
    M_j = skel_from_joint(t) · joint_from_skel_bind = T_j · R_j · S_j
    s   = Σ_i w_i S_{j_i} b    if any joint of the mesh scales at t (|S_j − I| > 1e-6), else b
    d   = normalize(Σ_i ±w_i D_{j_i})             D_j the unit dual quaternion of (R_j, T_j)
    p_skel = d(s) = rot(d) s + trans(d)

``R_j`` is the rotation of the polar decomposition of M_j's 3×3 (what
``GfMatrix4d::Factor`` gives; a mirror keeps a proper rotation and a negative
scale) and ``S_j = R_jᵀ M_j`` the rest, scale and shear, applied before the
rigid part and blended linearly. ± is the antipodality fix: a D_j whose real
part points away from the pivot's (the point's influence of largest weight,
the first in authored order) enters with −w, so that q and −q (one rotation)
do not cancel. The blend is normalised by its real part's length; the weights
are not renormalised (a point whose weights sum to 0.6 is still moved
rigidly, only its scale part shrinks). Normals, as UsdSkel: from the normal
matrices ``N_j = invT(M_j)`` (3×3), a rotation ``Q_j`` by UsdSkel's own
iterative orthonormalisation of N_j (rows of the USD row-vector matrix;
:func:`_orthonormalize_usd`; not quite the polar rotation when M_j shears),
``Sn_j = Q_j⁻¹ N_j``; ``n = rot(normalize(Σ ±w_i q(Q_{j_i}))) Σ w_i Sn_{j_i} invT(G) n``
(same pivot and flag rules, the flag computed on Sn).

The per-(frame, joint) quantities (dual quaternions, normal quaternions, both
3×3 scale parts, the two per-frame flags) are computed in numpy, float64, by
:func:`dqs_tables_np` (a polar decomposition per matrix is no kernel work);
the per-point blend is the kernel :func:`dqs`. ``primvars:skel:skinningBlendWeights``
(a per-point LBS/DQS mix) is not in UsdSkel 26.11 and is not read.

Interchangeable methods by name: ``SKINNING = {"lbs": lbs, "dqs": dqs}``; look one up with
:func:`skinning_method`, which names the known ones on a typo.
"""

from __future__ import annotations

import numpy as np

from .backend import Float, UInt32, dr, jit
from .errors import RigError
from .transforms import matrix_to_quat, quat_multiply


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
    ``rows[4r + c][j·F + f]``), or one Float of 16-float records
    (:func:`rig.skeleton.skinning_rows_packed_np`: ``rows[16(j·F + f) + 4r + c]``).
    p: Array3f, mesh rest space (or None: normals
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
    if isinstance(rows, list):  # 12 arrays (the drjit / AD route)
        a = [dr.gather(Float, rows[k], at) for k in range(12)]
        r0, r1, r2 = a[0:4], a[4:8], a[8:12]
    else:  # one Float of 16-float records (skinning_rows_packed_np): one packet gather
        m = dr.gather(jit.Matrix4f, rows, at)
        r0, r1, r2 = m[0], m[1], m[2]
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


# ----------------------------------------------------------------------------
# dual-quaternion skinning
# ----------------------------------------------------------------------------

# Rows of the table :func:`dqs_tables_np` returns (each J·F long, joint-major).
DQ_REAL, DQ_DUAL, DQ_NORMAL_QUAT, DQ_SCALE, DQ_NORMAL_SCALE = 0, 4, 8, 12, 21
DQ_ROWS = 30
_SCALE_TOL = 1e-6      # UsdSkel: a joint "scales" when its scale part differs from I by more
_SINGULAR = 1e-10      # |det| below which GfMatrix4d::Factor fails (the joint then adds nothing)
_ORTHO_EPS = 1e-6      # GfOrthogonalizeBasis' default tolerance, 20 iterations at most


def _orthonormalize_usd(rows: np.ndarray) -> np.ndarray:
    """GfMatrix3d::GetOrthonormalized of (..., 3, 3) matrices given as their rows
    (USD row-vector layout): GfOrthogonalizeBasis' symmetric iteration, in which each
    row loses its projections on the other two (one after the other) and moves
    halfway there, renormalised, until a step moves the rows by less than 1e-6 (at
    most 20 steps; each matrix stops on its own). Returns the rows, float64."""
    t = rows / np.linalg.norm(rows, axis=-1, keepdims=True)
    live = np.ones(t.shape[:-2], bool)
    for _ in range(20):
        x, y, z = t[..., 0, :], t[..., 1, :], t[..., 2, :]

        def off(v, a, b):
            v = v - np.sum(a * v, -1, keepdims=True) * a
            return v - np.sum(b * v, -1, keepdims=True) * b

        b = np.stack([off(x, y, z), off(y, x, z), off(z, x, y)], axis=-2)
        c = 0.5 * (t + b)
        c /= np.linalg.norm(c, axis=-1, keepdims=True)
        live &= np.sum((t - c) ** 2, axis=(-2, -1)) >= _ORTHO_EPS ** 2
        if not live.any():
            break
        t = np.where(live[..., None, None], c, t)
    return t


def dqs_tables_np(skel_from_bind: np.ndarray, joints=None):
    """What :func:`dqs` gathers, per (frame, joint), from the skinning transforms.

    skel_from_bind: (F, J, 4, 4) column-vector ``skel_from_joint(t) ·
    joint_from_skel_bind`` (bind-pose skeleton space -> posed skeleton space;
    no geomBindTransform). joints: (K,) skeleton indices whose scale decides the
    per-frame flags (the mesh's joint order), None for all.
    Returns (table (30, J·F) float32, entry k of joint j at frame f at
    ``[k, j·F + f]``: real quaternion (4), dual part (4), normal quaternion (4),
    scale part S (9, row-major, column-vector), normal scale part Sn (9);
    flags (2, F) float32, 1 where some joint scales at frame f, for points and
    for normals)."""
    m = np.asarray(skel_from_bind, np.float64)
    F, J = m.shape[:2]
    a = m[..., :3, :3]
    t = m[..., :3, 3]
    det = np.linalg.det(a)
    ok = np.abs(det) >= _SINGULAR
    a_safe = np.where(ok[..., None, None], a, np.eye(3))
    u, _sv, vt = np.linalg.svd(a_safe)
    r = u @ vt  # the polar rotation (det ±1)
    r *= np.sign(np.linalg.det(r))[..., None, None]  # a mirror: proper rotation, negative scale (Factor)
    scale = np.swapaxes(r, -1, -2) @ a_safe
    q = matrix_to_quat(r)
    dual = 0.5 * quat_multiply(np.concatenate([np.zeros((F, J, 1)), t], -1), q)
    q = np.where(ok[..., None], q, 0.0)
    dual = np.where(ok[..., None], dual, 0.0)
    scale = np.where(ok[..., None, None], scale, np.eye(3))
    # Normals: N = invT(a) in column form, whose USD row-vector matrix is inv(a): its rows.
    inv = np.linalg.inv(a_safe)
    rot_rows = _orthonormalize_usd(inv)
    rot_n = np.swapaxes(rot_rows, -1, -2)  # column-vector rotation
    qn = np.where(ok[..., None], matrix_to_quat(rot_n), 0.0)
    scale_n = np.linalg.inv(rot_n) @ np.swapaxes(inv, -1, -2)
    scale_n = np.where(ok[..., None, None], scale_n, np.eye(3))
    sel = slice(None) if joints is None else np.asarray(joints, np.int64)
    flags = np.stack([np.abs(s[:, sel] - np.eye(3)).max(axis=(1, 2, 3), initial=0.0) > _SCALE_TOL
                      for s in (scale.astype(np.float32), scale_n.astype(np.float32))]).astype(np.float32)
    table = np.concatenate([q, dual, qn, scale.reshape(F, J, 9), scale_n.reshape(F, J, 9)], axis=-1)
    return (np.ascontiguousarray(table.transpose(2, 1, 0).reshape(DQ_ROWS, J * F).astype(np.float32)),
            np.ascontiguousarray(flags))


def pivot_joints_np(joint_indices: np.ndarray, joint_weights: np.ndarray) -> np.ndarray:
    """(N,) uint32: each point's influence of largest weight, the first in authored order
    (UsdSkel's DQS pivot). joint_indices (N, E), joint_weights (N, E), as authored."""
    k = np.argmax(np.asarray(joint_weights, np.float32), axis=1)
    return np.take_along_axis(np.asarray(joint_indices), k[:, None], axis=1)[:, 0].astype(np.uint32)


def _rotate(q, v):
    """v rotated by the unit quaternion q = (w, x, y, z): v + 2w(u×v) + 2u×(u×v)."""
    u = jit.Array3f(q[1], q[2], q[3])
    c = dr.cross(u, v)
    return v + 2.0 * (q[0] * c + dr.cross(u, c))


def _mat3_times(a, v):
    """The 3×3 a (9 entries row-major) times v."""
    return jit.Array3f(dr.fma(a[0], v[0], dr.fma(a[1], v[1], a[2] * v[2])),
                       dr.fma(a[3], v[0], dr.fma(a[4], v[1], a[5] * v[2])),
                       dr.fma(a[6], v[0], dr.fma(a[7], v[1], a[8] * v[2])))


def dqs(point, frame, num_frames, influences: int, joint_indices, joint_weights, table, p, n=None,
        count=None, pivot=None, bind=None):
    """Inside a kernel: DQS of one (frame, point) lane (see the module docstring).

    Arguments as :func:`lbs`, except: table: the 30 + 2 arrays of
    :func:`dqs_tables_np` (30 rows of J·F, then the two (F,) flags) on the device;
    p: Array3f in *mesh rest* space (geomBindTransform is applied here, not
    folded into the table), n: Array3f mesh rest space or None. pivot: UInt32
    lanes, the point's pivot joint (:func:`pivot_joints_np`). bind: (Matrix4f G,
    Matrix3f invT(G's 3×3)), width 1. Returns (p, n) in skeleton space, n not
    normalised."""
    E = influences
    if isinstance(joint_indices, list):
        js, ws = joint_indices, joint_weights
    else:
        js, ws = influences_of(point, E, joint_indices, joint_weights)
    g4, g3n = bind
    b = None
    if p is not None:
        b = jit.Array3f(
            dr.fma(g4[0][0], p[0], dr.fma(g4[0][1], p[1], dr.fma(g4[0][2], p[2], g4[0][3]))),
            dr.fma(g4[1][0], p[0], dr.fma(g4[1][1], p[1], dr.fma(g4[1][2], p[2], g4[1][3]))),
            dr.fma(g4[2][0], p[0], dr.fma(g4[2][1], p[1], dr.fma(g4[2][2], p[2], g4[2][3]))))
    bn = None
    if n is not None:
        bn = jit.Array3f(dr.fma(g3n[0][0], n[0], dr.fma(g3n[0][1], n[1], g3n[0][2] * n[2])),
                         dr.fma(g3n[1][0], n[0], dr.fma(g3n[1][1], n[1], g3n[1][2] * n[2])),
                         dr.fma(g3n[2][0], n[0], dr.fma(g3n[2][1], n[1], g3n[2][2] * n[2])))
    at_pivot = pivot * num_frames + frame
    scaled_p = dr.gather(Float, table[DQ_ROWS], frame) > 0.5
    scaled_n = dr.gather(Float, table[DQ_ROWS + 1], frame) > 0.5

    def quat(k, at, active=True):
        return jit.Array4f(*[dr.gather(Float, table[k + c], at, active) for c in range(4)])

    piv = quat(DQ_REAL, at_pivot) if p is not None else None
    piv_n = quat(DQ_NORMAL_QUAT, at_pivot) if n is not None else None

    def add(j, w, acc):
        """acc (real, dual, scaled p, normal quat, scaled n) += influence (j, w)."""
        at = j * num_frames + frame
        real, dual, sp, qn, sn = acc
        if p is not None:
            r = quat(DQ_REAL, at)
            sw = dr.select(dr.dot(r, piv) < 0.0, -w, w)  # onto the pivot's hemisphere
            real = dr.fma(r, sw, real)
            dual = dr.fma(quat(DQ_DUAL, at), sw, dual)
            s = [dr.gather(Float, table[DQ_SCALE + c], at, scaled_p) for c in range(9)]
            sp = dr.fma(_mat3_times(s, b), w, sp)
        if n is not None:
            r = quat(DQ_NORMAL_QUAT, at)
            qn = dr.fma(r, dr.select(dr.dot(r, piv_n) < 0.0, -w, w), qn)
            s = [dr.gather(Float, table[DQ_NORMAL_SCALE + c], at, scaled_n) for c in range(9)]
            sn = dr.fma(_mat3_times(s, bn), w, sn)
        return real, dual, sp, qn, sn

    # Absent parts (no points, or no normals) ride through the loop as empty lists.
    z4 = (lambda want: jit.Array4f(0.0) if want else [])
    z3 = (lambda want: jit.Array3f(0.0) if want else [])
    acc = (z4(p is not None), z4(p is not None), z3(p is not None), z4(n is not None), z3(n is not None))
    if count is not None and E > 1:
        def body(e, *acc):
            j, w = js[0], ws[0]
            for k in range(1, E):
                j = dr.select(e == k, js[k], j)
                w = dr.select(e == k, ws[k], w)
            return (e + 1, *add(j, w, acc))

        state = (dr.zeros(UInt32, dr.width(count)), *acc)
        _e, *acc = dr.while_loop(state, lambda e, *a: e < count, body,
                                 labels=("e", "real", "dual", "sp", "qn", "sn"), label="dq_influences")
    else:
        for e in range(E):
            acc = add(js[e], ws[e], acc)
    real, dual, sp, qn, sn = acc
    out_p = out_n = None
    if p is not None:
        s = dr.select(scaled_p, sp, b)
        len2 = dr.squared_norm(real)
        live = len2 >= 1e-20  # GfDualQuat::Normalize: a zero blend is the identity
        inv2 = dr.rcp(dr.select(live, len2, 1.0))
        q = real * dr.sqrt(inv2)
        # trans(d) = 2·vec(dual ⊗ conj(real)) / |real|²
        rw, rv = real[0], jit.Array3f(real[1], real[2], real[3])
        dw, dv = dual[0], jit.Array3f(dual[1], dual[2], dual[3])
        trans = 2.0 * inv2 * (dw * -rv + rw * dv - dr.cross(dv, rv))
        out_p = dr.select(live, _rotate(q, s) + trans, s)
    if n is not None:
        s = dr.select(scaled_n, sn, bn)
        len2 = dr.squared_norm(qn)
        live = len2 >= 1e-20
        out_n = dr.select(live, _rotate(qn * dr.rsqrt(dr.select(live, len2, 1.0)), s), s)
    return out_p, out_n


SKINNING = {"lbs": lbs, "dqs": dqs}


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


def dqs_np(points, normals, joint_indices, joint_weights, skel_from_bind, geom_bind, joints=None):
    """numpy reference DQS for one frame (slow, float64; the kernel's test oracle).

    points: (N, 3) mesh rest space; normals: (N, 3) or None; joint_indices,
    joint_weights: (N, E) as authored; skel_from_bind: (J, 4, 4) column-vector
    (no geomBindTransform); geom_bind: (4, 4). joints: see :func:`dqs_tables_np`.
    Returns (points (N, 3), normals (N, 3) unit or None), skeleton space."""
    table, flags = dqs_tables_np(np.asarray(skel_from_bind, np.float64)[None], joints)
    tab = table.astype(np.float64).T  # (J, 30)
    ji = np.asarray(joint_indices, np.int64)
    w = np.asarray(joint_weights, np.float64)
    piv = pivot_joints_np(ji, w).astype(np.int64)
    g = np.asarray(geom_bind, np.float64)

    def blend(k, pivot_k, vecs, scale_k, flag):
        t = tab[ji]                                  # (N, E, 30)
        sign = np.where(np.einsum("nei,ni->ne", t[..., k:k + 4], tab[piv, pivot_k:pivot_k + 4]) < 0, -1.0, 1.0)
        sw = (sign * w)[..., None]
        s = t[..., scale_k:scale_k + 9].reshape(*ji.shape, 3, 3)
        scaled = np.einsum("ne,neij,nj->ni", w, s, vecs) if flag else vecs
        return sw, t, scaled

    def rot(q, v):
        u = q[:, 1:]
        c = np.cross(u, v)
        return v + 2.0 * (q[:, :1] * c + np.cross(u, c))

    b = np.asarray(points, np.float64) @ g[:3, :3].T + g[:3, 3]
    sw, t, scaled = blend(DQ_REAL, DQ_REAL, b, DQ_SCALE, flags[0, 0] > 0.5)
    real = (sw * t[..., 0:4]).sum(1)
    dual = (sw * t[..., 4:8]).sum(1)
    len2 = (real ** 2).sum(1, keepdims=True)
    trans = 2.0 * quat_multiply(dual, real * [1, -1, -1, -1])[:, 1:] / len2
    out_p = rot(real / np.sqrt(len2), scaled) + trans
    out_n = None
    if normals is not None:
        bn = np.asarray(normals, np.float64) @ np.linalg.inv(g[:3, :3])
        sw, t, scaled = blend(DQ_NORMAL_QUAT, DQ_NORMAL_QUAT, bn, DQ_NORMAL_SCALE, flags[1, 0] > 0.5)
        qn = (sw * t[..., 8:12]).sum(1)
        out_n = rot(qn / np.linalg.norm(qn, axis=1, keepdims=True), scaled)
        out_n /= np.linalg.norm(out_n, axis=1, keepdims=True)
    return out_p, out_n


__all__ = ["SKINNING", "lbs", "lbs_np", "dqs", "dqs_np", "dqs_tables_np", "pivot_joints_np", "skinning_method",
           "influences_of", "nonzero_first_np"]
