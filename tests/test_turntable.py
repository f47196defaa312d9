"""`facerender turntable`: the authored USD shot, the frames the normal renderer
makes from it, the contact sheet and the MP4.

One tiny render of the ICT asset (48×48, 4 frames, 2 spp, joy held) is shared
by the module; everything else authors USD or reuses those frames.
"""

from __future__ import annotations

import math
import shutil

import numpy as np
import pytest

from pipeline import turntable as tt
from pipeline.cli import EXIT_BAD_INPUT, main
from pipeline.output.image_io import read_image
from pipeline.shot.reader import read_shot
from rig.errors import RigError
from shading.colour import linear_to_display

FRAMES, SIZE, SPP, TILE = 4, 48, 2, 24
OPTIONS = tt.TurntableOptions(frames=FRAMES, resolution=(SIZE, SIZE), spp=SPP, expressions=(("joy", 1.0),),
                              tile=TILE, progress=False)
CLI_ARGS = ["--frames", str(FRAMES), "--resolution", str(SIZE), "--spp", str(SPP), "--expression", "joy"]


@pytest.fixture(scope="module")
def rendered(ict_asset, tmp_path_factory):
    out = tmp_path_factory.mktemp("turntable")
    return tt.turntable(ict_asset, out, OPTIONS)


def _rgba(path) -> np.ndarray:
    """(H, W, 4) R, G, B, A by channel name (frames may carry AOV channels too)."""
    pixels, spec = read_image(path)
    names = list(spec.channelnames)
    return pixels[..., [names.index(c) for c in "RGBA"]]


def _rest_bound(asset):
    """Head centre and size from the raw mesh points (the asset has no transforms above them)."""
    from pxr import Usd, UsdGeom

    stage = Usd.Stage.Open(str(asset))
    pts = np.concatenate([np.asarray(UsdGeom.Mesh(p).GetPointsAttr().Get())
                          for p in stage.Traverse() if p.IsA(UsdGeom.Mesh)])
    lo, hi = pts.min(0), pts.max(0)
    return (lo + hi) / 2, hi - lo


def test_frames_exist_and_a_rerun_resumes(rendered, ict_asset):
    names = [p.name for p in rendered.frames]
    assert names == [f"ict_face_turntable.{f:04d}.exr" for f in range(1, FRAMES + 1)]
    assert all(p.exists() and p.with_suffix(".png").exists() for p in rendered.frames)
    assert rendered.rendered == FRAMES
    again = tt.turntable(ict_asset, rendered.shot.parent, OPTIONS)
    assert (again.rendered, again.skipped) == (0, FRAMES)


def test_camera_circles_the_head_at_the_framing_distance(rendered, ict_asset):
    shot = read_shot(rendered.shot)
    centre, size = _rest_bound(ict_asset)
    cam = shot.camera.world_from_camera
    assert cam.shape == (FRAMES, 4, 4)
    tan_y = math.tan(math.radians(shot.camera.fov_x) / 2) * shot.height / shot.width
    radius = size[1] / (2 * tt.FRAMING * tan_y)  # the head's height is 70% of the frame height
    pos = cam[:, :3, 3]
    np.testing.assert_allclose(np.linalg.norm(pos - centre, axis=1), radius, rtol=1e-5)
    np.testing.assert_allclose(pos[:, 1], centre[1], atol=1e-4)  # a horizontal circle at the centre's height
    angles = np.degrees(np.arctan2(pos[:, 0] - centre[0], pos[:, 2] - centre[2])) % 360
    np.testing.assert_allclose(angles, [0, 90, 180, 270], atol=1e-6)  # one full turn, starting in front
    forward = -cam[:, :3, 2]  # USD cameras look down -Z
    np.testing.assert_allclose(forward, (centre - pos) / radius, atol=1e-6)
    assert (shot.width, shot.height, shot.spp) == (SIZE, SIZE, SPP)
    assert {light.kind for light in shot.lights} == {"RectLight", "SphereLight", "DomeLight"}


def test_each_frame_shows_the_face_and_the_view_changes(rendered):
    frames = [_rgba(p) for p in rendered.frames]
    for f, px in enumerate(frames, start=1):
        alpha = px[..., 3]
        rows = np.flatnonzero(alpha.max(axis=1) > 0.5)
        assert rows.size, f"frame {f} has no silhouette"
        # the head spans about FRAMING of the height (perspective makes the near side a bit larger)
        assert 0.6 <= (rows[-1] - rows[0] + 1) / SIZE <= 0.9, f"frame {f}: head spans rows {rows[[0, -1]]}"
    for f in range(1, FRAMES):
        a, b = frames[f - 1], frames[f]
        assert np.abs(a - b).mean() > 0.01, f"frames {f} and {f + 1} look the same"


