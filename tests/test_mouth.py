"""The mouth's look (rig/ict/mouth_look.py, shading/translucency.py), tested on the committed
ICT asset against its own geometry (vertex colours and roughness sampled where the geometry
says gum, tongue, incisal edge), and by rendering: the open mouth of surprise in the mouth
close-up (scenes/mouth_closeup.usda, frame 26), a thin translucent slab at final quality,
and roughness read from a primvar."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from pxr import Gf, Sdf, Usd, UsdGeom, UsdLux, UsdRender, UsdShade, Vt

from pipeline.render.frame_loop import RenderOptions, ShotRenderer
from pipeline.shot.data import ShotError
from pipeline.shot.reader import read_shot
from shot_builders import tiny_shot

REPO = Path(__file__).resolve().parents[1]
ICT = REPO / "scenes" / "assets" / "ict_face" / "ict_face.usdc"
MOUTH_SHOT = REPO / "scenes" / "mouth_closeup.usda"
SURPRISE_FRAME = 26  # scenes/make_emotions_shot.py: surprise = 1 at frames 24..28


def _luminance(rgb):
    return rgb @ np.array([0.2126, 0.7152, 0.0722])


def _saturation(rgb):
    return (rgb.max(axis=-1) - rgb.min(axis=-1)) / np.maximum(rgb.max(axis=-1), 1e-9)


@pytest.fixture(scope="module")
def head():
    """(points (N, 3) cm, displayColor (N, 3), {subset: vertex ids}, {subset: face ids},
    face count) of the committed asset's head."""
    stage = Usd.Stage.Open(str(ICT))
    mesh = UsdGeom.Mesh(stage.GetPrimAtPath("/ICTFace/Head"))
    points = np.array(mesh.GetPointsAttr().Get(), np.float64)
    colour = np.array(mesh.GetDisplayColorPrimvar().Get(), np.float64)
    counts = np.array(mesh.GetFaceVertexCountsAttr().Get())
    indices = np.array(mesh.GetFaceVertexIndicesAttr().Get())
    starts = np.concatenate([[0], np.cumsum(counts)[:-1]])
    faces, verts = {}, {}
    for subset in UsdGeom.Subset.GetAllGeomSubsets(mesh):
        f = np.array(subset.GetIndicesAttr().Get())
        faces[subset.GetPrim().GetName()] = f
        verts[subset.GetPrim().GetName()] = np.unique(np.concatenate([indices[s:s + c] for s, c in
                                                                      zip(starts[f], counts[f])]))
    return points, colour, verts, faces, len(counts)


def _nearest(a, b):
    return np.array([np.linalg.norm(b - p, axis=1).min() for p in a])


def test_the_mouths_lining_is_its_own_subset_inside_the_mouth(head):
    points, _, verts, faces, n_faces = head
    allf = np.concatenate(list(faces.values()))
    assert len(allf) == n_faces == len(np.unique(allf))  # still a partition
    socket = points[verts["M_MouthSocket"]]
    teeth = points[verts["M_Teeth"]]
    assert len(faces["M_MouthSocket"]) > 1000
    # it surrounds the teeth: within the mouth's box, around the teeth's centroid
    lo, hi = teeth.min(axis=0) - 1.0, teeth.max(axis=0) + 1.0
    assert ((socket > lo - [0, 0, 5]) & (socket < hi)).all()  # (it runs back into the throat)
    # what is left of the back of the head's skin is outside the mouth
    back = points[verts["M_BackHead"]]
    inside = (np.abs(back[:, 0]) < 2.5) & (back[:, 1] > -5.0) & (back[:, 1] < -1.5) & (back[:, 2] > 4.0) \
        & (back[:, 2] < 9.0)
    assert not inside.any()
    stage = Usd.Stage.Open(str(ICT))
    surface = UsdShade.Material(stage.GetPrimAtPath("/ICTFace/Looks/M_MouthSocket")).ComputeSurfaceSource()[0]
    assert surface.GetInput("diffuseColor").HasConnectedSource()  # reads displayColor
    assert stage.GetPrimAtPath("/ICTFace/Looks/M_MouthSocket").GetAttribute("facerender:skinMaps").Get() is None


