"""DOFs that drive the renderer (rig/dof.py kinds light, material, skinLayer), tested by rendering.

The shots are tiny_shot's two quads (/Char/Quad behind /Char/Front) with their
materials given UsdPreviewSurfaces, the DistantLight /Sun and a SphereLight
/Key, and a Controls prim whose DOFs drive them, keyed per test. Frames are
rendered through the scene handle with one seed for every frame, so the
noise is the same sample for sample and ratios that are exact in the light
transport (a light's contribution is linear in its emission) hold to float
precision; one test goes through the whole frame loop to the EXR files.
"""

from __future__ import annotations

from contextlib import contextmanager
from pathlib import Path

import numpy as np
import pytest
from pxr import Gf, Sdf, Usd, UsdGeom, UsdLux, UsdShade

from pipeline.bench import bench_render
from pipeline.output.image_io import read_image
from pipeline.render.frame_loop import RenderOptions, ShotRenderer, render_shot
from pipeline.shot.data import ShotError
from rig.controls import RigSpec, key_dofs, write_controls
from rig.dof import Dof, DofTable
from rig.errors import RigError
from shot_builders import tiny_shot

SEED = 7
SIZE = dict(width=32, height=24)
FRONT = (0.7, 0.3, 0.2)  # /Looks/Front's diffuseColor
TINT = (0.25, 1.0, 0.5)  # tint DOF's colour at value 1
KEY_COLOUR = (1.0, 0.5, 0.25)
GREEN = (0.1, 0.7, 0.15)  # /Looks/Green's diffuseColor (roughness 0.3), bound to nothing  # the key light's colour DOF at value 1

# Every test's rig: these DOFs (keyGain is computed from dim by the rig's expression).
DOFS = (
    Dof("dim", "control", default=0.0, minimum=0.0, maximum=2.0),
    Dof("keyGain", "light", default=1.0, minimum=0.0, maximum=1.0, target="/Key", parameter="intensity"),
    Dof("keyStops", "light", default=0.0, minimum=-4.0, maximum=4.0, target="/Key", parameter="exposure"),
    Dof("keyColour", "light", target="/Key", parameter="color", colors=((1, 1, 1), KEY_COLOUR)),
    Dof("sunGain", "light", default=1.0, target="/Sun", parameter="intensity"),
    Dof("frontTint", "material", target="/Looks/Front", parameter="tint", colors=((1, 1, 1), TINT)),
    Dof("frontRough", "material", default=1.0, target="/Looks/Front", parameter="roughness"),
    Dof("backToGreen", "material", target="/Looks/Back", parameter="blend", blend_with="/Looks/Green"),
)
EXPRESSIONS = {"keyGain": "1 - 0.5 * dim"}


def _surface(stage, path, colour, roughness):
    material = UsdShade.Material.Define(stage, path)
    shader = UsdShade.Shader.Define(stage, f"{path}/Surface")
    shader.CreateIdAttr("UsdPreviewSurface")
    shader.CreateInput("diffuseColor", Sdf.ValueTypeNames.Color3f).Set(Gf.Vec3f(*colour))
    shader.CreateInput("roughness", Sdf.ValueTypeNames.Float).Set(float(roughness))
    material.CreateSurfaceOutput().ConnectToSource(shader.ConnectableAPI(), "surface")


def dof_shot(path, keys: dict, *, front=FRONT, front_roughness=0.4, back=(0.6, 0.6, 0.6), back_roughness=0.6,
             dofs=DOFS,
             expressions=EXPRESSIONS, spp=8):
    """tiny_shot's two quads, still, with surfaces, a key light and the DOFs; ``keys``: DOF
    name -> [(frame, value), ...] authored on ``over "Controls"`` in a layer of its own."""
    tiny_shot(path, rise=0.0, second_quad=True, frames=(1, 3))
    stage = Usd.Stage.Open(str(path))
    _surface(stage, "/Looks/Front", front, front_roughness)
    _surface(stage, "/Looks/Back", back, back_roughness)
    _surface(stage, "/Looks/Green", GREEN, 0.3)
    key = UsdLux.SphereLight.Define(stage, "/Key")
    key.CreateRadiusAttr(0.5)
    key.CreateIntensityAttr(60.0)
    key.AddTranslateOp().Set(Gf.Vec3d(-2.0, 1.5, 5.0))
    stage.GetPrimAtPath("/Cam").GetAttribute("xformOp:translate").Set(Gf.Vec3d(1.2, 0.0, 6.0))  # closer
    stage.GetPrimAtPath("/Render/Settings").GetAttribute("facerender:samplesPerPixel").Set(spp)
    table = DofTable(dofs)
    write_controls(stage, "/Char", table, [RigSpec("main", table.names, expressions)])
    stage.Save()
    # The animation, as a shot keys a character: an over on its Controls prim.
    anim = Usd.Stage.Open(str(path))
    key_dofs(anim, "/Char/Controls", keys)
    anim.Save()
    return path


