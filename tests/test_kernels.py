"""The kernels' small battery: known values, identity/zero cases, round trips,
batched vs one-at-a-time, physical bounds (weights sum to 1, unit normals)."""

from __future__ import annotations

import numpy as np
import pytest
from pxr import Gf, UsdSkel, Vt

from rig import animation, morph, skeleton, skinning, topology, transforms
from rig.backend import Float, TensorXf, UInt32, dr, jit
from rig.character import Track
from rig.errors import RigError

RNG = np.random.default_rng(11)


def _unit_quats(n):
    q = RNG.normal(size=(n, 4))
    return q / np.linalg.norm(q, axis=1, keepdims=True)


# ------------------------------------------------------------------ transforms

def test_from_usd_matrix_puts_translation_in_last_column():
    m = Gf.Matrix4d().SetTranslate(Gf.Vec3d(1, 2, 3))
    c = transforms.from_usd_matrix(m)
    np.testing.assert_array_equal(c[:3, 3], [1, 2, 3])
    np.testing.assert_array_equal(c[3], [0, 0, 0, 1])
    p = Gf.Vec3d(0.5, -1, 2)
    np.testing.assert_allclose(c @ [*p, 1.0], [*m.Transform(p), 1.0])


def test_usd_matrix_round_trip_and_batches():
    a = RNG.normal(size=(3, 4, 4))
    back = transforms.from_usd_matrix(transforms.to_usd_matrix(a))
    np.testing.assert_allclose(back, a, atol=1e-12)
    np.testing.assert_allclose(transforms.to_usd_matrix(a, gf=False), np.swapaxes(a, -1, -2))
    g = transforms.to_usd_matrix(a[0])
    assert isinstance(g, Gf.Matrix4d)


def test_quaternion_matrix_agrees_with_gf_and_round_trips():
    q = _unit_quats(16)
    r = transforms.quat_to_matrix(q)
    for qi, ri in zip(q, r):
        gf = Gf.Matrix4d().SetRotate(Gf.Quatd(qi[0], Gf.Vec3d(*qi[1:])))
        np.testing.assert_allclose(transforms.from_usd_matrix(gf)[:3, :3], ri, atol=1e-12)
    np.testing.assert_allclose(np.einsum("nij,nkj->nik", r, r), np.broadcast_to(np.eye(3), r.shape), atol=1e-12)
    back = transforms.matrix_to_quat(r)
    np.testing.assert_allclose(np.abs(np.sum(back * q, axis=1)), 1.0, atol=1e-12)  # same up to sign
    np.testing.assert_allclose(transforms.quat_to_matrix([1, 0, 0, 0]), np.eye(3))


def test_quaternion_matrix_is_the_formulas_bit_for_bit():
    """quat_to_matrix (an outer product and two gathers) gives the bits of the written-out
    formulas r00 = 1 - 2(y² + z²), r01 = 2(xy - zw), … (zero signs included), for float32
    and float64 input, unnormalised quaternions, any batch shape."""
    def formulas(q):
        w, x, y, z = (np.asarray(q, np.float64)[..., k] for k in range(4))
        return np.stack([np.stack([1.0 - 2.0 * (y * y + z * z), 2.0 * (x * y - z * w), 2.0 * (z * x + y * w)], -1),
                         np.stack([2.0 * (x * y + z * w), 1.0 - 2.0 * (z * z + x * x), 2.0 * (y * z - x * w)], -1),
                         np.stack([2.0 * (z * x - y * w), 2.0 * (y * z + x * w), 1.0 - 2.0 * (y * y + x * x)], -1)],
                        -2)
    cases = [RNG.normal(size=(240, 6, 4)).astype(np.float32), 3.0 * RNG.normal(size=(7, 4)), RNG.normal(size=4),
             np.array([[1.0, 0, 0, 0], [0, -0.0, 1, 0], [0.5, -0.5, 0.5, -0.5], [0, 0, 0, 0]])]
    for q in cases:
        ours, ref = transforms.quat_to_matrix(q), formulas(q)
        assert ours.shape == ref.shape == np.shape(q)[:-1] + (3, 3)
        np.testing.assert_array_equal(ours, ref)
        np.testing.assert_array_equal(np.signbit(ours), np.signbit(ref))


