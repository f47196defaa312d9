"""Motion blur from the camera's shutter (pipeline.shot.shutter, pipeline.scene.motion_blur):
a closed shutter renders as before; an open one is the average of the sharp renders at the
sub-frame times (rendered here as frames of a retimed copy of the shot, with the same samples
and seeds); the streak lies along the motion; the shutter is in the EXR header; bad shutters
and settings are errors naming the file, the prim and the value; nothing compiles after frame 1."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from pxr import Gf, Sdf, Usd, UsdGeom, Vt

from pipeline.output import image_io
from pipeline.render.frame_loop import RenderOptions, ShotRenderer, render_shot
from pipeline.shot.data import ShotError
from pipeline.shot.reader import read_shot
from pipeline.shot.shutter import PASS_SEED_STRIDE, pass_offsets, pass_seed, split_samples
from kernel_history import render_recording_kernels
from shot_builders import tiny_shot

SEED = 100  # the shot's facerender:seed: large enough that each reference frame's seed stays >= 0
FPS = 24.0


def _shot(path: Path, *, shutter=(-0.25, 0.25), spp=8, size=(48, 32), samples=None, **kwargs) -> Path:
    """tiny_shot (a quad rising 1 unit a frame, the camera dollying) with a shutter, a size,
    samples per pixel, seed and (when given) facerender:motionSamples."""
    tiny_shot(path, quad_x=0.0, rise=1.0, **kwargs)
    stage = Usd.Stage.Open(str(path))
    if shutter is not None:
        cam = stage.GetPrimAtPath("/Cam")
        cam.GetAttribute("shutter:open").Set(float(shutter[0]))
        cam.GetAttribute("shutter:close").Set(float(shutter[1]))
    settings = stage.GetPrimAtPath("/Render/Settings")
    settings.GetAttribute("resolution").Set(Gf.Vec2i(*size))
    settings.GetAttribute("facerender:samplesPerPixel").Set(spp)
    settings.CreateAttribute("facerender:seed", Sdf.ValueTypeNames.Int).Set(SEED)
    if samples is not None:
        settings.CreateAttribute("facerender:motionSamples", Sdf.ValueTypeNames.Int).Set(samples)
    stage.GetRootLayer().Save()
    return path


def _render(shot: Path, out: Path, frames="2", **options) -> tuple[np.ndarray, dict, object]:
    """Render ``frames`` (one) of ``shot``; the EXR's (beauty, {layer: pixels}, spec)."""
    (result,) = render_shot(shot, out, RenderOptions(frames=frames, progress=False, preview=False, **options))
    assert result.ok, result.error
    return image_io.read_exr_layers(result.path)


def test_a_closed_shutter_renders_the_sharp_frame_unchanged(tmp_path):
    """An authored but closed shutter (open == close) is today's frame: the same pixels in every
    layer, through the same single pass (no motion samples at all)."""
    plain = _shot(tmp_path / "plain.usda", shutter=None)
    closed = _shot(tmp_path / "closed.usda", shutter=(0.3, 0.3))
    assert ShotRenderer(closed, RenderOptions()).shot.motion is None
    a, la, spec = _render(plain, tmp_path / "a")
    b, lb, spec_b = _render(closed, tmp_path / "b")
    np.testing.assert_array_equal(a, b)
    assert la.keys() == lb.keys() and la
    for name in la:
        np.testing.assert_array_equal(la[name], lb[name], err_msg=name)
    assert spec_b.getattribute("facerender:motionSamples") == 1
    assert spec_b.getattribute("facerender:shutterAngle") == 0.0


def _retimed_reference(tmp_path: Path, k: int, time_code: float, spp: int, frame_seed: int):
    """The sharp render of the shot at ``time_code`` with ``spp`` samples and seed ``frame_seed``:
    the same shot at 16× the frame rate, so that the time code is a whole frame (frame f at time
    code f · 24 / 384), its seed set so that seed + frame is ``frame_seed``; shutter closed."""
    fps = FPS * 16
    frame = time_code * fps / FPS
    assert abs(frame - round(frame)) < 1e-9
    frame = int(round(frame))
    path = _shot(tmp_path / f"ref{k}.usda", shutter=None, spp=spp, moving=True)
    stage = Usd.Stage.Open(str(path))
    stage.SetFramesPerSecond(fps)
    stage.SetTimeCodesPerSecond(FPS)  # the animation stays on its time codes
    stage.SetStartTimeCode(frame * FPS / fps)
    stage.SetEndTimeCode(frame * FPS / fps)
    stage.GetPrimAtPath("/Render/Settings").GetAttribute("facerender:seed").Set(frame_seed - frame)
    stage.GetRootLayer().Save()
    return _render(path, tmp_path / f"ref{k}", frames=str(frame))