def render_frames(path, frames, aovs=("materialId",)):
    """(rgba (H, W, 4), layers) per frame of ``frames``, all with seed SEED."""
    renderer = ShotRenderer(path, RenderOptions(**SIZE, progress=False))
    renderer._ensure_scene(frames)
    handle = renderer._handle
    geometry = renderer._rig.evaluate(renderer.shot.time_codes(frames), space="world")
    out = []
    for i, frame in enumerate(frames):
        handle.set_frame(geometry, i, frame - renderer.shot.frame_start)
        out.append(handle.render_layers(SEED, aovs))
    return out, handle


def pixels_of(layers, handle, material: str) -> np.ndarray:
    """(H, W) bool: the pixels whose first hit is ``material``."""
    ids = {name: i for i, name in handle.material_names.items()}
    return np.rint(layers["materialId"][..., 0]) == ids[material]


# ------------------------------------------------------------------- lights

def test_intensity_dof_dims_the_key_light_by_the_expression(tmp_path):
    """dim 0, 1, 2 → keyGain = 1 − 0.5·dim = 1, 0.5, 0: the key's share of every pixel
    (frame minus the key-off frame, the sun's share being the same) halves."""
    shot = dof_shot(tmp_path / "dim.usda", {"dim": [(1, 0.0), (2, 1.0), (3, 2.0)]})
    (full, _), (half, _), (off, _) = render_frames(shot, [1, 2, 3])[0]
    key_full, key_half = full[..., :3] - off[..., :3], half[..., :3] - off[..., :3]
    assert key_full.mean() > 0.05 * full[..., :3].mean()  # the key lights the frame
    assert full[..., :3].mean() > half[..., :3].mean() > off[..., :3].mean()
    np.testing.assert_allclose(key_half, 0.5 * key_full, atol=1e-5 * full.max())


def test_exposure_dof_follows_powers_of_two(tmp_path):
    """keyStops 0, 1, 2: the key's share doubles per stop, (I2 − I1) = 2 (I1 − I0)."""
    shot = dof_shot(tmp_path / "stops.usda", {"keyStops": [(1, 0.0), (2, 1.0), (3, 2.0)]})
    (i0, _), (i1, _), (i2, _) = render_frames(shot, [1, 2, 3])[0]
    step1, step2 = i1[..., :3] - i0[..., :3], i2[..., :3] - i1[..., :3]
    assert step1.mean() > 0.1 * i0[..., :3].mean()
    np.testing.assert_allclose(step2, 2.0 * step1, atol=1e-5 * i2.max())


def test_colour_dof_tints_the_light(tmp_path):
    """The sun off (its gain 0), keyColour 0 → 1: each channel scales by KEY_COLOUR."""
    shot = dof_shot(tmp_path / "colour.usda", {"sunGain": [(1, 0.0)], "keyColour": [(1, 0.0), (2, 1.0)]})
    (white, _), (tinted, _) = render_frames(shot, [1, 2])[0]
    lit = white[..., :3].sum(axis=-1) > 1e-3
    assert lit.mean() > 0.3
    for c in range(3):
        np.testing.assert_allclose(tinted[lit, c], KEY_COLOUR[c] * white[lit, c], rtol=1e-4, atol=1e-6)


