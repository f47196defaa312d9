"""Dual-quaternion skinning (``primvars:skel:skinningMethod = "dualQuaternion"``) against
pxr.UsdSkel's own DQS: the kernels, the synthetic rigs, the ICT head, BakeSkinning.

Tolerance as for LBS (tests/test_rig_vs_usdskel.py): points within 1e-5 × the mesh's
bounding-box diagonal, unit normals within 1e-5.
"""

from __future__ import annotations

import warnings

import numpy as np
import pytest
from pxr import Gf, Sdf, Usd, UsdGeom, UsdSkel, Vt

from rig import skinning, transforms
from rig.backend import Float, UInt32, dr, jit
from rig.errors import RigError
from rig.rig import Rig
from synthetic_rigs import full_rig_stage, simple_rig_stage, usdskel_reference, with_random_animation

REL_TOL = 1e-5
TIMES = [0.0, 1.0, 2.5, 4.0, 7.3, 10.0, 10.5, 11.0, 15.0]
RNG = np.random.default_rng(17)


def _with_method(stage, method="dualQuaternion", paths=None):
    """Author ``primvars:skel:skinningMethod`` on every Mesh (or on ``paths``), in memory."""
    for prim in stage.Traverse():
        if prim.IsA(UsdGeom.Mesh) and (paths is None or str(prim.GetPath()) in paths):
            UsdSkel.BindingAPI(prim).CreateSkinningMethodAttr().Set(method)
    return stage


def _diag(points):
    p = points.reshape(-1, 3)
    return float(np.linalg.norm(p.max(axis=0) - p.min(axis=0)))


def _errors(ours, ref):
    """{mesh: (max point error / diagonal, max normal error or None)}."""
    out = {}
    for m in ours:
        p, n = m.numpy()
        rp, rn = ref[m.path]
        out[m.path] = (float(np.abs(p - rp).max()) / _diag(rp),
                       None if rn is None else float(np.abs(n - rn).max()))
    return out


def _check(ours, ref):
    for path, (perr, nerr) in _errors(ours, ref).items():
        assert perr <= REL_TOL, f"{path}: points max error {perr:.3g} × diagonal"
        assert nerr is None or nerr <= 1e-5, f"{path}: normals max error {nerr:.3g}"


# ---------------------------------------------------------------- kernels

def _random_case(J=6, N=300, E=3, scaled=True, mirror=False):
    def quat():
        q = RNG.normal(size=4)
        return q / np.linalg.norm(q)

    local = transforms.compose_trs(RNG.normal(size=(J, 3)), np.array([quat() for _ in range(J)]),
                                   RNG.uniform(0.6, 1.5, (J, 3)) if scaled else np.ones((J, 3)))
    m = local.copy()
    for j in range(1, J):  # a chain: non-uniform scales under rotations shear
        m[j] = m[j - 1] @ local[j]
    if mirror:
        m[2][:3, 0] *= -1.0
    g = transforms.compose_trs(RNG.normal(size=3) * 0.1, quat(), np.array([1.0, 1.1, 0.9]))
    ji = np.stack([RNG.permutation(J)[:E] for _ in range(N)])
    w = RNG.uniform(0.0, 1.0, (N, E))
    w[:, -1] = 0.0
    w /= w.sum(axis=1, keepdims=True)
    w[0] *= 0.6  # weights summing to 0.6 and 1.4: not renormalised
    w[1] *= 1.4
    p = RNG.normal(size=(N, 3)).astype(np.float32)
    n = RNG.normal(size=(N, 3)).astype(np.float32)
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    return m, g, ji, w.astype(np.float32), p, n


def _pxr_dqs(m, g, ji, w, p, n):
    xf = Vt.Matrix4dArray([Gf.Matrix4d(x.T.tolist()) for x in m])
    gb = Gf.Matrix4d(g.T.tolist())
    idx = Vt.IntArray.FromNumpy(ji.reshape(-1).astype(np.int32))
    wts = Vt.FloatArray.FromNumpy(w.reshape(-1))
    pts = Vt.Vec3fArray.FromNumpy(p)
    assert UsdSkel.SkinPoints(UsdSkel.Tokens.dualQuaternion, gb, xf, idx, wts, ji.shape[1], pts)
    nm = Vt.Matrix3dArray([x.ExtractRotationMatrix().GetInverse().GetTranspose() for x in xf])
    nrm = Vt.Vec3fArray.FromNumpy(n)
    assert UsdSkel.SkinNormals(UsdSkel.Tokens.dualQuaternion, gb.ExtractRotationMatrix().GetInverse().GetTranspose(),
                               nm, idx, wts, ji.shape[1], nrm)
    return np.asarray(pts, np.float64), np.asarray(nrm, np.float64)