def test_compose_trs_matches_usdskel_and_drjit():
    t = RNG.normal(size=(5, 3)).astype(np.float32)
    q = _unit_quats(5).astype(np.float32)
    s = RNG.uniform(0.5, 2.0, (5, 3)).astype(np.float32)
    ours = transforms.compose_trs(t, q, s)
    usd = UsdSkel.MakeTransforms(Vt.Vec3fArray.FromNumpy(t),
                                 Vt.QuatfArray([Gf.Quatf(*map(float, x)) for x in q]),
                                 Vt.Vec3hArray([Gf.Vec3h(*map(float, x)) for x in s]))
    # UsdSkel stores scales as half: compare with half-rounded scales.
    ours_h = transforms.compose_trs(t, q, s.astype(np.float16))
    np.testing.assert_allclose(transforms.from_usd_matrix(usd), ours_h, atol=1e-6)
    m = transforms.compose_trs_dr(jit.Array3f(t.T), jit.Array4f(q.T), jit.Array3f(s.T))
    np.testing.assert_allclose(np.array(m).transpose(2, 0, 1), ours, atol=1e-5)  # (4, 4, W) -> (W, 4, 4)


# -------------------------------------------------------------------- topology

def test_topology_from_paths_and_validation():
    topo = topology.Topology.from_paths(["a", "a/b", "a/b/c", "d", "a/e"])
    np.testing.assert_array_equal(topo.parents, [-1, 0, 1, -1, 0])
    np.testing.assert_array_equal(topo.depth, [0, 1, 2, 0, 1])
    assert [lv.tolist() for lv in topo.levels] == [[0, 3], [1, 4], [2]]
    assert topology.validate([-1, 0, 0, 2]) == (True, "")
    ok, why = topology.validate([1, 2, 0])
    assert not ok and "cycle" in why
    ok, why = topology.validate([-1, 2, 0])
    assert not ok and "joint 1 comes before its parent 2" in why
    ok, why = topology.validate([-1, 7])
    assert not ok and "outside" in why
    with pytest.raises(ValueError, match="listed twice"):
        topology.Topology.from_paths(["a", "a"])


# -------------------------------------------------------------------- skeleton

def _pose_arrays(F, J):
    t = RNG.normal(size=(F, J, 3)).astype(np.float32)
    q = _unit_quats(F * J).reshape(F, J, 4).astype(np.float32)
    s = RNG.uniform(0.7, 1.3, (F, J, 3)).astype(np.float32)
    return t, q, s


def test_skinning_rows_match_numpy_fk_batched_and_single():
    parents = np.array([-1, 0, 1, 1, 0, 4])
    F, J = 5, len(parents)
    t, q, s = _pose_arrays(F, J)
    bind = transforms.compose_trs(*[a[0] for a in _pose_arrays(1, J)])
    gbt = transforms.compose_trs([0.1, 0.2, 0.3], [0.9, 0.1, 0.3, 0.2], [1, 1.1, 0.9])
    chains = skeleton.ChainTable.from_parents(parents)
    table = Float(skeleton.bind_table(bind, gbt).astype(np.float32).reshape(-1))

    def rows_for(tt, qq, ss):
        r = skeleton.skinning_rows(Float(tt.reshape(-1)), Float(qq.reshape(-1)), Float(ss.reshape(-1)),
                                   tt.shape[0], chains, chains.to_device(), table)
        return skeleton.matrices_from_rows(r, tt.shape[0], J)

    rows = rows_for(t, q, s)
    expect = skeleton.forward_kinematics_np(parents, transforms.compose_trs(t, q, s)) @ np.linalg.inv(bind) @ gbt
    np.testing.assert_allclose(rows, expect, atol=1e-4)
    host = skeleton.skinning_rows_np(t, q, s, parents, skeleton.bind_table(bind, gbt))
    np.testing.assert_allclose(skeleton.matrices_from_rows(host, F, J), expect, atol=1e-5)
    one = rows_for(t[2:3], q[2:3], s[2:3])
    np.testing.assert_allclose(one[0], rows[2], atol=1e-6)
    # The lane-parallel FK equals the one-loop-over-joints reference.
    lists = skeleton.forward_kinematics_lists(parents, skeleton.joint_local_transforms(
        Float(t.reshape(-1)), Float(q.reshape(-1)), Float(s.reshape(-1)), F, J))
    np.testing.assert_allclose(np.array(lists[3]).transpose(2, 0, 1),
                               skeleton.forward_kinematics_np(parents, transforms.compose_trs(t, q, s))[:, 3],
                               atol=1e-4)


