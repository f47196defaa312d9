"""``facerender bench denoise``'s guides that look through see-through layers, on a rendered card."""

from __future__ import annotations

import numpy as np
import pytest

from pipeline.bench.bench_denoise import face_regions, look_through_guides
from pipeline.render.frame_loop import RenderOptions, ShotRenderer
from pipeline.scene.build import build_scene
from test_sampling import _see_through_shot


def test_look_through_guides_see_the_card_behind_clear_layers(tmp_path):
    """A grey card (albedo 0.18) behind two fully clear cards (albedo 0.5, opacity 0):
    Mitsuba's first-hit albedo guide shows the clear layer's 0.5 (a ``mask`` reports its
    layer's diffuse reflectance, whatever its opacity), the look-through guide the card:
    its albedo and its normal (facing the camera, +z)."""
    shot = _see_through_shot(tmp_path / "covered.usda", layers=2)
    renderer = ShotRenderer(shot, RenderOptions(frames=(1,), progress=False, quality="preview"))
    renderer.prepare([1])
    handle = build_scene(renderer.shot, renderer._rigs)
    handle.set_frame(renderer.evaluate([1], check=False), 0, 0)
    middle = (slice(12, 18), slice(6, 12))  # the lower left: the softbox (upper right) is in the guides
    first_hit = handle.render_guides(3, 4, ("albedo", "N"))
    through = look_through_guides(handle, 3, 4)
    np.testing.assert_allclose(first_hit["albedo"][middle], 0.5, atol=0.005)
    assert through["albedo"].shape == (24, 24, 3)
    np.testing.assert_allclose(through["albedo"][middle], 0.18, atol=0.005)
    np.testing.assert_allclose(through["N"][middle].reshape(-1, 3), np.tile([0.0, 0.0, 1.0], (36, 1)), atol=1e-3)


def test_face_regions_lie_inside_the_frame():
    regions = face_regions((96, 96, 3))
    assert set(regions) == {"forehead", "brows", "eyes", "cheek"}
    for rows, cols in regions.values():
        assert 0 <= rows.start < rows.stop <= 96 and 0 <= cols.start < cols.stop <= 96
