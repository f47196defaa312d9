"""Render DOFs in a shot of two characters (pipeline/scene/dof_targets.py render_drivers): two
references to one asset (shot_builders.two_character_shot, the smile held at 0) whose Controls carry
the same DOFs — ``sunGain`` on the shot's light /Sun (an absolute path) and ``skinTint`` on the
asset's own material ``Looks/Skin`` (a path relative to the character's SkelRoot, so each reference
tints its own). Keyed differently per character; the frames are rendered with one seed under the sun
alone (flat quads side by side: direct light only), so a pixel's value is linear in the light's
emission and the albedo, and ratios hold to float precision."""

from __future__ import annotations

import numpy as np
import pytest
from pxr import Gf, Sdf, Usd, UsdShade

from pipeline.render.frame_loop import RenderOptions, ShotRenderer, render_shot
from pipeline.shot.data import ShotError
from rig.controls import RigSpec, key_dofs, write_controls
from rig.dof import Dof, DofTable
from shot_builders import render_through_handle, two_character_shot

CHARACTERS = ("/Shot/Left", "/Shot/Right")
TINT = (0.3, 1.0, 0.6)
DOFS = (Dof("sunGain", "light", default=1.0, target="/Sun", parameter="intensity"),
        Dof("skinTint", "material", target="Looks/Skin", parameter="tint", colors=((1, 1, 1), TINT)))
SEED = 5


def driven_pair(folder, keys: dict, dofs=DOFS, shot_materials=(), colour=(0.6, 0.5, 0.4)):
    """two_character_shot with its asset given a UsdPreviewSurface /Face/Looks/Skin on its Geo and
    Controls with ``dofs``; ``keys``: character -> {DOF: [(frame, value)]} on its ``over "Controls"``;
    ``shot_materials``: material paths defined in the shot itself; ``colour``: the skin's diffuseColor."""
    path = two_character_shot(folder / "pair.usda", (1, 3))
    asset = Usd.Stage.Open(str(folder / "smile_face.usda"))
    material = UsdShade.Material.Define(asset, "/Face/Looks/Skin")
    shader = UsdShade.Shader.Define(asset, "/Face/Looks/Skin/Surface")
    shader.CreateIdAttr("UsdPreviewSurface")
    shader.CreateInput("diffuseColor", Sdf.ValueTypeNames.Color3f).Set(Gf.Vec3f(*(float(c) for c in colour)))
    material.CreateSurfaceOutput().ConnectToSource(shader.ConnectableAPI(), "surface")
    UsdShade.MaterialBindingAPI.Apply(asset.GetPrimAtPath("/Face/Geo")).Bind(material)
    table = DofTable(dofs)
    write_controls(asset, "/Face", table, [RigSpec("main", table.names)])
    asset.Save()
    stage = Usd.Stage.Open(str(path))
    stage.GetPrimAtPath("/Shot/Right/Anim").GetAttribute("blendShapeWeights").Clear()  # hold the smile at 0
    for m in shot_materials:
        UsdShade.Material.Define(stage, m)
    for character, k in keys.items():
        key_dofs(stage, f"{character}/Controls", k)
    stage.Save()
    return path


def render_pair(path, frames):
    """(handle, [rgba per frame]) rendered through the scene handle with SEED; the objectId masks of
    the characters (at frame 1: nothing moves)."""
    handle, out = render_through_handle(path, frames, RenderOptions(progress=False),
                                        lambda h: h.render_layers(SEED, ("objectId",)))
    ids = {name: i for i, name in handle.object_names.items()}
    layers = out[0][1]
    masks = {c: (layers["objectId"][..., 0] == ids[f"{c}/Geo"]) & (out[0][0][..., 3] == 1) for c in CHARACTERS}
    return handle, [rgba for rgba, _ in out], masks


