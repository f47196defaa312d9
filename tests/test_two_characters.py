"""Two characters in one shot (shot_builders.two_character_shot: two references to one
asset, keyed differently): each gets its own rig, its points match pxr.UsdSkel, both
render with distinct object ids and Cryptomatte names, one smiles while the other holds
still, no kernel compiles after the first frame, and the tools that take one character
say so."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from pxr import Usd

from pipeline.render.frame_loop import RenderOptions, ShotRenderer, render_shot
from pipeline.shot.data import ShotError
from pipeline.shot.reader import read_shot
from shot_builders import two_character_shot
from synthetic_rigs import usdskel_reference

FRAMES = (1, 3)
CHARACTERS = ("/Shot/Left", "/Shot/Right")


@pytest.fixture(scope="module")
def shot(tmp_path_factory) -> Path:
    return two_character_shot(tmp_path_factory.mktemp("two") / "two.usda", FRAMES)


@pytest.fixture(scope="module")
def rendered(shot):
    """(renderer, {frame: (rgba, layers, {object name: id})}) of both frames, both at the
    shot's seed (the same samples: what holds still covers the same pixels exactly)."""
    renderer = ShotRenderer(shot, RenderOptions(progress=False))
    renderer._ensure_scene(FRAMES)
    handle, out = renderer._handle, {}
    for frame in FRAMES:
        handle.set_frame(renderer.evaluate([frame]), 0, frame - renderer.shot.frame_start)
        rgba, layers = handle.render_layers(renderer.shot.seed, ("objectId", "P"))
        out[frame] = (rgba, layers, {name: i for i, name in handle.object_names.items()})
    return renderer, out


def test_every_skelroot_is_a_character_with_its_own_rig(shot, rendered):
    renderer, _ = rendered
    assert read_shot(shot).characters == CHARACTERS
    assert [r.character.skel_root for r in renderer._rigs] == list(CHARACTERS)


def test_each_characters_points_match_usdskel(shot, rendered):
    renderer, _ = rendered
    stage = Usd.Stage.Open(str(shot))
    geometry = renderer.evaluate(list(FRAMES))
    assert [m.path for m in geometry] == [f"{c}/Geo" for c in CHARACTERS]
    for root, ours in zip(CHARACTERS, geometry):
        ref = usdskel_reference(stage, np.array(FRAMES, np.float64), skel_root=root, space="world")
        np.testing.assert_allclose(np.array(ours.points), ref[ours.path][0], atol=1e-5)
    # keyed differently: at the last frame the right one smiles (its top corners up 0.8), the left does not
    left, right = (np.array(m.points) for m in geometry)
    np.testing.assert_allclose(right[0] - left[0], np.broadcast_to([3.2, 0, 0], left[0].shape), atol=1e-5)
    lift = right[1] - left[1] - [3.2, 0, 0]
    np.testing.assert_allclose(lift[[15, 19], 1], 0.8, atol=1e-5)
    assert np.abs(np.delete(lift, [15, 19], axis=0)).max() < 1e-5


def test_both_render_with_distinct_ids_and_one_smiles(rendered):
    renderer, frames = rendered
    masks = {f: {c: frames[f][1]["objectId"][..., 0] == frames[f][2][f"{c}/Geo"] for c in CHARACTERS}
             for f in FRAMES}
    for f in FRAMES:
        assert all(m.sum() > 50 for m in masks[f].values())
        assert not (masks[f][CHARACTERS[0]] & masks[f][CHARACTERS[1]]).any()
        # each one's pixels are on its own side of the frame, at z = 0
        for c, side in zip(CHARACTERS, (-1, 1)):
            p = frames[f][1]["P"][masks[f][c]]
            assert (np.sign(p[:, 0]) == side).all()
            np.testing.assert_allclose(p[:, 2], 0.0, atol=1e-4)
    # the left one holds still: the same pixels; the right one's smile covers more of them
    np.testing.assert_array_equal(masks[1][CHARACTERS[0]], masks[3][CHARACTERS[0]])
    assert masks[3][CHARACTERS[1]].sum() > masks[1][CHARACTERS[1]].sum() + 20
    names = renderer._handle.crypto_names["CryptoObject"]
    assert {f"{c}/Geo" for c in CHARACTERS} <= set(names)


def test_the_job_writes_both_characters_ids(shot, tmp_path):
    from pipeline.output import image_io

    results = render_shot(shot, tmp_path / "out", RenderOptions(frames="1", progress=False))
    assert [r.status for r in results] == ["done"]
    _, spec = image_io.read_image(results[0].path)
    ids = str(spec.getattribute("facerender:objectIds"))
    assert "/Shot/Left/Geo" in ids and "/Shot/Right/Geo" in ids, ids


def test_no_kernel_compiles_after_the_first_frame(shot):
    from pipeline.bench import bench_render

    r = bench_render.measure(shot, "1-3", "preview", width=32, height=24, spp=1)
    assert r["kernels_compiled_after_first"] == 0, r["new_kernels"]
    assert r["kernels_new_after_first"] == 0, r["new_kernels"]


def test_a_turntable_of_two_characters_is_an_error_naming_them(shot, tmp_path):
    from pipeline.turntable import author_turntable

    with pytest.raises(ShotError, match=r"two\.usda: 2 characters \(/Shot/Left, /Shot/Right\)"):
        author_turntable(shot, tmp_path / "tt")