@pytest.mark.parametrize("scaled,mirror", [(False, False), (True, False), (True, True)],
                         ids=["rigid", "scale-shear", "mirrored-joint"])
def test_numpy_dqs_matches_pxr_skin_points_and_normals(scaled, mirror):
    m, g, ji, w, p, n = _random_case(scaled=scaled, mirror=mirror)
    rp, rn = _pxr_dqs(m, g, ji, w, p, n)
    op, on = skinning.dqs_np(p, n, ji, w, m, g)
    assert np.abs(op - rp).max() <= 1e-5 * _diag(rp)
    assert np.abs(on - rn).max() <= 1e-5


def test_dqs_kernel_matches_numpy_reference_all_and_counted_influences():
    m, g, ji, w, p, n = _random_case()
    rp, rn = skinning.dqs_np(p, n, ji, w, m, g)
    table, flags = skinning.dqs_tables_np(m[None])
    assert flags.tolist() == [[1.0], [1.0]]
    rows = [Float(x) for x in table] + [Float(x) for x in flags]
    idx, wts, count = skinning.nonzero_first_np(ji, w)
    N, E = ji.shape
    point = dr.arange(UInt32, N)
    g4 = transforms.matrix_dr(g)
    g3n = jit.Matrix3f(*[dr.opaque(Float, float(v), 1) for v in np.linalg.inv(g[:3, :3]).T.reshape(-1)])
    pivot = UInt32(skinning.pivot_joints_np(ji, w))
    for used in (None, UInt32(count)):
        op, on = skinning.dqs(point, dr.zeros(UInt32, N), 1, E, UInt32(idx.reshape(-1)), Float(wts.reshape(-1)),
                              rows, jit.Array3f(p.T), jit.Array3f(n.T), count=used, pivot=pivot, bind=(g4, g3n))
        op, on = np.array(op).T, np.array(on).T
        on /= np.linalg.norm(on, axis=1, keepdims=True)
        assert np.abs(op - rp).max() <= 1e-5 * _diag(rp)
        assert np.abs(on - rn).max() <= 1e-5


def test_dqs_rigid_motion_and_identity():
    """One common rigid motion moves every point rigidly, whatever the weights sum to
    (to float32: the reference reads the same float32 tables as the kernel)."""
    m, g, ji, w, p, n = _random_case(scaled=False)
    rigid = transforms.compose_trs([1.0, -2.0, 0.5], np.array([0.6, 0.0, 0.8, 0.0]), [1.0, 1.0, 1.0])
    same = np.broadcast_to(rigid, m.shape)
    op, on = skinning.dqs_np(p, n, ji, w, same, np.eye(4))
    np.testing.assert_allclose(op, p @ rigid[:3, :3].T + rigid[:3, 3], atol=1e-6)
    np.testing.assert_allclose(on, n @ rigid[:3, :3].T, atol=1e-6)
    op, _ = skinning.dqs_np(p, None, ji, w, np.broadcast_to(np.eye(4), m.shape), np.eye(4))
    np.testing.assert_allclose(op, p, atol=1e-6)


# ---------------------------------------------------------------- rigs against pxr

@pytest.mark.parametrize("held", [False, True], ids=["linear", "held"])
def test_full_rig_dqs_matches_usdskel(held):
    """Five influences, joint scales, a non-identity geomBindTransform, rotations past
    90°: within tolerance of pxr's DQS, and visibly not LBS."""
    stage = _with_method(full_rig_stage(held=held))
    rig = Rig.from_usd(stage)
    assert {p.path: p.method for p in rig._plans} == {"/Char/Cap": "dqs", "/Char/Geo/Face": "dqs",
                                                       "/Char/Geo/Prop": "dqs"}
    ours = rig.evaluate(TIMES)
    ref = usdskel_reference(stage, TIMES)
    _check(ours, ref)
    lbs = {m.path: m.numpy()[0] for m in Rig.from_usd(stage, skinning="lbs").evaluate(TIMES)}
    face = ref["/Char/Geo/Face"][0]
    assert np.abs(lbs["/Char/Geo/Face"] - face).max() > 0.05 * _diag(face)  # LBS is far from it


def test_mixed_methods_and_batched_equals_one_at_a_time():
    stage = _with_method(full_rig_stage(), paths={"/Char/Geo/Face"})
    rig = Rig.from_usd(stage)
    assert [p.method for p in rig._plans] == ["lbs", "dqs", "lbs"]
    _check(rig.evaluate(TIMES), usdskel_reference(stage, TIMES))
    batched = [m.numpy() for m in rig.evaluate(TIMES)]
    for f, t in enumerate(TIMES[:4]):
        for (bp, bn), m in zip(batched, rig.evaluate([t])):
            sp, sn = m.numpy()
            np.testing.assert_allclose(bp[f], sp[0], rtol=0, atol=1e-6)
            if bn is not None:
                np.testing.assert_allclose(bn[f], sn[0], rtol=0, atol=1e-6)


