"""Fear's pallor (rig/ict/blush_wrinkle.py pallor_region, rig/facs.py ``pallor``, shading/maps.py
PALLOR_BLOOD_LOSS): the ICT asset declares the attribute and its region, fear drives it, and in
a render fear lowers the cheeks' CIELAB a* where joy raises it while the forehead stays."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from face_regions import region_lab

REPO = Path(__file__).resolve().parents[1]
ICT = REPO / "scenes" / "assets" / "ict_face" / "ict_face.usdc"


def test_pallor_blending_lowers_the_blood_and_matches_numpy():
    from rig.backend import TensorXf
    from rig.usd_import import load_character
    from shading.maps import blend_albedo_blood, blend_albedo_blood_np
    from shading.skin_appearance import appearance_maps
    from shading.uv_layout import UVLayout

    mesh = load_character(ICT).meshes[0].topology
    layout = UVLayout.build(mesh, 32, faces="M_Face")
    look = appearance_maps(mesh, layout, (0.56, 0.36, 0.27))
    pallor = np.linspace(0, 1, 32 * 32, dtype=np.float32).reshape(32, 32)
    zero = np.zeros_like(pallor)
    dev = [TensorXf(np.ascontiguousarray(a, np.float32)) for a in (look.albedo(), look.shade, look.melanin, look.blood)]
    out = blend_albedo_blood(*dev, TensorXf(zero), pallor_mask=TensorXf(pallor)).numpy()
    np.testing.assert_allclose(out, blend_albedo_blood_np(look.albedo(), look.shade, look.melanin, look.blood, zero,
                                                          pallor=pallor), atol=2e-6)
    np.testing.assert_array_equal(out[pallor == 0], look.albedo()[pallor == 0])
    pale = pallor > 0.5
    assert (out[..., 1][pale] > look.albedo()[..., 1][pale]).all()  # less blood: less absorbed green
    assert np.isfinite(out).all() and (out >= 0).all()


def test_the_ict_asset_declares_pallor_strongest_on_the_cheeks():
    from rig.usd_import import load_character

    mesh = load_character(ICT).meshes[0]
    names = [a.name for a in mesh.attributes]
    assert "pallor" in names
    region = next(a for a in mesh.attributes if a.name == "pallor").region
    rest = mesh.topology.rest_points
    cheek = (np.abs(rest[:, 0]) > 2.5) & (np.abs(rest[:, 0]) < 5.0) & (rest[:, 1] > -1.5) & (rest[:, 1] < 2.0) \
        & (rest[:, 2] > 7.0)
    forehead = (np.abs(rest[:, 0]) < 3.0) & (rest[:, 1] > 8.0) & (rest[:, 1] < 11.0) & (rest[:, 2] > 6.0)
    assert np.percentile(region[cheek], 90) > 0.8
    assert region[forehead].max() <= 0.6 + 1e-6  # the brows and forehead by 0.6 at most
    assert region.min() >= 0.0 and region.max() <= 1.0


def _shot(tmp_path: Path) -> Path:
    """The emotions shot with every control held at 0 but joy at frame 2 and fear at frame 3."""
    from pxr import Sdf, Usd

    src = REPO / "scenes" / "emotions.usda"
    shot = tmp_path / "joy_fear.usda"
    stage = Usd.Stage.CreateNew(str(shot))
    base = Usd.Stage.Open(str(src))
    for key in ("framesPerSecond", "upAxis", "metersPerUnit", "renderSettingsPrimPath"):
        stage.SetMetadata(key, base.GetMetadata(key))
    stage.SetStartTimeCode(1)
    stage.SetEndTimeCode(3)
    stage.GetRootLayer().subLayerPaths.append(str(src))
    controls = base.GetPrimAtPath("/Shot/Character/Controls")
    over = stage.OverridePrim("/Shot/Character/Controls")
    for attr in controls.GetAttributes():
        if attr.GetName().startswith("facerender:dof:") and attr.GetNumTimeSamples() > 0:
            a = over.GetAttribute(attr.GetName())
            a.Clear()
            a.Set(0.0)
    for name, frame in (("joy", 2), ("fear", 3)):
        a = over.CreateAttribute(f"facerender:dof:{name}", Sdf.ValueTypeNames.Float, custom=True)
        a.Clear()
        for f in (1, 2, 3):
            a.Set(1.0 if f == frame else 0.0, f)
    stage.GetRootLayer().Save()
    return shot


def test_fear_pales_the_cheeks_where_joy_flushes_them_and_the_forehead_stays(tmp_path):
    """Preview, 96², the beauty pass: the cheeks' a* rises with joy (its smile's blush) and falls
    with fear (its pallor), by a visible amount; fear also lightens them (L* up); the forehead
    does not redden (fear's AU4 carries the brow lowerer's blush, which the pallor offsets)."""
    lab = region_lab(_shot(tmp_path), (1, 2, 3))
    joy = lab["cheeks", 1][1] - lab["cheeks", 0][1]
    fear = lab["cheeks", 2][1] - lab["cheeks", 0][1]
    fear_forehead = lab["forehead", 2][1] - lab["forehead", 0][1]
    print(f"cheek a*: neutral {lab['cheeks', 0][1]:.2f}, joy {joy:+.2f}, fear {fear:+.2f}; "
          f"cheek L* fear {lab['cheeks', 2][0] - lab['cheeks', 0][0]:+.2f}; forehead a* fear {fear_forehead:+.2f}")
    assert joy > 1.0
    assert fear < -1.0
    assert lab["cheeks", 2][0] > lab["cheeks", 0][0]  # paler is lighter too
    assert fear_forehead < 0.3 * abs(fear)