def test_a_bad_second_character_is_an_input_error_before_any_frame(shot, tmp_path):
    """The second character is prepared and checked like the first: its error names it."""
    from pxr import Sdf, Vt

    from rig.errors import RigError

    bad = tmp_path / "bad.usda"
    stage = Usd.Stage.Open(str(shot))
    stage.GetRootLayer().Export(str(bad))
    stage = Usd.Stage.Open(str(bad))
    stage.OverridePrim("/Shot/Right/Anim").CreateAttribute("translations", Sdf.ValueTypeNames.Float3Array).Set(
        Vt.Vec3fArray([(float("nan"), 0, 0)]))
    stage.Save()
    with pytest.raises(RigError, match=r"/Shot/Right/Anim"):
        render_shot(bad, tmp_path / "out", RenderOptions(frames="1", progress=False))
    assert not any((tmp_path / "out").glob("*.exr"))


def ict_pair_shot(path: Path, asset: Path) -> Path:
    """Two references to the ICT head side by side (/Shot/Left, /Shot/Right, 32 cm apart),
    each with its own ``over "Controls"``: only the right one keys ``joy`` 0 → 1 over frames 1-2."""
    from pxr import Gf, Sdf, UsdGeom, UsdLux, UsdRender

    stage = Usd.Stage.CreateNew(str(path))
    UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.y)
    UsdGeom.SetStageMetersPerUnit(stage, 0.01)
    stage.SetStartTimeCode(1)
    stage.SetEndTimeCode(2)
    stage.SetFramesPerSecond(24)
    for name, x in (("Left", -16.0), ("Right", 16.0)):
        char = stage.DefinePrim(f"/Shot/{name}")
        char.GetReferences().AddReference(str(asset), "/ICTFace")
        UsdGeom.Xformable(char).AddTranslateOp().Set(Gf.Vec3d(x, 0, 0))
    for name, joy in (("Left", (0.0, 0.0)), ("Right", (0.0, 1.0))):
        attr = stage.OverridePrim(f"/Shot/{name}/Controls").CreateAttribute("facerender:dof:joy",
                                                                            Sdf.ValueTypeNames.Float)
        attr.Set(joy[0], 1)
        attr.Set(joy[1], 2)
    cam = UsdGeom.Camera.Define(stage, "/Cam")
    cam.CreateFocalLengthAttr(50.0)
    cam.CreateHorizontalApertureAttr(36.0)
    cam.CreateClippingRangeAttr(Gf.Vec2f(1.0, 1000.0))
    UsdGeom.Xformable(cam).AddTranslateOp().Set(Gf.Vec3d(0, -4, 110))
    UsdLux.DistantLight.Define(stage, "/Sun").CreateIntensityAttr(3.0)
    settings = UsdRender.Settings.Define(stage, "/Render/Settings")
    settings.CreateResolutionAttr(Gf.Vec2i(96, 48))
    settings.CreateCameraRel().SetTargets([cam.GetPath()])
    settings.GetPrim().CreateAttribute("facerender:samplesPerPixel", Sdf.ValueTypeNames.Int).Set(1)
    stage.Save()
    return path


def test_two_ict_faces_one_smiling(ict_asset, tmp_path):
    """The issue's case: two ICT characters keyed through their own controls; both render,
    the smiling one's mouth moves, the other's pixels stay as they were."""
    renderer = ShotRenderer(ict_pair_shot(tmp_path / "pair.usda", ict_asset),
                            RenderOptions(progress=False, texture_resolution=64, write_masks=True))
    renderer._ensure_scene([1, 2])
    handle, masks = renderer._handle, {}
    geometry = {}
    for frame in (1, 2):
        geometry[frame] = [np.array(m.points) for m in renderer.evaluate([frame])]
        handle.set_frame(renderer.evaluate([frame]), 0, frame - 1)
        _, layers = handle.render_layers(renderer.shot.seed, ("objectId",))
        ids = {name: i for i, name in handle.object_names.items()}
        masks[frame] = {c: layers["objectId"][..., 0] == ids[f"{c}/Head"] for c in CHARACTERS}
    assert all(masks[f][c].sum() > 100 for f in (1, 2) for c in CHARACTERS)
    meshes = [m.path for r in renderer._rigs for m in r.meshes]
    left = [i for i, p in enumerate(meshes) if p.startswith("/Shot/Left/")]
    right = [i for i, p in enumerate(meshes) if p.startswith("/Shot/Right/")]
    assert all(np.array_equal(geometry[1][i], geometry[2][i]) for i in left)
    head = meshes.index("/Shot/Right/Head")
    assert np.abs(geometry[2][head] - geometry[1][head]).max() > 0.3  # cm: the smile
    assert any(not np.array_equal(geometry[1][i], geometry[2][i]) for i in right)
    np.testing.assert_array_equal(masks[1]["/Shot/Left"], masks[2]["/Shot/Left"])
    # --write-masks: each head's skin groups get files of their own (not one overwriting the other)
    assert [r.status for r in renderer.render([2], tmp_path / "out")] == ["done"]
    masks_written = sorted(p.name for p in (tmp_path / "out" / "masks").glob("*.exr"))
    for c in ("Shot_Left_Head", "Shot_Right_Head"):
        assert any(name.startswith(f"pair.{c}_") for name in masks_written), masks_written


def test_bake_bakes_both_characters_like_usdskel(shot, tmp_path):
    from rig.bake import bake_usd
    from test_bake import assert_baked_like_usdskel

    out = tmp_path / "baked.usda"
    bake_usd(shot, out)
    baked = assert_baked_like_usdskel(str(shot), out)
    for root in CHARACTERS:
        assert baked.GetPrimAtPath(f"{root}/Geo").GetAttribute("points").GetNumTimeSamples() == len(
            range(FRAMES[0], FRAMES[1] + 1))