def test_gums_are_pinker_than_the_tongue_and_darken_at_the_teeth(head):
    """Sampled at vertices, by the geometry alone: gum is the mucosa hugging the teeth
    (2–3.5 mm from one; its margin, within 0.7 mm), tongue the top of the mass in the middle of the mouth, far from
    every tooth."""
    points, colour, verts, _, _ = head
    inside = verts["M_GumsTongue"]
    teeth = points[verts["M_Teeth"]]
    to_tooth = _nearest(points[inside], teeth)
    gum = inside[(to_tooth < 0.35) & (to_tooth > 0.2)]
    margin = inside[to_tooth < 0.07]
    p = points[inside]
    tongue_top = inside[(to_tooth > 0.8) & (np.abs(p[:, 0]) < 1.0) & (p[:, 2] > 6.0) & (p[:, 2] < 8.5)
                        & (p[:, 1] > -4.2)]
    assert len(gum) > 50 and len(margin) > 20 and len(tongue_top) > 10, (len(gum), len(margin), len(tongue_top))
    g, m, t = (colour[ids].mean(axis=0) for ids in (gum, margin, tongue_top))
    print(f"gum {g.round(3)} margin {m.round(3)} tongue {t.round(3)}")
    assert g[1] / g[0] > 1.15 * t[1] / t[0]  # pinker: more green (and blue) for its red
    assert g[2] / g[0] > 1.1 * t[2] / t[0]
    assert _luminance(m) < 0.8 * _luminance(g)  # the margin is darker
    assert t[0] > 2.5 * t[1]  # the tongue is red, not grey


def test_teeth_run_from_a_grey_translucent_edge_to_a_yellower_neck(head):
    """Upper front incisors: the lowest fifth of the crowns (the biting edge) is greyer and
    bluer than the fifth next to the gums."""
    points, colour, verts, _, _ = head
    teeth = verts["M_Teeth"]
    gums = points[verts["M_GumsTongue"]]
    front = teeth[(np.abs(points[teeth, 0]) < 0.9) & (points[teeth, 1] > -3.4) & (points[teeth, 2] > 9.6)]
    y = points[front, 1]
    at_gum = front[_nearest(points[front], gums) < 0.06]
    gum_line = np.median(points[at_gum, 1])
    edge = front[y < y.min() + 0.2 * (gum_line - y.min())]
    neck = front[(y < gum_line) & (y > gum_line - 0.2 * (gum_line - y.min()))]
    assert len(edge) > 5 and len(neck) > 5
    e, n = colour[edge].mean(axis=0), colour[neck].mean(axis=0)
    print(f"incisal edge {e.round(3)}, neck {n.round(3)}")
    assert e[2] / e[0] > 1.3 * n[2] / n[0]  # bluer (less yellow) at the edge
    assert _saturation(e) < 0.7 * _saturation(n)


@pytest.fixture(scope="module")
def surprise_render():
    """The open mouth of surprise, preview, 96², 16 spp: (rgba, layers, {material: id})."""
    renderer = ShotRenderer(MOUTH_SHOT, RenderOptions(width=96, height=96, spp=16, texture_resolution=128,
                                                      denoise=False))
    renderer._ensure_scene()
    handle = renderer._handle
    handle.set_frame(renderer.evaluate([SURPRISE_FRAME]), 0, SURPRISE_FRAME - renderer.shot.frame_start)
    rgba, layers = handle.render_layers(seed=3, aovs=("albedo", "Z", "materialId"))
    ids = {name.rsplit("/", 1)[-1]: i for i, name in handle.material_names.items()}
    return rgba, layers, ids


