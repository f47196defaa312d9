"""Display views (shading/colour.py): the sRGB transfer function and OpenColorIO's views.

Oracles: PyOpenColorIO's own processor for the OCIO views (the same OpenColorIO
release OpenImageIO links, on the same built-in config), and the IEC 61966-2-1
formula written out for the sRGB view.
"""

from __future__ import annotations

import html

import numpy as np
import PyOpenColorIO as OCIO  # not skipped when missing: pinned in requirements.txt and the [test] extra
import pytest
from pxr import Sdf, Usd

from pipeline.output import image_io
from pipeline.shot.data import ShotError
from pipeline.shot.reader import read_shot
from shading import colour
from shading.colour import (DEFAULT_VIEW, OCIO_CONFIG, OCIO_DISPLAY, OCIO_WORKING_SPACE, SRGB_VIEW, check_view,
                            display_views, linear_to_display)
from shot_builders import tiny_shot

ACES_VIEW = "ACES 2.0 - SDR 100 nits (Rec.709)"
OCIO_VIEWS = [v for v in display_views() if v != SRGB_VIEW]

# Linear working-space colours: black, mid grey, white, a skin tone, saturated primaries,
# highlights above 1 and a tiny value on the sRGB curve's linear toe.
COLOURS = np.array([[0.0, 0.0, 0.0], [0.18, 0.18, 0.18], [1.0, 1.0, 1.0], [0.45, 0.24, 0.16],
                    [1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [2.0, 2.0, 2.0], [4.0, 4.0, 4.0],
                    [16.0, 8.0, 4.0], [0.002, 0.002, 0.002]])


def ocio_reference(rgb: np.ndarray, view: str) -> np.ndarray:
    """PyOpenColorIO's display-view processor on the same built-in config (float, unclipped)."""
    config = OCIO.Config.CreateFromBuiltinConfig(OCIO_CONFIG.removeprefix("ocio://"))
    transform = OCIO.DisplayViewTransform(src=OCIO_WORKING_SPACE, display=OCIO_DISPLAY, view=view)
    cpu = config.getProcessor(transform).getDefaultCPUProcessor()
    flat = np.ascontiguousarray(rgb.reshape(-1, 3), dtype=np.float32)
    return np.asarray(cpu.applyRGB(flat.ravel().tolist()), np.float64).reshape(rgb.shape)


def srgb_encode(linear: np.ndarray) -> np.ndarray:
    """IEC 61966-2-1, written out."""
    x = np.clip(linear, 0.0, 1.0)
    return np.where(x <= 0.0031308, 12.92 * x, 1.055 * x ** (1 / 2.4) - 0.055)


def test_views_are_srgb_then_the_configs_views():
    views = display_views()
    assert views[0] == SRGB_VIEW == DEFAULT_VIEW
    assert ACES_VIEW in views and "Un-tone-mapped" in views
    assert OCIO.__version__.startswith("2.5"), "the oracle should be the OpenColorIO OpenImageIO links"


@pytest.mark.parametrize("view", OCIO_VIEWS)
def test_ocio_view_gives_what_ocios_own_processor_gives(view):
    expected = np.round(np.clip(ocio_reference(COLOURS, view), 0.0, 1.0) * 255.0)
    got = linear_to_display(COLOURS, view=view)
    assert got.dtype == np.uint8 and got.shape == COLOURS.shape
    np.testing.assert_array_equal(got, expected)
    # The float path itself, before 8 bits: OIIO's OCIO and PyOpenColorIO agree to float32 rounding.
    np.testing.assert_allclose(colour._ocio_display(COLOURS, view), ocio_reference(COLOURS, view),
                               rtol=1e-5, atol=1e-6)


def test_aces_view_compresses_highlights_instead_of_clipping():
    greys = np.array([[v, v, v] for v in (1.0, 2.0, 4.0, 16.0)])
    shown = colour._ocio_display(greys, ACES_VIEW)[:, 0]
    assert np.all(shown < 1.0), shown  # 4.0 (two stops over white) still below display white
    assert np.all(np.diff(shown) > 0), shown  # and brighter stays brighter
    assert linear_to_display(greys[2], view=ACES_VIEW).max() < 255
    assert linear_to_display(greys[2], view=SRGB_VIEW).min() == 255  # the sRGB view clips


def test_srgb_view_is_the_iec_curve_and_ocios_untonemapped_view():
    np.testing.assert_array_equal(linear_to_display(COLOURS), np.round(srgb_encode(COLOURS) * 255.0))
    # OpenColorIO's colorimetric sRGB display agrees within a code for the values it does not clip.
    in_range = COLOURS[(COLOURS <= 1.0).all(axis=1)]
    untonemapped = linear_to_display(in_range, view="Un-tone-mapped").astype(int)
    assert np.abs(untonemapped - linear_to_display(in_range).astype(int)).max() <= 1


@pytest.mark.parametrize("view", [SRGB_VIEW, ACES_VIEW])
def test_view_keeps_shape_exposure_and_shows_nan_black(view):
    image = np.random.default_rng(0).uniform(0.0, 3.0, (5, 7, 3))
    assert linear_to_display(image, view=view).shape == (5, 7, 3)
    np.testing.assert_array_equal(linear_to_display(image, exposure=1.0, view=view),
                                  linear_to_display(image * 2.0, view=view))
    # Batched vs one at a time.
    np.testing.assert_array_equal(linear_to_display(image, view=view)[2, 3], linear_to_display(image[2, 3], view=view))
    bad = np.array([[np.nan, np.nan, np.nan], [0.18, 0.18, 0.18]])
    out = linear_to_display(bad, view=view)
    assert out[0].tolist() == [0, 0, 0] and out[1].tolist() == linear_to_display(bad[1], view=view).tolist()
    assert linear_to_display(np.zeros((0, 3)), view=view).shape == (0, 3)


def test_unknown_view_names_the_choices():
    with pytest.raises(ValueError, match=r"--view 'aces' is not a display view; choose one of: 'sRGB', 'ACES 2\.0"):
        check_view("aces", "--view")
    with pytest.raises(ValueError, match="not a display view"):
        linear_to_display(COLOURS, view="ACES 1.0 - SDR Video")  # the v1 configs' name, not in this config


def _with_view(path, value, type_name=Sdf.ValueTypeNames.String):
    stage = Usd.Stage.Open(str(path))
    stage.GetPrimAtPath("/Render/Settings").CreateAttribute("facerender:view", type_name).Set(value)
    stage.GetRootLayer().Save()
    return path


def test_view_setting_is_read_and_checked(tmp_path):
    assert read_shot(tiny_shot(tmp_path / "d.usda")).view == DEFAULT_VIEW
    shot = read_shot(_with_view(tiny_shot(tmp_path / "a.usda"), ACES_VIEW))
    assert shot.view == ACES_VIEW
    with pytest.raises(ShotError, match=r"b\.usda: /Render/Settings: facerender:view 'sRGB2' is not a display "
                                        r"view; choose one of: 'sRGB'"):
        read_shot(_with_view(tiny_shot(tmp_path / "b.usda"), "sRGB2"))
    with pytest.raises(ShotError, match=r"facerender:view = 3 is not a string"):
        read_shot(_with_view(tiny_shot(tmp_path / "c.usda"), 3, Sdf.ValueTypeNames.Int))


def test_render_view_changes_the_preview_not_the_exr(tmp_path):
    from pipeline.render.frame_loop import RenderOptions, render_shot

    shot = tiny_shot(tmp_path / "t.usda", frames=(1, 1))
    opts = dict(width=32, height=24, spp=2, progress=False)
    render_shot(shot, tmp_path / "srgb", RenderOptions(**opts))
    render_shot(shot, tmp_path / "aces", RenderOptions(**opts, view=ACES_VIEW))
    exr_s, _ = image_io.read_image(tmp_path / "srgb" / "t.0001.exr")
    exr_a, _ = image_io.read_image(tmp_path / "aces" / "t.0001.exr")
    np.testing.assert_array_equal(exr_s, exr_a)  # scene-linear either way
    assert exr_a[..., :3].max() > 0.0
    # The preview is made from the float beauty, the EXR holds it as half: a code apart at most.
    for folder, view in (("aces", ACES_VIEW), ("srgb", SRGB_VIEW)):
        png, _ = image_io.read_image(tmp_path / folder / "t.0001.png")
        shown = np.round(png * 255.0)
        assert np.abs(shown - linear_to_display(exr_a[..., :3], view=view)).max() <= 1, view
        other = SRGB_VIEW if view == ACES_VIEW else ACES_VIEW
        assert np.abs(shown - linear_to_display(exr_a[..., :3], view=other)).max() > 1, view
    with pytest.raises(ValueError, match=r"--view 'nope' is not a display view"):
        render_shot(shot, tmp_path / "bad", RenderOptions(**opts, view="nope"))


def _exrs(tmp_path, n=2, size=(12, 16)):
    rng = np.random.default_rng(1)
    paths = []
    for f in range(1, n + 1):
        rgba = np.concatenate([rng.uniform(0.0, 4.0, (*size, 3)), np.ones((*size, 1))], axis=-1)
        paths.append(image_io.write_exr(tmp_path / f"s.{f:04d}.exr", rgba))
    return paths


def test_contact_sheet_and_mp4_go_through_the_view(tmp_path):
    from pipeline.turntable import contact_sheet, downscale, read_rgb, write_mp4

    paths = _exrs(tmp_path)
    sheet, _ = image_io.read_image(contact_sheet(paths, tmp_path / "sheet.png", tile=16, view=ACES_VIEW))
    tile = linear_to_display(downscale(read_rgb(paths[1]), (16, 12)), view=ACES_VIEW)
    np.testing.assert_array_equal(np.round(sheet[:, 16:32] * 255.0), tile)
    import imageio_ffmpeg

    movie = write_mp4(paths, tmp_path / "s.mp4", 24.0, view=ACES_VIEW)
    reader = imageio_ffmpeg.read_frames(str(movie))
    meta = next(reader)
    first = np.frombuffer(next(reader), np.uint8).reshape(meta["size"][1], meta["size"][0], 3)
    # H.264 4:2:0 is lossy: compare the mean level with the ACES and the sRGB encodings.
    aces, srgb = (linear_to_display(read_rgb(paths[0]), view=v).astype(float) for v in (ACES_VIEW, SRGB_VIEW))
    assert abs(first.mean() - aces.mean()) < 4 < abs(first.mean() - srgb.mean())


def test_diff_report_images_go_through_the_view(tmp_path):
    from pipeline.review.diff_cli import main_diff

    a = _exrs(tmp_path / "a")
    _exrs(tmp_path / "b")
    assert main_diff([str(tmp_path / "a"), str(tmp_path / "b"), "--html", str(tmp_path / "r"), "--view", ACES_VIEW,
                      "-q", "--no-flip"]) == 0
    shown, _ = image_io.read_image(tmp_path / "r" / "frames" / "0001_a.png")
    rgb = image_io.read_image(a[0])[0][..., :3]
    np.testing.assert_array_equal(np.round(shown * 255.0), linear_to_display(rgb, view=ACES_VIEW))
    assert html.escape(f"OpenColorIO view '{ACES_VIEW}'") in (tmp_path / "r" / "index.html").read_text()
    with pytest.raises(SystemExit) as exc:  # a usage error (5), not "the images differ" (2)
        main_diff([str(tmp_path / "a"), str(tmp_path / "b"), "--html", str(tmp_path / "r"), "--view", "aces"])
    assert exc.value.code == 5
