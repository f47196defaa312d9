"""DOFs that drive the hair (rig/dof.py kind ``hair``: pipeline/scene/dof_targets.py, rig/strands.py lift),
tested by rendering tiny frames of a few strands in front of tiny_shot's camera.

Free strands (the character's quad out of view) for the fibre's parameters: every frame is rendered
with one seed, so a DOF's value renders exactly what the hair authored at that value renders. Strands
bound to the quad (its top edge, lying along +y nearly flat on it) for the lift: the tips' image row
is where the camera projects the turned strand's tip.
"""

from __future__ import annotations

import numpy as np
import pytest
from pxr import Gf, Sdf, Usd, UsdGeom, Vt

from pipeline.bench import bench_render
from pipeline.render.frame_loop import RenderOptions, ShotRenderer
from pipeline.shot.data import ShotError
from rig.controls import RigSpec, key_dofs, write_controls
from rig.dof import Dof, DofTable
from rig.errors import RigError
from shot_builders import render_through_handle, tiny_shot

SEED = 3
SIZE = dict(width=48, height=48, spp=8)
EU, PHEO = 1.3, 0.2  # the strands' authored melanin (dark brown)
XS = np.linspace(-1.2, 1.2, 5)  # the strands' x
HAIR = "/Hair/Strands"
# Mitsuba 3.9 hair.cpp's absorption per unit concentration (Chiang et al. 2016 / d'Eon et al. 2011), RGB
SIGMA_EU = np.array([0.419, 0.697, 1.37])
SIGMA_PHEO = np.array([0.187, 0.4, 1.05])


def _strands(stage, path, points, counts, widths=0.5):
    c = UsdGeom.BasisCurves.Define(stage, path)
    c.CreateTypeAttr("linear")
    c.CreateCurveVertexCountsAttr(Vt.IntArray([int(n) for n in counts]))
    c.CreatePointsAttr(Vt.Vec3fArray.FromNumpy(np.asarray(points, np.float32)))
    c.CreateWidthsAttr(Vt.FloatArray([widths]))
    c.SetWidthsInterpolation("constant")
    return c


def _pigment(curves, eumelanin=None, pheomelanin=None, colour=None):
    api = UsdGeom.PrimvarsAPI(curves)
    if eumelanin is not None:
        api.CreatePrimvar("facerender:eumelanin", Sdf.ValueTypeNames.FloatArray, "constant").Set([eumelanin])
        api.CreatePrimvar("facerender:pheomelanin", Sdf.ValueTypeNames.FloatArray, "constant").Set([pheomelanin])
    if colour is not None:
        curves.CreateDisplayColorPrimvar("constant").Set(Vt.Vec3fArray([Gf.Vec3f(*colour)]))


def free_hair_shot(path, dofs, keys, *, eumelanin=EU, pheomelanin=PHEO, colour=None, frames=(1, 3)):
    """Five vertical strands at z = 0 in front of the camera (the quad out of view), their
    pigment melanin (or ``colour``), the rig's ``dofs`` keyed by ``keys`` (DOF -> [(frame, value)])."""
    tiny_shot(path, quad_x=20.0, rise=0.0, frames=frames)
    stage = Usd.Stage.Open(str(path))
    points = [(x, y, 0.0) for x in XS for y in (-2.0, 2.0)]
    curves = _strands(stage, HAIR, points, [2] * len(XS))
    _pigment(curves, None if colour is not None else eumelanin, pheomelanin, colour)
    table = DofTable(dofs)
    write_controls(stage, "/Char", table, [RigSpec("main", table.names)])
    stage.Save()
    anim = Usd.Stage.Open(str(path))
    key_dofs(anim, "/Char/Controls", keys)
    anim.Save()
    return path


def render(path, frames):
    """[(rgba (H, W, 4), layers)] of ``frames`` through the scene handle, all with SEED."""
    return render_through_handle(path, frames, RenderOptions(**SIZE, progress=False),
                                 lambda handle: handle.render_beauty(SEED, SIZE["spp"]))[1]


MELANIN = Dof("hairDark", "hair", default=1.0, target=HAIR, parameter="melanin")