def test_the_open_mouth_falls_off_from_the_lips_and_is_neither_black_nor_flat(surprise_render):
    rgba, layers, ids = surprise_render
    mid = layers["materialId"][..., 0]
    interior = np.isin(mid, [ids["M_GumsTongue"], ids["M_MouthSocket"]])
    face = mid == ids["M_Face"]
    assert interior.sum() > 150, interior.sum()  # the mouth is open and in view
    lum = _luminance(rgba[..., :3])
    depth = layers["Z"][..., 0]
    near_cut, far_cut = np.percentile(depth[interior], [25, 75])
    near = lum[interior & (depth <= near_cut)].mean()
    far = lum[interior & (depth >= far_cut)].mean()
    skin = lum[face].mean()
    print(f"interior near {near:.5f} far {far:.5f} (face {skin:.4f}), {interior.sum()} px")
    assert near > 1.5 * far  # darker towards the throat
    assert lum[interior].mean() > 0.015 * skin  # not a black hole
    assert np.percentile(lum[interior], 90) > 3.0 * np.percentile(lum[interior], 10)  # not flat
    red = rgba[..., :3][interior].mean(axis=0)
    assert red[0] > 2.0 * red[1]  # it reads as flesh


def test_teeth_render_brighter_and_less_saturated_than_the_gums(surprise_render):
    rgba, layers, ids = surprise_render
    mid = layers["materialId"][..., 0]
    teeth, gums = mid == ids["M_Teeth"], mid == ids["M_GumsTongue"]
    assert teeth.sum() > 10 and gums.sum() > 10, (teeth.sum(), gums.sum())
    for name in ("beauty", "albedo"):
        rgb = rgba[..., :3] if name == "beauty" else layers["albedo"]
        t, g = rgb[teeth].mean(axis=0), rgb[gums].mean(axis=0)
        print(f"{name}: teeth {t.round(4)} gums {g.round(4)}")
        assert _luminance(t) > 1.5 * _luminance(g)
        # In the beauty the teeth also take the red light the tongue and lips bounce onto them.
        assert _saturation(t) < (0.75 if name == "albedo" else 0.85) * _saturation(g)


# --- final quality: a translucent shell -------------------------------------------------------

def _slab_shot(path: Path, thickness_cm: float, mean_free_path_mm=None) -> Path:
    """A closed 4 × 4 cm slab ``thickness_cm`` thick facing a camera on +Z, lit only from
    behind (a distant light shining towards the camera), at final quality; its material
    white-ish and, with ``mean_free_path_mm``, translucent."""
    stage = Usd.Stage.CreateNew(str(path))
    stage.SetStartTimeCode(1)
    stage.SetEndTimeCode(1)
    UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.y)
    UsdGeom.SetStageMetersPerUnit(stage, 0.01)
    h, t = 2.0, thickness_cm / 2
    corners = [(x, y, z) for z in (-t, t) for y in (-h, h) for x in (-h, h)]
    quads = [(0, 2, 3, 1), (4, 5, 7, 6), (0, 1, 5, 4), (2, 6, 7, 3), (0, 4, 6, 2), (1, 3, 7, 5)]  # outward
    slab = UsdGeom.Mesh.Define(stage, "/Slab")
    slab.CreatePointsAttr(Vt.Vec3fArray(corners))
    slab.CreateFaceVertexCountsAttr(Vt.IntArray([4] * 6))
    slab.CreateFaceVertexIndicesAttr(Vt.IntArray([i for q in quads for i in q]))
    slab.CreateSubdivisionSchemeAttr("none")
    mat = UsdShade.Material.Define(stage, "/Looks/Enamel")
    surf = UsdShade.Shader.Define(stage, "/Looks/Enamel/Surface")
    surf.CreateIdAttr("UsdPreviewSurface")
    surf.CreateInput("diffuseColor", Sdf.ValueTypeNames.Color3f).Set(Gf.Vec3f(0.6, 0.55, 0.45))
    surf.CreateInput("ior", Sdf.ValueTypeNames.Float).Set(1.63)
    mat.CreateSurfaceOutput().ConnectToSource(surf.ConnectableAPI(), "surface")
    if mean_free_path_mm is not None:
        mat.GetPrim().CreateAttribute("facerender:translucency:meanFreePathMm", Sdf.ValueTypeNames.Float3,
                                      variability=Sdf.VariabilityUniform).Set(Gf.Vec3f(*mean_free_path_mm))
    UsdShade.MaterialBindingAPI.Apply(slab.GetPrim()).Bind(mat)
    cam = UsdGeom.Camera.Define(stage, "/Camera")
    cam.CreateFocalLengthAttr(50.0)
    cam.CreateHorizontalApertureAttr(12.0)
    cam.CreateVerticalApertureAttr(12.0)
    UsdGeom.Xformable(cam).AddTranslateOp().Set(Gf.Vec3d(0, 0, 20))
    sun = UsdLux.DistantLight.Define(stage, "/Sun")  # shines down its -Z: turned to shine along +Z
    sun.CreateIntensityAttr(3.0)
    UsdGeom.Xformable(sun).AddRotateYOp().Set(180.0)
    settings = UsdRender.Settings.Define(stage, "/Render/Settings")
    settings.CreateResolutionAttr(Gf.Vec2i(16, 16))
    settings.CreateCameraRel().SetTargets([cam.GetPath()])
    settings.GetPrim().CreateAttribute("facerender:quality", Sdf.ValueTypeNames.Token).Set("final")
    settings.GetPrim().CreateAttribute("facerender:samplesPerPixel", Sdf.ValueTypeNames.Int).Set(64)
    stage.SetMetadata("renderSettingsPrimPath", "/Render/Settings")
    stage.GetRootLayer().Save()
    return path


