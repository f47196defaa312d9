"""The rig against its oracle, pxr.UsdSkel: points and normals, batched and not.

Tolerance: max abs error <= 1e-5 × the mesh's bounding-box diagonal (float32
evaluation against UsdSkel's float/double mix; observed ~1e-7 relative).
"""

from __future__ import annotations

import numpy as np
import pytest
from pxr import Sdf, Usd, UsdGeom, UsdSkel

from rig.rig import Rig
from synthetic_rigs import ANIM_TIMES, full_rig_stage, usdskel_reference, with_random_animation

REL_TOL = 1e-5
# Before, on, between (fractional) and after the samples at 1, 4, 10, 11.
TIMES = [0.0, 1.0, 2.5, 4.0, 7.3, 10.0, 10.5, 11.0, 15.0]


def _tol(points: np.ndarray) -> float:
    p = points.reshape(-1, 3)
    return REL_TOL * float(np.linalg.norm(p.max(axis=0) - p.min(axis=0)))


def _check(ours, ref):
    assert set(ref) == {m.path for m in ours}
    for m in ours:
        p, n = m.numpy()
        rp, rn = ref[m.path]
        assert p.shape == rp.shape
        tol = _tol(rp)
        err = np.abs(p - rp).max()
        assert err <= tol, f"{m.path}: points max error {err:.3g} > {tol:.3g}"
        if rn is None:
            assert n is None
        else:
            nerr = np.abs(n - rn).max()
            assert nerr <= 1e-5, f"{m.path}: normals max error {nerr:.3g}"


@pytest.mark.parametrize("held", [False, True], ids=["linear", "held"])
def test_matches_usdskel_queries(held):
    stage = full_rig_stage(held=held)
    rig = Rig.from_usd(stage)
    _check(rig.evaluate(TIMES), usdskel_reference(stage, TIMES))


def test_matches_bake_skinning(full_stage, full_rig):
    """UsdSkel.BakeSkinning on a copy: deforming meshes get points/normals in
    mesh space; the rigid prop gets a baked transform instead (compared in world)."""
    layer = Sdf.Layer.CreateAnonymous(".usda")
    layer.TransferContent(full_stage.GetRootLayer())
    copy = Usd.Stage.Open(layer)
    assert UsdSkel.BakeSkinning(copy.Traverse())
    times = [1.0, 4.0, 7.0, 11.0]
    mesh_space = {m.path: m.numpy() for m in full_rig.evaluate(times, space="mesh")}
    world_space = {m.path: m.numpy() for m in full_rig.evaluate(times, space="world")}
    for path, (p, n) in mesh_space.items():
        mesh = UsdGeom.Mesh(copy.GetPrimAtPath(path))
        rigid = not mesh.GetPointsAttr().GetTimeSamples()
        for f, t in enumerate(times):
            if rigid:
                m = UsdGeom.Xformable(mesh.GetPrim()).ComputeLocalToWorldTransform(t)
                rp = np.array([m.Transform(q) for q in mesh.GetPointsAttr().Get(t)])
                ours = world_space[path][0][f]
            else:
                rp = np.asarray(mesh.GetPointsAttr().Get(t))
                ours = p[f]
            err = np.abs(ours - rp).max()
            assert err <= _tol(rp), f"{path} t={t}: {err:.3g}"
            if n is not None and not rigid:
                rn = np.asarray(mesh.GetNormalsAttr().Get(t), np.float64)
                rn /= np.linalg.norm(rn, axis=1, keepdims=True)
                assert np.abs(n[f] - rn).max() <= 1e-5, path


def test_world_space_is_world_from_mesh_of_mesh_space(full_rig):
    mesh = full_rig.evaluate([2.5, 9.0], space="mesh")
    world = full_rig.evaluate([2.5, 9.0], space="world")
    for topo, a, b in zip(full_rig.meshes, mesh, world):
        m = topo.world_from_mesh
        pa, na = a.numpy()
        pb, nb = b.numpy()
        expect = pa @ m[:3, :3].T + m[:3, 3]
        assert np.abs(expect - pb).max() <= _tol(pb)
        if na is not None:
            en = na @ np.linalg.inv(m[:3, :3])
            en /= np.linalg.norm(en, axis=-1, keepdims=True)
            assert np.abs(en - nb).max() <= 1e-5
            assert np.allclose(np.linalg.norm(nb, axis=-1), 1.0, atol=1e-5)


def test_batched_equals_one_at_a_time(full_rig):
    times = np.array([0.5, 1.0, 3.25, 10.75])
    batched = [m.numpy() for m in full_rig.evaluate(times)]
    for f, t in enumerate(times):
        single = [m.numpy() for m in full_rig.evaluate([t])]
        for (bp, bn), (sp, sn) in zip(batched, single):
            np.testing.assert_allclose(bp[f], sp[0], rtol=0, atol=1e-6)
            if bn is not None:
                np.testing.assert_allclose(bn[f], sn[0], rtol=0, atol=1e-6)