def test_melanin_dof_renders_as_the_melanin_authored_and_darkens_blue_most(tmp_path):
    """hairDark 0, 0.5, 1 scales both concentrations: each frame renders what the strands authored at
    (0.5 · EU, 0.5 · PHEO) and (0, 0) render, sample for sample; 0 → 1 darkens the hair, blue the most
    and red the least (σ_a rises from red to blue), to under half but not below the inner paths' own
    transmission exp(-2 σ_a) (≈ 2 % in blue): the cuticle's reflection R is not absorbed, and under a
    frontal light it carries a good share of a white fibre's light back (TRT the rest)."""
    shot = free_hair_shot(tmp_path / "dark.usda", (MELANIN,), {"hairDark": [(1, 0.0), (2, 0.5), (3, 1.0)]})
    white, half, dark = render(shot, [1, 2, 3])
    half_authored, = render(free_hair_shot(tmp_path / "half.usda", (MELANIN,), {}, eumelanin=0.5 * EU,
                                           pheomelanin=0.5 * PHEO), [1])
    white_authored, = render(free_hair_shot(tmp_path / "white.usda", (MELANIN,), {}, eumelanin=0.0,
                                            pheomelanin=0.0), [1])
    np.testing.assert_allclose(half, half_authored, rtol=1e-4, atol=1e-6)
    np.testing.assert_allclose(white, white_authored, rtol=1e-4, atol=1e-6)
    hair = dark[..., 3] > 0.99
    assert hair.sum() > 60
    ratio = dark[hair, :3].mean(axis=0) / white[hair, :3].mean(axis=0)
    assert ratio[2] < ratio[1] < ratio[0] < 1.0, ratio
    sigma = EU * SIGMA_EU + PHEO * SIGMA_PHEO
    assert np.all(np.exp(-2 * sigma) < ratio) and ratio[0] < 0.5, ratio
    mid = half[hair, :3].mean(axis=0) / white[hair, :3].mean(axis=0)
    assert np.all(ratio < mid) and np.all(mid < 1.0)  # monotonic in the value


def test_roughness_and_eumelanin_dofs_render_as_authored(tmp_path):
    """longitudinalRoughness 0.5 and eumelanin 0.5 on (β_m 0.3, EU): what the hair BSDF at β_m 0.15
    and eumelanin EU / 2 renders (the hair BSDF's traversed values), and a different frame than 1."""
    from shading import hair as hair_shading

    dofs = (Dof("rough", "hair", default=1.0, target=HAIR, parameter="longitudinalRoughness"),
            Dof("eu", "hair", default=1.0, target=HAIR, parameter="eumelanin"))
    shot = free_hair_shot(tmp_path / "rough.usda", dofs, {"rough": [(1, 1.0), (2, 0.5)], "eu": [(1, 1.0), (2, 0.5)]},
                          frames=(1, 2))
    renderer = ShotRenderer(shot, RenderOptions(**SIZE, progress=False))
    renderer._ensure_scene([1, 2])
    handle = renderer._handle
    geometry = renderer.evaluate([1, 2])
    handle.set_frame(geometry, 0, 0)
    plain = handle.render_beauty(SEED, SIZE["spp"])
    handle.set_frame(geometry, 1, 1)
    driven = handle.render_beauty(SEED, SIZE["spp"])
    (part,) = handle.hair
    beta = float(np.array(handle.params[f"{part.key}.bsdf.longitudinal_roughness"])[0])
    eu = float(np.array(handle.params[f"{part.key}.bsdf.eumelanin"])[0])
    assert beta == pytest.approx(0.5 * hair_shading.LONGITUDINAL_ROUGHNESS, rel=1e-6)
    assert eu == pytest.approx(0.5 * EU, rel=1e-6)
    assert np.abs(driven - plain).max() > 0.02 * plain.max()