def test_dome_exposure_dof_scales_the_environment(tmp_path):
    """A DomeLight (the procedural sky) alone — sun and key at gain 0 — with domeStops 0 → −1:
    envmap's scale halves, and so does every pixel (its sampling does not depend on the scale)."""
    dofs = (DOFS[1], DOFS[4], Dof("domeStops", "light", minimum=-2.0, target="/Dome", parameter="exposure"))
    shot = dof_shot(tmp_path / "dome.usda", {"keyGain": [(1, 0.0)], "sunGain": [(1, 0.0)],
                                             "domeStops": [(1, 0.0), (2, -1.0)]}, dofs=dofs, expressions={})
    stage = Usd.Stage.Open(str(shot))
    UsdLux.DomeLight.Define(stage, "/Dome").CreateIntensityAttr(0.5)
    stage.Save()
    (full, _), (half, _) = render_frames(shot, [1, 2])[0]
    assert full[..., :3].mean() > 0.02
    np.testing.assert_allclose(half[..., :3], 0.5 * full[..., :3], rtol=1e-5, atol=1e-7)


def test_dimmed_light_through_the_frame_loop(tmp_path):
    """render_shot to EXR files: one quad under the sun alone (direct light only, so every
    sample of a pixel inside the quad is the same), sunGain keyed 1 → 0.5: frame 2 is half frame 1."""
    tiny_shot(tmp_path / "sun.usda", rise=0.0, frames=(1, 2))
    stage = Usd.Stage.Open(str(tmp_path / "sun.usda"))
    table = DofTable((Dof("sunGain", "light", default=1.0, target="/Sun", parameter="intensity"),))
    write_controls(stage, "/Char", table, [RigSpec("main", table.names)])
    key_dofs(stage, "/Char/Controls", {"sunGain": [(1, 1.0), (2, 0.5)]})
    stage.Save()
    results = render_shot(tmp_path / "sun.usda", tmp_path / "out", RenderOptions(progress=False, preview=False))
    (a, _), (b, _) = (read_image(r.path) for r in results)
    lit = (a[..., 3] == 1) & (b[..., 3] == 1)  # wholly on the quad in both (edge pixels' coverage is noise)
    assert lit.mean() > 0.03
    np.testing.assert_allclose(b[lit, :3], 0.5 * a[lit, :3], rtol=2e-3)  # half floats: 11 bits


# ---------------------------------------------------------------- materials

def test_tint_dof_renders_as_the_tinted_colour_authored(tmp_path):
    """frontTint at 1 renders what /Looks/Front authored with diffuseColor FRONT × TINT renders
    (the same seed: the same paths); at 0 the material as authored; the back quad keeps its colour."""
    driven, handle = render_frames(dof_shot(tmp_path / "tint.usda", {"frontTint": [(1, 0.0), (2, 1.0)]}), [1, 2])
    authored, _ = render_frames(dof_shot(tmp_path / "tinted.usda", {}, front=np.multiply(FRONT, TINT)), [1])
    (plain, layers), (tinted, _) = driven
    front = pixels_of(layers, handle, "/Looks/Front")
    assert front.mean() > 0.1
    np.testing.assert_allclose(tinted, authored[0][0], rtol=1e-4, atol=1e-6)
    redness = lambda img: img[front, 0].sum() / img[front, 1].sum()  # noqa: E731
    assert redness(tinted) < 0.5 * redness(plain)  # green-tinted: far less red than green


def test_roughness_dof_changes_the_highlight_as_authored(tmp_path):
    """frontRough 0.25 on roughness 0.4 renders as roughness 0.1 authored, and differs from 0.4."""
    driven, handle = render_frames(dof_shot(tmp_path / "rough.usda", {"frontRough": [(1, 1.0), (2, 0.25)]}),
                                   [1, 2])
    authored, _ = render_frames(dof_shot(tmp_path / "glossy.usda", {}, front_roughness=0.1), [1])
    (rough, layers), (glossy, _) = driven
    front = pixels_of(layers, handle, "/Looks/Front")
    np.testing.assert_allclose(glossy, authored[0][0], rtol=1e-4, atol=1e-6)
    change = np.abs(glossy[front, :3] - rough[front, :3]).max()
    assert change > 0.05 * rough[front, :3].max()