def test_contact_sheet_tiles_are_the_downscaled_frames(rendered):
    sheet, _ = read_image(rendered.contact_sheet)
    assert sheet.shape == (TILE, FRAMES * TILE, 3)  # 4 frames: one row (fewer than 8 per row)
    for i, p in enumerate(rendered.frames):
        rgb = _rgba(p)[..., :3].astype(np.float64)
        box = rgb.reshape(TILE, 2, TILE, 2, 3).mean(axis=(1, 3))  # 2×2 area average, linear light
        tile = np.round(sheet[:, i * TILE:(i + 1) * TILE] * 255)
        assert np.abs(tile - linear_to_display(box)).max() <= 1, f"tile {i} is not frame {i + 1}"


def test_contact_sheet_wraps_rows_and_leaves_spare_cells_black(rendered, tmp_path):
    path = tt.contact_sheet(rendered.frames, tmp_path / "sheet.png", columns=3, tile=16)
    sheet, _ = read_image(path)
    assert sheet.shape == (2 * 16, 3 * 16, 3)
    assert sheet[16:, 16:].max() == 0  # cells 5 and 6 are empty
    assert sheet[16:, :16].max() > 0  # frame 4 starts the second row


def test_mp4_has_every_frame(rendered):
    import imageio_ffmpeg

    movie = rendered.movie
    assert movie is not None and movie.stat().st_size > 0, rendered.movie_note
    assert imageio_ffmpeg.count_frames_and_secs(str(movie))[0] == FRAMES
    reader = imageio_ffmpeg.read_frames(str(movie))
    meta = next(reader)
    reader.close()
    assert meta["codec"] == "h264" and meta["pix_fmt"].startswith("yuv420p")
    assert meta["size"] == (SIZE, SIZE) and meta["fps"] == 24.0


def test_cli_resumes_and_says_when_the_mp4_is_skipped(rendered, ict_asset, tmp_path, monkeypatch, capsys):
    out = tmp_path  # as deep as the fixture's folder, so the layer's relative asset path is the same
    shutil.copytree(rendered.shot.parent, out, dirs_exist_ok=True)
    (out / "ict_face_turntable.mp4").unlink()
    monkeypatch.setattr(tt, "encoder", lambda: (None, "imageio-ffmpeg is not installed"))
    assert main(["-q", "turntable", str(ict_asset), "-o", str(out)] + CLI_ARGS) == 0
    text = capsys.readouterr().out
    assert "0 frame(s) rendered, 4 already complete" in text
    assert "MP4 skipped: imageio-ffmpeg is not installed" in text
    assert not (out / "ict_face_turntable.mp4").exists()


def test_bad_expression_names_it_and_its_neighbours(ict_asset, tmp_path, capsys):
    with pytest.raises(RigError, match=r"no control 'jyo' \(did you mean 'joy'\?\)"):
        tt.author_turntable(ict_asset, tmp_path, tt.TurntableOptions(expressions=(("jyo", 1.0),)))
    with pytest.raises(RigError, match="computes 'joyMix' by the expression"):
        tt.author_turntable(ict_asset, tmp_path, tt.TurntableOptions(expressions=(("joyMix", 1.0),)))
    with pytest.raises(RigError, match=r"joy=2 is outside the control's range \[0, 1\]"):
        tt.author_turntable(ict_asset, tmp_path, tt.TurntableOptions(expressions=(("joy", 2.0),)))
    assert main(["-q", "turntable", str(ict_asset), "-o", str(tmp_path), "--expression", "angr=0.5"]) \
        == EXIT_BAD_INPUT
    err = capsys.readouterr().err
    assert "'angr'" in err and "'anger'" in err and "ict_face.usdc" in err
    assert not list(tmp_path.glob("*.exr"))


def test_missing_input_is_a_clear_error(tmp_path, capsys):
    missing = tmp_path / "no_such_asset.usdc"
    assert main(["-q", "turntable", str(missing), "-o", str(tmp_path / "out")]) == EXIT_BAD_INPUT
    err = capsys.readouterr().err
    assert str(missing) in err and "no such shot or asset file" in err


