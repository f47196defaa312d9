"""The appearance model (shading.skin_appearance, skin_spectral): chromophore maps placed on
the ICT face, checked against ICT's own landmark vertices; the two-layer model's colours;
blush as haemoglobin in a render (CIELAB a* of the cheek and the forehead); bad input."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from rig.usd_import import load_character
from shading.skin_appearance import (REGION_CHROMOPHORES, appearance_maps, read_region_file, region_weights,
                                     ear_centres, with_scanned_albedo)
from shading.skin_spectral import appearance_lut, fit_chromophores, lut_lookup_np, skin_rgb
from shading.skin_textures import Landmarks
from shading.uv_layout import UVLayout

from face_regions import region_lab

REPO = Path(__file__).resolve().parents[1]
ICT = REPO / "scenes" / "assets" / "ict_face" / "ict_face.usdc"
ICT_INDICES = REPO.parent / "shared" / "assets" / "ict-facekit" / "vertex_indices.json"
TONE = (0.56, 0.36, 0.27)  # rig/ict/look.py SKIN_ALBEDO

# iBUG 68-point layout, which ICT's idx_to_landmark_verts follows: 0-16 jaw, 17-26 brows,
# 27-35 nose, 36-47 eyes, 48-59 outer lip contour, 60-67 inner lip contour
LIP_LANDMARKS = list(range(48, 68))
NOT_LIPS = list(range(0, 17)) + list(range(17, 27)) + list(range(36, 48)) + [27, 28, 29, 30]


@pytest.fixture(scope="module")
def mesh():
    return load_character(ICT).meshes[0].topology


def _weights_at(mesh, ids):
    from rig.backend import Array3f, Float

    lm = Landmarks.from_mesh(mesh)
    p = mesh.rest_points[ids].astype(np.float32)
    w = region_weights(Array3f(*[Float(p[:, k]) for k in range(3)]), lm, ear_centres(mesh, lm))
    return {k: v.numpy() for k, v in w.items()}


@pytest.mark.skipif(not ICT_INDICES.is_file(), reason="the ICT FaceKit is not in ../shared/assets")
def test_the_lips_region_is_on_ict_lip_landmarks_and_nowhere_else(mesh):
    landmarks = np.asarray(json.loads(ICT_INDICES.read_text())["idx_to_landmark_verts"])
    w = _weights_at(mesh, landmarks)
    lips = w["lips"]
    assert lips[LIP_LANDMARKS].min() > 0.5, lips[LIP_LANDMARKS].round(2)
    assert lips[NOT_LIPS].max() < 0.05, lips[NOT_LIPS].round(2)
    # the nose tip (landmark 30) is the nose tip's, the chin (8) the beard's, the jaw's ends
    # (0, 16), beside the ears, more the ears' than the nose or chin are
    assert w["nose_tip"][30] > 0.8 and w["nose_tip"][LIP_LANDMARKS].max() < 0.3
    assert w["beard"][8] > 0.5 and w["beard"][LIP_LANDMARKS].max() < 0.5  # the chin, not the lips
    assert w["ears"][[0, 16]].min() > w["ears"][[30, 8]].max()


def test_the_two_layer_model_darkens_with_melanin_and_reddens_with_blood():
    light, dark = skin_rgb(0.02, 0.01), skin_rgb(0.3, 0.01)
    assert (dark < 0.5 * light).all()
    pale, flushed = skin_rgb(0.04, 0.005), skin_rgb(0.04, 0.05)
    assert flushed[1] / pale[1] < flushed[0] / pale[0] - 0.2  # haemoglobin absorbs green, not red
    assert ((skin_rgb(0.0, 0.0) > 0) & (skin_rgb(0.0, 0.0) < 1)).all()
    # the table is the model (bilinear between entries)
    for cm, ch in ((0.04, 0.0098), (0.13, 0.07), (0.01, 0.003)):
        np.testing.assert_allclose(lut_lookup_np(np.float32(cm), np.float32(ch)), skin_rgb(cm, ch), atol=2e-3)
    assert appearance_lut().shape[-1] == 3
    # the ICT tone is a skin colour: the fitted fractions reproduce it within 5 %
    cm, ch = fit_chromophores(TONE)
    assert 0.005 < cm < 0.15 and 0.002 < ch < 0.05
    np.testing.assert_allclose(skin_rgb(cm, ch), TONE, rtol=0.05)


def test_the_maps_keep_the_tone_and_vary_by_region(mesh):
    layout = UVLayout.build(mesh, 128, faces="M_Face")
    look = appearance_maps(mesh, layout, TONE)
    albedo = look.albedo()
    filled = layout.filled_np
    np.testing.assert_allclose(albedo[filled].mean(axis=0), TONE, rtol=1e-3)
    lips, forehead = look.regions["lips"] > 0.8, look.regions["forehead"] > 0.8
    assert lips.sum() > 10 and forehead.sum() > 10
    assert look.blood[lips].mean() > 3 * look.blood[forehead].mean()
    assert look.melanin[lips].mean() < look.melanin[forehead].mean()
    # mottling, freckles and vessels: the albedo is not uniform, even inside one region
    spread = albedo[forehead].std(axis=0) / albedo[forehead].mean(axis=0)
    assert (spread > 0.01).all(), spread


def test_a_scanned_albedo_keeps_its_low_frequencies_and_takes_the_model_detail(mesh):
    layout = UVLayout.build(mesh, 64, faces="M_Face")
    look = appearance_maps(mesh, layout, TONE)
    scan = np.full((64, 64, 3), (0.3, 0.2, 0.15), np.float32)
    out = with_scanned_albedo(look, scan, texel_cm=0.4)
    a = out.albedo()
    np.testing.assert_allclose(np.median(a[layout.filled_np], axis=0), scan[0, 0], rtol=0.03)
    np.testing.assert_array_equal(out.blood, look.blood)  # the dynamic part stays the model's
    with pytest.raises(ValueError, match=r"scan\.exr.*\(64, 64, 3\).*\(64, 64, 4\)"):
        with_scanned_albedo(look, np.zeros((64, 64, 4), np.float32), 0.4, source="scan.exr")
    with pytest.raises(ValueError, match=r"\(32, 32, 3\)"):
        with_scanned_albedo(look, np.zeros((32, 32, 3), np.float32), 0.4)


def test_region_files_override_and_name_what_is_wrong(tmp_path):
    good = tmp_path / "regions.toml"
    good.write_text("[lips]\nblood = 8.0\n[forehead]\nmelanin = 1.3\nshade = 0.9\n")
    factors = read_region_file(good)
    assert factors["lips"][1] == 8.0 and factors["lips"][0] == REGION_CHROMOPHORES["lips"][0]
    assert factors["forehead"] == (1.3, REGION_CHROMOPHORES["forehead"][1], 0.9)
    for text, match in (("[lipz]\nblood = 2.0\n", r"regions\.toml: unknown skin region 'lipz'"),
                        ("[lips]\nhaemoglobin = 2.0\n", r"\[lips\] unknown key 'haemoglobin'"),
                        ("[cheeks]\nblood = -1.0\n", r"\[cheeks\] blood = -1\.0 must be a positive"),
                        ("[cheeks]\nblood = 'a lot'\n", r"\[cheeks\] blood = 'a lot'"),
                        ("lips = 3\n", r"\[lips\] must be a table"),
                        ("[lips\n", r"cannot read")):
        bad = tmp_path / "regions.toml"
        bad.write_text(text)
        with pytest.raises(ValueError, match=match):
            read_region_file(bad)


def test_blush_raises_the_cheeks_a_star_in_a_render_and_leaves_the_forehead(tmp_path):
    """The emotions shot at frame 16 (joy) with its whole-face ``flush`` keyed to 0, so only
    the smile's and the cheek raiser's blush remain: in the rendered image (preview, 96²,
    the beauty pass, not an AOV), the cheeks' CIELAB a* rises by a visible amount and the
    forehead's stays within the noise of a re-render."""
    from pxr import Usd

    src = REPO / "scenes" / "emotions.usda"
    shot = tmp_path / "joy_no_flush.usda"
    stage = Usd.Stage.CreateNew(str(shot))
    base = Usd.Stage.Open(str(src))
    for key in ("startTimeCode", "endTimeCode", "framesPerSecond", "upAxis", "metersPerUnit",
                "renderSettingsPrimPath"):
        stage.SetMetadata(key, base.GetMetadata(key))
    stage.GetRootLayer().subLayerPaths.append(str(src))
    flush = stage.OverridePrim("/Shot/Character/Controls").GetAttribute("facerender:dof:flush")
    assert flush.IsValid()
    flush.Clear()
    flush.Set(0.0)
    stage.GetRootLayer().Save()

    lab = region_lab(shot, (1, 16))
    a_star = {key: float(v[1]) for key, v in lab.items()}
    d_cheek = a_star["cheeks", 1] - a_star["cheeks", 0]
    d_forehead = a_star["forehead", 1] - a_star["forehead", 0]
    print(f"a*: cheeks {a_star['cheeks', 0]:.2f} -> {a_star['cheeks', 1]:.2f}, "
          f"forehead {a_star['forehead', 0]:.2f} -> {a_star['forehead', 1]:.2f}")
    # A flush, not a just-noticeable difference (a* 1 ≈ ΔE 1): measured 2.1 on the skin alone,
    # 1.9 once the portrait rig's light selection and the groom's brows and vellus came in.
    assert d_cheek > 1.5
    assert abs(d_forehead) < 0.2 * d_cheek


