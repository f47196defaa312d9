"""UsdUVTexture inputs of UsdPreviewSurface, tested by rendering a textured quad: colour
decoding (sRGB vs raw), image orientation against USD's st, opacity from a texture's
alpha, and bad references."""

from __future__ import annotations

import numpy as np
import pytest
from pxr import Sdf, UsdGeom, UsdShade, Vt

from pipeline.render.frame_loop import RenderOptions, ShotRenderer
from pipeline.shot.data import ShotError
from pipeline.shot.reader import read_shot
from shot_builders import tiny_shot, write_png


def _textured_shot(tmp_path, texture, *, space="auto", output="rgb", target="diffuseColor", file_name=None):
    """tiny_shot's quad centred in view with st (0,0) at its bottom-left, bound to a
    material whose ``target`` input reads ``texture`` through a UsdUVTexture."""
    from pxr import Usd

    path = tiny_shot(tmp_path / "tex.usda", quad_x=0.0, rise=0.0)
    stage = Usd.Stage.Open(str(path))
    quad = UsdGeom.Mesh(stage.GetPrimAtPath("/Char/Quad"))
    UsdGeom.PrimvarsAPI(quad).CreatePrimvar("st", Sdf.ValueTypeNames.TexCoord2fArray, UsdGeom.Tokens.vertex).Set(
        Vt.Vec2fArray([(0, 0), (1, 0), (1, 1), (0, 1)]))
    mat = UsdShade.Material.Define(stage, "/Char/Looks/Tex")
    surf = UsdShade.Shader.Define(stage, "/Char/Looks/Tex/Surface")
    surf.CreateIdAttr("UsdPreviewSurface")
    tex = UsdShade.Shader.Define(stage, "/Char/Looks/Tex/Texture")
    tex.CreateIdAttr("UsdUVTexture")
    tex.CreateInput("file", Sdf.ValueTypeNames.Asset).Set(file_name or texture.name)
    tex.CreateInput("sourceColorSpace", Sdf.ValueTypeNames.Token).Set(space)
    reader = UsdShade.Shader.Define(stage, "/Char/Looks/Tex/St")
    reader.CreateIdAttr("UsdPrimvarReader_float2")
    reader.CreateInput("varname", Sdf.ValueTypeNames.String).Set("st")
    tex.CreateInput("st", Sdf.ValueTypeNames.Float2).ConnectToSource(reader.ConnectableAPI(), "result")
    kind = Sdf.ValueTypeNames.Color3f if output == "rgb" else Sdf.ValueTypeNames.Float
    tex.CreateOutput(output, Sdf.ValueTypeNames.Float3 if output == "rgb" else Sdf.ValueTypeNames.Float)
    surf.CreateInput(target, kind).ConnectToSource(tex.ConnectableAPI(), output)
    mat.CreateSurfaceOutput().ConnectToSource(surf.ConnectableAPI(), "surface")
    UsdShade.MaterialBindingAPI.Apply(quad.GetPrim()).Bind(mat)
    stage.GetRootLayer().Save()
    return path


def _render(shot, aovs=("albedo",)):
    renderer = ShotRenderer(shot, RenderOptions(width=96, height=96, spp=8))
    renderer._ensure_scene()
    geometry = renderer._rig.evaluate(np.array([1.0]), space="world")
    renderer._handle.set_frame(geometry, 0, 0)
    return renderer._handle.render_layers(seed=1, aovs=aovs)


@pytest.fixture
def halves(tmp_path):
    """Left half pure red, right half sRGB-encoded grey 128; top row band blue (v = 1)."""
    img = np.zeros((8, 8, 3), np.uint8)
    img[:, :4] = (255, 0, 0)
    img[:, 4:] = (128, 128, 128)
    img[:2] = (0, 0, 255)
    return write_png(tmp_path / "halves.png", img)


def test_texture_colours_decode_and_orient_like_usd(tmp_path, halves):
    rgba, layers = _render(_textured_shot(tmp_path, halves))
    alb = layers["albedo"]
    covered = rgba[..., 3] > 0.99
    rows, cols = np.nonzero(covered)
    top, bottom, left, right = rows.min(), rows.max(), cols.min(), cols.max()
    mid_row = (top + bottom) // 2 + 2
    lq, rq = left + (right - left) // 4, right - (right - left) // 4
    np.testing.assert_allclose(alb[mid_row, lq], [1.0, 0.0, 0.0], atol=0.02)
    grey = ((128 / 255 + 0.055) / 1.055) ** 2.4  # sRGB decoding (IEC 61966-2-1)
    np.testing.assert_allclose(alb[mid_row, rq], [grey] * 3, atol=0.01)
    # the image's top rows (blue) land on the quad's top edge: st v = 1 is the top of the file
    assert alb[top + 1, lq][2] > 0.9 and alb[bottom - 1, lq][0] > 0.9


def test_raw_colour_space_is_not_decoded(tmp_path, halves):
    _, layers = _render(_textured_shot(tmp_path, halves, space="raw"))
    alb = layers["albedo"]
    right = alb[..., 0] - alb[..., 2]
    grey_pixels = alb[(np.abs(right) < 0.01) & (alb[..., 0] > 0.3)]
    assert len(grey_pixels) > 10
    np.testing.assert_allclose(grey_pixels.mean(axis=0), [128 / 255] * 3, atol=0.01)


