"""Bad input fails loudly: a RigError naming the file, the prim and the problem."""

from __future__ import annotations

import numpy as np
import pytest
from pxr import Gf, Vt

from rig.errors import RigError
from rig.rig import Pose, Rig
from rig.usd_import import load_character
from synthetic_rigs import save, simple_rig_stage


def _load_saved(stage, tmp_path, name="rig.usda"):
    path = save(stage, tmp_path / name)
    return path, lambda: load_character(path)


def _expect(load, *fragments):
    with pytest.raises(RigError) as info:
        load()
    msg = str(info.value)
    for frag in fragments:
        assert frag in msg, f"{frag!r} not in {msg!r}"
    return info.value


def test_offsets_length_differs_from_point_indices(tmp_path):
    stage = simple_rig_stage()
    stage.GetPrimAtPath("/Rig/Mesh/Smile").GetAttribute("offsets").Set(Vt.Vec3fArray([(1, 0, 0)] * 3))
    path, load = _load_saved(stage, tmp_path)
    err = _expect(load, path, "</Rig/Mesh/Smile>", "offsets has 3 entries", "2 points")
    assert err.prim == "/Rig/Mesh/Smile" and err.file == path


def test_point_index_outside_mesh(tmp_path):
    stage = simple_rig_stage()
    stage.GetPrimAtPath("/Rig/Mesh/Smile").GetAttribute("pointIndices").Set(Vt.IntArray([1, 12]))
    _path, load = _load_saved(stage, tmp_path)
    _expect(load, "</Rig/Mesh/Smile>", "pointIndices has index 12", "[0, 12)")


def test_joint_index_out_of_range(tmp_path):
    stage = simple_rig_stage()
    attr = stage.GetPrimAtPath("/Rig/Mesh").GetAttribute("primvars:skel:jointIndices")
    idx = list(attr.Get())
    idx[7] = 9
    attr.Set(Vt.IntArray(idx))
    _path, load = _load_saved(stage, tmp_path)
    _expect(load, "</Rig/Mesh>", "joint index 9 at point 3", "outside [0, 5)")


@pytest.mark.parametrize("joints, problem", [
    (["Hips/Spine", "Hips", "Hips/Spine/Head", "Hips/Spine/Head/Jaw", "Hips/ArmL"],
     "comes before its parent 'Hips'"),
    (["Hips", "Hips/Spine", "Hips/Spine", "Hips/Spine/Head/Jaw", "Hips/ArmL"], "listed twice"),
    (["Hips", "Hips/Spine", "Hips/Neck/Head", "Hips/Spine/Head/Jaw", "Hips/ArmL"],
     "'Hips/Neck/Head' (index 2): its parent path 'Hips/Neck' is not a joint"),
], ids=["misordered", "duplicate", "missing-parent"])
def test_bad_skeleton_topology(tmp_path, joints, problem):
    stage = simple_rig_stage()
    stage.GetPrimAtPath("/Rig/Skel").GetAttribute("joints").Set(joints)
    _path, load = _load_saved(stage, tmp_path)
    _expect(load, "</Rig/Skel>", "invalid skeleton topology", problem)


def test_nan_influence_weight(tmp_path):
    stage = simple_rig_stage()
    attr = stage.GetPrimAtPath("/Rig/Mesh").GetAttribute("primvars:skel:jointWeights")
    w = list(attr.Get())
    w[5] = float("nan")
    attr.Set(Vt.FloatArray(w))
    _path, load = _load_saved(stage, tmp_path)
    _expect(load, "</Rig/Mesh>", "jointWeights has a non-finite value", "point 2, influence 1")


def test_nan_animation_blend_shape_weight(tmp_path):
    stage = simple_rig_stage()
    stage.GetPrimAtPath("/Rig/Skel/Anim").GetAttribute("blendShapeWeights").Set(
        Vt.FloatArray([float("nan")]), 4.0)
    _path, load = _load_saved(stage, tmp_path)
    _expect(load, "</Rig/Skel/Anim>", "blendShapeWeights at time 4", "non-finite")


def test_animation_size_mismatch(tmp_path):
    stage = simple_rig_stage()
    stage.GetPrimAtPath("/Rig/Skel/Anim").GetAttribute("translations").Set(
        Vt.Vec3fArray([Gf.Vec3f(0, 0, 0)] * 2), 1.0)
    _path, load = _load_saved(stage, tmp_path)
    _expect(load, "</Rig/Skel/Anim>", "translations changes length")


def test_missing_file(tmp_path):
    missing = tmp_path / "nope" / "face.usda"
    _expect(lambda: Rig.from_usd(missing), str(missing), "file not found")


def test_malformed_usda(tmp_path):
    bad = tmp_path / "broken.usda"
    bad.write_text('#usda 1.0\n(\n    defaultPrim = "Rig"\n)\ndef SkelRoot "Rig" {\n    def Mesh "M" {\n'
                   '        point3f[] points = [(0, 0, 0), (1, 0\n    }\n}\n')
    _expect(lambda: load_character(bad), str(bad), "cannot open as a USD stage")


def test_no_skel_root(tmp_path):
    bad = tmp_path / "plain.usda"
    bad.write_text('#usda 1.0\ndef Xform "World" {\n}\n')
    _expect(lambda: load_character(bad), str(bad), "no SkelRoot")


def test_unknown_skinning_space_and_bad_pose():
    with pytest.raises(RigError, match="unknown skinning method 'dqs_typo'; known: dqs, lbs"):
        Rig.from_usd(simple_rig_stage(), skinning="dqs_typo")
    rig = Rig.from_usd(simple_rig_stage())
    with pytest.raises(RigError, match="unknown space 'skel'"):
        rig.evaluate([1.0], space="skel")
    bad = rig.rest_pose(2).numpy()
    with pytest.raises(RigError, match="Pose has 4 joints; the rig has 5"):
        rig.evaluate_pose(Pose(bad["translations"][:, :4], bad["rotations"][:, :4], bad["scales"][:, :4],
                               bad["blend_shape_weights"]))
    with pytest.raises(RigError, match="finite"):
        rig.sample_pose([1.0, np.nan])