def test_expression_and_resolution_arguments():
    assert tt.parse_expression("joy") == ("joy", 1.0)
    assert tt.parse_expression("AU12_L=0.7") == ("AU12_L", 0.7)
    assert tt.parse_resolution("512") == (512, 512)
    assert tt.parse_resolution("640x360") == (640, 360)
    for bad in ("joy=much", "=1", "joy=nan"):
        with pytest.raises(ValueError, match="--expression"):
            tt.parse_expression(bad)
    for bad in ("0", "wide", "1x2x3"):
        with pytest.raises(ValueError, match="--resolution"):
            tt.parse_resolution(bad)


def test_the_held_expression_is_keyed_on_the_controls(rendered):
    from pxr import Usd

    stage = Usd.Stage.Open(str(rendered.shot))
    attr = stage.GetPrimAtPath("/Turntable/Character/Controls").GetAttribute("facerender:dof:joy")
    assert [attr.Get(f) for f in range(1, FRAMES + 1)] == [1.0] * FRAMES


def test_head_mode_turns_the_head_through_its_controls(ict_asset, tmp_path):
    """The facs rig's head yaw is computed from AU51 (left) and AU52 (right):
    those are keyed, one swing each, and the camera stays put."""
    from pxr import Usd

    path, _ = tt.author_turntable(ict_asset, tmp_path, tt.TurntableOptions(frames=8, mode="head"))
    assert path.name == "ict_face_headturn.usda"
    stage = Usd.Stage.Open(str(path))
    controls = stage.GetPrimAtPath("/Turntable/Character/Controls")
    left = [controls.GetAttribute("facerender:dof:AU51").Get(f) for f in range(1, 9)]
    right = [controls.GetAttribute("facerender:dof:AU52").Get(f) for f in range(1, 9)]
    np.testing.assert_allclose(left, [0, 0.7071068, 1, 0.7071068, 0, 0, 0, 0], atol=1e-6)
    np.testing.assert_allclose(right, [0, 0, 0, 0, 0, 0.7071068, 1, 0.7071068], atol=1e-6)
    cam = read_shot(path).camera.world_from_camera
    assert np.allclose(cam, cam[0])
    with pytest.raises(ValueError, match="AU51"):
        tt.author_turntable(ict_asset, tmp_path, tt.TurntableOptions(mode="head", expressions=(("AU51", 1.0),)))


def test_head_mode_without_a_head_turn_control_says_so(tmp_path):
    from pipeline.shot.data import ShotError
    from shot_builders import tiny_shot

    shot = tiny_shot(tmp_path / "tiny.usda")
    with pytest.raises(ShotError, match="no head-turn control.*use --mode orbit"):
        tt.author_turntable(shot, tmp_path / "out", tt.TurntableOptions(mode="head"))


def test_a_shot_keeps_its_lights_and_settings(tmp_path):
    from conftest import REPO

    shot_file = REPO / "scenes" / "default.usda"
    path, _ = tt.author_turntable(shot_file, tmp_path, tt.TurntableOptions(frames=4, resolution=(32, 32)))
    original, turn = read_shot(shot_file), read_shot(path)
    assert [light.path for light in turn.lights] == [light.path for light in original.lights]
    assert (turn.spp, turn.max_depth, turn.fps) == (original.spp, original.max_depth, original.fps)
    assert (turn.width, turn.height, turn.frame_start, turn.frame_end) == (32, 32, 1, 4)
    assert turn.camera.path == "/Turntable/Camera"


def test_a_changed_turntable_removes_its_stale_frames(ict_asset, tmp_path):
    path, changed = tt.author_turntable(ict_asset, tmp_path, tt.TurntableOptions(frames=4))
    assert changed
    stale = [tmp_path / "ict_face_turntable.0003.exr", tmp_path / "ict_face_turntable.0012.png"]
    other = tmp_path / "someone_else.0003.exr"
    for p in stale + [other]:
        p.write_bytes(b"x")
    assert tt.author_turntable(ict_asset, tmp_path, tt.TurntableOptions(frames=4)) == (path, False)
    assert all(p.exists() for p in stale)  # same layer: frames are kept for the renderer to resume
    assert tt.author_turntable(ict_asset, tmp_path, tt.TurntableOptions(frames=4, expressions=(("anger", 1.0),)))[1]
    assert not any(p.exists() for p in stale) and other.exists()
    assert "facerender:dof:anger" in path.read_text()


def test_preview_quality_is_asked_for_when_the_renderer_knows_it(rendered):
    from pipeline.shot.settings import SETTING_DEFAULTS

    text = rendered.shot.read_text()
    assert ('facerender:quality = "preview"' in text) == ("facerender:quality" in SETTING_DEFAULTS)