def test_opacity_from_a_texture_channel(tmp_path):
    img = np.full((8, 8, 4), 255, np.uint8)
    img[:, :4, 3] = 0  # left half transparent
    tex = write_png(tmp_path / "alpha.png", img)
    rgba, _ = _render(_textured_shot(tmp_path, tex, output="a", target="opacity"))
    (tmp_path / "solid").mkdir()
    opaque = write_png(tmp_path / "solid" / "solid.png", np.full((8, 8, 4), 255, np.uint8))
    solid = _render(_textured_shot(tmp_path / "solid", opaque, output="a", target="opacity"))[0][..., 3] > 0.5
    cols = np.nonzero(solid.any(axis=0))[0]
    left, right = cols.min(), cols.max()
    middle = (left + right) // 2
    alpha = rgba[..., 3]
    # the right half of the quad stays covered, the left half is see-through (its edge column
    # excepted: bilinear filtering with wrap "repeat" borrows the opaque texels across u = 0)
    assert alpha[:, middle + 2:right].max() > 0.99
    assert alpha[:, left + 2:middle - 1].max() < 0.01


def test_missing_texture_file_names_it(tmp_path, halves):
    shot = _textured_shot(tmp_path, halves, file_name="nope.png")
    with pytest.raises(ShotError, match=r"Texture.*texture file 'nope\.png' \(inputs:diffuseColor\) does not exist"):
        read_shot(shot)


def test_unknown_colour_space_is_an_error(tmp_path, halves):
    shot = _textured_shot(tmp_path, halves, space="linearRec2020")
    with pytest.raises(ShotError, match="sourceColorSpace 'linearRec2020'"):
        read_shot(shot)


def test_resampled_pixels_are_decoded_once_until_the_file_changes(tmp_path, monkeypatch):
    """A skin set's resampled file (``decode`` with a resolution) is read once per file, colour
    space, scale, bias and resolution: every call gets its own writable copy, each channel of the
    file the same entry, and a file rewritten in place is read again."""
    import os

    from shading.materials import TextureFile
    from shading.texture_files import _resampled, decode

    monkeypatch.setenv("FACERENDER_CACHE_DIR", str(tmp_path / "cache"))
    rng = np.random.default_rng(7)
    path = write_png(tmp_path / "scan.png", rng.integers(0, 256, (32, 32, 4), np.uint8))
    tex = TextureFile(str(path), colour_space="raw")
    before = _resampled.cache_info()
    first = decode(tex, False, 16)
    again = decode(tex, False, 16)
    alpha = decode(TextureFile(str(path), channels="a", colour_space="raw"), False, 16)
    after = _resampled.cache_info()
    assert (after.misses - before.misses, after.hits - before.hits) == (1, 2)
    assert first.shape == (16, 16, 3) and alpha.shape == (16, 16, 1)
    np.testing.assert_array_equal(first, again)
    first[:] = -1.0  # the caller's copy: the next call does not see it
    np.testing.assert_array_equal(decode(tex, False, 16), again)
    # another scale is another entry, and scales the same pixels
    halved = decode(TextureFile(str(path), colour_space="raw", scale=(0.5,) * 4), False, 16)
    np.testing.assert_allclose(halved, 0.5 * again, rtol=1e-6, atol=1e-7)

    write_png(path, 255 - rng.integers(0, 256, (32, 32, 4), np.uint8))  # rewritten in place, saved later
    stat = path.stat()
    os.utime(path, ns=(stat.st_atime_ns, stat.st_mtime_ns + 10**9))
    changed = decode(tex, False, 16)
    assert not np.array_equal(changed, again)
    np.testing.assert_array_equal(changed, decode(tex, False, 16))


def test_resampled_pixels_are_shared_between_processes_through_the_disk_cache(tmp_path, monkeypatch):
    """A process that finds the entry (here: this one with its memory cache emptied) reads the
    pixels from it, exactly as decoded; an unreadable entry is decoded again and replaced."""
    from shading import texture_cache
    from shading.materials import TextureFile
    from shading.texture_files import _resampled, decode

    cache = tmp_path / "cache"
    monkeypatch.setenv("FACERENDER_CACHE_DIR", str(cache))
    path = write_png(tmp_path / "scan.png", np.random.default_rng(3).integers(0, 256, (32, 32, 3), np.uint8))
    tex = TextureFile(str(path), colour_space="sRGB")
    decoded = decode(tex, True, 16)
    (entry,) = cache.iterdir()
    assert entry.name.startswith("texture-16-") and entry.suffix == ".npy"
    assert entry == texture_cache.entry_path(str(path), "sRGB", tex.scale, tex.bias, True, 16)
    np.testing.assert_array_equal(np.load(entry)[..., :3], decoded)
    # what is on disk is what a new process gets
    np.save(entry, np.load(entry) * np.float32(0.5))
    _resampled.cache_clear()
    np.testing.assert_array_equal(decode(tex, True, 16), decoded * np.float32(0.5))
    # another resolution or colour space is another entry
    decode(tex, True, 8)
    decode(TextureFile(str(path), colour_space="raw"), True, 16)
    assert len(list(cache.glob("texture-*.npy"))) == 3
    # a truncated entry is decoded again and replaced; no temporary file is left
    entry.write_bytes(b"\x93NUMPY")
    _resampled.cache_clear()
    np.testing.assert_array_equal(decode(tex, True, 16), np.load(entry)[..., :3])
    assert np.load(entry).shape == (16, 16, 4) and not list(cache.glob("*.tmp"))
    # (the half-value entry was replaced by a fresh decode: the original pixels again)
    np.testing.assert_array_equal(np.load(entry)[..., :3], decoded)
