"""UsdPreviewSurface inputs beyond the basic five, tested by rendering tiny_shot's quad:
emissiveColor (an area emitter on the shape), clearcoat and clearcoatRoughness,
opacityThreshold (a binary cut-out), the specular workflow, and the inputs that are only
warned about (occlusion, displacement), each warning naming the prim and the input."""

from __future__ import annotations

import warnings

import numpy as np
import pytest
from pxr import Gf, Sdf, Usd, UsdGeom, UsdLux, UsdShade, Vt

from pipeline.render.frame_loop import RenderOptions, ShotRenderer
from pipeline.shot.reader import read_shot
from shading.materials import CLEARCOAT_ROUGHEST, Material, bsdf_for, clearcoat_gloss, specular_eta
from shot_builders import tiny_shot, write_png

SURFACE = "/Char/Looks/M/Surface"

_TYPES = {"emissiveColor": Sdf.ValueTypeNames.Color3f, "diffuseColor": Sdf.ValueTypeNames.Color3f,
          "specularColor": Sdf.ValueTypeNames.Color3f, "useSpecularWorkflow": Sdf.ValueTypeNames.Int,
          "normal": Sdf.ValueTypeNames.Normal3f}


def _shot(tmp_path, *, light: float = 2.0, name: str = "m.usda", texture=None, **inputs):
    """tiny_shot's quad centred in view (st (0,0) at its bottom-left), bound to a
    UsdPreviewSurface with ``inputs``; the sun's intensity ``light``. ``texture``:
    (input, file, output) read through a UsdUVTexture."""
    path = tiny_shot(tmp_path / name, quad_x=0.0, rise=0.0)
    stage = Usd.Stage.Open(str(path))
    quad = UsdGeom.Mesh(stage.GetPrimAtPath("/Char/Quad"))
    UsdGeom.PrimvarsAPI(quad).CreatePrimvar("st", Sdf.ValueTypeNames.TexCoord2fArray, UsdGeom.Tokens.vertex).Set(
        Vt.Vec2fArray([(0, 0), (1, 0), (1, 1), (0, 1)]))
    UsdLux.DistantLight(stage.GetPrimAtPath("/Sun")).GetIntensityAttr().Set(light)
    mat = UsdShade.Material.Define(stage, "/Char/Looks/M")
    surf = UsdShade.Shader.Define(stage, SURFACE)
    surf.CreateIdAttr("UsdPreviewSurface")
    for key, value in inputs.items():
        kind = _TYPES.get(key, Sdf.ValueTypeNames.Float)
        surf.CreateInput(key, kind).Set(Gf.Vec3f(*value) if isinstance(value, tuple) else value)
    if texture is not None:
        target, file, output = texture
        tex = UsdShade.Shader.Define(stage, "/Char/Looks/M/Texture")
        tex.CreateIdAttr("UsdUVTexture")
        tex.CreateInput("file", Sdf.ValueTypeNames.Asset).Set(str(file))
        tex.CreateOutput(output, Sdf.ValueTypeNames.Float3 if output == "rgb" else Sdf.ValueTypeNames.Float)
        kind = _TYPES.get(target, Sdf.ValueTypeNames.Float)
        surf.CreateInput(target, kind).ConnectToSource(tex.ConnectableAPI(), output)
    mat.CreateSurfaceOutput().ConnectToSource(surf.ConnectableAPI(), "surface")
    UsdShade.MaterialBindingAPI.Apply(quad.GetPrim()).Bind(mat)
    stage.GetRootLayer().Save()
    return path


def _render(shot, spp=16, size=48):
    renderer = ShotRenderer(shot, RenderOptions(width=size, height=size, spp=spp))
    renderer._ensure_scene()
    geometry = renderer._rig.evaluate(np.array([1.0]), space="world")
    renderer._handle.set_frame(geometry, 0, 0)
    return renderer._handle.render_layers(seed=1, aovs=())[0]


def _quad_pixels(tmp_path, rgba=None):
    """(rows, cols) slices well inside the quad (2 pixels in from its edges), from an opaque render."""
    if rgba is None:
        rgba = _render(_shot(tmp_path, name="solid.usda"), spp=4)
    rows, cols = np.nonzero(rgba[..., 3] > 0.99)
    return slice(rows.min() + 2, rows.max() - 1), slice(cols.min() + 2, cols.max() - 1)