def test_sample_pose_matches_usd_attribute_interpolation(full_stage, full_rig):
    """Pose values at fractional times equal attr.Get(t) (lerp, GfSlerp, half3)."""
    anim = UsdSkel.Animation(full_stage.GetPrimAtPath("/Char/Skel/Anim"))
    times = np.concatenate([[0.0, 2.5, 4.0, 5.123, 10.5, 30.0], np.linspace(1.0, 11.0, 41)])
    pose = full_rig.sample_pose(times).numpy()
    order = [full_rig.joint_names.index(j) for j in anim.GetJointsAttr().Get()]
    for f, t in enumerate(times):
        tr = np.asarray(anim.GetTranslationsAttr().Get(t))
        ro = np.array([[q.GetReal(), *q.GetImaginary()] for q in anim.GetRotationsAttr().Get(t)])
        sc = np.asarray(anim.GetScalesAttr().Get(t), np.float32)
        np.testing.assert_allclose(pose["translations"][f, order], tr, atol=1e-6)
        np.testing.assert_allclose(pose["rotations"][f, order], ro, atol=1e-6)
        np.testing.assert_array_equal(pose["scales"][f, order], sc)
        w = np.asarray(anim.GetBlendShapeWeightsAttr().Get(t))
        chans = [full_rig.blend_shape_names.index(c) for c in anim.GetBlendShapesAttr().Get()]
        np.testing.assert_allclose(pose["blend_shape_weights"][f, chans], w, atol=1e-6)
    assert full_rig.time_range == (ANIM_TIMES[0], ANIM_TIMES[-1])


def test_sample_pose_on_the_samples_is_the_samples(full_stage, full_rig):
    """Times that all fall on samples take sample_track's shortcut (no blend); they must give
    what the blend gives them in a batch that does blend (one off-sample time added) and
    exactly what USD stores (attr.Get at a sample time is the sample)."""
    from rig.animation import _bracket

    anim = UsdSkel.Animation(full_stage.GetPrimAtPath("/Char/Skel/Anim"))
    # every sample but the last (there the bracket is the last span at alpha 1), and before the first
    on = np.array(ANIM_TIMES[:-1] + [ANIM_TIMES[0] - 1.0])
    assert not _bracket(np.array(ANIM_TIMES), on, False)[2].any()  # the shortcut's premise
    alone = full_rig.sample_pose(on).numpy()
    mixed = full_rig.sample_pose(np.append(on, 2.5)).numpy()
    for name, values in alone.items():
        assert values.tobytes() == mixed[name][:-1].tobytes(), name
    order = [full_rig.joint_names.index(j) for j in anim.GetJointsAttr().Get()]
    for f, t in enumerate(ANIM_TIMES[:-1]):
        ro = np.array([[q.GetReal(), *q.GetImaginary()] for q in anim.GetRotationsAttr().Get(t)], np.float32)
        np.testing.assert_array_equal(alone["rotations"][f, order], ro)
        np.testing.assert_array_equal(alone["translations"][f, order],
                                      np.asarray(anim.GetTranslationsAttr().Get(t), np.float32))


def test_ict_asset_matches_usdskel(ict_asset):
    """The ICT head (26,719 points, 57 shapes) with a random animation over it."""
    stage = with_random_animation(ict_asset, times=(0.0, 1.0), seed=3)
    rig = Rig.from_usd(stage)
    times = [0.0, 0.3, 1.0]
    _check(rig.evaluate(times), usdskel_reference(stage, times))


def test_drjit_pose_path_equals_numpy_path(full_rig):
    """A Pose with AD enabled takes the all-drjit route (FK and in-between
    weights as kernels); it must give the same geometry as the numpy route."""
    from rig.backend import dr
    from rig.rig import Pose

    times = [0.0, 2.5, 10.5]
    plain = [m.numpy() for m in full_rig.evaluate(times)]
    pose = full_rig.sample_pose(times)
    for t in (pose.translations, pose.rotations, pose.scales, pose.blend_shape_weights):
        dr.enable_grad(t)
    assert isinstance(pose, Pose)
    traced = [m.numpy() for m in full_rig.evaluate_pose(pose)]
    for (pp, pn), (tp, tn) in zip(plain, traced):
        np.testing.assert_allclose(tp, pp, atol=2e-5 * max(1.0, float(np.abs(pp).max())))
        if pn is not None:
            np.testing.assert_allclose(tn, pn, atol=1e-5)


