"""``facerender bench denoise``'s guides that look through see-through layers, on a rendered card."""

from __future__ import annotations

import numpy as np
import pytest

from pipeline.bench.bench_denoise import face_regions
from pipeline.scene.guides import look_through_guides
from pipeline.bench.reference_frames import StackedReference, cached_frame, frame_path
from pipeline.render.frame_loop import RenderOptions, ShotRenderer
from pipeline.scene.build import build_scene
from test_sampling import _see_through_shot


def _card_handle(tmp_path, layers=0):
    shot = _see_through_shot(tmp_path / "covered.usda", layers=layers)
    renderer = ShotRenderer(shot, RenderOptions(frames=(1,), progress=False, quality="preview"))
    renderer.prepare([1])
    handle = build_scene(renderer.shot, renderer._rigs)
    handle.set_frame(renderer.evaluate([1], check=False), 0, 0)
    return handle


def test_look_through_guides_see_the_card_behind_clear_layers(tmp_path):
    """A grey card (albedo 0.18) behind two fully clear cards (albedo 0.5, opacity 0):
    Mitsuba's first-hit albedo guide shows the clear layer's 0.5 (a ``mask`` reports its
    layer's diffuse reflectance, whatever its opacity), the look-through guide the card:
    its albedo and its normal (facing the camera, +z)."""
    handle = _card_handle(tmp_path, layers=2)
    middle = (slice(12, 18), slice(6, 12))  # the lower left: the softbox (upper right) is in the guides
    first_hit = handle.render_guides(3, 4, ("albedo", "N"))
    through = look_through_guides(handle, 3, 4)
    np.testing.assert_allclose(first_hit["albedo"][middle], 0.5, atol=0.005)
    assert through["albedo"].shape == (24, 24, 3)
    np.testing.assert_allclose(through["albedo"][middle], 0.18, atol=0.005)
    np.testing.assert_allclose(through["N"][middle].reshape(-1, 3), np.tile([0.0, 0.0, 1.0], (36, 1)), atol=1e-3)


def test_face_regions_lie_inside_the_frame():
    regions = face_regions((96, 96, 3))
    assert set(regions) == {"forehead", "brows", "eyes", "cheek", "lips"}
    for rows, cols in regions.values():
        assert 0 <= rows.start < rows.stop <= 96 and 0 <= cols.start < cols.stop <= 96


def test_cached_frames_render_once_and_refuse_a_mismatch(tmp_path):
    """A clean reference's frames are rendered once: the second call loads the file (no
    half-written ``.part`` left) and gives the same pixels, which are the render's; a file
    that holds another frame is refused, naming it."""
    handle = _card_handle(tmp_path)
    frames = tmp_path / "frames"
    logged = []
    first = cached_frame(handle, frames, "preview", 24, 4, None, 7, log=logged.append)
    again = cached_frame(handle, frames, "preview", 24, 4, None, 7, log=logged.append)
    assert len(logged) == 1 and first.shape == (24, 24, 3)
    np.testing.assert_array_equal(first, again)
    np.testing.assert_array_equal(first, np.maximum(handle.render_beauty(7, 4)[..., :3], 0.0))
    assert [p.name for p in frames.iterdir()] == [frame_path(frames, "preview", 24, 4, None, 7).name]
    wrong = frame_path(frames, "preview", 24, 4, None, 8)
    wrong.write_bytes(frame_path(frames, "preview", 24, 4, None, 7).read_bytes())
    with pytest.raises(ValueError, match=r"seed8\.npz: holds a \(24, 24, 3\) frame of 4 spp, seed 7, not .* seed 8"):
        cached_frame(handle, frames, "preview", 24, 4, None, 8)


def test_stacked_reference_tells_its_own_noise():
    """Frames of a known image plus independent noise of a known relative size: the stack's
    mean is the image, its noise that of one frame over sqrt(n)."""
    rng = np.random.default_rng(5)
    truth = np.full((64, 64, 3), 0.5)
    frames = [truth + rng.normal(0.0, 0.05, (64, 64, 1)) * np.ones(3) for _ in range(4)]
    mask = np.ones((64, 64), bool)
    ref = StackedReference(frames, mask)
    assert abs(ref.frame_noise - 0.1) < 0.005 and abs(ref.noise - 0.05) < 0.003
    np.testing.assert_allclose(ref.image, np.mean(frames, axis=0))
    with pytest.raises(ValueError, match="at least 2 frames"):
        StackedReference(frames[:1], mask)


def test_low_frequency_error_tells_mottling_from_grain():
    """White noise (grain) keeps ~1 / (2 sigma sqrt(pi)) of its RMSE after the blur; a blotch
    several pixels wide keeps most of it; and a frame that carries the raw frame's blotches
    correlates with it (``mottle_kept`` near 1), one with its own blotches does not."""
    from pipeline.bench.bench_denoise import MOTTLE_SIGMA, low_frequency_error, mottle_kept

    rng = np.random.default_rng(3)
    truth = np.full((96, 96, 3), 0.5)
    mask = np.ones((96, 96), bool)
    grain = truth + rng.normal(0.0, 0.05, (96, 96, 1))
    expected = 0.1 / (2 * MOTTLE_SIGMA * np.sqrt(np.pi))
    assert 0.7 * expected < low_frequency_error(truth, grain, mask) < 1.3 * expected
    yy, xx = np.mgrid[:96, :96]
    bumps = lambda cy, cx: 0.05 * np.exp(-((yy - cy) ** 2 + (xx - cx) ** 2) / (2 * 6.0 ** 2))[..., None]  # noqa: E731
    blotched = truth + bumps(30, 40) - bumps(70, 60)
    assert low_frequency_error(truth, blotched, mask) > 0.5 * np.sqrt(np.mean((blotched - truth) ** 2)) / 0.5
    assert mottle_kept(truth, blotched + 0.2 * (grain - truth), blotched, mask) > 0.9
    assert abs(mottle_kept(truth, truth + bumps(30, 70) - bumps(70, 20), blotched, mask)) < 0.5


@pytest.mark.parametrize("bench", ["denoise", "textures"])
def test_a_frame_size_below_one_is_an_error_naming_size(bench, capsys):
    """Before any scene is built: exit 2, naming the benches' own --size (the frame loop's
    check would name a --width these benches do not take)."""
    from pipeline.cli import main as cli_main

    assert cli_main(["bench", bench, "--size", "0"]) == 2
    assert "--size 0 must be at least 1" in capsys.readouterr().err
