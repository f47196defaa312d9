"""Animated transforms on the character (issue 17): a moving parent Xform, an animated
Skeleton prim and an animated mesh transform, against pxr.UsdSkel per time code."""

from __future__ import annotations

import math

import numpy as np
import pytest
from pxr import Gf, Usd, UsdGeom, UsdSkel

from pipeline.output import image_io
from pipeline.render.frame_loop import RenderOptions, render_shot
from rig import bake
from rig.errors import RigError
from rig.rig import Rig, check_frames
from shot_builders import tiny_shot
from synthetic_rigs import animated_xform_stage, full_rig_stage, save, usdskel_reference
from test_render import _coverage_centroid

REL_TOL = 1e-5
# Before, on, between (fractional) and after both the skeleton's and the transforms' samples.
TIMES = [0.0, 1.0, 2.5, 4.0, 7.3, 10.0, 10.5, 11.0, 15.0, 17.0]


def _check(ours, ref):
    assert set(ref) == {m.path for m in ours}
    for m in ours:
        p, n = m.numpy()
        rp, rn = ref[m.path]
        tol = REL_TOL * float(np.linalg.norm(np.ptp(rp.reshape(-1, 3), axis=0)))
        err = np.abs(p - rp).max()
        assert err <= tol, f"{m.path}: points max error {err:.3g} > {tol:.3g}"
        if rn is not None:
            assert np.abs(n - rn).max() <= 1e-5, m.path


@pytest.fixture(scope="module")
def stage():
    return animated_xform_stage()


@pytest.fixture(scope="module")
def rig(stage):
    return Rig.from_usd(stage)


def test_animated_prims_recorded(rig):
    assert rig.animated_transforms == ("/World", "/World/Char/Geo/Face", "/World/Char/Skel")
    assert "animated transforms: /World" in repr(rig)
    static = Rig.from_usd(full_rig_stage())
    assert static.animated_transforms == () and static.character.sample_transforms is None


@pytest.mark.parametrize("space", ["mesh", "world"])
def test_matches_usdskel_per_time(stage, rig, space):
    ref = usdskel_reference(stage, TIMES, space=space)
    # The transforms really move the points (else the test would prove nothing).
    assert max(np.abs(np.diff(p, axis=0)).max() for p, _ in ref.values()) > 1.0
    _check(rig.evaluate(TIMES, space=space), ref)


def test_batched_equals_one_at_a_time(rig):
    batch = [m.numpy()[0] for m in rig.evaluate(TIMES, space="world")]
    for f, t in enumerate(TIMES):
        one = [m.numpy()[0][0] for m in rig.evaluate([t], space="world")]
        for a, b in zip(batch, one):
            np.testing.assert_allclose(a[f], b, rtol=0, atol=1e-5)


def test_transforms_sampled_once(stage):
    rig = Rig.from_usd(stage)
    calls = []
    hook = rig.character.sample_transforms
    object.__setattr__(rig.character, "sample_transforms", lambda t: calls.append(len(t)) or hook(t))
    check_frames(rig, TIMES)  # the render path's prepare: all of the job's times, one call
    rig.evaluate(TIMES[:4], space="world")
    rig.evaluate(TIMES[4:], space="world")
    assert calls == [len(TIMES)]


def test_evaluate_pose_needs_times(rig):
    with pytest.raises(RigError, match="evaluate_pose needs times="):
        rig.evaluate_pose(rig.sample_pose([1.0]))
    with pytest.raises(RigError, match="2 times for a Pose of 1 frames"):
        rig.evaluate_pose(rig.sample_pose([1.0]), times=[1.0, 2.0])


@pytest.mark.parametrize("prim_path, op, value, why", [
    ("/World", "scale", Gf.Vec3f(1, 0, 1), "singular"),
    ("/World/Char/Skel", "translate", Gf.Vec3d(math.nan, 0, 0), "not finite"),
    ("/World/Char/Geo/Face", "scale", Gf.Vec3f(math.inf, 1, 1), "not finite"),
])
def test_bad_transform_names_prim_and_time(prim_path, op, value, why):
    stage = animated_xform_stage()
    xf = UsdGeom.Xformable(stage.GetPrimAtPath(prim_path))
    attr = (xf.AddScaleOp if op == "scale" else xf.AddTranslateOp)(opSuffix="bad")
    for t in (0.0, 6.5):  # (bad only from 6.5 on: a NaN key spreads to its interpolated neighbours)
        attr.Set(Gf.Vec3f(1, 1, 1) if op == "scale" else Gf.Vec3d(0, 0, 0), t)
    attr.Set(value, 7.0)
    attr.Set(Gf.Vec3f(1, 1, 1) if op == "scale" else Gf.Vec3d(0, 0, 0), 8.0)
    rig = Rig.from_usd(stage)
    check_frames(rig, [0.0, 1.0])  # fine where the transform is
    with pytest.raises(RigError, match=f"{why}.* at time code 7") as err:
        check_frames(rig, [6.0, 7.0])
    assert err.value.prim == prim_path


def test_bake_matches_bake_skinning(stage, tmp_path):
    """facerender bake's mesh-space points under animated transforms == BakeSkinning's."""
    src = save(stage, tmp_path / "animated.usda")
    out = bake.bake_usd(src, tmp_path / "baked.usda", frames=(1.0, 11.0), progress=False)
    ours = Usd.Stage.Open(str(out))
    oracle = Usd.Stage.Open(Usd.Stage.Open(src).Flatten())
    assert UsdSkel.BakeSkinning(oracle.Traverse(), Gf.Interval(1.0, 11.0))
    checked = 0
    for path in ("/World/Char/Geo/Face", "/World/Char/Cap"):
        mine, ref = UsdGeom.Mesh(ours.GetPrimAtPath(path)), UsdGeom.Mesh(oracle.GetPrimAtPath(path))
        for t in mine.GetPointsAttr().GetTimeSamples():
            p, q = (np.asarray(m.GetPointsAttr().Get(t), np.float64) for m in (mine, ref))
            tol = REL_TOL * float(np.linalg.norm(np.ptp(q, axis=0)))
            assert np.abs(p - q).max() <= tol, (path, t)
            checked += 1
    assert checked == 22


def test_moving_skel_root_moves_the_render(tmp_path):
    """The /Char SkelRoot slides in -X over the shot: the quad's coverage centroid moves
    left in the image frame by frame (it used to stay put: the transform was read once)."""
    shot = tiny_shot(tmp_path / "tiny.usda", quad_x=2.0, rise=0.0)
    stage = Usd.Stage.Open(str(shot))
    slide = UsdGeom.Xformable(stage.GetPrimAtPath("/Char")).AddTranslateOp()
    for frame in (1, 2, 3):
        slide.Set(Gf.Vec3d(-1.5 * (frame - 1), 0, 0), frame)
    stage.Save()
    results = render_shot(shot, tmp_path / "out", RenderOptions(progress=False))
    centroids = [_coverage_centroid(image_io.read_exr_layers(r.path)[0][..., 3]) for r in results]
    xs, ys = [c[0] for c in centroids], [c[1] for c in centroids]
    assert xs[0] > xs[1] > xs[2], xs
    # 1.5 units at 12 units from a 50 mm lens on 36 mm: ~4 of the 32 pixels per frame.
    px = 1.5 * 50.0 / 36.0 * 32 / 12.0
    np.testing.assert_allclose(np.diff(xs), -px, atol=1.0)
    assert max(ys) - min(ys) < 0.5, ys
