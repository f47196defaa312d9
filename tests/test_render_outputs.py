"""What a render job leaves on disk, tested by rendering: the --write-masks files,
a render product's names and layers (and resume with them), denoising through the
pipeline, bit-identical frames whatever the thread count, and resume after the
process is killed mid-sequence.

Renders are tiny (≤ 48×48, ≤ 64 spp, skin textures 64²); the file runs in 10-15
s on two cores. Nothing is mocked: faults come from the documented
FACERENDER_FAULT hook (pipeline/render/jobs.py), one thread count from a fresh process.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

from pipeline.output import image_io
from pipeline.render.jobs import FAULT_ENV, FAULT_EXIT_STATUS, FAULT_STATE_ENV
from pipeline.render.frame_loop import RenderOptions, frame_path, mask_path, render_shot
from shot_builders import product_shot, tiny_shot

REPO = Path(__file__).resolve().parents[1]
DEFAULT_SHOT = REPO / "scenes" / "default.usda"
needs_default_shot = pytest.mark.skipif(not DEFAULT_SHOT.is_file(), reason="scenes/default.usda not authored yet")
NEUTRAL_FRAME, JOY_FRAME = 1, 16  # scenes/default.usda: no expression at 1, the smile at 16
SKIN_GROUPS = ("M_Face", "M_BackHead")
QUIET = dict(progress=False, preview=False)


def _hidden(folder: Path) -> list[str]:
    return sorted(p.name for p in folder.rglob(".*"))


# --- --write-masks ---------------------------------------------------------------------------------

@needs_default_shot
def test_write_masks_writes_each_skin_groups_uv_masks(tmp_path):
    results = render_shot(DEFAULT_SHOT, tmp_path, RenderOptions(frames=(NEUTRAL_FRAME, JOY_FRAME), width=24,
                                                                height=24, spp=1, texture_resolution=64,
                                                                aovs=(), write_masks=True, **QUIET))
    assert all(r.ok and not r.skipped for r in results)
    masks = {}
    for frame in (NEUTRAL_FRAME, JOY_FRAME):
        for group in SKIN_GROUPS:
            path = mask_path(tmp_path, "default", group, frame)
            assert path == tmp_path / "masks" / f"default.{group}.{frame:04d}.exr"
            pixels, spec = image_io.read_image(path)
            assert tuple(spec.channelnames) == ("blush", "wrinkle"), spec.channelnames
            assert pixels.shape == (64, 64, 2), "UV space: one texel per skin-map texel"
            assert spec.getattribute("facerender:frame") == frame
            assert 0.0 <= pixels.min() and pixels.max() <= 1.0
            masks[group, frame] = pixels
    # Only the skin groups have masks (no eyes, teeth, lashes ...).
    assert sorted(p.name.split(".")[1] for p in (tmp_path / "masks").glob("*.exr")) == sorted(SKIN_GROUPS * 2)
    blush = lambda group, frame: masks[group, frame][..., 0]  # noqa: E731
    assert np.all(blush("M_Face", NEUTRAL_FRAME) == 0.0) and np.all(masks["M_Face", NEUTRAL_FRAME] == 0.0)
    assert blush("M_Face", JOY_FRAME).max() > 0.2, blush("M_Face", JOY_FRAME).max()
    # The smile blushes a region (the cheeks), not the whole face.
    assert 0.0 < np.mean(blush("M_Face", JOY_FRAME) > 0.05) < 0.5
    assert not _hidden(tmp_path), "temporary files left behind"


# --- render products -------------------------------------------------------------------------------


def test_render_product_names_the_files_and_chooses_the_layers(tmp_path):
    shot = product_shot(tmp_path / "prod.usda", "beauty.####.exr", ("color", "albedo", "Z"))
    out = tmp_path / "out"
    results = render_shot(shot, out, RenderOptions(progress=False))
    assert [r.frame for r in results] == [1, 2, 3] and all(r.ok and not r.skipped for r in results)
    assert [r.path for r in results] == [out / f"beauty.{f:04d}.exr" for f in (1, 2, 3)]
    assert sorted(p.name for p in out.glob("*.exr")) == ["beauty.0001.exr", "beauty.0002.exr", "beauty.0003.exr"]
    assert sorted(p.name for p in out.glob("*.png")) == ["beauty.0001.png", "beauty.0002.png", "beauty.0003.png"]
    assert not list(out.glob("prod.*")), "the shot's own names must not be used beside the product's"
    rgba, layers, spec = image_io.read_exr_layers(out / "beauty.0002.exr")
    assert set(layers) == {"albedo", "Z"}
    assert sorted(spec.channelnames) == sorted(["R", "G", "B", "A", "albedo.R", "albedo.G", "albedo.B", "Z"])
    covered = rgba[..., 3] > 0.99
    assert covered.any() and np.all(np.abs(layers["Z"][covered] - 12.0) < 1.0)  # the quad, 12 cm away
    assert layers["albedo"][covered].mean() > 0.05
    assert json.loads(spec.getattribute("facerender:settings"))["aovs"] == ["albedo", "Z"]
    assert not _hidden(out), "temporary files left behind"

    # Resume works with the pattern: nothing to do, then only the frame that went missing.
    again = render_shot(shot, out, RenderOptions(progress=False))
    assert all(r.skipped for r in again) and [r.path for r in again] == [r.path for r in results]
    (out / "beauty.0002.exr").unlink()
    third = render_shot(shot, out, RenderOptions(progress=False))
    assert [r.frame for r in third if not r.skipped] == [2]
    np.testing.assert_array_equal(image_io.read_exr_layers(out / "beauty.0002.exr")[0], rgba)


# --- denoising through the pipeline ---------------------------------------------------------------

# RMSE over the face of the 4 spp frame against a 64 spp one, noisy / denoised: the brief's
# 1.5x; OIDN at 48 px has little context (see tests/test_denoise.py), so this is a floor that
# fails a denoiser that does nothing (1x) or is fed the wrong guides, not a quality target.
MIN_DENOISE_GAIN = 1.5


def _rmse(a: np.ndarray, b: np.ndarray, where: np.ndarray) -> float:
    return float(np.sqrt(np.mean((a[where].astype(np.float64) - b[where]) ** 2)))


@needs_default_shot
def test_denoise_brings_a_noisy_frame_closer_to_many_samples(tmp_path):
    size = dict(frames=(NEUTRAL_FRAME,), width=48, height=48, texture_resolution=64, **QUIET)
    out = tmp_path / "out"
    (den,) = render_shot(DEFAULT_SHOT, out, RenderOptions(spp=4, denoise=True, aovs=(), **size))
    denoised, layers, spec = image_io.read_exr_layers(den.path)
    # The guides the denoiser needs are not written when the product omits them; the raw render is.
    assert set(layers) == {"noisy"}
    assert json.loads(spec.getattribute("facerender:settings"))["denoise"] is True
    # Same folder without denoise: the settings differ, so the frame renders again (not skipped).
    (noisy_r,) = render_shot(DEFAULT_SHOT, out, RenderOptions(spp=4, denoise=False, aovs=(), **size))
    assert not noisy_r.skipped and noisy_r.path == den.path
    noisy = image_io.read_exr_layers(noisy_r.path)[0]
    assert json.loads(image_io.read_image(noisy_r.path)[1].getattribute("facerender:settings"))["denoise"] is False
    # And the same settings again: skipped.
    (same,) = render_shot(DEFAULT_SHOT, out, RenderOptions(spp=4, denoise=False, aovs=(), **size))
    assert same.skipped
    (ref,) = render_shot(DEFAULT_SHOT, tmp_path / "ref", RenderOptions(spp=64, aovs=(), **size))
    reference = image_io.read_exr_layers(ref.path)[0]

    face = reference[..., 3] > 0.99
    assert face.sum() > 400
    np.testing.assert_array_equal(denoised[..., 3], noisy[..., 3])  # alpha is not denoised
    # The noisy layer is the frame as rendered without --denoise (same seed): bit for bit.
    np.testing.assert_array_equal(layers["noisy"], noisy)
    before, after = _rmse(noisy[..., :3], reference[..., :3], face), _rmse(denoised[..., :3], reference[..., :3], face)
    print(f"face RMSE vs 64 spp: 4 spp {before:.5f}, denoised {after:.5f}, gain {before / after:.2f}x")
    assert before > MIN_DENOISE_GAIN * after
    # No shift of the face's level (a bias the RMSE could hide): the denoiser keeps its input's
    # mean over the face within 2 % (against the noisy frame it was given, not the 64-spp one:
    # at 4 spp the face's mean itself carries ~2-3 % of sample noise, which is not the denoiser's).
    print("face mean: noisy", noisy[..., :3][face].mean(axis=0), "denoised", denoised[..., :3][face].mean(axis=0),
          "64 spp", reference[..., :3][face].mean(axis=0))
    np.testing.assert_allclose(denoised[..., :3][face].mean(axis=0), noisy[..., :3][face].mean(axis=0),
                               rtol=0.02)


# --- determinism across thread counts -----------------------------------------------------------

_THREADS_SCRIPT = textwrap.dedent("""
    import json, sys
    import rig.backend
    from pipeline.render.frame_loop import RenderOptions, render_shot
    from rig.backend import dr
    sys.path.insert(0, "tests")
    from test_render_outputs import thread_options
    shot, out, threads = sys.argv[1], sys.argv[2], int(sys.argv[3])
    paths = {}
    for quality in ("preview", "final"):
        (r,) = render_shot(shot, f"{out}/{quality}", thread_options(quality, threads))
        paths[quality] = str(r.path)
    print(json.dumps({"threads": dr.thread_count(), "paths": paths}))