def test_emissive_quad_is_bright_with_the_light_off(tmp_path):
    dark = _render(_shot(tmp_path, light=0.0, name="dark.usda"))
    lit = _render(_shot(tmp_path, light=0.0, emissiveColor=(2.0, 1.0, 0.5)))
    rows, cols = _quad_pixels(tmp_path)
    assert np.abs(dark[rows, cols, :3]).max() == 0.0  # no light, no emission: black
    # seen head-on, an area emitter's radiance is the pixel's value (plus nothing reflected)
    np.testing.assert_allclose(lit[rows, cols, :3].reshape(-1, 3).mean(axis=0), [2.0, 1.0, 0.5], rtol=1e-3)
    assert lit[rows, cols, 3].min() > 0.99  # the emitting quad still covers its pixels


def test_textured_emission_follows_the_texture(tmp_path):
    img = np.zeros((8, 8, 3), np.uint8)
    img[:, 4:] = 255  # right half emits white (sRGB 255 = linear 1)
    tex = write_png(tmp_path / "half.png", img)
    rgba = _render(_shot(tmp_path, light=0.0, texture=("emissiveColor", tex.name, "rgb")))
    rows, cols = _quad_pixels(tmp_path)
    mid = (cols.start + cols.stop) // 2
    assert rgba[rows, mid + 2:cols.stop, :3].min() > 0.99
    assert rgba[rows, cols.start:mid - 2, :3].max() < 0.01


def test_clearcoat_adds_a_highlight_as_sharp_as_its_roughness(tmp_path):
    # the sun is behind the camera: its mirror reflection is at the quad's centre
    def centre_and_side(**inputs):
        rgba = _render(_shot(tmp_path, name=f"c{len(inputs)}{inputs.get('clearcoatRoughness', '')}.usda",
                             roughness=0.8, **inputs), spp=64)
        lum = rgba[..., :3].mean(axis=-1)
        return lum[24, 24], lum[24, 20]

    plain = centre_and_side()
    rough = centre_and_side(clearcoat=1.0, clearcoatRoughness=0.3)
    sharp = centre_and_side(clearcoat=1.0, clearcoatRoughness=0.05)
    assert abs(plain[0] / plain[1] - 1.0) < 0.05  # a rough base: no highlight to speak of
    assert rough[0] > 1.5 * plain[0] and rough[1] > 1.5 * plain[1]  # a broad coat lobe
    assert sharp[0] > 10 * rough[0] and sharp[0] / sharp[1] > 10  # a sharp one, peaked at the centre


def test_clearcoat_roughness_maps_onto_mitsubas_gloss():
    # the same GGX alpha: UsdPreviewSurface's r², Mitsuba's lerp(0.1, 0.001, gloss)
    for r in (0.0, 0.05, 0.2, CLEARCOAT_ROUGHEST):
        g = clearcoat_gloss(r)
        alpha = 0.1 + (0.001 - 0.1) * g
        assert alpha == pytest.approx(max(r * r, 0.001), abs=1e-9)
    assert clearcoat_gloss(0.9) == 0.0  # rougher than Mitsuba's coat can be: its roughest
    bsdf = bsdf_for(Material("/m", clearcoat=0.5, clearcoat_roughness=0.2))
    assert bsdf["clearcoat"] == 0.5 and bsdf["clearcoat_gloss"] == pytest.approx(clearcoat_gloss(0.2))
    assert "clearcoat" not in bsdf_for(Material("/m"))  # no coat: the BSDF as before


def test_opacity_threshold_cuts_out_a_constant_opacity(tmp_path):
    rows, cols = _quad_pixels(tmp_path)
    below = _render(_shot(tmp_path, name="below.usda", opacity=0.4, opacityThreshold=0.5))
    above = _render(_shot(tmp_path, name="above.usda", opacity=0.6, opacityThreshold=0.5))
    translucent = _render(_shot(tmp_path, name="plain.usda", opacity=0.6))
    assert below[..., 3].max() == 0.0  # below the threshold: fully cut out
    assert above[rows, cols, 3].min() == 1.0  # from the threshold on: fully present, not 60 %
    assert translucent[rows, cols, 3].mean() < 0.8  # (without a threshold, opacity 0.6 is see-through)


