"""HDRI environments and `facerender lookdev`: the DomeLight's orientation seen in renders,
the grey and chrome balls against their analytic values, the contact sheet, bad HDRIs.

Every render is tiny (16²–64², a few spp) and goes through the project's own path: a USD
DomeLight read by the shot reader, turned into Mitsuba's envmap by pipeline/scene/emitters.py.
"""

from __future__ import annotations

import math
import re
import warnings
from pathlib import Path

import numpy as np
import pytest
from pxr import Sdf, Usd, UsdGeom, UsdLux

from pipeline.cli import main
from pipeline.lookdev import BALL_FRAME, DOME_PRIM, GREY_ALBEDO, committed_hdris, render_balls, sheet_layout
from pipeline.output import image_io
from pipeline.render.frame_loop import RenderOptions, ShotRenderer
from pipeline.shot.data import ShotError
from pipeline.shot.environment import read_latlong
from pipeline.shot.reader import read_shot
from rig.backend import dr
from shot_builders import tiny_shot

BALL_PX = 64


def _directions(h: int) -> np.ndarray:
    """(h, 2h, 3) world directions of a latlong's pixel centres, OpenEXR's layout
    (written out independently of the code under test: left edge longitude +π, centre +Z)."""
    v, u = np.meshgrid((np.arange(h) + 0.5) / h, (np.arange(2 * h) + 0.5) / (2 * h), indexing="ij")
    lat, lon = math.pi * (0.5 - v), math.pi * (1.0 - 2.0 * u)
    return np.stack([np.cos(lat) * np.sin(lon), np.sin(lat), np.cos(lat) * np.cos(lon)], axis=-1)


def _write_latlong(path: Path, rgb: np.ndarray) -> Path:
    """An RGB float EXR, written by OpenImageIO itself (the project's writer refuses NaN, rightly)."""
    import OpenImageIO as oiio

    h, w, _ = rgb.shape
    out = oiio.ImageOutput.create(str(path))
    assert out.open(str(path), oiio.ImageSpec(w, h, 3, "float")), oiio.geterror()
    assert out.write_image(np.ascontiguousarray(rgb, dtype=np.float32)), out.geterror()
    out.close()
    return path


def _spot(path: Path, direction, h: int = 64, radius_deg: float = 8.0) -> Path:
    """A dark latlong (0.05) with a bright disc (50) around ``direction``."""
    d = np.asarray(direction, np.float64) / np.linalg.norm(direction)
    inside = _directions(h) @ d > math.cos(math.radians(radius_deg))
    return _write_latlong(path, np.where(inside[..., None], 50.0, 0.05) * np.ones(3))


def _constant(path: Path, rgb, h: int = 16) -> Path:
    return _write_latlong(path, np.broadcast_to(np.asarray(rgb, np.float64), (h, 2 * h, 3)).copy())


def _dome_shot(path: Path, texture: Path, rotate_y=0.0) -> Path:
    """tiny_shot lit only by a DomeLight with ``texture``, turned by ``rotate_y`` degrees
    about +Y (a number, or {frame: degrees} keys for an animated dome)."""
    tiny_shot(path)
    stage = Usd.Stage.Open(str(path))
    stage.RemovePrim("/Sun")
    dome = UsdLux.DomeLight.Define(stage, "/Dome")
    dome.CreateTextureFileAttr(Sdf.AssetPath(str(texture)))
    op = UsdGeom.Xformable(dome).AddRotateYOp()
    for frame, angle in (rotate_y.items() if isinstance(rotate_y, dict) else [(None, rotate_y)]):
        op.Set(float(angle), frame) if frame is not None else op.Set(float(angle))
    stage.Save()
    return path


def _read(path):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return read_shot(path)