""")


def thread_options(quality: str, threads: int) -> RenderOptions:
    """The thread-count test's frame: 16 of the default shot, 24², 4 spp, 64² skin maps."""
    return RenderOptions(frames=(16,), width=24, height=24, spp=4, texture_resolution=64, quality=quality, aovs=(),
                         threads=threads, progress=False, preview=False)


@needs_default_shot
def test_frames_are_bit_identical_whatever_the_thread_count(tmp_path):
    """The same frame (box filter, the shot's seed) rendered with 1 Dr.Jit thread in a fresh
    process and with 2 in this one, at both presets: the beauty pixels are bit-identical.
    (One fresh process: a second would only repeat the start-up and the scene builds; the farm
    test compares 1-thread worker processes with this process's pool too.)"""
    from rig.backend import dr

    proc = subprocess.run([sys.executable, "-c", _THREADS_SCRIPT, str(DEFAULT_SHOT), str(tmp_path / "t1"), "1"],
                          cwd=REPO, capture_output=True, text=True, timeout=240)
    assert proc.returncode == 0, proc.stderr[-3000:]
    one_thread = json.loads(proc.stdout.strip().splitlines()[-1])
    assert one_thread["threads"] == 1, "RenderOptions(threads=1) did not size Dr.Jit's pool"
    pool = dr.thread_count()
    try:
        two_threads = {}
        for quality in ("preview", "final"):
            (r,) = render_shot(DEFAULT_SHOT, tmp_path / "t2" / quality, thread_options(quality, 2))
            assert dr.thread_count() == 2, "RenderOptions(threads=2) did not size Dr.Jit's pool"
            two_threads[quality] = r.path
    finally:
        dr.set_thread_count(pool)  # the rest of the session keeps its own pool
    for quality in ("preview", "final"):
        one = image_io.read_exr_layers(one_thread["paths"][quality])[0]
        two = image_io.read_exr_layers(two_threads[quality])[0]
        assert one[..., 3].mean() > 0.2, "the face should be in the frame"
        diff = np.abs(one - two).max()
        assert diff == 0.0, f"{quality}: 1 vs 2 threads differ by up to {diff}"


