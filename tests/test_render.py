"""The renderer, tested by rendering: camera and light import from USD, the
per-frame update through mi.traverse, EXR output and resume.

Renders are tiny (≤ 64×64, few spp) so the file runs in well under a minute.
"""

from __future__ import annotations

import math
import os
from pathlib import Path

import numpy as np
import pytest

from pipeline.output import image_io
from pipeline.render.frame_loop import RenderOptions, frame_path, parse_frame_range, render_shot
from pipeline.shot.data import ShotError
from pipeline.shot.reader import read_shot
from rig.errors import RigError
from shot_builders import tiny_shot

REPO = Path(__file__).resolve().parents[1]
DEFAULT_SHOT = REPO / "scenes" / "default.usda"


def test_read_shot_camera_lights_settings(tmp_path):
    shot = read_shot(tiny_shot(tmp_path / "tiny.usda"))
    assert (shot.frame_start, shot.frame_end, shot.fps) == (1, 3, 24.0)
    assert (shot.width, shot.height, shot.spp) == (32, 24, 4)
    assert shot.camera.fov_x == pytest.approx(math.degrees(2 * math.atan(18.0 / 50.0)))
    assert shot.camera.world_from_camera.shape == (3, 4, 4)
    np.testing.assert_allclose(shot.camera.world_from_camera[0][:3, 3], [0, 0, 12])
    (sun,) = shot.lights
    assert sun.kind == "DistantLight"
    # 6500 K is (nearly) the D65 white of the working space: a neutral light.
    rgb = np.array(sun.rgb) / 2.0
    assert np.all(np.abs(rgb - 1.0) < 0.08), rgb


def test_unknown_setting_is_an_error_naming_the_key(tmp_path):
    path = tiny_shot(tmp_path / "typo.usda", extra_setting="facerender:sampels")
    with pytest.raises(ShotError, match=r"typo\.usda.*/Render/Settings.*facerender:sampels"):
        read_shot(path)


def test_malformed_and_missing_shot_files(tmp_path):
    bad = tmp_path / "bad.usda"
    bad.write_text("#usda 1.0\ndef Xform \"A\" {\n  float x = \n")
    with pytest.raises(RigError, match=r"bad\.usda: cannot open as a USD stage"):
        read_shot(bad)
    with pytest.raises(RigError, match=r"missing\.usda: file not found"):
        read_shot(tmp_path / "missing.usda")


@pytest.mark.parametrize("text,expected", [("5", (5, 5)), ("1-48", (1, 48)), (" 2-3 ", (2, 3))])
def test_parse_frame_range(text, expected):
    assert parse_frame_range(text) == expected


@pytest.mark.parametrize("text", ["10-1", "1-x", "", "1-2-3"])
def test_parse_frame_range_rejects_nonsense(text):
    with pytest.raises(ValueError):
        parse_frame_range(text)


def _coverage_centroid(alpha: np.ndarray) -> tuple[float, float]:
    ys, xs = np.nonzero(alpha > 0.5)
    assert len(xs) > 0, "nothing rendered"
    return float(xs.mean()), float(ys.mean())


def test_camera_convention_and_per_frame_update(tmp_path):
    """A quad at +X must appear on the image's right; a joint rising in +Y
    moves it up the image frame by frame (rows count down from the top)."""
    shot = tiny_shot(tmp_path / "tiny.usda", quad_x=2.0, rise=1.5)
    results = render_shot(shot, tmp_path / "out", RenderOptions(progress=False))
    assert [r.frame for r in results] == [1, 2, 3] and not any(r.skipped for r in results)
    centroids = []
    for r in results:
        rgba, _, spec = image_io.read_exr_layers(r.path)
        assert rgba.shape == (24, 32, 4)
        centroids.append(_coverage_centroid(rgba[..., 3]))
        lit = rgba[..., :3][rgba[..., 3] > 0.5]
        assert lit.min() > 0.01, "the lit quad should not be black"
    xs = [c[0] for c in centroids]
    ys = [c[1] for c in centroids]
    assert all(x > 16 for x in xs), xs  # right half
    assert ys[0] > ys[1] > ys[2], ys  # moving up