def test_blend_dof_goes_from_one_material_to_the_other(tmp_path):
    """backToGreen 0 → 1: /Char/Quad renders as /Looks/Back, then as /Looks/Green authored on
    /Looks/Back (the blend's sample choice uses the same random number, rescaled: within 2 %)."""
    driven, handle = render_frames(dof_shot(tmp_path / "blend.usda", {"backToGreen": [(1, 0.0), (2, 1.0)]},
                                            spp=32), [1, 2])
    grey, _ = render_frames(dof_shot(tmp_path / "grey.usda", {}, spp=32), [1])
    green, _ = render_frames(dof_shot(tmp_path / "green.usda", {}, back=GREEN, back_roughness=0.3, spp=32), [1])
    (at0, layers), (at1, _) = driven
    back = pixels_of(layers, handle, "/Looks/Back")
    assert back.mean() > 0.1
    mean = lambda img: img[back, :3].mean(axis=0)  # noqa: E731
    np.testing.assert_allclose(mean(at0), mean(grey[0][0]), rtol=0.02)
    np.testing.assert_allclose(mean(at1), mean(green[0][0]), rtol=0.02)
    assert mean(at1)[1] > 2 * mean(at1)[0]


def test_tint_and_roughness_dofs_scale_a_textured_material(tmp_path):
    """A material whose diffuseColor and roughness read texture files (test_texture_files'
    quad): the tint scales the texture's pixels, so the first-hit albedo is the plain one
    × TINT; the roughness DOF scales the roughness texture (the beauty changes)."""
    from shot_builders import write_png
    from test_texture_files import _textured_shot

    texture = write_png(tmp_path / "albedo.png", np.dstack([np.full((4, 4), v, np.uint8) for v in (200, 120, 60)]))
    shot = _textured_shot(tmp_path, texture, space="raw")
    stage = Usd.Stage.Open(str(shot))
    UsdShade.Shader(stage.GetPrimAtPath("/Char/Looks/Tex/Surface")).CreateInput(
        "roughness", Sdf.ValueTypeNames.Float).ConnectToSource(
        UsdShade.Shader(stage.GetPrimAtPath("/Char/Looks/Tex/Texture")).ConnectableAPI(), "r")
    UsdShade.Shader(stage.GetPrimAtPath("/Char/Looks/Tex/Texture")).CreateOutput("r", Sdf.ValueTypeNames.Float)
    table = DofTable((Dof("tint", "material", target="/Char/Looks/Tex", parameter="tint", colors=((1, 1, 1), TINT)),
                      Dof("rough", "material", target="/Char/Looks/Tex", parameter="roughness")))
    write_controls(stage, "/Char", table, [RigSpec("main", table.names)])
    key_dofs(stage, "/Char/Controls", {"tint": [(1, 0.0), (2, 1.0), (3, 1.0)], "rough": [(1, 1.0), (2, 1.0), (3, 0.2)]})
    stage.Save()
    (plain, a), (tinted, b), (glossy, _) = render_frames(shot, [1, 2, 3], aovs=("albedo", "materialId"))[0]
    quad = (a["materialId"][..., 0] == 1) & (plain[..., 3] == 1)
    assert quad.sum() > 30
    np.testing.assert_allclose(b["albedo"][quad], a["albedo"][quad] * np.float32(TINT), rtol=1e-5, atol=1e-6)
    assert np.abs(glossy[quad, :3] - tinted[quad, :3]).max() > 0.01 * tinted[quad, :3].max()


# ------------------------------------------------------------------ kernels

def test_no_kernel_compiled_after_the_first_frame_with_lights_and_materials_animated(tmp_path):
    """bench render's counter over frames 1-3 while a light and two materials animate."""
    shot = dof_shot(tmp_path / "kernels.usda", {"dim": [(1, 0.0), (3, 2.0)], "keyColour": [(1, 0.0), (3, 1.0)],
                                                    "frontTint": [(1, 0.0), (3, 1.0)],
                                                    "frontRough": [(1, 1.0), (3, 0.3)],
                                                    "backToGreen": [(1, 0.0), (3, 1.0)]})
    r = bench_render.measure(shot, "1-3", "preview", spp=2, **SIZE)
    assert r["kernels_launched_after_first"] > 0
    assert r["kernels_compiled_after_first"] == 0, r["new_kernels"]
    assert r["kernels_new_after_first"] == 0, r["new_kernels"]


# ------------------------------------------------------------------- errors