def test_bind_pose_gives_geom_bind_transform():
    """Posed exactly at the bind pose, every skinning transform is the geomBindTransform."""
    parents = np.array([-1, 0, 1])
    t, q, s = _pose_arrays(1, 3)
    local = transforms.compose_trs(t, q, s)[0]
    bind = skeleton.forward_kinematics_np(parents, local)
    gbt = transforms.compose_trs([1, 2, 3], [1, 0, 0, 0], [2, 2, 2])
    chains = skeleton.ChainTable.from_parents(parents)
    r = skeleton.skinning_rows(Float(t.reshape(-1)), Float(q.reshape(-1)), Float(s.reshape(-1)), 1, chains,
                               chains.to_device(), Float(skeleton.bind_table(bind, gbt).astype(np.float32).reshape(-1)))
    np.testing.assert_allclose(skeleton.matrices_from_rows(r, 1, 3)[0], np.broadcast_to(gbt, (3, 4, 4)), atol=1e-5)


# ----------------------------------------------------------------------- morph

def test_sub_shape_weights_match_usdskel(full_stage, full_rig):
    """Our in-between rule equals BlendShapeQuery.ComputeSubShapeWeights for
    weights below 0, between knots, on knots and above 1."""
    from pxr import UsdSkel as S
    prim = full_stage.GetPrimAtPath("/Char/Geo/Face")
    bq = S.BlendShapeQuery(S.BindingAPI(prim))
    plan = next(p for p in full_rig._plans if p.path == "/Char/Geo/Face")
    shapes = plan.mesh.blend_shapes  # same order as skel:blendShapeTargets
    grid = np.array([-2.0, -1.0, -0.7, -0.5, -0.2, 0.0, 1e-7, 0.2, 0.4, 0.5, 0.75, 0.9, 1.0, 1.2, 1.5, 2.0, 3.0],
                    np.float32)
    F, B = len(grid), len(shapes)
    W = np.stack([np.roll(grid, b) for b in range(B)], axis=1)  # (F, B) mesh order
    ours_np = morph.sub_shape_weights_np(W, plan.layout)
    # drjit version, through the rig's channel mapping (rig channel c <- mesh shape b).
    S_rig = len(full_rig.blend_shape_names)
    Wr = np.zeros((F, S_rig), np.float32)
    for b, bs in enumerate(shapes):
        Wr[:, full_rig.blend_shape_names.index(bs.channel)] = W[:, b]
    for F_try in (F, 1):
        Bk, Fb = morph.frame_blocking(F_try)
        out = morph.sub_shape_weights(Float(Wr[:F_try].reshape(-1)), F_try, S_rig, plan.tables, Bk, Fb)
        ours_dr = np.array(out).reshape(plan.K, Bk * Fb).T[:F_try]  # [k, f], frames padded
        np.testing.assert_allclose(ours_dr, ours_np[:F_try], atol=1e-6)
    for f in range(F):
        sw, bi, si = bq.ComputeSubShapeWeights(Vt.FloatArray.FromNumpy(W[f]))
        dense = np.zeros(plan.K, np.float32)
        # Map pxr's sub-shape index to ours via (blend shape, in-between weight).
        for w, b, k in zip(sw, bi, si):
            ib = bq.GetInbetween(k)
            wt = ib.GetWeight() if ib and ib.IsDefined() else 1.0
            ours_k = next(sub for bb, ks in plan.layout.knots if bb == b for x, sub in ks if abs(x - wt) < 1e-6) \
                if shapes[b].inbetweens else int(np.nonzero(plan.layout.sub_channel == b)[0][0])
            dense[ours_k] = w
        np.testing.assert_allclose(ours_np[f], dense, atol=1e-6, err_msg=f"weights {W[f]}")