def _ball_pixels(size: int, inner: float = 0.9) -> tuple[np.ndarray, np.ndarray]:
    """(mask, normals): the pixels whose centre lies within ``inner`` of the ball's radius,
    and their camera-space normals (x right, y up, z towards the camera), for the ball
    cameras' framing of ±BALL_FRAME radii."""
    c = ((np.arange(size) + 0.5) / size * 2 - 1) * BALL_FRAME
    x, y = np.meshgrid(c, -c)
    r2 = x * x + y * y
    normals = np.stack([x, y, np.sqrt(np.clip(1 - r2, 0, None))], axis=-1)
    return r2 < inner ** 2, normals


def _brightest_reflection(chrome: np.ndarray) -> np.ndarray:
    """The world direction a mirror ball reflects at its brightest pixel (camera looking down -Z)."""
    lum = chrome.sum(axis=-1)
    y, x = np.unravel_index(np.argmax(lum), lum.shape)
    _, normals = _ball_pixels(chrome.shape[0])
    n, view = normals[y, x], np.array([0.0, 0.0, 1.0])
    return 2 * n.dot(view) * n - view


def _angle(a, b) -> float:
    a, b = np.asarray(a) / np.linalg.norm(a), np.asarray(b) / np.linalg.norm(b)
    return math.degrees(math.acos(np.clip(a.dot(b), -1, 1)))


def test_rotating_the_dome_prim_rotates_the_environment_in_the_render(tmp_path):
    """A bright spot towards (-1, 0.3, 1); the DomeLight prim turned 90° about +Y carries it to
    (1, 0.3, 1). The chrome ball's brightest pixel, read back as a reflected direction, moves
    by the same 90° and lands where the spot is (within the ball's pixel size, ~5°)."""
    spot = np.array([-1.0, 0.3, 1.0])
    tex = _spot(tmp_path / "spot.exr", spot)
    seen = {}
    for angle in (0.0, 90.0):
        shot = _read(_dome_shot(tmp_path / f"dome{angle:g}.usda", tex, angle))
        _, chrome = render_balls(shot, BALL_PX, 8)
        seen[angle] = _brightest_reflection(chrome)
    turned = np.array([spot[2], spot[1], -spot[0]])  # Ry(90°): x' = z, z' = -x
    assert _angle(seen[0.0], spot) < 8, seen[0.0]
    assert _angle(seen[90.0], turned) < 8, seen[90.0]
    assert abs(_angle(seen[0.0] * [1, 0, 1], seen[90.0] * [1, 0, 1]) - 90) < 8  # the turn, in azimuth


def test_an_animated_dome_turns_per_frame_through_traverse_without_new_kernels(tmp_path):
    """A bright +Z half faces the camera-facing quad at frame 1; keyed to 180° at frame 3 it
    faces away. Frames 2 and 3 are reached by per-frame writes and compile no kernel."""
    tex = _write_latlong(tmp_path / "half.exr", np.where((_directions(32)[..., 2] > 0)[..., None], 4.0, 0.02)
                         * np.ones(3))
    path = _dome_shot(tmp_path / "spin.usda", tex, {1: 0.0, 3: 180.0})
    (dome,) = _read(path).lights
    assert dome.animated
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        renderer = ShotRenderer(path, RenderOptions(width=32, height=24, spp=4, aovs=(), denoise=False,
                                                    preview=False, progress=False, force=True))
        (first,) = renderer.render([1], tmp_path / "out", preview=False)
        was = dr.flag(dr.JitFlag.KernelHistory)
        dr.set_flag(dr.JitFlag.KernelHistory, True)
        try:
            dr.kernel_history_clear()
            later = renderer.render([2, 3], tmp_path / "out", preview=False)
            history = dr.kernel_history([dr.KernelType.JIT])
        finally:
            dr.set_flag(dr.JitFlag.KernelHistory, was)
    compiled = [k for k in history if not k.get("cache_hit", True)]
    assert history and not compiled, f"{len(compiled)} kernel(s) compiled after frame 1"

    def lit(result):
        rgba = image_io.read_exr_layers(result.path)[0].astype(np.float64)
        return float(rgba[..., :3][rgba[..., 3] > 0.5].mean())

    assert lit(first) > 0.5 and lit(later[1]) < 0.15, (lit(first), lit(later[1]))