def _front_brightness(path: Path, quality: str = "final") -> float:
    renderer = ShotRenderer(path, RenderOptions(quality=quality, denoise=False))
    renderer._ensure_scene()
    renderer._handle.set_frame(renderer.evaluate([1]), 0, 0)
    rgba = renderer._handle.render_layers(seed=1, aovs=())[0]
    return float(_luminance(rgba[4:12, 4:12, :3]).mean())  # the middle of the slab's front


def test_a_thin_translucent_shell_lets_the_light_through_at_final(tmp_path):
    mfp = (1.2, 0.9, 0.7)
    thin = _front_brightness(_slab_shot(tmp_path / "thin.usda", 0.1, mfp))
    thick = _front_brightness(_slab_shot(tmp_path / "thick.usda", 1.5, mfp))
    opaque = _front_brightness(_slab_shot(tmp_path / "opaque.usda", 0.1))
    preview = _front_brightness(_slab_shot(tmp_path / "thin_preview.usda", 0.1, mfp), quality="preview")
    print(f"front of the slab lit from behind: thin {thin:.4f} thick {thick:.5f} opaque {opaque:.5f} "
          f"thin at preview {preview:.5f}")
    assert thin > 0.02 and thin > 20 * max(opaque, 1e-4)
    assert thin > 5 * thick  # 1 mm of enamel-like scattering passes light; 15 mm does not
    assert preview < 0.05 * thin  # preview renders the surface alone, as authored


@pytest.mark.parametrize("value", [(0.0, 1.0, 1.0), (1.0, float("nan"), 1.0), (-1.0, 1.0, 1.0)])
def test_a_bad_mean_free_path_is_an_error_naming_the_prim_and_value(tmp_path, value):
    path = _slab_shot(tmp_path / "bad.usda", 0.1, value)
    with pytest.raises(ShotError, match=r"bad\.usda.*/Looks/Enamel.*meanFreePathMm"):
        read_shot(path)


def test_the_tongues_top_is_matte_and_its_underside_glossy(head):
    """primvars:roughness, read by the gums-and-tongue material: the papillae of the tongue's
    top are rougher than the wet underside and sides."""
    points, _, verts, _, _ = head
    stage = Usd.Stage.Open(str(ICT))
    mesh = UsdGeom.Mesh(stage.GetPrimAtPath("/ICTFace/Head"))
    roughness = np.array(UsdGeom.PrimvarsAPI(mesh).GetPrimvar("roughness").Get())
    normals = np.array(mesh.GetNormalsAttr().Get())
    inside = verts["M_GumsTongue"]
    far = inside[_nearest(points[inside], points[verts["M_Teeth"]]) > 0.8]
    top, under = far[normals[far, 1] > 0.8], far[normals[far, 1] < -0.3]
    assert len(top) > 20 and len(under) > 20
    print(f"tongue roughness: top {roughness[top].mean():.3f}, underside {roughness[under].mean():.3f}")
    assert roughness[top].mean() > roughness[under].mean() + 0.2
    reader = stage.GetPrimAtPath("/ICTFace/Looks/M_GumsTongue/roughnessReader")
    assert reader and reader.GetAttribute("inputs:varname").Get() == "roughness"