def test_morph_zero_weights_is_rest_and_linear_in_weight():
    from rig.character import BlendShape
    N = 6
    shapes = (BlendShape("/a", "a", np.array([1, 4], np.int32), np.array([[1, 0, 0], [0, 2, 0]], np.float32),
                         None),
              BlendShape("/b", "b", None, RNG.normal(size=(N, 3)).astype(np.float32), None))
    lay = morph.build_layout(shapes, N)
    rest = RNG.normal(size=(N, 3)).astype(np.float32)
    zero = morph.apply_morph_np(rest, lay, np.zeros((1, 2), np.float32))
    np.testing.assert_array_equal(zero[0], rest)
    one = morph.apply_morph_np(rest, lay, np.array([[1.0, 0.0], [2.0, 0.0]], np.float32))
    np.testing.assert_allclose(one[0, 1] - rest[1], [1, 0, 0], atol=1e-6)
    np.testing.assert_allclose(one[1] - rest, 2 * (one[0] - rest), atol=1e-6)
    assert lay.nnz == 2 + N and np.all(np.diff(lay.row_ptr.astype(int)) >= 1)


def test_frame_blocking_covers_all_frames():
    for F in (1, 2, 3, 7, 16, 17, 240, 1000):
        B, Fb = morph.frame_blocking(F)
        assert B * Fb >= F and B * (Fb - 1) < F and B <= 16


# -------------------------------------------------------------------- skinning

def _rows(mats):
    """(J, 4, 4) for one frame -> the 12 joint-major arrays skinning.lbs reads."""
    return [Float(np.ascontiguousarray(mats[:, r, c], np.float32)) for r in range(3) for c in range(4)]


def test_lbs_identity_and_weights_sum_to_one():
    N, E, J = 7, 3, 4
    pts = RNG.normal(size=(N, 3))
    idx = RNG.integers(0, J, (N, E))
    w = RNG.uniform(size=(N, E))
    w /= w.sum(axis=1, keepdims=True)
    np.testing.assert_allclose(w.sum(axis=1), 1.0)
    eye = np.broadcast_to(np.eye(4), (J, 4, 4))
    np.testing.assert_allclose(skinning.lbs_np(pts, idx, w, eye), pts, atol=1e-12)
    # A common rigid motion is reproduced exactly when weights sum to 1 ...
    m = transforms.compose_trs([1, -2, 0.5], _unit_quats(1)[0], [1, 1, 1])
    moved = skinning.lbs_np(pts, idx, w, np.broadcast_to(m, (J, 4, 4)))
    np.testing.assert_allclose(moved, pts @ m[:3, :3].T + m[:3, 3], atol=1e-12)
    # ... and the drjit kernel agrees with the numpy reference.
    mats = transforms.compose_trs(*[a[0] for a in _pose_arrays(1, J)])
    point = dr.arange(UInt32, N)
    p, _ = skinning.lbs(point, dr.zeros(UInt32, N), 1, E, UInt32(idx.astype(np.uint32).reshape(-1)),
                        Float(w.astype(np.float32).reshape(-1)), _rows(mats),
                        jit.Array3f(pts.astype(np.float32).T), None)
    np.testing.assert_allclose(np.array(p).T, skinning.lbs_np(pts, idx, w, mats), atol=1e-5)


def test_skinning_table_names_known_methods():
    assert skinning.skinning_method("lbs") is skinning.lbs
    with pytest.raises(RigError, match="known: dqs, lbs"):
        skinning.skinning_method("LBS ")


# ------------------------------------------------------------------- animation

def test_track_sampling_clamps_interpolates_and_holds():
    tr = Track(times=np.array([0.0, 10.0]), values=np.array([[[0, 0, 0]], [[10, 20, 30]]], np.float32))
    out = animation.sample_track(tr, [-5, 0, 2.5, 10, 99])
    np.testing.assert_allclose(out[:, 0], [[0, 0, 0], [0, 0, 0], [2.5, 5, 7.5], [10, 20, 30], [10, 20, 30]])
    held = animation.sample_track(tr, [2.5, 9.99, 10.0], held=True)
    np.testing.assert_allclose(held[:, 0], [[0, 0, 0], [0, 0, 0], [10, 20, 30]])
    const = Track(times=np.zeros(0), values=np.array([[[1, 2, 3]]], np.float32))
    np.testing.assert_allclose(animation.sample_track(const, [1, 2])[:, 0], [[1, 2, 3], [1, 2, 3]])