@pytest.mark.parametrize("dof, message", [
    (Dof("x", "light", default=1.0, target="/Kye", parameter="intensity"), "targets light '/Kye'.*did you mean '/Key'"),
    (Dof("x", "material", target="/Looks/Frnt", parameter="tint"), "material '/Looks/Frnt'.*did you mean"),
    (Dof("x", "material", target="/Looks/Back", parameter="blend", blend_with="/Looks/Blue"),
     "material '/Looks/Blue'"),
    (Dof("x", "material", target="/Looks/Green", parameter="tint"), "bound to no mesh"),
])
def test_bad_targets_are_errors_naming_the_dof_and_the_path(dof, message, tmp_path):
    shot = dof_shot(tmp_path / "bad.usda", {}, dofs=(dof,), expressions={})
    with pytest.raises(ShotError, match=f"Controls.*DOF 'x'.*{message}"):
        ShotRenderer(shot, RenderOptions(**SIZE, progress=False))._ensure_scene([1])


def test_a_tint_on_a_colour_read_from_a_primvar_has_no_parameter(tmp_path):
    """/Looks/Front's diffuseColor from a UsdPrimvarReader: Mitsuba's mesh_attribute has no
    traversable colour, so the tint DOF is an error naming it, not a silent no-op."""
    shot = dof_shot(tmp_path / "primvar.usda", {}, dofs=(DOFS[5],), expressions={})
    stage = Usd.Stage.Open(str(shot))
    UsdGeom.PrimvarsAPI(stage.GetPrimAtPath("/Char/Front")).CreatePrimvar(
        "displayColor", Sdf.ValueTypeNames.Color3fArray, UsdGeom.Tokens.vertex).Set([(1, 0, 0)] * 4)
    reader = UsdShade.Shader.Define(stage, "/Looks/Front/Colour")
    reader.CreateIdAttr("UsdPrimvarReader_float3")
    reader.CreateInput("varname", Sdf.ValueTypeNames.String).Set("displayColor")
    UsdShade.Shader(stage.GetPrimAtPath("/Looks/Front/Surface")).GetInput("diffuseColor").ConnectToSource(
        reader.ConnectableAPI(), "result")
    stage.Save()
    with pytest.raises(ShotError, match="DOF 'frontTint'.*'/Looks/Front'.*base colour.*no mi.traverse parameter"):
        ShotRenderer(shot, RenderOptions(**SIZE, progress=False))._ensure_scene([1])


def test_a_skin_layer_no_mesh_declares_is_a_rig_error(tmp_path):
    shot = dof_shot(tmp_path / "layer.usda", {}, dofs=(Dof("x", "skinLayer", target="blush"),), expressions={})
    with pytest.raises(RigError, match="Controls.*DOF 'x' targets shading attribute 'blush', which no mesh"):
        ShotRenderer(shot, RenderOptions(**SIZE, progress=False)).prepare([1])


def test_dome_colour_has_no_parameter(tmp_path):
    shot = dof_shot(tmp_path / "dome.usda", {}, dofs=(Dof("x", "light", target="/Dome", parameter="color"),),
                    expressions={})
    stage = Usd.Stage.Open(str(shot))
    UsdLux.DomeLight.Define(stage, "/Dome")
    stage.Save()
    with pytest.raises(ShotError, match="DOF 'x'.*'/Dome'.*dome"):
        ShotRenderer(shot, RenderOptions(**SIZE, progress=False))._ensure_scene([1])


@pytest.mark.parametrize("kw, message", [
    (dict(kind="light", target="/Key"), "needs a parameter"),
    (dict(kind="light", target="/Key", parameter="intesity"), "did you mean 'intensity'"),
    (dict(kind="material", target="/M", parameter="blend"), "needs blendWith"),
    (dict(kind="material", target="/M", parameter="roughness", colors=((1, 1, 1), (0, 1, 0))), "colorAt0"),
    (dict(kind="skinLayer", target="freckles"), "not one of blush, wrinkle"),
    (dict(kind="control", parameter="intensity"), "takes no parameter"),
])
def test_bad_render_dof_fields_are_rig_errors(kw, message):
    with pytest.raises(RigError, match=message):
        Dof("x", **kw)