def test_dqs_matches_bake_skinning():
    stage = _with_method(full_rig_stage())
    rig = Rig.from_usd(stage)
    layer = Sdf.Layer.CreateAnonymous(".usda")
    layer.TransferContent(stage.GetRootLayer())
    copy = Usd.Stage.Open(layer)
    assert UsdSkel.BakeSkinning(copy.Traverse())
    times = [1.0, 4.0, 7.0, 11.0]
    for m in rig.evaluate(times):
        if m.path == "/Char/Geo/Prop":
            continue  # rigid: BakeSkinning writes a transform (LBS test covers the route)
        p, n = m.numpy()
        mesh = UsdGeom.Mesh(copy.GetPrimAtPath(m.path))
        for f, t in enumerate(times):
            rp = np.asarray(mesh.GetPointsAttr().Get(t), np.float64)
            assert np.abs(p[f] - rp).max() <= REL_TOL * _diag(rp), (m.path, t)
            rn = np.asarray(mesh.GetNormalsAttr().Get(t), np.float64)
            rn /= np.linalg.norm(rn, axis=1, keepdims=True)
            assert np.abs(n[f] - rn).max() <= 1e-5, (m.path, t)


def test_ict_head_dqs_matches_usdskel(ict_asset):
    """The ICT head with DQS authored in memory and a random animation of large angles
    (no joint scale: UsdSkel's unscaled branch)."""
    stage = with_random_animation(ict_asset, times=(0.0, 1.0), seed=11, max_angle=120.0)
    _with_method(stage)
    rig = Rig.from_usd(stage)
    times = [0.0, 0.3, 1.0]
    ours = rig.evaluate(times)
    ref = usdskel_reference(stage, times)
    _check(ours, ref)
    lbs = Rig.from_usd(stage, skinning="lbs").evaluate(times)
    assert max(np.abs(m.numpy()[0] - ref[m.path][0]).max() / _diag(ref[m.path][0]) for m in lbs) > 1e-3


# ---------------------------------------------------------------- reading the method

def test_unknown_method_warns_naming_the_prim_and_skins_lbs():
    stage = _with_method(simple_rig_stage(), "spline")
    with pytest.warns(UserWarning, match=r"</Rig/Mesh>: primvars:skel:skinningMethod = 'spline'.*classicLinear"):
        rig = Rig.from_usd(stage)
    assert rig._plans[0].method == "lbs"
    plain = Rig.from_usd(simple_rig_stage()).evaluate([2.0])[0].numpy()[0]
    np.testing.assert_array_equal(rig.evaluate([2.0])[0].numpy()[0], plain)


def test_unprefixed_skinning_method_attribute_warns():
    stage = simple_rig_stage()
    stage.GetPrimAtPath("/Rig/Mesh").CreateAttribute("skel:skinningMethod", Sdf.ValueTypeNames.Token).Set(
        "dualQuaternion")
    with pytest.warns(UserWarning, match="</Rig/Mesh>: skel:skinningMethod .* not read by UsdSkel"):
        rig = Rig.from_usd(stage)
    assert rig._plans[0].method == "lbs"


def test_dualquaternion_reads_silently_and_forced_method():
    stage = _with_method(simple_rig_stage())
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        rig = Rig.from_usd(stage)
    assert rig._plans[0].method == "dqs" and "dqs" in repr(rig)
    assert Rig.from_usd(stage, skinning="lbs")._plans[0].method == "lbs"


def test_dqs_with_derivatives_is_refused_naming_the_mesh():
    rig = Rig.from_usd(_with_method(simple_rig_stage()))
    pose = rig.sample_pose([1.0])
    dr.enable_grad(pose.rotations)
    with pytest.raises(RigError, match="/Rig/Mesh.*dual-quaternion skinning of a Pose with derivatives"):
        rig.evaluate_pose(pose)


def test_skinning_blend_weights_not_in_this_usd():
    """``primvars:skel:skinningBlendWeights`` (a per-point LBS/DQS mix) is not part of
    usd-core 26.11's UsdSkel; when it is, this test fails and the rig should read it."""
    names = set(UsdSkel.BindingAPI.GetSchemaAttributeNames())
    assert not any("skinningBlendWeights" in n for n in names)
    assert not hasattr(UsdSkel.Tokens, "primvarsSkelSkinningBlendWeights")