def test_opacity_threshold_on_a_texture_is_a_binary_mask(tmp_path):
    img = np.full((8, 8, 4), 255, np.uint8)
    img[..., 3] = np.linspace(0, 255, 8).astype(np.uint8)[None, :]  # alpha ramps up to the right
    tex = write_png(tmp_path / "ramp.png", img)
    rgba = _render(_shot(tmp_path, texture=("opacity", tex.name, "a"), opacityThreshold=0.5))
    rows, cols = _quad_pixels(tmp_path)
    alpha = rgba[rows, cols, 3]
    # texel columns 0-3 (alpha < 0.5) cut, 4-7 kept; pixels inside a texel are 0 or 1 exactly
    inside = np.abs(alpha - 0.5) > 0.49
    assert inside.mean() > 0.85
    assert set(np.unique(alpha[inside])) <= {0.0, 1.0}
    assert alpha[:, :alpha.shape[1] // 2 - 1].max() < 1e-6 and alpha[:, alpha.shape[1] // 2 + 1:].min() == 1.0


def test_specular_workflow_sets_the_reflectance_from_specular_colour(tmp_path):
    assert specular_eta((0.04, 0.04, 0.04)) == pytest.approx(1.5)  # F0 4 %: glass
    bsdf = bsdf_for(Material("/m", metallic=1.0, use_specular_workflow=True, specular_color=(0.04, 0.04, 0.04)))
    assert bsdf["metallic"] == 0.0 and bsdf["eta"] == pytest.approx(1.5)  # metallic is not used in it
    dull = _render(_shot(tmp_path, name="dull.usda", roughness=0.3, useSpecularWorkflow=1,
                         specularColor=(0.02, 0.02, 0.02)), spp=64)
    shiny = _render(_shot(tmp_path, name="shiny.usda", roughness=0.3, useSpecularWorkflow=1,
                          specularColor=(0.5, 0.5, 0.5)), spp=64)
    assert shiny[24, 24, :3].mean() > 3 * dull[24, 24, :3].mean()


def _warnings(shot) -> list[str]:
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        read_shot(shot)
    return [str(w.message) for w in caught]


@pytest.mark.parametrize("inputs, says", [
    ({"occlusion": 0.5}, r"inputs:occlusion is not used: .*path tracer computes occlusion itself"),
    ({"displacement": 0.1}, r"inputs:displacement is not rendered: Mitsuba 3 has no displacement"),
    ({"useSpecularWorkflow": 1, "specularColor": (0.5, 0.2, 0.1)},
     r"inputs:specularColor .*useSpecularWorkflow = 1.*luminance.*hue is dropped"),
    ({"clearcoat": 1.0, "clearcoatRoughness": 0.6}, r"inputs:clearcoatRoughness 0.6 is rougher than"),
])
def test_inputs_not_rendered_as_written_are_warned_about_naming_prim_and_input(tmp_path, inputs, says):
    messages = _warnings(_shot(tmp_path, **inputs))
    hits = [m for m in messages if SURFACE in m]
    assert len(hits) == 1 and __import__("re").search(says, hits[0]), messages


def test_a_texture_on_displacement_or_occlusion_is_warned_about(tmp_path):
    tex = write_png(tmp_path / "grey.png", np.full((4, 4, 3), 128, np.uint8))
    for target in ("displacement", "occlusion"):
        messages = _warnings(_shot(tmp_path, name=f"{target}.usda", texture=(target, tex.name, "r")))
        assert [m for m in messages if f"{SURFACE}: inputs:{target} is not" in m], messages


def test_inputs_at_their_fallbacks_are_not_warned_about(tmp_path):
    shot = _shot(tmp_path, occlusion=1.0, displacement=0.0, useSpecularWorkflow=0, specularColor=(0.5, 0.2, 0.1),
                 clearcoat=0.0, clearcoatRoughness=0.9, opacityThreshold=0.0, emissiveColor=(0.0, 0.0, 0.0))
    assert not [m for m in _warnings(shot) if SURFACE in m]


def test_a_primvar_reader_on_an_input_read_only_as_a_constant_is_warned_about(tmp_path):
    shot = _shot(tmp_path)
    stage = Usd.Stage.Open(str(shot))
    reader = UsdShade.Shader.Define(stage, "/Char/Looks/M/Metal")
    reader.CreateIdAttr("UsdPrimvarReader_float")
    reader.CreateInput("varname", Sdf.ValueTypeNames.String).Set("metal")
    reader.CreateInput("fallback", Sdf.ValueTypeNames.Float).Set(0.25)
    reader.CreateOutput("result", Sdf.ValueTypeNames.Float)
    surf = UsdShade.Shader(stage.GetPrimAtPath(SURFACE))
    surf.CreateInput("metallic", Sdf.ValueTypeNames.Float).ConnectToSource(reader.ConnectableAPI(), "result")
    stage.GetRootLayer().Save()
    messages = _warnings(shot)
    assert [m for m in messages if f"{SURFACE}: inputs:metallic reads primvar 'metal'" in m], messages
    with pytest.warns(UserWarning, match="inputs:metallic reads primvar"):
        assert read_shot(shot).materials["/Char/Looks/M"].metallic == 0.25  # the reader's fallback