def test_render_dofs_read_back_from_usd_with_neutral_defaults(tmp_path):
    """write_controls → read: the fields survive; an unauthored default is the neutral value."""
    shot = dof_shot(tmp_path / "read.usda", {})
    stage = Usd.Stage.Open(str(shot))
    for name in ("keyGain", "frontRough"):
        stage.GetPrimAtPath("/Char/Controls").RemoveProperty(f"facerender:dof:{name}:default")
    stage.Save()
    rig = ShotRenderer(shot, RenderOptions(**SIZE, progress=False))
    rig.prepare([1])
    dofs = {d.name: d for d in rig._rig.render_dofs}
    assert set(dofs) == {d.name for d in DOFS if d.kind != "control"}
    assert dofs["keyGain"].default == 1.0 and dofs["frontRough"].default == 1.0
    assert dofs["keyColour"].colors == ((1, 1, 1), KEY_COLOUR)
    assert dofs["backToGreen"].blend_with == "/Looks/Green"


# --------------------------------------------------------------- skin layers

EMOTIONS = Path(__file__).resolve().parents[1] / "scenes" / "emotions.usda"
FACE = "/Shot/Character/Looks/M_Face"
GREENER = (0.5, 1.0, 0.6)
SKIN_SIZE = dict(width=64, height=64, spp=2, texture_resolution=128)


def skin_shot(path, keys: dict) -> Path:
    """scenes/emotions.usda (the ICT face keyed through its controls) as a sublayer, with two
    DOFs added to its rig in the stronger layer: blushGain (skinLayer blush) and skinTint
    (material tint of the face's skin, white → GREENER)."""
    source = Usd.Stage.Open(str(EMOTIONS))
    stage = Usd.Stage.CreateNew(str(path))
    stage.GetRootLayer().subLayerPaths.append(str(EMOTIONS))
    for key in ("startTimeCode", "endTimeCode", "framesPerSecond", "timeCodesPerSecond", "metersPerUnit",
                "upAxis", "renderSettingsPrimPath"):
        stage.SetMetadata(key, source.GetMetadata(key))
    controls = stage.GetPrimAtPath("/Shot/Character/Controls")
    T = Sdf.ValueTypeNames

    def put(name, type_name, value):
        controls.CreateAttribute(name, type_name, custom=True, variability=Sdf.VariabilityUniform).Set(value)

    rig = controls.GetAttribute("facerender:rigs").Get()[0]
    for listing in ("facerender:dofs", f"facerender:rig:{rig}:dofs"):
        put(listing, T.TokenArray, list(controls.GetAttribute(listing).Get()) + ["blushGain", "skinTint"])
    put("facerender:dof:blushGain:kind", T.Token, "skinLayer")
    put("facerender:dof:blushGain:target", T.String, "blush")
    put("facerender:dof:blushGain:max", T.Double, 4.0)
    put("facerender:dof:skinTint:kind", T.Token, "material")
    put("facerender:dof:skinTint:target", T.String, FACE)
    put("facerender:dof:skinTint:parameter", T.Token, "tint")
    put("facerender:dof:skinTint:colorAt1", T.Color3f, Gf.Vec3f(*GREENER))
    key_dofs(stage, "/Shot/Character/Controls", keys)
    stage.Save()
    return path


def skin_frames(path, frames):
    """Per frame: (the face's UV maps as numpy, the albedo / blush / materialId layers), and
    per frame the kernels its set_frame and render launched that were new to the process."""
    renderer = ShotRenderer(path, RenderOptions(**SKIN_SIZE, progress=False))
    renderer._ensure_scene(frames)
    handle = renderer._handle
    face = next(p.key for p in handle.parts if p.material == FACE)
    geometry = renderer._rig.evaluate(renderer.shot.time_codes(frames), space="world")
    out, compiled = [], []
    for i, frame in enumerate(frames):
        with _kernel_history() as history:
            handle.set_frame(geometry, i, frame - renderer.shot.frame_start)
            _, layers = handle.render_layers(SEED, ("albedo", "blush", "materialId"))
        # new to this process: compiled, or loaded from the disk cache (a kernel recompiled
        # every frame would be a disk hit on a second run), as bench render counts them
        compiled.append([k for k in history if not k.get("cache_hit", True) or k.get("cache_disk", False)])
        out.append(({k: np.array(v) for k, v in handle.maps[face].items()}, layers))
    return out, compiled


