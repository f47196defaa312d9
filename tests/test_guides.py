"""final's denoiser guides that look past the see-through layers (pipeline.scene.guides), in the
frame loop: rendered for a denoised final frame only, used by OIDN, never written, and no kernel
compiled for them after the first frame."""

from __future__ import annotations

import numpy as np
from pxr import Usd

from pipeline.output.image_io import read_exr_layers
from pipeline.render.frame_loop import RenderOptions, ShotRenderer, finish_layers
from pipeline.scene.build import build_scene
from pipeline.scene.denoise import denoise
from pipeline.scene.guides import look_through_guides
from pipeline.scene.handle import DENOISE_GUIDES
from kernel_history import render_recording_kernels
from test_sampling import _see_through_shot


def _covered_card(tmp_path, last_frame=1):
    shot = _see_through_shot(tmp_path / "covered.usda", layers=2)
    stage = Usd.Stage.Open(str(shot))
    stage.SetEndTimeCode(last_frame)
    stage.GetRootLayer().Save()
    return shot


def _handle(shot, quality, denoise_on):
    renderer = ShotRenderer(shot, RenderOptions(frames=(1,), progress=False, quality=quality, denoise=denoise_on,
                                                spp=8))
    renderer.prepare([1])
    handle = build_scene(renderer.shot, renderer._rigs)
    handle.set_frame(renderer.evaluate([1], check=False), 0, 0)
    return renderer, handle


def test_final_denoised_frames_get_look_through_guides_and_oidn_uses_them(tmp_path):
    """At final with denoise the layers carry the look-through guides (the card's 0.18 behind
    the clear layers, where the first-hit albedo AOV shows the layer's, black at final); the denoised
    beauty is OIDN's with them and cleanAux, bit for bit; they are not written. Preview and
    undenoised final frames do not render them."""
    shot = _covered_card(tmp_path)
    renderer, handle = _handle(shot, "final", True)
    rgba, layers = handle.render_layers(5, ("albedo", "N"))
    middle = (slice(12, 18), slice(6, 12))
    assert layers["albedo"][middle].max() < 0.05  # the first-hit AOV: the clear layer's, not the card's
    np.testing.assert_allclose(layers[DENOISE_GUIDES["albedo"]][middle], 0.18, atol=0.005)
    np.testing.assert_array_equal(layers[DENOISE_GUIDES["albedo"]], look_through_guides(handle, 5, 8)["albedo"])
    out_rgba, out, _ = finish_layers(renderer.shot, handle, rgba, layers)
    expected = denoise(np.maximum(rgba[..., :3], 0.0), layers[DENOISE_GUIDES["albedo"]], layers[DENOISE_GUIDES["N"]],
                       clean_aux=True)
    assert out_rgba[..., :3].tobytes() == expected.tobytes()
    assert not set(DENOISE_GUIDES.values()) & set(out)
    for quality, denoise_on in (("preview", True), ("final", False)):
        _, other = _handle(shot, quality, denoise_on)
        assert not set(DENOISE_GUIDES.values()) & set(other.render_layers(5, ("albedo", "N"))[1])


def test_no_kernel_is_compiled_after_the_first_final_denoised_frame(tmp_path):
    """Frames 2 and 3 of a denoised final shot reuse frame 1's kernels, the look-through pass's
    included (its seed changes every frame); the EXR has no look-through layer."""
    shot = _covered_card(tmp_path, last_frame=3)
    renderer = ShotRenderer(shot, RenderOptions(progress=False, preview=False, quality="final", denoise=True, spp=8))
    renderer.render([1], tmp_path / "out")
    results, history, new = render_recording_kernels(renderer, [2, 3], tmp_path / "out")
    assert all(r.ok for r in results), [r.error for r in results]
    assert history, "no kernels launched: the history does not record"
    assert new == [], [(e.get("hash"), e.get("size")) for e in new]
    exr = sorted((tmp_path / "out").rglob("*.exr"))[-1]
    _, layers, _ = read_exr_layers(exr)
    assert "noisy" in layers and not any(name.startswith("denoise.") for name in layers)


def test_guides_in_passes_are_the_same_bits_each_run(tmp_path, monkeypatch):
    """A frame too big for one pass goes in several (here 24² x 8 spp in passes of 3, 3, 2
    samples): the card's albedo still, and the same bits on a second run (fixed-order sums)."""
    import pipeline.scene.guides as guides

    _, handle = _handle(_covered_card(tmp_path), "final", True)
    monkeypatch.setattr(guides, "PASS_LANES", 24 * 24 * 3)
    first, again = look_through_guides(handle, 9, 8), look_through_guides(handle, 9, 8)
    assert first["albedo"].tobytes() == again["albedo"].tobytes() and first["N"].tobytes() == again["N"].tobytes()
    np.testing.assert_allclose(first["albedo"][12:18, 6:12], 0.18, atol=0.005)