def test_exr_contract_and_resume(tmp_path):
    shot = tiny_shot(tmp_path / "tiny.usda")
    out = tmp_path / "out"
    render_shot(shot, out, RenderOptions(progress=False))
    exr = frame_path(out, "tiny", 2)
    rgba, layers, spec = image_io.read_exr_layers(exr)
    names = tuple(spec.channelnames)
    formats = dict(zip(names, (str(f) for f in spec.channelformats)))
    assert names[:4] == ("R", "G", "B", "A") and all(formats[c] == "half" for c in "RGBA")
    assert set(layers) == {"albedo", "N", "Z", "P", "uv", "objectId", "materialId", "blush", "wrinkle"}
    assert formats["Z"] == formats["P.X"] == formats["objectId"] == "float" and formats["albedo.R"] == "half"
    assert spec.getattribute("compression") == "zip"
    assert spec.getattribute("facerender:frame") == 2
    assert spec.getattribute("framesPerSecond") == (24, 1)
    assert len(spec.getattribute("chromaticities")) == 8
    assert spec.getattribute("facerender:quality") == "preview" and spec.getattribute("facerender:version")
    assert spec.getattribute("facerender:objectIds") == "1=/Char/Quad"
    # the quad: covered pixels have its id and a depth about the camera distance (12)
    covered = rgba[..., 3] > 0.99
    empty = rgba[..., 3] == 0
    assert covered.any() and np.all(layers["objectId"][covered] == 1)
    # the data layers take one sample per pixel: at the quad's edge it may hit where the beauty's missed
    assert np.mean(layers["objectId"][empty] == 0) > 0.95
    assert np.all(np.abs(layers["Z"][covered] - 12.0) < 1.0)
    assert frame_path(out, "tiny", 2, "png").is_file()
    assert not [p for p in os.listdir(out) if p.startswith(".")], "temporary files left behind"

    # Rerun: nothing to do. Truncate frame 2: only frame 2 renders again.
    again = render_shot(shot, out, RenderOptions(progress=False))
    assert all(r.skipped for r in again)
    data = exr.read_bytes()
    exr.write_bytes(data[: len(data) // 2])
    assert not image_io.image_is_complete(exr)
    third = render_shot(shot, out, RenderOptions(progress=False))
    assert [r.frame for r in third if not r.skipped] == [2]
    rerendered, _, _ = image_io.read_exr_layers(exr)
    np.testing.assert_array_equal(rerendered, rgba)  # same seed, box filter: bit-identical
    # Other settings (more samples): the finished frames do not match, so all render again.
    fourth = render_shot(shot, out, RenderOptions(spp=6, progress=False))
    assert not any(r.skipped for r in fourth)


def test_frames_outside_the_shot_are_rejected(tmp_path):
    shot = tiny_shot(tmp_path / "tiny.usda")
    with pytest.raises(ShotError, match="outside the shot's range"):
        render_shot(shot, tmp_path / "out", RenderOptions(frames=(2, 9), progress=False))


@pytest.mark.skipif(not DEFAULT_SHOT.is_file(), reason="scenes/default.usda not authored yet")
def test_default_shot_renders_the_face(tmp_path):
    """Two tiny frames of the real default shot: the face covers the centre,
    the frames differ (the performance moves), the background is empty."""
    # one job of both frames: one scene build, the second frame through the per-frame update
    neutral, smiling = render_shot(DEFAULT_SHOT, tmp_path, RenderOptions(frames=(1, 16), width=48, height=48, spp=2,
                                                                          progress=False, preview=False))
    assert (neutral.frame, smiling.frame) == (1, 16)
    first, _, _ = image_io.read_exr_layers(neutral.path)
    last, _, _ = image_io.read_exr_layers(smiling.path)
    assert first[24, 24, 3] == 1.0 and first[0, 0, 3] == 0.0
    assert 0.15 < first[..., 3].mean() < 0.9
    assert np.abs(first[..., :3] - last[..., :3]).mean() > 1e-3


def test_render_settings_naming_a_non_camera_is_an_error(tmp_path):
    from pxr import Usd

    path = tiny_shot(tmp_path / "tiny.usda")
    stage = Usd.Stage.Open(str(path))
    stage.GetPrimAtPath("/Render/Settings").GetRelationship("camera").SetTargets(["/Sun"])
    stage.Save()
    with pytest.raises(ShotError, match=r"tiny\.usda: /Sun: the render settings' camera does not name a Camera prim"):
        read_shot(path)