def test_one_character_dims_the_light_and_the_other_tints_its_own_material(tmp_path):
    """Frame 2: Left's sunGain 0.5 (the shot's sun: both halve) and Right's skinTint 1 (Right's
    /Shot/Right/Looks/Skin only: it renders as the tinted colour authored, halved); frame 3: both
    characters' sunGain 0.5 — one light, two DOFs: the product, a quarter — and Right's tint back at 0."""
    keys = {"/Shot/Left": {"sunGain": [(1, 1.0), (2, 0.5), (3, 0.5)]},
            "/Shot/Right": {"skinTint": [(1, 0.0), (2, 1.0), (3, 0.0)], "sunGain": [(1, 1.0), (2, 1.0), (3, 0.5)]}}
    handle, (plain, driven, both), masks = render_pair(driven_pair(tmp_path / "a", keys), [1, 2, 3])
    _, (authored,), _ = render_pair(driven_pair(tmp_path / "b", {}, colour=np.multiply((0.6, 0.5, 0.4), TINT)), [1])
    left, right = masks["/Shot/Left"], masks["/Shot/Right"]
    assert left.sum() > 100 and right.sum() > 100 and plain[left, :3].min() > 0.01
    np.testing.assert_allclose(driven[left, :3], 0.5 * plain[left, :3], rtol=1e-4)
    np.testing.assert_allclose(driven[right, :3], 0.5 * authored[right, :3], rtol=1e-4)
    assert (driven[right, 0] / driven[right, 1]).mean() < 0.8 * (plain[right, 0] / plain[right, 1]).mean()
    np.testing.assert_allclose(both[left | right, :3], 0.25 * plain[left | right, :3], rtol=1e-4)
    assert {b.dof.target for b in handle.targets.dofs if b.dof.kind == "material"} == {
        "/Shot/Left/Looks/Skin", "/Shot/Right/Looks/Skin"}


def test_the_frame_loop_keeps_the_characters_values_apart(tmp_path):
    """render_shot to EXR: Right alone tints (the DOF names are the same in both characters): Left's
    pixels stay, Right's lose red against green."""
    from pipeline.output.image_io import read_image

    keys = {"/Shot/Right": {"skinTint": [(1, 0.0), (2, 1.0)]}}
    path = driven_pair(tmp_path, keys)
    _, _, masks = render_pair(path, [1])
    results = render_shot(path, tmp_path / "out", RenderOptions(frames="1-2", progress=False, preview=False))
    (a, _), (b, _) = (read_image(r.path) for r in results)
    left, right = masks["/Shot/Left"], masks["/Shot/Right"]
    np.testing.assert_allclose(b[left, :3], a[left, :3], rtol=2e-3)
    redness = lambda img: img[right, 0].sum() / img[right, 1].sum()  # noqa: E731
    assert redness(b) < 0.6 * redness(a)


def test_two_characters_blending_one_material_is_an_error_naming_both(tmp_path):
    dofs = (Dof("toOther", "material", target="/Looks/Shared", parameter="blend", blend_with="/Looks/Other"),)
    path = driven_pair(tmp_path, {}, dofs=dofs, shot_materials=("/Looks/Shared", "/Looks/Other"))
    with pytest.raises(ShotError, match=r"DOFs 'toOther' \(/Shot/Left/Controls\) and 'toOther' "
                                        r"\(/Shot/Right/Controls\) both blend material '/Looks/Shared'"):
        render_shot(path, tmp_path / "out", RenderOptions(frames="1", progress=False))
    assert not any((tmp_path / "out").glob("*.exr"))


def test_a_relative_target_the_character_lacks_names_its_resolved_path(tmp_path):
    dofs = (Dof("skinTint", "material", target="Looks/Skn", parameter="tint"),)
    with pytest.raises(ShotError, match=r"/Shot/Left/Controls.*DOF 'skinTint' names material "
                                        r"'/Shot/Left/Looks/Skn'.*did you mean '/Shot/Left/Looks/Skin'"):
        ShotRenderer(driven_pair(tmp_path, {}, dofs=dofs), RenderOptions(progress=False)).prepare([1])


def test_no_kernel_compiles_after_the_first_frame_with_both_characters_driving(tmp_path):
    from pipeline.bench import bench_render

    keys = {"/Shot/Left": {"sunGain": [(1, 1.0), (3, 0.4)]}, "/Shot/Right": {"skinTint": [(1, 0.0), (3, 1.0)]}}
    r = bench_render.measure(driven_pair(tmp_path, keys), "1-3", "preview", width=32, height=24, spp=1)
    assert r["kernels_compiled_after_first"] == 0, r["new_kernels"]
    assert r["kernels_new_after_first"] == 0, r["new_kernels"]