def test_tint_dof_on_a_display_colour_hair_renders_as_the_tinted_colour(tmp_path):
    """A displayColor hair (its σ_a from the colour): a tint to (1, 0.5, 0.25) at 1 renders what the
    colour × that authored renders."""
    base, tint = (0.6, 0.5, 0.4), (1.0, 0.5, 0.25)
    dofs = (Dof("warm", "hair", target=HAIR, parameter="tint", colors=((1, 1, 1), tint)),)
    driven = render(free_hair_shot(tmp_path / "tint.usda", dofs, {"warm": [(1, 1.0)]}, colour=base), [1])
    authored = render(free_hair_shot(tmp_path / "authored.usda", dofs, {}, colour=np.multiply(base, tint)), [1])
    np.testing.assert_allclose(driven[0], authored[0], rtol=1e-4, atol=1e-6)


# -------------------------------------------------------------------- lift

ROOT_Y, LENGTH, LEAN = 0.6, 1.5, np.radians(80.0)  # strands rooted on the quad, 80° from its normal


def lifted_hair_shot(path, keys):
    """tiny_shot's quad (x, y in [-1, 1], z = 0, normal +z toward the camera) holding five strands
    rooted at y = ROOT_Y, each LENGTH long, leaning LEAN from the normal toward +y (so at rest the
    tips stand above the quad's top edge in the image); DOF ``lift`` keyed by ``keys``."""
    tiny_shot(path, quad_x=0.0, rise=0.0, frames=(1, 3))
    stage = Usd.Stage.Open(str(path))
    xs = np.linspace(-0.8, 0.8, 5)
    steps = np.linspace(0.0, 1.0, 4)[:, None] * LENGTH * np.array([0.0, np.sin(LEAN), np.cos(LEAN)])
    points = np.concatenate([np.array([x, ROOT_Y, 0.0]) + steps for x in xs])
    curves = _strands(stage, HAIR, points, [4] * len(xs), widths=0.12)
    _pigment(curves, 0.3, 0.1)
    curves.GetPrim().CreateRelationship("facerender:bindMesh").SetTargets(["/Char/Quad"])
    api = UsdGeom.PrimvarsAPI(curves)
    tri, bary = [], []
    for x in xs:  # corners (-1,-1), (1,-1), (1,1), (-1,1): triangle 0 = (0, 1, 2), triangle 1 = (0, 2, 3)
        u, v = (x + 1) / 2, (ROOT_Y + 1) / 2
        if u >= v:
            tri.append(0), bary.append((u - v, v))  # p = v0 + b1 (v1 - v0) + b2 (v2 - v0)
        else:
            tri.append(1), bary.append((u, v - u))
    api.CreatePrimvar("facerender:rootFace", Sdf.ValueTypeNames.IntArray, "uniform").Set([0] * len(xs))
    api.CreatePrimvar("facerender:rootTriangle", Sdf.ValueTypeNames.IntArray, "uniform").Set(tri)
    api.CreatePrimvar("facerender:rootBarycentric", Sdf.ValueTypeNames.Float2Array, "uniform").Set(
        Vt.Vec2fArray([Gf.Vec2f(*b) for b in bary]))
    table = DofTable((Dof("hairUp", "hair", target=HAIR, parameter="lift"),))
    write_controls(stage, "/Char", table, [RigSpec("main", table.names)])
    key_dofs(stage, "/Char/Controls", keys)
    stage.Save()
    return path


def _tip_row(lift: float, height: int) -> float:
    """The image row (0 = top, pixel centres at +0.5) of the strand tips at ``lift``: the tip turned to
    LEAN · (1 − lift) from the normal, seen by tiny_shot's camera (z = 12, 50 mm lens, 36 mm aperture)."""
    angle = LEAN * (1.0 - lift)
    y, z = ROOT_Y + LENGTH * np.sin(angle), LENGTH * np.cos(angle)
    half = (12.0 - z) * 18.0 / 50.0
    return (1.0 - y / half) * height / 2


