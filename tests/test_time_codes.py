"""Frames and time codes: frame f of a shot is time code f · timeCodesPerSecond /
framesPerSecond (USD: time code = seconds × timeCodesPerSecond). The same motion
authored at 48 time codes per second (keyed on every time code) and at 24 renders,
poses and bakes the same on corresponding frames."""

from __future__ import annotations

import numpy as np
import pytest
from pxr import Usd, UsdGeom

from pipeline.output import image_io
from pipeline.render.frame_loop import RenderOptions, frame_path, render_shot
from pipeline.shot.data import ShotError
from pipeline.shot.reader import read_shot
from rig.bake import bake_times, bake_usd
from rig.controls import load_rig
from shot_builders import tiny_shot


@pytest.fixture
def pair(tmp_path):
    """(shot at tcps = fps = 24, the same shot at tcps = 48), frames 1-3, moving camera and light."""
    return (tiny_shot(tmp_path / "at24.usda", moving=True),
            tiny_shot(tmp_path / "at48.usda", moving=True, time_codes_per_second=48))


def test_frames_map_to_time_codes(pair):
    a, b = (read_shot(p) for p in pair)
    assert (a.frame_start, a.frame_end, a.fps, a.time_codes_per_second) == (1, 3, 24.0, 24.0)
    assert (b.frame_start, b.frame_end, b.fps, b.time_codes_per_second) == (1, 3, 24.0, 48.0)
    assert b.stage.GetStartTimeCode() == 2.0 and b.stage.GetEndTimeCode() == 6.0
    np.testing.assert_array_equal(a.time_codes(a.frames), [1, 2, 3])
    np.testing.assert_array_equal(b.time_codes(b.frames), [2, 4, 6])
    assert b.time_code(2) == 4.0 and b.time_codes_per_frame == 2.0
    # camera and lights are sampled at the frames' time codes: the same per frame
    np.testing.assert_allclose(b.camera.world_from_camera, a.camera.world_from_camera, atol=1e-12)
    assert a.camera.world_from_camera[0, 0, 3] != a.camera.world_from_camera[2, 0, 3]  # it does move
    for la, lb in zip(a.lights, b.lights):
        np.testing.assert_allclose(lb.world_from_light, la.world_from_light, atol=1e-12)
        assert la.animated


def test_rig_poses_agree_on_corresponding_frames(pair):
    a, b = (read_shot(p) for p in pair)
    ra, rb = load_rig(a.stage), load_rig(b.stage)
    pa = ra.evaluate(a.time_codes(a.frames), space="world")[0].numpy()[0]
    pb = rb.evaluate(b.time_codes(b.frames), space="world")[0].numpy()[0]
    np.testing.assert_allclose(pb, pa, atol=1e-6)
    assert np.abs(pa[2] - pa[0]).max() > 1.0  # and the quad moves over the shot


def test_renders_agree_on_corresponding_frames(pair, tmp_path):
    outs = []
    for shot in pair:
        out = tmp_path / ("out_" + shot.stem)
        results = render_shot(shot, out, RenderOptions(progress=False, preview=False))
        assert [r.frame for r in results] == [1, 2, 3] and all(r.status == "done" for r in results)
        outs.append((out, shot.stem))
    for f in (1, 2, 3):
        (ra, la, sa), (rb, lb, sb) = (image_io.read_exr_layers(frame_path(o, s, f)) for o, s in outs)
        assert sa.getattribute("framesPerSecond") == sb.getattribute("framesPerSecond") == (24, 1)
        assert sa.getattribute("facerender:frame") == sb.getattribute("facerender:frame") == f
        np.testing.assert_allclose(rb, ra, atol=1e-6)
        np.testing.assert_allclose(lb["P"], la["P"], atol=1e-5)


def test_bake_samples_the_frames_time_codes(pair, tmp_path):
    shot = read_shot(pair[1])
    baked = bake_usd(pair[1], tmp_path / "baked.usda", progress=False)
    stage = Usd.Stage.Open(str(baked))
    pts = UsdGeom.Mesh(stage.GetPrimAtPath("/Char/Quad")).GetPointsAttr()
    assert pts.GetTimeSamples() == [2.0, 4.0, 6.0]
    ours = load_rig(shot.stage).evaluate(shot.time_codes(shot.frames), space="mesh")[0].numpy()[0]
    for f, t in enumerate(shot.time_codes(shot.frames)):
        np.testing.assert_allclose(np.asarray(pts.Get(t)), ours[f], atol=1e-6)
    # A range that starts between frames begins at the next frame, as a render would.
    np.testing.assert_array_equal(bake_times(1.0, 6.0, 2.0), [2, 4, 6])
    np.testing.assert_array_equal(bake_times(0.0, 1.0, 0.5), [0, 0.5, 1])