def test_an_open_shutter_is_the_average_of_the_sharp_sub_frames(tmp_path):
    """Four passes of 2 samples over [-0.25, 0.25] at frame 2, the quad rising, the camera dollying
    and the light turning: the beauty and the albedo/N guides are the mean of four sharp renders
    at time codes 2 ± 0.0625, 2 ± 0.1875 with 2 samples and the passes' seeds (equal to the
    half-float rounding of the files); Z, P and the ids are the sharp frame's at the shutter's
    centre (time code 2, the frame's own seed)."""
    shot = _shot(tmp_path / "blur.usda", samples=4, moving=True)
    rgba, layers, spec = _render(shot, tmp_path / "blur")
    frame_seed = SEED + 2
    offsets = pass_offsets(-0.25, 0.25, 4)
    np.testing.assert_allclose(offsets, [-0.1875, -0.0625, 0.0625, 0.1875])
    refs = [_retimed_reference(tmp_path, k, 2.0 + offsets[k], 2, pass_seed(frame_seed, k)) for k in range(4)]
    mean = np.mean([r[0].astype(np.float64) for r in refs], axis=0)
    assert rgba[..., 3].max() > 0.9  # the quad is in view
    np.testing.assert_allclose(rgba, mean, rtol=2e-3, atol=2e-4)
    for name in ("albedo", "N"):
        np.testing.assert_allclose(layers[name], np.mean([r[1][name] for r in refs], axis=0), rtol=2e-3,
                                   atol=2e-4, err_msg=name)
    # A single sharp sub-frame is far from the average: the comparison can tell them apart.
    assert np.abs(refs[0][0] - rgba).max() > 0.2
    sharp, sharp_layers, _ = _render(_shot(tmp_path / "sharp.usda", shutter=None, moving=True), tmp_path / "sharp")
    for name in ("Z", "P", "objectId"):
        np.testing.assert_array_equal(layers[name], sharp_layers[name], err_msg=name)
    assert not np.array_equal(rgba, sharp)


def _move_char_along_x(path: Path) -> Path:
    """The character's SkelRoot slides 1 unit a frame along +X (an animated transform), its joint
    held still at frame 2's height."""
    stage = Usd.Stage.Open(str(path))
    op = UsdGeom.Xformable(stage.GetPrimAtPath("/Char")).AddTranslateOp()
    for t in (1, 2, 3):
        op.Set(Gf.Vec3d(t - 2.0, 0, 0), t)
    rise = stage.GetPrimAtPath("/Char/Anim").GetAttribute("translations")
    for t in rise.GetTimeSamples():
        rise.Set(Vt.Vec3fArray([Gf.Vec3f(0, 1, 0)]), t)
    stage.GetRootLayer().Save()
    return path


@pytest.mark.parametrize("mover", ["joint", "skel_root"])
def test_the_streak_lies_along_the_motion(tmp_path, mover):
    """The quad moves 1 unit a frame in front of a still camera, up by its joint or sideways with
    its SkelRoot's transform: with the shutter open for the whole frame its alpha ramps over ~1 unit
    (7 px) at the two edges across the motion, while the edges along it stay as sharp as the closed
    shutter's."""
    def partial(alpha, axis):
        """Pixels of partial coverage across the quad's middle, along ``axis`` (0: a column)."""
        ys, xs = np.indices(alpha.shape)
        cy, cx = (int(round(float((c * alpha).sum() / alpha.sum()))) for c in (ys, xs))  # the quad's centroid
        line = alpha[:, cx] if axis == 0 else alpha[cy, :]
        return int(np.sum((line > 0.1) & (line < 0.9)))

    common = dict(spp=64, size=(64, 64), moving=False)
    shots = [_shot(tmp_path / "blur.usda", shutter=(-0.5, 0.5), samples=8, **common),
             _shot(tmp_path / "sharp.usda", shutter=None, **common)]
    if mover == "skel_root":
        for path in shots:
            _move_char_along_x(path)
    blurred = _render(shots[0], tmp_path / "b")[0][..., 3]
    sharp = _render(shots[1], tmp_path / "s")[0][..., 3]
    across, along = (0, 1) if mover == "joint" else (1, 0)
    # 64 px span 2 · 12 · 18 / 50 = 8.64 units: 7.4 px a unit; an edge ramps over ~7 px, in two edges.
    assert partial(blurred, across) >= 10
    assert partial(blurred, along) <= 2
    assert partial(sharp, 0) <= 2 and partial(sharp, 1) <= 2
    # Coverage is conserved: the streak spreads the quad's area, it does not add to it.
    assert blurred.sum() == pytest.approx(sharp.sum(), rel=0.03)