@contextmanager
def _kernel_history():
    from rig.backend import dr

    was = dr.flag(dr.JitFlag.KernelHistory)
    dr.set_flag(dr.JitFlag.KernelHistory, True)
    dr.kernel_history_clear()
    history: list = []
    try:
        yield history
        history += [k for k in dr.kernel_history() if k["type"] == dr.KernelType.JIT]
    finally:
        dr.set_flag(dr.JitFlag.KernelHistory, was)


def test_info_lists_the_render_targets(tmp_path):
    from rig.describe import describe

    text = describe(dof_shot(tmp_path / "info.usda", {"dim": [(1, 0.0)]}))
    assert "render targets (7 DOFs" in text
    assert "light /Key: intensity <- keyGain" in text and "dim -> renderer: keyGain" in text
    assert "light /Key: color ((1, 1, 1) -> (1, 0.5, 0.25)) <- keyColour" in text
    assert "material /Looks/Back: blend with /Looks/Green <- backToGreen" in text


@pytest.fixture(scope="module")
def skin_renders(ict_asset, tmp_path_factory):
    """Frames 15 and 16 (joy, head still) of the plain emotions shot and of one whose frame 15
    doubles the blush layer and whose frame 16 tints the face green (after a warm-up frame 14
    with other values: 15 and 16 must reuse its kernels)."""
    folder = tmp_path_factory.mktemp("skin")
    keys = {"blushGain": [(14, 0.5), (15, 2.0), (16, 1.0)], "skinTint": [(14, 0.5), (15, 0.0), (16, 1.0)]}
    (_, *driven), compiled = skin_frames(skin_shot(folder / "dofs.usda", keys), [14, 15, 16])
    plain, _ = skin_frames(EMOTIONS, [15, 16])
    return driven, plain, compiled[1:]


def test_blush_layer_dof_raises_the_cheeks_blush_and_redness(skin_renders):
    """blushGain 2: the blush mask doubles (where the per-point values stay under the clamp) and
    the cheeks' rendered albedo reddens; nothing changes where there is no blush."""
    driven, plain, _ = skin_renders
    (maps, layers), (plain_maps, plain_layers) = driven[0], plain[0]
    m, m0 = maps["blush_mask"], plain_maps["blush_mask"]
    moderate = (m0 > 0.02) & (m0 < 0.3)
    assert moderate.sum() > 100
    assert abs(np.median(m[moderate] / m0[moderate]) - 2.0) < 1e-3 and m.max() <= 1.0
    k = maps["albedo"].shape[0] // m0.shape[0]  # the masks are coarser than the maps at film size
    zero = np.repeat(np.repeat(m0 == 0, k, axis=0), k, axis=1)
    np.testing.assert_array_equal(maps["albedo"][zero], plain_maps["albedo"][zero])
    cheeks = (plain_layers["blush"][..., 0] > 0.15) & (layers["materialId"][..., 0] == 1)
    assert cheeks.sum() > 20
    redness = lambda lay: lay["albedo"][cheeks, 0].mean() / lay["albedo"][cheeks, 1].mean()  # noqa: E731
    assert redness(layers) > 1.02 * redness(plain_layers)
    assert layers["blush"][cheeks].mean() > 1.5 * plain_layers["blush"][cheeks].mean()


def test_skin_tint_dof_turns_the_face_green_and_compiles_nothing(skin_renders):
    """skinTint 1 at frame 16: the face's albedo map is the plain one × GREENER, texel for texel;
    frames 15 and 16 (new gain and tint values) compile no kernel after frame 14."""
    driven, plain, compiled = skin_renders
    (maps, layers), (plain_maps, plain_layers) = driven[1], plain[1]
    np.testing.assert_allclose(maps["albedo"], plain_maps["albedo"] * np.float32(GREENER), rtol=1e-6, atol=1e-7)
    face = layers["materialId"][..., 0] == 1
    assert face.sum() > 200
    ratio = layers["albedo"][face].mean(axis=0) / plain_layers["albedo"][face].mean(axis=0)
    np.testing.assert_allclose(ratio, GREENER, rtol=0.02)
    assert compiled == [[], []], [[k.get("hash") for k in c] for c in compiled]