def test_grey_ball_is_018_L_and_chrome_is_L_under_a_constant_environment(tmp_path):
    """Under a constant radiance L a Lambertian ball of albedo ρ has radiance ρ·L everywhere
    (its own interreflection is nil: a convex ball sees only sky), and a perfect mirror L."""
    radiance = np.array([0.5, 1.0, 2.0])
    shot = _read(_dome_shot(tmp_path / "flat.usda", _constant(tmp_path / "flat.exr", radiance)))
    grey, chrome = render_balls(shot, 32, 16)
    inside, _ = _ball_pixels(32)
    np.testing.assert_allclose(grey[inside].mean(axis=0), GREY_ALBEDO * radiance, rtol=0.02)
    assert np.abs(grey[inside] / (GREY_ALBEDO * radiance) - 1).max() < 0.25  # no dark or hot region either
    np.testing.assert_allclose(chrome[inside], np.broadcast_to(radiance, chrome[inside].shape), rtol=0.01)
    corner = ~_ball_pixels(32, inner=1.05)[0]
    assert grey[corner].max() == 0 and chrome[corner].max() == 0  # the environment is hidden from the camera


def test_chrome_ball_reflects_sky_above_and_ground_below(tmp_path):
    """A sky of 1 over a ground of 0: the mirror's upper half (normals up, reflecting upwards)
    is bright, its lower half dark; the grey ball is brighter on top, as a sky-lit ball is."""
    tex = _write_latlong(tmp_path / "sky.exr", np.where((_directions(32)[..., 1] > 0)[..., None], 1.0, 0.0)
                         * np.ones(3))
    grey, chrome = render_balls(_read(_dome_shot(tmp_path / "sky.usda", tex)), 32, 16)
    inside, normals = _ball_pixels(32, inner=0.8)
    up, down = inside & (normals[..., 1] > 0.1), inside & (normals[..., 1] < -0.1)
    assert chrome[up].min() > 0.95 and chrome[down].max() < 0.05
    assert grey[up].mean() > 2 * grey[down].mean()


def _sheet_shape(tiles: int, width: int, height: int) -> tuple[int, int]:
    rows, cols = sheet_layout(tiles)
    tile_h = height + width // 2 + max(8, width // 12)
    return rows * tile_h, cols * width


def test_lookdev_command_writes_one_tile_per_environment(tmp_path, capsys):
    """Four environments of four colours: a 2 × 3 sheet; each tile's grey ball has its
    environment's hue, the unused cells are black, and the shots light with the dome alone."""
    colours = {"red": (1.0, 0.05, 0.05), "green": (0.05, 1.0, 0.05), "blue": (0.05, 0.05, 1.0),
               "white": (1.0, 1.0, 1.0)}
    hdris = [str(_constant(tmp_path / f"{n}.exr", c)) for n, c in colours.items()]
    shot = tiny_shot(tmp_path / "tiny.usda")
    sheet = tmp_path / "sheet.png"
    code = main(["-q", "lookdev", str(shot), "--hdri", ",".join(hdris[:2]), "--hdri", hdris[2], "--hdri", hdris[3],
                 "--width", "16", "--height", "16", "--spp", "2", "-o", str(sheet)])
    assert code == 0, capsys.readouterr().err
    pixels, _ = image_io.read_image(sheet)
    assert pixels.shape[:2] == _sheet_shape(4, 16, 16) == (64, 48)
    tile_h = 16 + 8 + 8
    for i, (name, colour) in enumerate(colours.items()):
        r, c = divmod(i, 3)
        grey_ball = pixels[r * tile_h + 16:r * tile_h + 24, c * 16:c * 16 + 8, :3]
        mean = grey_ball.reshape(-1, 3).mean(axis=0)
        assert np.argmax(mean) == np.argmax(colour) and (name != "white" or np.ptp(mean) < 0.05), (name, mean)
        label = pixels[r * tile_h + 24:(r + 1) * tile_h, c * 16:(c + 1) * 16]
        assert label.max() > 0.5, name  # the name is written under the balls
    assert pixels[tile_h:, 16:].max() == 0  # cells 5 and 6 are empty
    work = tmp_path / "sheet.lookdev"
    tile_shot = _read(work / "tiny_red.usda")
    assert [(light.path, light.kind) for light in tile_shot.lights] == [(DOME_PRIM, "DomeLight")]
    assert "4 tiles: red, green, blue, white" in capsys.readouterr().out