def test_lift_turns_the_strands_toward_the_normal_and_moves_the_tips(tmp_path):
    """hairUp 0, 0.5, 1: the topmost hair row in the image sits where the camera sees the turned tips
    (within a pixel and a half: the strands' radius and coverage); the roots stay put; no kernel is
    compiled after frame 1 (bench render's counter over frames 1-3)."""
    shot = lifted_hair_shot(tmp_path / "lift.usda", {"hairUp": [(1, 0.0), (2, 0.5), (3, 1.0)]})
    frames = render(shot, [1, 2, 3])
    h = SIZE["height"]
    quad_top = (1.0 - 1.0 / (12.0 * 18.0 / 50.0)) * h / 2  # the quad's top edge, z = 0
    for lift, rgba in zip((0.0, 0.5), frames):
        rows = np.flatnonzero(rgba[..., 3].max(axis=1) > 0.3)
        assert rows.min() + 0.5 == pytest.approx(_tip_row(lift, h), abs=1.5), (lift, rows.min())
        assert rows.min() < quad_top - 3  # above the quad: the hair alone
    standing = frames[2][..., 3]
    assert standing[: int(quad_top) - 1].max() < 0.05  # at 1: every strand points at the camera
    r = bench_render.measure(shot, "1-3", "preview", spp=2, width=32, height=32)
    assert r["kernels_compiled_after_first"] == 0, r["new_kernels"]
    assert r["kernels_new_after_first"] == 0, r["new_kernels"]


def test_no_kernel_compiled_after_the_first_frame_with_melanin_and_roughness_animated(tmp_path):
    dofs = (MELANIN, Dof("rough", "hair", default=1.0, target=HAIR, parameter="azimuthalRoughness"))
    shot = free_hair_shot(tmp_path / "k.usda", dofs, {"hairDark": [(1, 0.2), (3, 1.0)], "rough": [(1, 1.0), (3, 0.4)]})
    r = bench_render.measure(shot, "1-3", "preview", spp=2, width=32, height=32)
    assert r["kernels_launched_after_first"] > 0
    assert r["kernels_compiled_after_first"] == 0, r["new_kernels"]
    assert r["kernels_new_after_first"] == 0, r["new_kernels"]


# ------------------------------------------------------------------ errors

@pytest.mark.parametrize("dof, colour, message", [
    (Dof("x", "hair", default=1.0, target="/Hair/Strnds", parameter="melanin"), None,
     r"DOF 'x' targets curves '/Hair/Strnds'.*did you mean '/Hair/Strands'"),
    (Dof("x", "hair", default=1.0, target=HAIR, parameter="melanin"), (0.5, 0.4, 0.3),
     r"DOF 'x' \(hair melanin\) targets '/Hair/Strands'.*displayColor.*no melanin"),
    (Dof("x", "hair", target=HAIR, parameter="tint"), None, r"DOF 'x' \(hair tint\).*coloured by melanin"),
    (Dof("x", "hair", target=HAIR, parameter="lift"), None, r"DOF 'x' \(hair lift\).*not bound to a mesh"),
])
def test_bad_hair_targets_are_errors_naming_the_dof_and_the_prim(tmp_path, dof, colour, message):
    shot = free_hair_shot(tmp_path / "bad.usda", (dof,), {}, colour=colour)
    with pytest.raises(ShotError, match=f"/Char/Controls.*{message}"):
        ShotRenderer(shot, RenderOptions(**SIZE, progress=False))._ensure_scene([1])


def test_a_parameter_the_hair_does_not_have_is_a_rig_error():
    with pytest.raises(RigError, match=r"DOF 'x'.*one of melanin.*did you mean 'melanin'"):
        Dof("x", "hair", target=HAIR, parameter="melanine")


def test_a_nan_key_is_an_error_naming_the_dof_and_the_prim(tmp_path):
    shot = free_hair_shot(tmp_path / "nan.usda", (MELANIN,), {"hairDark": [(1, float("nan"))]})
    with pytest.raises(RigError, match=r"Controls.*facerender:dof:hairDark.*non-finite"):
        ShotRenderer(shot, RenderOptions(**SIZE, progress=False)).prepare([1])


def test_info_lists_the_hair_targets(tmp_path):
    from rig.describe import describe

    dofs = (MELANIN, Dof("lift", "hair", target=HAIR, parameter="lift"))
    text = describe(free_hair_shot(tmp_path / "info.usda", dofs, {}))
    assert "render targets (2 DOFs" in text
    assert f"hair {HAIR}: melanin <- hairDark" in text and f"hair {HAIR}: lift <- lift" in text