def test_slerp_matches_gf_and_endpoints():
    q0, q1 = _unit_quats(2)
    q1 = -q1 if np.dot(q0, q1) > 0 else q1  # exercise the short-way flip
    for a in (0.0, 0.3, 1.0):
        g = Gf.Slerp(a, Gf.Quatd(q0[0], Gf.Vec3d(*q0[1:])), Gf.Quatd(q1[0], Gf.Vec3d(*q1[1:])))
        ours = animation.slerp(np.array(a), q0, q1)
        np.testing.assert_allclose(ours, [g.GetReal(), *g.GetImaginary()], atol=1e-12)


def test_tensor_pose_round_trip(full_rig):
    pose = full_rig.sample_pose([1.0, 2.0])
    assert isinstance(pose.translations, TensorXf)
    assert pose.translations.shape == (2, full_rig.num_joints, 3)
    again = type(pose)(**pose.numpy())
    for k, v in pose.numpy().items():
        np.testing.assert_array_equal(again.numpy()[k], v)


def test_lbs_normals_by_cofactors_equal_inverse_transpose():
    """Normals: Σ w invT(M) n, with invT formed in-kernel from the rows (cofactors)."""
    N, E, J = 9, 2, 3
    idx = RNG.integers(0, J, (N, E))
    w = RNG.uniform(size=(N, E))
    n = RNG.normal(size=(N, 3))
    t, q, s = _pose_arrays(1, J)
    mats = transforms.compose_trs(t[0], q[0], s[0])
    expect = np.einsum("neij,nj,ne->ni", np.swapaxes(np.linalg.inv(mats[:, :3, :3]), -1, -2)[idx], n, w)
    point = dr.arange(UInt32, N)
    _, got = skinning.lbs(point, dr.zeros(UInt32, N), 1, E, UInt32(idx.astype(np.uint32).reshape(-1)),
                          Float(w.astype(np.float32).reshape(-1)), _rows(mats), None,
                          jit.Array3f(n.astype(np.float32).T))
    np.testing.assert_allclose(np.array(got).T, expect, atol=1e-5)