# --- killed mid-sequence, then resumed (the in-process path) ------------------------------------
# tests/test_cli.py::test_frames_finished_before_a_crash_are_recorded_as_they_finish kills the
# in-process job in its last frame and checks the manifest; tests/test_farm.py resumes farm jobs.
# Neither resumes an in-process job killed in the middle of its sequence.

_KILLED_SCRIPT = textwrap.dedent("""
    import sys
    import rig.backend
    from pipeline.render.frame_loop import RenderOptions, render_shot
    render_shot(sys.argv[1], sys.argv[2], RenderOptions(progress=False, preview=False))
    print("not killed")
""")


def test_killed_in_frame_2_then_a_rerun_renders_only_what_is_missing(tmp_path, monkeypatch):
    shot = tiny_shot(tmp_path / "tiny.usda")
    out = tmp_path / "out"
    state = tmp_path / "fault-state"
    state.mkdir()
    env = dict(os.environ, **{FAULT_ENV: "exit:2", FAULT_STATE_ENV: str(state)})
    proc = subprocess.run([sys.executable, "-c", _KILLED_SCRIPT, str(shot), str(out)], cwd=REPO, env=env,
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == FAULT_EXIT_STATUS, (proc.returncode, proc.stdout, proc.stderr[-2000:])
    assert (state / "tiny.exit.2.0").exists(), "the hook fired in frame 2"
    # Frame 1 finished under its name; frame 2 died during its write (half a temporary file, hidden),
    # frame 3 never started. No partial file under a final name.
    assert image_io.image_is_complete(frame_path(out, "tiny", 1))
    assert not frame_path(out, "tiny", 2).exists() and not frame_path(out, "tiny", 3).exists()
    leftovers = list(out.glob(".tiny.0002.tmp*.exr"))
    assert len(leftovers) == 1 and not image_io.image_is_complete(leftovers[0])
    first_bytes = frame_path(out, "tiny", 1).read_bytes()

    monkeypatch.delenv(FAULT_ENV, raising=False)  # the rerun in this process, without the fault
    results = render_shot(shot, out, RenderOptions(**QUIET))
    assert [(r.frame, r.skipped) for r in results] == [(1, True), (2, False), (3, False)]
    assert all(r.ok for r in results)
    assert frame_path(out, "tiny", 1).read_bytes() == first_bytes, "the finished frame was not rewritten"
    for f in (1, 2, 3):
        assert image_io.image_is_complete(frame_path(out, "tiny", f))
    assert _hidden(out) == [], "the killed process's temporary file must go when the rerun's job ends"
    manifest = json.loads((out / "facerender.manifest.json").read_text())
    frames = manifest["shots"]["tiny"]["frames"]
    assert all(frames[str(f)]["status"] == "done" for f in (1, 2, 3))
