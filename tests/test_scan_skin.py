"""The scan's specular and displacement carried into the character (shading/scan_height.py,
pipeline/scan_textures.py, shading/skin_shader.py): the displacement's scale calibrated
against a normal map of known slope, its fine band kept; the scan's specular replacing the
region model where it has data; the committed Lee Perry-Smith asset reading both through
UsdUVTexture into the skin's sharp lobe and pore normals."""

from __future__ import annotations

import warnings
from pathlib import Path

import numpy as np
import pytest

from shading.scan_height import MID_GREY, calibrate_height_scale, height_detail_cm, specular_factor
from shading.skin_specular import SHARP_WEIGHT, broad_roughness, sharp_weight, with_scanned_specular
from shading.skin_textures import gaussian_blur, height_to_normal

REPO = Path(__file__).resolve().parents[1]
LPS = REPO / "scenes" / "assets" / "lee_perry_smith" / "lee_perry_smith.usdc"


def _sculpt(n: int, seed: int = 3) -> np.ndarray:
    """(n, n) smooth random relief in [0, 1] around mid grey, with a gutter of exact mid grey."""
    rng = np.random.default_rng(seed)
    h = gaussian_blur(rng.normal(size=(n, n)).astype(np.float32), n / 128.0)
    h = MID_GREY + 0.25 * h / np.abs(h).max()
    h[: n // 16] = MID_GREY  # a gutter band, as the scan's map has
    return h.astype(np.float32)


def test_the_displacement_scale_is_recovered_from_a_normal_map_of_known_slope():
    """A 4× finer height field, its normal map made at a known 0.3 cm per grey unit and
    0.05 cm texels: the calibration finds the scale within 5 % (the band-pass and the 4×4
    averaging are the only differences between the two). The same normal map transposed
    (another layout) is refused."""
    h = _sculpt(2048)
    coarse = h.reshape(512, 4, 512, 4).mean(axis=(1, 3))
    scale, texel = 0.3, 0.05
    normal = height_to_normal((coarse - MID_GREY) * scale, texel, texel)
    cal = calibrate_height_scale(h, normal, texel)
    assert cal["cm_per_unit"] == pytest.approx(scale, rel=0.05)
    assert min(cal["correlation_u"], cal["correlation_v"]) > 0.9
    with pytest.raises(ValueError, match="not one sculpt in one UV layout"):
        calibrate_height_scale(h, np.ascontiguousarray(normal.transpose(1, 0, 2)), texel)


def test_the_height_detail_keeps_the_fine_band_and_drops_the_slow_one():
    n = 512
    y, x = np.mgrid[0:n, 0:n] / n
    fine = 0.02 * np.sin(2 * np.pi * x * 128)  # 4-texel period
    slow = 0.2 * (y - 0.5)
    h = (MID_GREY + 0.05 + slow + fine).astype(np.float32)
    out = height_detail_cm(h, 2.0, texel_cm=0.01, highpass_cm=0.05)[..., 0]
    core = out[64:-64, 64:-64]
    assert np.corrcoef(core.ravel(), 2.0 * fine[64:-64, 64:-64].ravel())[0, 1] > 0.98
    assert abs(float(core.mean())) < 1e-3  # no slope, no offset left


def test_the_scanned_specular_replaces_the_region_model_only_where_the_scan_has_data():
    R = 32
    regions = {k: np.zeros((R, R), np.float32) for k in ("forehead", "nose_tip", "lips", "cheeks")}
    regions["forehead"][:, : R // 2] = 1.0
    pores = np.zeros((R, R), np.float32)
    pores[::4, ::4] = -0.004
    sharp, rough = sharp_weight(regions, pores), broad_roughness(regions, pores)
    scan = np.full((R, R), 2.0 * SHARP_WEIGHT, np.float32)  # twice the plain skin's
    s0, r0 = with_scanned_specular(sharp, rough, regions, pores, scan, np.zeros((R, R), np.float32))
    np.testing.assert_array_equal(s0, sharp)
    np.testing.assert_array_equal(r0, rough)
    s1, r1 = with_scanned_specular(sharp, rough, regions, pores, scan, np.ones((R, R), np.float32))
    plain, tzone = (slice(None), slice(R // 2, None)), (slice(None), slice(None, R // 2))
    # the T-zone already asked twice the plain weight: the scan agrees there, so no change in width
    np.testing.assert_allclose(r1[tzone], rough[tzone], atol=1e-6)
    assert (r1[plain] < rough[plain]).all()  # shinier than the model says: smoother
    np.testing.assert_allclose(s1[1::4, 1::4], 2.0 * SHARP_WEIGHT, rtol=1e-6)  # the scan's weight
    assert (s1[::4, ::4] < s1[1::4, 1::4]).all()  # pores still occlude it


def test_the_specular_factor_is_one_at_the_skin_median_ignoring_the_gutter():
    s = np.full((64, 64), 0.5, np.float32)  # gutter
    s[8:56, 8:56] = np.linspace(0.1, 0.3, 48 * 48, dtype=np.float32).reshape(48, 48)
    f, median = specular_factor(s)
    assert median == pytest.approx(0.2, abs=0.005)
    assert f[32, 32, 0] == pytest.approx(s[32, 32] / median, rel=1e-5)


@pytest.mark.slow  # loads the 12 MB character and builds its skin: ~20 s quiet, 100 s at load 20
@pytest.mark.skipif(not LPS.is_file(), reason="the scanned character is not committed")
def test_the_scanned_character_reads_its_specular_and_displacement_through_usd():
    """The committed asset's M_Face reads clearcoat and displacement from UsdUVTexture files
    (no warning); its skin texture set takes the sharp lobe from the scan where it has data
    (it follows the file's grey there) and puts the displacement's relief into the pore normals."""
    from dataclasses import replace

    from rig.usd_import import load_character
    from shading.material_reading import read_materials
    from shading.skin_shader import SkinTextureSet
    from shading.texture_files import decode
    from pxr import Usd

    stage = Usd.Stage.Open(str(LPS))
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        materials = read_materials(LPS, stage)
    face = materials["/ICTFace/Looks/M_Face"]
    assert {"diffuseColor", "normal", "clearcoat", "displacement"} <= set(face.textures)
    mesh = load_character(LPS).meshes[0].topology
    faces = np.asarray(mesh.subsets["M_Face"])
    R = 256
    skin = SkinTextureSet(mesh, faces, face, R)
    spec = decode(face.textures["clearcoat"], False, R)
    coverage = decode(replace(face.textures["clearcoat"], channels="a"), False, R)[..., 0]
    covered = (coverage > 0.99) & skin.layout.filled_np
    sharp = np.asarray(skin.sharp_lobe)[..., 0]
    assert covered.mean() > 0.5
    assert np.corrcoef(sharp[covered], spec[..., 0][covered])[0, 1] > 0.8
    # the relief is in the pore normals: their x follows the height's downhill slope along +u
    height = decode(face.textures["displacement"], False, R)[..., 0]
    slope = -np.gradient(height, axis=1)
    # (the fused per-frame maps keep the pore normal as its height gradient, -n.x / n.z along +u)
    nx = -skin.fused.static_map("slope_x")
    assert np.corrcoef(nx[covered], slope[covered])[0, 1] > 0.3
