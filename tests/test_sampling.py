"""The sampling recipes (pipeline/scene/sampling.py): the sampler keeps every count the
scene renders, light samples pass see-through layers, emitter choice follows what the
lights send the subject, and none of it changes the picture's mean."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from pxr import Gf, Sdf, Usd, UsdGeom, UsdLux, UsdRender, UsdShade, Vt

import rig.backend  # noqa: F401  (libLLVM before drjit)
from pipeline.render.frame_loop import RenderOptions, ShotRenderer
from pipeline.scene.build import build_scene, sample_counts
from pipeline.scene.emitters import UNIFORM_SHARE, light_key, selection_weights
from pipeline.scene.sampling import CURRENT, PREVIOUS, SAMPLINGS, keeps_count, sampler_dict, sampling
from pipeline.shot.reader import read_shot

DEFAULT_SHOT = Path(__file__).resolve().parents[1] / "scenes" / "default.usda"


def test_the_multijitter_rule_is_mitsubas():
    """keeps_count is asked of Mitsuba itself: the counts it keeps and those it rounds up."""
    import mitsuba as mi

    mi.set_variant(rig.backend.MITSUBA_VARIANT)
    level = mi.logger().log_level()
    mi.logger().set_log_level(mi.LogLevel.Error)  # rounding is warned about per count
    try:
        for n in range(1, 301):
            probe = mi.load_dict({"type": "multijitter", "sample_count": 1})
            probe.set_sample_count(n)
            assert keeps_count("multijitter", n) == (probe.sample_count() == n), n
    finally:
        mi.logger().set_log_level(level)
    assert keeps_count("multijitter", 64) and not keeps_count("multijitter", 32)
    with pytest.raises(ValueError, match="choose one of"):
        keeps_count("sobol", 4)


def test_a_count_the_sampler_would_round_falls_back_to_independent_samples():
    recipe = sampling(CURRENT)
    assert sampler_dict(recipe, {64, 16, 1}) == {"type": "multijitter"}
    assert sampler_dict(recipe, {32, 16, 1}) == {"type": "independent"}  # 32 would become 35
    assert sampler_dict(sampling(PREVIOUS), {64, 16, 1}) == {"type": "independent"}
    with pytest.raises(ValueError, match="2026.12-uniform"):
        sampling("nope")


def test_the_scene_counts_its_passes():
    shot = read_shot(DEFAULT_SHOT)
    assert sample_counts(shot) == {shot.spp, min(shot.spp, 16), 1}


def test_light_selection_follows_what_each_light_sends_the_face():
    """The default shot's portrait rig: the key gets most light samples, the fill (two stops
    under it) fewer, every light at least the uniform share, the mean weight 1."""
    shot = read_shot(DEFAULT_SHOT)
    weights = selection_weights(shot, subject=(0.0, 0.0, 5.0))
    by_name = {light.path.rsplit("/", 1)[-1]: weights[light_key(i, light)] for i, light in enumerate(shot.lights)}
    assert set(by_name) == {"Key", "Fill", "Rim", "Dome"}
    assert by_name["Key"] == max(by_name.values())
    assert by_name["Key"] > 2 * by_name["Fill"]
    assert min(by_name.values()) >= UNIFORM_SHARE - 1e-9
    assert np.mean(list(by_name.values())) == pytest.approx(1.0)


def _see_through_shot(path: Path, layers: int) -> Path:
    """A grey card facing the camera, lit by a softbox beside the camera, behind ``layers``
    fully clear cards (opacity 0: see-through ``mask`` layers), as the lash cards, the
    eye-occlusion and eye-blend layers and the preview cornea lie over the iris."""
    stage = Usd.Stage.CreateNew(str(path))
    stage.SetStartTimeCode(1)
    stage.SetEndTimeCode(1)
    UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.y)
    cards = [("/Set/Card", 0.0, 0.18)] + [(f"/Set/Layer{k}", 1.0 + 0.3 * k, None) for k in range(layers)]
    for prim_path, z, grey in cards:
        mesh = UsdGeom.Mesh.Define(stage, prim_path)
        mesh.CreatePointsAttr(Vt.Vec3fArray([(-2, -2, z), (2, -2, z), (2, 2, z), (-2, 2, z)]))
        mesh.CreateFaceVertexCountsAttr(Vt.IntArray([4]))
        mesh.CreateFaceVertexIndicesAttr(Vt.IntArray([0, 1, 2, 3]))
        material = UsdShade.Material.Define(stage, f"/Looks/{prim_path.rsplit('/', 1)[-1]}")
        shader = UsdShade.Shader.Define(stage, f"{material.GetPath()}/Surface")
        shader.CreateIdAttr("UsdPreviewSurface")
        shader.CreateInput("diffuseColor", Sdf.ValueTypeNames.Color3f).Set(Gf.Vec3f(grey or 0.5))
        if grey is None:
            shader.CreateInput("opacity", Sdf.ValueTypeNames.Float).Set(0.0)
        material.CreateSurfaceOutput().ConnectToSource(shader.ConnectableAPI(), "surface")
        UsdShade.MaterialBindingAPI.Apply(mesh.GetPrim()).Bind(material)
    cam = UsdGeom.Camera.Define(stage, "/Cam")
    cam.CreateFocalLengthAttr(50.0)
    cam.CreateHorizontalApertureAttr(36.0)
    UsdGeom.Xformable(cam).AddTranslateOp().Set(Gf.Vec3d(0, 0, 10))
    light = UsdLux.RectLight.Define(stage, "/Softbox")
    light.CreateWidthAttr(3.0)
    light.CreateHeightAttr(3.0)
    light.CreateIntensityAttr(4.0)
    UsdGeom.Xformable(light).AddTranslateOp().Set(Gf.Vec3d(2, 1, 6))
    settings = UsdRender.Settings.Define(stage, "/Render/Settings")
    settings.CreateResolutionAttr(Gf.Vec2i(24, 24))
    settings.CreateCameraRel().SetTargets([cam.GetPath()])
    stage.Save()
    return path


def _card_brightness(shot_path: Path, recipe: str) -> float:
    renderer = ShotRenderer(shot_path, RenderOptions(frames=(1,), progress=False, quality="preview"))
    renderer.prepare([1])
    handle = build_scene(renderer.shot, renderer._rigs, sampling_name=recipe)
    handle.set_frame(renderer.evaluate([1], check=False), 0, 0)
    rgb = handle.render_beauty(3, 64)[6:18, 6:18, :3]  # the card's middle
    return float(rgb.mean())


def test_see_through_layers_do_not_end_paths(tmp_path):
    """Behind four clear layers the card is as bright as without them (the current recipe's
    volpath does not count a null pass as a bounce); the previous recipe's path tracer
    spent its maxDepth of 6 on them and rendered the card black, as the eyes' dark ring was."""
    bare = _see_through_shot(tmp_path / "bare.usda", layers=0)
    covered = _see_through_shot(tmp_path / "covered.usda", layers=4)
    now = _card_brightness(covered, CURRENT) / _card_brightness(bare, CURRENT)
    before = _card_brightness(covered, PREVIOUS) / _card_brightness(bare, PREVIOUS)
    assert now == pytest.approx(1.0, abs=0.04)
    assert before < 0.2


def test_every_recipe_is_named_by_its_key():
    assert all(name == recipe.name for name, recipe in SAMPLINGS.items())
    assert {CURRENT, PREVIOUS} <= set(SAMPLINGS)