@pytest.mark.parametrize("case", ["missing", "square", "nan"])
def test_bad_hdris_are_refused_before_anything_is_written(tmp_path, capsys, case):
    shot = tiny_shot(tmp_path / "tiny.usda")
    if case == "missing":
        hdri, expected = "nowhere", r"--hdri 'nowhere': no such environment; give a file or one of city, courtyard, "
    elif case == "square":
        hdri = str(_write_latlong(tmp_path / "square.exr", np.ones((16, 16, 3))))
        expected = rf"--hdri {hdri}: {DOME_PRIM}: inputs:texture:file '{hdri}' is 16x16: a latlong environment " \
                   "must be 2:1"
    else:
        img = np.ones((16, 32, 3))
        img[3, 7] = np.nan
        hdri = str(_write_latlong(tmp_path / "nan.exr", img))
        expected = rf"{DOME_PRIM}: inputs:texture:file '{hdri}' has 1 NaN or infinite pixel\(s\), the first at x=7, y=3"
    sheet = tmp_path / "sheet.png"
    assert main(["-q", "lookdev", str(shot), "--hdri", hdri, "-o", str(sheet)]) == 2
    err = capsys.readouterr().err
    assert err.startswith("facerender lookdev: error: ") and len(err.strip().splitlines()) == 1
    assert re.search(expected, err), err
    assert not sheet.exists() and not (tmp_path / "sheet.lookdev").exists()


def test_a_shot_with_a_nan_hdri_is_refused_when_read(tmp_path):
    img = np.ones((8, 16, 3))
    img[0, 0] = np.inf
    tex = _write_latlong(tmp_path / "inf.exr", img)
    with pytest.raises(ShotError, match=r"bad\.usda: /Dome: inputs:texture:file '.*inf\.exr' has 1 NaN or "
                                        r"infinite pixel\(s\), the first at x=0, y=0"):
        read_shot(_dome_shot(tmp_path / "bad.usda", tex))


def test_committed_hdris_are_latlong_with_their_licence():
    """The six committed environments read as 2:1 latlongs, finite, with no negative left
    (the raw files hold a few tiny negatives: forest reaches -0.0022), and their licence."""
    from pipeline.lookdev import HDRI_DIR

    assert committed_hdris() == ["city", "courtyard", "forest", "interior", "studio", "sunset"]
    for name in committed_hdris():
        pixels = read_latlong("test", DOME_PRIM, HDRI_DIR / f"{name}.exr")
        assert pixels.shape == (512, 1024, 3) and pixels.min() >= 0 and pixels.mean() > 0.1, name
    raw, _ = image_io.read_image(HDRI_DIR / "forest.exr")
    assert raw.min() < 0
    assert "CC0" in (HDRI_DIR / "LICENSE.txt").read_text() and "Greg Zaal" in (HDRI_DIR / "SOURCE.md").read_text()


@pytest.mark.parametrize("value", ["", " , "])
def test_an_hdri_option_naming_nothing_is_an_error_not_every_environment(value, tmp_path):
    """``--hdri ""`` (an empty shell variable) exits 2 naming the value; nothing is written."""
    import subprocess
    import sys

    sheet = tmp_path / "sheet.png"
    proc = subprocess.run([sys.executable, "-m", "pipeline.cli", "lookdev", "scenes/assets/ict_face/ict_face.usdc",
                           "--hdri", value, "-o", str(sheet)], cwd=Path(__file__).resolve().parents[1],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2, proc.stderr
    assert f"--hdri {value!r} names no environment" in proc.stderr
    assert not sheet.exists() and not any(tmp_path.iterdir())