@pytest.mark.parametrize("sort", [False, True], ids=["csr", "jagged"])
def test_accumulate_blocked_equals_numpy_morph(sort):
    """The in-kernel sparse morph (both storage orders, 1 and 4 frames per lane)
    equals the numpy reference, positions and normal offsets."""
    from rig.character import BlendShape
    N, K, F = 23, 3, 7
    shapes = tuple(BlendShape(f"/s{k}", f"s{k}", np.sort(RNG.choice(N, 5 + 4 * k, replace=False)).astype(np.int32),
                              RNG.normal(size=(5 + 4 * k, 3)).astype(np.float32),
                              RNG.normal(size=(5 + 4 * k, 3)).astype(np.float32)) for k in range(K))
    lay = morph.build_layout(shapes, N)
    rest = RNG.normal(size=(N, 3)).astype(np.float32)
    W = RNG.uniform(-1, 2, (F, K)).astype(np.float32)
    expect_p = morph.apply_morph_np(rest, lay, W)
    expect_n = morph.apply_morph_np(rest, lay, W, normals=True)
    table = morph.JaggedLayout.build(lay, True, sort=sort)
    dev = table.to_device()
    tables = morph.SubShapeTables.build(lay, np.arange(K))
    for B in (1, 4):
        Fb = -(-F // B)
        subw = Float(morph.sub_shape_weights_blocked_np(W, tables, B, Fb))
        lane = dr.arange(UInt32, N * Fb)
        pos = lane // Fb
        fb = lane - pos * Fb
        point = dr.gather(UInt32, UInt32(table.order), pos)
        p0 = dr.gather(jit.Array3f, Float(rest.reshape(-1)), point)
        P, Q = morph.accumulate_blocked(pos, fb, Fb, B, dev, subw, [p0] * B, [p0] * B)
        pts = np.array(point)
        for i in range(B):
            f = i * Fb + np.array(fb)
            ok = f < F
            np.testing.assert_allclose(np.array(P[i]).T[ok], expect_p[f[ok], pts[ok]], atol=1e-5)
            np.testing.assert_allclose(np.array(Q[i]).T[ok], expect_n[f[ok], pts[ok]], atol=1e-5)


def test_inactive_sub_shapes_dropped_bit_for_bit():
    """Restricting the CSR table to the sub-shapes with a weight in the batch
    (|w| >= 1e-6 in some frame, UsdSkelApplyBlendShape's early out) sums the same
    terms in the same order: the morph is bit-for-bit that of the full table."""
    from rig.character import BlendShape
    N, K, F = 31, 5, 6
    shapes = tuple(BlendShape(f"/s{k}", f"s{k}", np.sort(RNG.choice(N, 6 + 3 * k, replace=False)).astype(np.int32),
                              RNG.normal(size=(6 + 3 * k, 3)).astype(np.float32),
                              RNG.normal(size=(6 + 3 * k, 3)).astype(np.float32)) for k in range(K))
    lay = morph.build_layout(shapes, N)
    tables = morph.SubShapeTables.build(lay, np.arange(K))
    W = RNG.uniform(-1, 2, (F, K)).astype(np.float32)
    W[:, 1] = 0.0
    W[:, 3] = 4e-7          # below UsdSkel's epsilon in every frame: skipped
    W[2, 4] = -5e-7         # one frame below it: that frame's term is dropped
    rest = Float(RNG.normal(size=N * 3).astype(np.float32))
    for B in (1, 4):
        Fb = -(-F // B)
        w = morph.sub_shape_weights_blocked_np(W, tables, B, Fb)
        active = morph.drop_inactive(w, K)
        np.testing.assert_array_equal(active, [True, False, True, False, True])
        table = w.reshape(K, -1)  # [k, frame]
        assert np.all(table[3] == 0) and table[4, 2] == 0 and np.all(table[4, [0, 1, 3, 4, 5]] != 0)
        sub = morph.restrict_layout(lay, active)
        assert sub.nnz == int(np.isin(lay.sub, np.nonzero(active)[0]).sum())
        lane = dr.arange(UInt32, N * Fb)
        pos = lane // Fb
        fb = lane - pos * Fb
        p0 = dr.gather(jit.Array3f, rest, pos)
        out = []
        for layout in (lay, sub):
            dev = morph.JaggedLayout.build(layout, True, sort=False).to_device()
            P, Q = morph.accumulate_blocked(pos, fb, Fb, B, dev, Float(w), [p0] * B, [p0] * B)
            out.append([np.array(x) for x in P + Q])
        for full, restricted in zip(*out):
            np.testing.assert_array_equal(restricted, full)


def test_lbs_zero_weight_influences_skipped_bit_for_bit():
    """Influences reordered non-zero first and summed ``count`` at a time (a
    loop) give exactly the sum over all E influences in the authored order."""
    N, E, J = 40, 3, 5
    idx = RNG.integers(0, J, (N, E))
    w = RNG.uniform(size=(N, E)).astype(np.float32)
    w[RNG.uniform(size=(N, E)) < 0.4] = 0.0
    w[0] = 0.0  # no influence at all
    pts = RNG.normal(size=(N, 3)).astype(np.float32)
    nrm = RNG.normal(size=(N, 3)).astype(np.float32)
    t, q, s = _pose_arrays(1, J)
    rows = _rows(transforms.compose_trs(t[0], q[0], s[0]))
    ridx, rw, count = skinning.nonzero_first_np(idx, w)
    assert np.all(rw[np.arange(E)[None] >= count[:, None]] == 0)
    assert np.all(rw[np.arange(E)[None] < count[:, None]] != 0)
    point = dr.arange(UInt32, N)
    frame = dr.zeros(UInt32, N)
    p, n = jit.Array3f(pts.T), jit.Array3f(nrm.T)
    ref = skinning.lbs(point, frame, 1, E, UInt32(idx.astype(np.uint32).reshape(-1)),
                       Float(w.reshape(-1)), rows, p, n)
    got = skinning.lbs(point, frame, 1, E, UInt32(ridx.reshape(-1)), Float(rw.reshape(-1)), rows, p, n,
                       count=UInt32(count))
    for a, b in zip(got, ref):
        np.testing.assert_array_equal(np.array(a), np.array(b))