def test_the_exr_header_records_the_shutter(tmp_path):
    """Open/close in time codes, the angle in degrees at timeCodesPerSecond 48 (a frame is 2 time
    codes: 1 time code open is 180°), the passes and OpenEXR's expTime in seconds."""
    shot = _shot(tmp_path / "blur.usda", shutter=(-0.5, 0.5), spp=6, samples=3, time_codes_per_second=48.0)
    _, _, spec = _render(shot, tmp_path / "out")
    assert spec.getattribute("facerender:shutterOpen") == -0.5
    assert spec.getattribute("facerender:shutterClose") == 0.5
    assert spec.getattribute("facerender:shutterAngle") == pytest.approx(180.0)
    assert spec.getattribute("facerender:motionSamples") == 3
    assert spec.getattribute("ExposureTime") == pytest.approx(1.0 / 48.0)  # OIIO's name for expTime
    assert spec.getattribute("facerender:spp") == 6
    assert '"motion_samples":3' in spec.getattribute("facerender:settings")


def test_samples_split_over_the_passes_keep_the_total():
    assert split_samples(64, 8) == (8,) * 8
    assert split_samples(10, 4) == (3, 3, 2, 2) and sum(split_samples(10, 4)) == 10
    assert split_samples(16, 3) == (6, 5, 5)
    assert pass_seed(7, 0) == 7 and pass_seed(7, 2) == 7 + 2 * PASS_SEED_STRIDE
    assert pass_seed(2**32 - 1, 1) == PASS_SEED_STRIDE - 1  # wraps as Mitsuba's uint32 seed


def test_more_motion_samples_than_samples_per_pixel_renders_one_sample_a_pass(tmp_path):
    shot = _shot(tmp_path / "s.usda", spp=3)
    with pytest.warns(UserWarning, match=r"/Cam: 8 motion samples but 3 samples per pixel"):
        renderer = ShotRenderer(shot, RenderOptions())
    assert renderer.shot.motion.passes == 3 and renderer.shot.motion.spp == (1, 1, 1)
    assert ShotRenderer(shot, RenderOptions(spp=16)).shot.motion.passes == 8  # an override counts


@pytest.mark.parametrize("attr, value, match", [
    ("shutter:open", math.nan, r"/Cam: shutter:open = nan at time 1 is not a finite number"),
    ("shutter:close", math.inf, r"/Cam: shutter:close = inf at time 1 is not a finite number"),
    ("shutter:close", -1.0, r"/Cam: shutter:close = -1 is before shutter:open = -0.25 at frame 1"),
])
def test_bad_shutter_values_are_errors_naming_file_prim_and_value(tmp_path, attr, value, match):
    shot = _shot(tmp_path / "bad.usda")
    stage = Usd.Stage.Open(str(shot))
    stage.GetPrimAtPath("/Cam").GetAttribute(attr).Set(value)
    stage.GetRootLayer().Save()
    with pytest.raises(ShotError, match=rf"{shot}: {match}"):
        read_shot(shot)


@pytest.mark.parametrize("value, match", [(0, "must be at least 1"), (65, "must be at most 64"),
                                          (2.5, "must be a whole number")])
def test_bad_motion_samples_are_errors(tmp_path, value, match):
    shot = _shot(tmp_path / "bad.usda")
    stage = Usd.Stage.Open(str(shot))
    prim = stage.GetPrimAtPath("/Render/Settings")
    prim.CreateAttribute("facerender:motionSamples", Sdf.ValueTypeNames.Double).Set(value)
    stage.GetRootLayer().Save()
    with pytest.raises(ShotError, match=rf"{shot}: /Render/Settings: facerender:motionSamples = .*{match}"):
        read_shot(shot)
    with pytest.raises(ValueError, match="--motion-samples 0: choose 1..64"):
        ShotRenderer(_shot(tmp_path / "ok.usda"), RenderOptions(motion_samples=0))