def test_blend_shapes_without_joint_influences_match_bake_skinning():
    """A mesh with blend shapes but no influences is morphed, not skinned (UsdSkel)."""
    from synthetic_rigs import simple_rig_stage

    stage = simple_rig_stage()
    prim = stage.GetPrimAtPath("/Rig/Mesh")
    prim.RemoveProperty("primvars:skel:jointIndices")
    prim.RemoveProperty("primvars:skel:jointWeights")
    UsdGeom.Xformable(prim).AddTranslateOp().Set((1.0, 2.0, 3.0))
    rig = Rig.from_usd(stage)
    layer = Sdf.Layer.CreateAnonymous(".usda")
    layer.TransferContent(stage.GetRootLayer())
    copy = Usd.Stage.Open(layer)
    assert UsdSkel.BakeSkinning(copy.Traverse())
    times = [1.0, 4.0, 10.0]
    ours = rig.evaluate(times)[0].numpy()[0]
    baked = UsdGeom.Mesh(copy.GetPrimAtPath("/Rig/Mesh")).GetPointsAttr()
    rest = np.asarray(UsdGeom.Mesh(prim).GetPointsAttr().Get())
    for f, t in enumerate(times):
        np.testing.assert_allclose(ours[f], np.asarray(baked.Get(t)), atol=1e-6)
    assert np.abs(ours[-1] - rest).max() > 1e-3  # the shape did move something


def _traced_with_full_table(rig, pose):
    """evaluate_pose traced afresh (no frozen replay) with every sub-shape's
    offsets walked (no active-set restriction): the reference for the fast path."""
    import rig.rig as rig_mod

    plans = rig._plans
    saved = rig_mod.FREEZE, [p.table_for for p in plans]
    rig_mod.FREEZE = False
    for p in plans:
        p.table_for = lambda active, p=p: p.csr
    try:
        return [m.numpy() for m in rig.evaluate_pose(pose)]
    finally:
        rig_mod.FREEZE = saved[0]
        for p, fn in zip(plans, saved[1]):
            p.table_for = fn


def test_active_set_and_frozen_replay_equal_full_trace_bit_for_bit(full_rig):
    """Skipping the sub-shapes whose weight is 0 in every frame of the batch, and
    replaying the frozen kernel, change no bit of the result."""
    # t = 1.0: "blink" has weight 0 (an active subset); rest pose: none active.
    poses = [full_rig.sample_pose(t) for t in ([1.0], [1.0, 2.5], [0.0, 4.0, 10.5, 11.0], [7.3])]
    poses.append(full_rig.rest_pose(3))
    for pose in poses * 2:  # the second round replays
        fast = [m.numpy() for m in full_rig.evaluate_pose(pose)]
        for (fp, fn), (rp, rn) in zip(fast, _traced_with_full_table(full_rig, pose)):
            np.testing.assert_array_equal(fp, rp)
            if rn is not None:
                np.testing.assert_array_equal(fn, rn)


def test_frozen_calls_replay_without_recompiling_or_aliasing(full_rig):
    """Repeated calls with the same frame count (and the same active sub-shapes:
    with in-betweens that set changes with the weight, and a new set records
    once) replay: no new recording, no kernel compiled; and they return fresh
    arrays (an earlier result is not overwritten)."""
    from rig.backend import dr

    # (Changing a JIT flag re-records a frozen function: set it before warming up.)
    dr.set_flag(dr.JitFlag.KernelHistory, True)
    try:
        dr.eval()  # earlier tests' pending work is launched now, not inside the first call
        first = full_rig.evaluate([2.5])
        kept = [m.numpy() for m in first]
        for t in (7.3, 3.0, 9.0, 2.5):  # every measured time has been seen after the first call
            full_rig.evaluate([t])
        counts = [f.n_recordings for f in full_rig._frozen.values()]
        dr.kernel_history()
        again = [full_rig.evaluate([t]) for t in (3.0, 9.0, 2.5)]
        history = [k for k in dr.kernel_history() if k["type"] == dr.KernelType.JIT]
    finally:
        dr.set_flag(dr.JitFlag.KernelHistory, False)
    compiled = [f"{k['hash']} size {k['size']} ops {k['operation_count']}:\n"
                + (k["ir"].getvalue()[:1500] if "ir" in k else "") for k in history if not k["cache_hit"]]
    assert history and not compiled, "kernels compiled while replaying:\n" + "\n".join(compiled)
    assert [f.n_recordings for f in full_rig._frozen.values()] == counts
    for (kp, kn), m, m2 in zip(kept, first, again[-1]):
        np.testing.assert_array_equal(m.numpy()[0], kp)
        np.testing.assert_array_equal(m2.numpy()[0], kp)


def test_ict_sparse_weights_match_usdskel(ict_asset):
    """The ICT head with most channels at 0 (the active-set path), one frame and
    a batch, against UsdSkel."""
    from pxr import Vt

    stage = with_random_animation(ict_asset, times=(0.0, 1.0), seed=5)
    anim = next(UsdSkel.Animation(p) for p in stage.Traverse() if p.IsA(UsdSkel.Animation))
    attr = anim.GetBlendShapeWeightsAttr()
    for t in (0.0, 1.0):
        w = np.asarray(attr.Get(t), np.float32).copy()
        w[np.arange(w.size) % 5 != 0] = 0.0
        w[1] = 3e-7  # below UsdSkel's epsilon: skipped by both
        attr.Set(Vt.FloatArray.FromNumpy(w), t)
    rig = Rig.from_usd(stage)
    for times in ([0.3], [0.0, 0.6, 1.0]):
        _check(rig.evaluate(times), usdskel_reference(stage, times))
