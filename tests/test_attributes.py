"""Shading attributes (blush, wrinkle) blended by the rig: against pxr's sub-shape
weights on a synthetic rig (in-betweens, weights outside [0, 1], clamping, DOFs),
bad input, and the ICT character's derived data."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from pxr import Sdf, UsdGeom, Vt

from rig.ict import blush_wrinkle as ict_attributes
from rig.attributes import AttributeLayout, blend_attributes_np
from rig.controls import load_rig
from rig.errors import RigError
from rig.rig import Rig
from synthetic_rigs import ANIM_TIMES, attribute_reference, full_rig_stage, simple_rig_stage, with_random_animation

REPO = Path(__file__).resolve().parents[1]
ICT = REPO / "scenes" / "assets" / "ict_face" / "ict_face.usdc"
TIMES = np.array([ANIM_TIMES[0], 2.5, ANIM_TIMES[1], 7.3, ANIM_TIMES[2], ANIM_TIMES[3]])
FACE = "/Char/Geo/Face"


@pytest.fixture(scope="module")
def full():
    stage = full_rig_stage()
    return stage, Rig.from_usd(stage)


def _face(rig, frames):
    return next(m for m in frames if m.path == FACE)


def test_blend_matches_pxr_sub_shape_weights_and_clamps(full):
    stage, rig = full
    assert rig.attribute_names == ("blush", "wrinkle")
    got = _face(rig, rig.evaluate(TIMES)).attributes
    want = attribute_reference(stage, TIMES)[FACE]
    for name in ("blush", "wrinkle"):
        raw, clamped = want[name]
        np.testing.assert_allclose(np.array(got[name]), clamped, atol=2e-6, rtol=0)
    # the animation drives weights below 0 and above 1 through in-betweens: the clamp acts
    raw_b, raw_w = want["blush"][0], want["wrinkle"][0]
    assert raw_b.max() > 1.0 and min(raw_b.min(), raw_w.min()) < 0.0


def test_dof_values_add_through_the_region(full):
    stage, rig = full
    dof = np.linspace(-0.5, 1.5, len(TIMES)).astype(np.float32)
    got = _face(rig, rig.evaluate_pose(rig.sample_pose(TIMES), attribute_dofs={"blush": dof})).attributes
    want = attribute_reference(stage, TIMES, {"blush": dof})[FACE]
    np.testing.assert_allclose(np.array(got["blush"]), want["blush"][1], atol=2e-6, rtol=0)
    # a DOF on one attribute leaves the other alone
    base = _face(rig, rig.evaluate(TIMES)).attributes
    np.testing.assert_array_equal(np.array(got["wrinkle"]), np.array(base["wrinkle"]))


def test_numpy_reference_agrees(full):
    _, rig = full
    mesh = next(m for m in rig.character.meshes if m.path == FACE)
    layout = AttributeLayout.build(mesh)
    from rig.morph import build_layout, sub_shape_weights_np

    pose = rig.sample_pose(TIMES).numpy()["blend_shape_weights"]
    chan = [rig.blend_shape_names.index(bs.channel) for bs in mesh.blend_shapes]
    subw = sub_shape_weights_np(pose[:, chan], build_layout(mesh.blend_shapes, mesh.topology.num_points))
    want = blend_attributes_np(layout, subw, {})
    got = _face(rig, rig.evaluate(TIMES)).attributes
    for name in layout.names:
        np.testing.assert_allclose(np.array(got[name]), want[name], atol=2e-6, rtol=0)


def test_attributes_can_be_skipped_and_meshes_without_them_have_none(full):
    _, rig = full
    frames = rig.evaluate(TIMES[:2], attributes=False)
    assert all(m.attributes == {} for m in frames)
    frames = rig.evaluate(TIMES[:2])
    assert [m.path for m in frames if m.attributes] == [FACE]


def test_nan_and_unknown_dof_values_are_refused(full):
    _, rig = full
    pose = rig.sample_pose(TIMES[:3])
    with pytest.raises(RigError, match=r"'blush' is nan at frame index 1"):
        rig.evaluate_pose(pose, attribute_dofs={"blush": [0.0, np.nan, 0.0]})
    with pytest.raises(RigError, match=r"'blsh', which no mesh declares \(attributes: blush, wrinkle\)"):
        rig.evaluate_pose(pose, attribute_dofs={"blsh": [0.0, 0.0, 0.0]})
    with pytest.raises(RigError, match=r"'blush' has 2 frames, the pose has 3"):
        rig.evaluate_pose(pose, attribute_dofs={"blush": [0.0, 0.0]})


def _declare(stage, mesh="/Rig/Mesh", names=("blush",)):
    prim = stage.GetPrimAtPath(mesh)
    prim.CreateAttribute("facerender:attributes", Sdf.ValueTypeNames.TokenArray).Set(list(names))
    return prim


def _shape_prim(stage):
    return next(p for p in stage.Traverse() if p.GetTypeName() == "BlendShape")


@pytest.mark.parametrize("breaker, words", [
    (lambda st: _shape_prim(st).CreateAttribute("facerender:offsets:wrinkle", Sdf.ValueTypeNames.FloatArray)
     .Set(Vt.FloatArray([0.1])), r"facerender:offsets:wrinkle is for attribute 'wrinkle', which mesh .* does not declare"),
    (lambda st: _shape_prim(st).CreateAttribute("facerender:offsets:blush", Sdf.ValueTypeNames.FloatArray)
     .Set(Vt.FloatArray([0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7])), r"facerender:offsets:blush has 7 entries"),
    (lambda st: _shape_prim(st).CreateAttribute("facerender:offsets:blush", Sdf.ValueTypeNames.FloatArray)
     .Set(Vt.FloatArray([float("nan")] * 2)), r"facerender:offsets:blush"),
    (lambda st: UsdGeom.PrimvarsAPI(st.GetPrimAtPath("/Rig/Mesh")).CreatePrimvar(
        "facerender:blush", Sdf.ValueTypeNames.FloatArray, UsdGeom.Tokens.vertex).Set(Vt.FloatArray([1.5] * 12)),
     r"primvars:facerender:blush has value 1.5, outside \[0, 1\]"),
])
def test_bad_attribute_data_names_the_prim(breaker, words):
    stage = simple_rig_stage()
    _declare(stage)
    breaker(stage)
    with pytest.raises(RigError, match=words):
        Rig.from_usd(stage)


def test_simple_rig_mesh_path():
    # the breakers above assume the simple rig's mesh and shape
    stage = simple_rig_stage()
    assert stage.GetPrimAtPath("/Rig/Mesh") and _shape_prim(stage)


# ---------------------------------------------------------------------------- derivation

def _grid(n=12):
    x, y = np.meshgrid(np.linspace(0, 1, n), np.linspace(0, 1, n))
    pts = np.stack([x.ravel(), y.ravel(), np.zeros(n * n)], axis=1)
    faces = []
    for j in range(n - 1):
        for i in range(n - 1):
            a = j * n + i
            faces += [a, a + 1, a + n + 1, a + n]
    return pts, np.full((n - 1) ** 2, 4), np.array(faces)


def test_wrinkle_follows_compression_not_stretch():
    pts, counts, idx = _grid()
    posed = pts.copy()
    left = pts[:, 0] < 0.5
    posed[left, 0] *= 0.6  # the left half shortens by 40 % along x
    posed[~left, 0] = 0.3 + (pts[~left, 0] - 0.5) * 1.5 + 0.2  # the right half stretches
    edges = ict_attributes.mesh_edges(counts, idx)
    w = ict_attributes.wrinkle_values(pts, posed, edges, np.ones(len(pts), bool))
    far_left, far_right = pts[:, 0] < 0.2, pts[:, 0] > 0.8
    assert w[far_left].min() > 0.9 and w[far_right].max() == 0.0
    assert w.dtype == np.float32 and 0.0 <= w.min() and w.max() <= 1.0
    # off the skin: nothing
    skin = ~far_left
    assert ict_attributes.wrinkle_values(pts, posed, edges, skin)[far_left].max() == 0.0


def test_blush_regions_sit_on_their_side():
    lm = {"eye_left": np.array([3.0, 3.5, 8.0]), "eye_right": np.array([-3.0, 3.5, 8.0]),
          "nose_tip": np.array([0.0, 0.0, 13.0])}
    rng = np.random.default_rng(0)
    pts = np.column_stack([rng.uniform(-8, 8, 5000), rng.uniform(-6, 10, 5000), rng.uniform(6, 12, 5000)])
    skin, front = np.ones(len(pts), bool), np.ones(len(pts))
    b = ict_attributes.blush_values("mouthSmile_L", pts, lm, skin, front)
    assert b.max() > 0.4 and pts[b > 0.1, 0].min() > 0  # the subject's left cheek only
    assert ict_attributes.blush_values("jawOpen", pts, lm, skin, front).max() == 0.0


# ---------------------------------------------------------------------------- the ICT character

@pytest.fixture(scope="module")
def ict():
    return load_rig(ICT)


def _emotion_attributes(rig, emotions):
    names = rig.dofs.names
    phi = np.repeat(rig.dofs.defaults()[None], len(emotions), 0).astype(np.float32)
    for i, e in enumerate(emotions):
        if e:
            phi[i, names.index(e)] = 1.0
    vals = rig._output_values(phi)
    frames = rig.rig.evaluate_pose(rig._apply(vals), attribute_dofs=rig._attribute_values(vals))
    return {k: np.array(v) for k, v in frames[0].attributes.items()}, frames[0]


def test_ict_expressions_blush_and_wrinkle_where_expected(ict):
    attrs, _ = _emotion_attributes(ict, ["", "joy", "surprise", "anger"])
    pts = ict.meshes[0].rest_points
    assert attrs["blush"][0].max() == 0.0 and attrs["wrinkle"][0].max() == 0.0  # neutral
    # joy: cheeks (below the eyes, off the midline) flush; the forehead does not
    blush = attrs["blush"][1]
    cheeks = (np.abs(pts[:, 0]) > 2.0) & (pts[:, 1] > -1.5) & (pts[:, 1] < 2.5) & (pts[:, 2] > 7.0)
    forehead = (np.abs(pts[:, 0]) < 3.0) & (pts[:, 1] > 6.5) & (pts[:, 2] > 6.0)
    assert blush[cheeks].max() > 0.5 and blush[forehead].max() < 0.05
    # surprise raises the brows: forehead folds
    assert np.quantile(attrs["wrinkle"][2][forehead], 0.75) > 0.3
    # anger flushes the whole face through the blush DOF (region > 0 nearly everywhere in front)
    assert (attrs["blush"][3][forehead] > 0.1).mean() > 0.9


def test_ict_attributes_match_pxr_under_random_weights():
    stage = with_random_animation(ICT, times=(0.0, 1.0), seed=3, weight_range=(-0.2, 1.3))
    rig = Rig.from_usd(stage)
    got = rig.evaluate([0.0, 1.0])[0].attributes
    want = attribute_reference(stage, [0.0, 1.0])[rig.meshes[0].path]
    for name in ("blush", "wrinkle"):
        np.testing.assert_allclose(np.array(got[name]), want[name][1], atol=3e-6, rtol=0)