def test_no_kernel_is_compiled_after_the_first_blurred_frame(tmp_path):
    """Frames 2 and 3 (rendered by another call, as a farm task would) reuse frame 1's kernels:
    none is compiled or even loaded from the disk cache."""
    shot = _shot(tmp_path / "blur.usda", spp=10, samples=4)  # passes of 3, 3, 2, 2 samples
    renderer = ShotRenderer(shot, RenderOptions(progress=False, preview=False))
    renderer.render([1], tmp_path / "out")
    results, history, new = render_recording_kernels(renderer, [2, 3], tmp_path / "out")
    assert all(r.ok for r in results), [r.error for r in results]
    assert history, "no kernels launched: the history does not record"
    assert new == [], [(e.get("hash"), e.get("size")) for e in new]


def test_cryptomatte_covers_the_streak_and_sums_to_the_blurred_alpha(tmp_path):
    """At spp <= 16 the Cryptomatte samples are the passes' own beauty samples, ranked together:
    a pixel's coverages add up to its shutter-averaged alpha, partial along the streak."""
    shot = _shot(tmp_path / "blur.usda", shutter=(-0.5, 0.5), spp=16, samples=8, size=(32, 32), moving=False)
    rgba, layers, _ = _render(shot, tmp_path / "out", aovs=("CryptoObject",))
    coverage = sum(layers[f"CryptoObject0{i}"][..., c] for i in range(3) for c in (1, 3))
    np.testing.assert_allclose(coverage, rgba[..., 3], atol=1e-3)  # alpha is half in the file
    partial = (coverage > 0.05) & (coverage < 0.95)
    assert partial.sum() >= 8


def test_an_animated_shutter_blurs_only_the_frames_it_is_open_on(tmp_path):
    """shutter:close keyed 0, 0.5, 0 on frames 1-3 (read at each frame's time code): frame 2 blurs, frames 1 and 3 are
    the sharp frames of a shot without a shutter, rendered in the same job."""
    shot = _shot(tmp_path / "keyed.usda", shutter=(0.0, 0.0), samples=2)
    stage = Usd.Stage.Open(str(shot))
    close = stage.GetPrimAtPath("/Cam").GetAttribute("shutter:close")
    for t, value in ((1, 0.0), (2, 0.5), (3, 0.0)):
        close.Set(value, t)
    stage.GetRootLayer().Save()
    results = render_shot(shot, tmp_path / "out", RenderOptions(progress=False, preview=False))
    plain = render_shot(_shot(tmp_path / "plain.usda", shutter=None), tmp_path / "plain",
                        RenderOptions(progress=False, preview=False))
    for r, p in zip(results, plain):
        rgba, _, spec = image_io.read_exr_layers(r.path)
        sharp, _, _ = image_io.read_exr_layers(p.path)
        blurred = r.frame == 2
        assert spec.getattribute("facerender:motionSamples") == (2 if blurred else 1), r.frame
        assert spec.getattribute("facerender:shutterClose") == (0.5 if blurred else 0.0)
        assert np.array_equal(rgba, sharp) != blurred, r.frame


def test_a_blurred_frame_renders_an_animated_prop(tmp_path):
    """Props outside the SkelRoot ride along under an open shutter (read per whole frame, so
    every pass has the frame's own prop): the card is where the sharp frame has it, opaque."""
    from shot_builders import add_quad

    def with_prop(path, shutter):
        _shot(path, shutter=shutter, spp=8)
        stage = Usd.Stage.Open(str(path))
        quad = add_quad(stage, "/Set/Card", center=(-2.5, 0.0, -1.0), half=0.6, color=(0.2, 0.6, 0.9))
        op = quad.AddTranslateOp()
        op.Set(Gf.Vec3d(0, 0, 0), 1.0)
        op.Set(Gf.Vec3d(0, 0.5, 0), 3.0)
        stage.GetRootLayer().Save()
        return path

    sharp, ls, _ = _render(with_prop(tmp_path / "sharp.usda", None), tmp_path / "a")
    blurred, lb, spec = _render(with_prop(tmp_path / "blur.usda", (-0.25, 0.25)), tmp_path / "b")
    assert spec.getattribute("facerender:motionSamples") == 8
    on_card = np.abs(ls["P"][..., 2] + 1.0) < 1e-3  # the card's plane, z = -1 (the quad's is z = 0)
    inner = on_card.copy()  # away from its edges, which the rising quad's streak may cross
    for axis in (0, 1):
        for step in (-1, 1):
            inner &= np.roll(on_card, step, axis=axis)
    assert inner.sum() >= 4
    np.testing.assert_array_equal(lb["P"][..., 2][inner], ls["P"][..., 2][inner])
    np.testing.assert_allclose(blurred[..., :3][inner], sharp[..., :3][inner], rtol=0.5)  # (noise differs)
    np.testing.assert_allclose(blurred[..., 3][inner], 1.0)