def _quad_shot(path: Path, roughness=None, primvar=None) -> Path:
    """tiny_shot's quad, centred, facing the camera and the sun head-on (its highlight in the
    middle), with a constant ``roughness`` or one read from a vertex ``primvar`` (4 values)."""
    tiny_shot(path, quad_x=0.0, rise=0.0)
    stage = Usd.Stage.Open(str(path))
    quad = UsdGeom.Mesh(stage.GetPrimAtPath("/Char/Quad"))
    mat = UsdShade.Material.Define(stage, "/Char/Looks/M")
    surf = UsdShade.Shader.Define(stage, "/Char/Looks/M/Surface")
    surf.CreateIdAttr("UsdPreviewSurface")
    surf.CreateInput("diffuseColor", Sdf.ValueTypeNames.Color3f).Set(Gf.Vec3f(0.05, 0.05, 0.05))
    rough = surf.CreateInput("roughness", Sdf.ValueTypeNames.Float)
    rough.Set(0.5 if roughness is None else roughness)
    if primvar is not None:
        UsdGeom.PrimvarsAPI(quad).CreatePrimvar("roughness", Sdf.ValueTypeNames.FloatArray,
                                                UsdGeom.Tokens.vertex).Set(Vt.FloatArray(primvar))
        reader = UsdShade.Shader.Define(stage, "/Char/Looks/M/RoughnessReader")
        reader.CreateIdAttr("UsdPrimvarReader_float")
        reader.CreateInput("varname", Sdf.ValueTypeNames.String).Set("roughness")
        rough.ConnectToSource(reader.ConnectableAPI(), "result")
    mat.CreateSurfaceOutput().ConnectToSource(surf.ConnectableAPI(), "surface")
    UsdShade.MaterialBindingAPI.Apply(quad.GetPrim()).Bind(mat)
    stage.GetRootLayer().Save()
    return path


def test_roughness_read_from_a_primvar_renders_as_that_roughness(tmp_path):
    def centre(path):
        renderer = ShotRenderer(path, RenderOptions(width=32, height=32, spp=64, denoise=False))
        renderer._ensure_scene()
        renderer._handle.set_frame(renderer.evaluate([1]), 0, 0)
        return float(_luminance(renderer._handle.render_layers(seed=1, aovs=())[0][12:20, 12:20, :3]).mean())

    glossy, matte = centre(_quad_shot(tmp_path / "g.usda", 0.2)), centre(_quad_shot(tmp_path / "m.usda", 0.8))
    from_primvar = centre(_quad_shot(tmp_path / "p.usda", primvar=[0.2] * 4))
    print(f"highlight: roughness 0.2 {glossy:.4f}, 0.8 {matte:.4f}, primvar 0.2 {from_primvar:.4f}")
    assert glossy > 2.0 * matte
    assert from_primvar == pytest.approx(glossy, rel=0.02)


def test_translucency_on_a_skin_material_is_warned_about_naming_it(tmp_path):
    path = _slab_shot(tmp_path / "skin.usda", 0.1, (1.0, 1.0, 1.0))
    stage = Usd.Stage.Open(str(path))
    stage.GetPrimAtPath("/Looks/Enamel").CreateAttribute("facerender:skinMaps", Sdf.ValueTypeNames.Token,
                                                         variability=Sdf.VariabilityUniform).Set("procedural")
    stage.GetRootLayer().Save()
    with pytest.warns(UserWarning, match=r"skin\.usda: /Looks/Enamel: facerender:translucency:meanFreePathMm is not"):
        read_shot(path)