def test_range_ends_between_frames_are_refused(tmp_path):
    path = tiny_shot(tmp_path / "odd.usda", time_codes_per_second=48)
    stage = Usd.Stage.Open(str(path))
    stage.SetStartTimeCode(3.0)  # frame 1.5
    stage.Save()
    with pytest.raises(ShotError, match=r"startTimeCode 3 is not on a whole frame \(at timeCodesPerSecond 48 "
                                        r"and framesPerSecond 24 a frame is every 2 time codes"):
        read_shot(path)


def test_no_authored_range_warns_naming_the_file_and_renders_frame_1(tmp_path):
    path = tiny_shot(tmp_path / "norange.usda", time_range=False)
    with pytest.warns(UserWarning, match=r"norange\.usda: the stage has no startTimeCode/endTimeCode; "
                                         r"rendering frame 1 only \(time code 1\)"):
        shot = read_shot(path)
    assert shot.frames == [1]


def test_turntable_of_a_48_tcps_shot_starts_on_its_first_frame(tmp_path):
    """The turntable keys one time code per frame; the shot beneath it, sublayered at
    another timeCodesPerSecond, is scaled by USD, and its first frame is turntable frame 1."""
    from pipeline import turntable as tt

    src = tiny_shot(tmp_path / "at48.usda", time_codes_per_second=48, frames=(5, 7))
    path, _ = tt.author_turntable(src, tmp_path / "tt", tt.TurntableOptions(frames=3, resolution=(16, 16)))
    turn = read_shot(path)
    assert (turn.frame_start, turn.frame_end, turn.time_codes_per_second) == (1, 3, 24.0)
    shot = read_shot(src)
    ours = load_rig(turn.stage).evaluate(turn.time_codes([1]), space="world")[0].numpy()[0]
    first = load_rig(shot.stage).evaluate(shot.time_codes([5]), space="world")[0].numpy()[0]
    np.testing.assert_allclose(ours[0], first[0], atol=1e-6)


def test_bake_frames_option_counts_shot_frames(pair, tmp_path):
    """``facerender bake --frames 2-3`` means the shot's frames 2-3 (time codes 4-6 at 48 tcps)."""
    out = bake_usd(pair[1], tmp_path / "part.usda", (2, 3), progress=False, shot_frames=True)
    stage = Usd.Stage.Open(str(out))
    assert UsdGeom.Mesh(stage.GetPrimAtPath("/Char/Quad")).GetPointsAttr().GetTimeSamples() == [4.0, 6.0]


def _with_lift(stage, expression: str, keys) -> None:
    """Controls on the tiny shot: a DOF ``t`` keyed ``keys`` ((time code, value)) driving the
    joint's lift through ``expression``."""
    from rig.controls import RigSpec, key_dofs, write_controls
    from rig.dof import Dof, DofTable

    table = DofTable((Dof("t", minimum=-100, maximum=100, clamp=False),
                      Dof("lift", "translate", minimum=-10, maximum=10, clamp=False, target="j", axis=(0, 1, 0))))
    prim = write_controls(stage, "/Char", table, [RigSpec("main", table.names, {"lift": "t"})])
    key_dofs(stage, "/Char/Controls", {"t": keys})
    prim.GetAttribute("facerender:rig:main:expr:lift").Set(expression)
    stage.GetRootLayer().Save()


@pytest.mark.parametrize("expression, keys, words", [
    # frame 3 is time code 6: the expression's NaN is named by the frame
    ("sqrt(2.5 - t)", [(2, 1.0), (4, 2.0), (6, 3.0)], "DOF 'lift' is NaN at frame 3: expression"),
    # a keyed NaN at time code 4 is frame 2 (found when the keys are read, before any frame)
    ("t", [(2, 1.0), (4, float("nan")), (6, 3.0)], "facerender:dof:t has a non-finite key: nan at frame 2 (time code 4)"),
])
def test_errors_name_the_shot_frame_not_the_time_code(tmp_path, capsys, expression, keys, words):
    from pipeline.cli import EXIT_BAD_INPUT, main

    shot = tiny_shot(tmp_path / "at48.usda", time_codes_per_second=48)
    _with_lift(Usd.Stage.Open(str(shot)), expression, keys)
    code = main(["-q", "render", str(shot), "-o", str(tmp_path / "out"), "--spp", "1"])
    err = capsys.readouterr().err
    assert code == EXIT_BAD_INPUT and words in err, err