def test_haemoglobin_blending_checks_its_maps_and_matches_numpy(mesh):
    from rig.backend import TensorXf
    from shading.maps import blend_albedo_blood, blend_albedo_blood_np

    layout = UVLayout.build(mesh, 32, faces="M_Face")
    look = appearance_maps(mesh, layout, TONE)
    mask = np.linspace(0, 1, 32 * 32, dtype=np.float32).reshape(32, 32)
    dev = [TensorXf(np.ascontiguousarray(a, np.float32)) for a in (look.albedo(), look.shade, look.melanin, look.blood)]
    out = blend_albedo_blood(*dev, TensorXf(mask)).numpy()
    np.testing.assert_allclose(out, blend_albedo_blood_np(look.albedo(), look.shade, look.melanin, look.blood, mask),
                               atol=2e-6)
    np.testing.assert_array_equal(out[mask == 0], look.albedo()[mask == 0])  # no blush: the base, bit for bit
    assert (out[..., 1][mask > 0.5] < look.albedo()[..., 1][mask > 0.5]).all()  # more blood: less green
    with pytest.raises(ValueError, match=r"blood: expected \(32, 32\), got \(16, 16\)"):
        blend_albedo_blood(dev[0], dev[1], dev[2], TensorXf(np.zeros((16, 16), np.float32)), TensorXf(mask))
    with pytest.raises(ValueError, match=r"shade: expected \(R, R, 3\), got \(32, 32, 4\)"):
        blend_albedo_blood(dev[0], TensorXf(np.zeros((32, 32, 4), np.float32)), dev[2], dev[3], TensorXf(mask))
