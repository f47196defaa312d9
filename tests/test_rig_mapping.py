"""Rig-to-character mapping: a rig that lists a subset of the character's DOFs (the rest hold
their defaults, keys on them are refused), and one performance — the same keys, authored once
— driving two characters with the same control names but different geometry, each checked
against pxr.UsdSkel given the values the DOFs promise; a control one character lacks."""

from __future__ import annotations

import numpy as np
import pytest
from pxr import Sdf, Usd

from rig.controls import RigSpec, key_dofs, key_groups, load_rig, write_controls
from rig.dof import Dof, DofTable
from rig.errors import RigError
from rig.groups import make_group
from synthetic_rigs import assert_matches_usdskel, full_rig_stage, pose_oracle_stage, save, simple_rig_stage

TIMES = np.array([1.0, 3.0, 5.5, 8.0, 11.0])
JAW, HEAD, SPINE = "Hips/Spine/Head/Jaw", "Hips/Spine/Head", "Hips/Spine"


# ------------------------------------------------------------------------------ a subset rig

SUBSET_DOFS = DofTable((
    Dof("smileW", "blendShape", minimum=-1, maximum=2, target="smile"),
    Dof("jawRot", "rotate", minimum=-45, maximum=45, target=JAW, axis=(1, 0, 0)),
    Dof("headTilt", "rotate", default=10.0, minimum=-30, maximum=30, target=HEAD, axis=(0, 0, 1)),
    Dof("blinkW", "blendShape", default=0.25, target="blink"),
    Dof("mood", default=0.5),
))


def subset_stage():
    stage = full_rig_stage()
    write_controls(stage, "/Char", SUBSET_DOFS, [RigSpec("mouth", ("smileW", "jawRot")),
                                                 RigSpec("all", SUBSET_DOFS.names)])
    key_dofs(stage, "/Char/Controls", {"smileW": [(1, 0.0), (11, 1.5)], "jawRot": [(1, -10.0), (8, 30.0)]})
    return stage


def test_a_subset_rig_keys_its_dofs_and_the_others_hold_their_defaults():
    """Rig 'mouth' lists two of the five DOFs: headTilt (10°) and blinkW (0.25) hold their
    defaults on every frame, as if the full rig ran with them un-keyed; the joints and
    channels no DOF moves keep the SkelAnimation's values (UsdSkel given the same)."""
    stage = subset_stage()
    rig = load_rig(stage)
    assert rig.spec.name == "mouth" and rig.dofs.names == ("smileW", "jawRot")
    prim = stage.GetPrimAtPath("/Char/Controls")
    smile = np.array([prim.GetAttribute("facerender:dof:smileW").Get(float(t)) for t in TIMES])
    jaw = np.array([prim.GetAttribute("facerender:dof:jawRot").Get(float(t)) for t in TIMES])
    oracle = pose_oracle_stage(stage, "/Char", TIMES, {"smile": smile, "blink": np.full(TIMES.size, 0.25)},
                               {JAW: [((1, 0, 0), jaw)], HEAD: [((0, 0, 1), np.full(TIMES.size, 10.0))]})
    assert_matches_usdskel(rig, oracle, TIMES, "/Char")
    # the same as the rig that lists everything, with those two un-keyed
    full = load_rig(stage, rig="all").sample_pose(TIMES).numpy()
    sub = rig.sample_pose(TIMES).numpy()
    for k in sub:
        np.testing.assert_allclose(sub[k], full[k], atol=1e-6, err_msg=k)


def test_a_key_on_a_dof_the_subset_rig_does_not_list_is_refused():
    stage = subset_stage()
    key_dofs(stage, "/Char/Controls", {"headTilt": [(1, 5.0)]})
    with pytest.raises(RigError, match=r"</Char/Controls>: facerender:dof:headTilt is keyed, but rig 'mouth' "
                                       r"does not drive 'headTilt' \(rigs that do: all\)"):
        load_rig(stage)
    assert load_rig(stage, rig="all").dofs.names == SUBSET_DOFS.names


# ------------------------------------------------------------------------------ one performance, two characters

def shared_table(jaw_joint, jaw_axis, blink=True):
    """The controls both characters define by name; what they move is each character's own."""
    dofs = [Dof("smileW", "blendShape", minimum=-1, maximum=2, target="smile"),
            Dof("jawRot", "rotate", minimum=-45, maximum=45, target=jaw_joint, axis=jaw_axis),
            Dof("headTurn", "rotate", minimum=-90, maximum=90, target=HEAD, axis=(0, 1, 0))]
    if blink:
        dofs.append(Dof("blinkW", "blendShape", target="blink"))
    return DofTable(tuple(dofs))


PERFORMANCE = {"smileW": [(1, 0.1), (6, 0.9), (11, 0.4)], "headTurn": [(1, -20.0), (11, 35.0)]}
GRIN = {"grin": [(1, 0.0), (5, 1.0), (11, 0.5)]}


def two_character_shot(tmp_path, *, blink_key=False):
    """/Shot/A (the full synthetic rig) and /Shot/B (the simple one: another mesh, one
    channel, no transforms), referenced from files; their Controls both inherit the class
    /Performance, which holds the keys once. Each character's "grin" group has its own gains."""
    a = full_rig_stage()
    write_controls(a, "/Char", shared_table(JAW, (1, 0, 0)), [RigSpec("face", shared_table(JAW, (1, 0, 0)).names)],
                   groups=[make_group("grin", ["smileW", "jawRot"], [0.5, 20.0])])
    b = simple_rig_stage()
    tb = shared_table(SPINE, (0, 0, 1), blink=False)
    write_controls(b, "/Rig", tb, [RigSpec("face", tb.names)],
                   groups=[make_group("grin", ["smileW", "jawRot"], [0.8, -12.0], {"smileW": "easeOut"})])
    a_path, b_path = save(a, tmp_path / "char_a.usda"), save(b, tmp_path / "char_b.usda")
    shot = Usd.Stage.CreateNew(str(tmp_path / "shot.usda"))
    shot.SetStartTimeCode(1)
    shot.SetEndTimeCode(11)
    shot.DefinePrim("/Shot/A").GetReferences().AddReference(a_path, "/Char")
    shot.DefinePrim("/Shot/B").GetReferences().AddReference(b_path, "/Rig")
    perf = shot.CreateClassPrim("/Performance")
    keys = dict(PERFORMANCE, **({"blinkW": [(1, 0.0), (11, 1.0)]} if blink_key else {}))
    for name, samples in keys.items():
        attr = perf.CreateAttribute(f"facerender:dof:{name}", Sdf.ValueTypeNames.Float, custom=True)
        for t, v in samples:
            attr.Set(float(v), float(t))
    key_groups(shot, "/Performance", GRIN)
    for ch in ("A", "B"):
        shot.OverridePrim(f"/Shot/{ch}/Controls").GetInherits().AddInherit("/Performance")
    shot.GetRootLayer().Save()
    return shot


def _composed(shot, prim, name):
    a = shot.GetPrimAtPath(prim).GetAttribute(name)
    return np.array([a.Get(float(t)) for t in TIMES], np.float64)


def test_one_performance_drives_two_characters(tmp_path):
    shot = two_character_shot(tmp_path)
    grin = np.clip(_composed(shot, "/Performance", "facerender:group:grin"), 0, 1)
    smile = _composed(shot, "/Performance", "facerender:dof:smileW")
    turn = _composed(shot, "/Performance", "facerender:dof:headTurn")
    ease_out = grin * (2 - grin)
    cases = {
        "/Shot/A": ({"smile": smile + 0.5 * grin},
                    {JAW: [((1, 0, 0), 20.0 * grin)], HEAD: [((0, 1, 0), turn)]}),
        "/Shot/B": ({"smile": smile + 0.8 * ease_out},
                    {SPINE: [((0, 0, 1), -12.0 * grin)], HEAD: [((0, 1, 0), turn)]}),
    }
    for root, (weights, rotations) in cases.items():
        # the keys reach each character through composition, authored once
        np.testing.assert_array_equal(_composed(shot, f"{root}/Controls", "facerender:dof:smileW"), smile)
        rig = load_rig(shot, skel_root=root)
        assert rig.controls.file == shot.GetRootLayer().identifier and rig.time_range == (1.0, 11.0)
        oracle = pose_oracle_stage(shot, root, TIMES, weights, rotations)
        assert_matches_usdskel(rig, oracle, TIMES, root)
    pa = load_rig(shot, skel_root="/Shot/A").sample_pose(TIMES).numpy()
    pb = load_rig(shot, skel_root="/Shot/B").sample_pose(TIMES).numpy()
    assert pa["blend_shape_weights"].shape[1] == 4 and pb["blend_shape_weights"].shape[1] == 1


def test_a_control_one_character_lacks_is_an_error_naming_it(tmp_path):
    """The performance keys blinkW, which only A defines: loading B fails, naming the shot,
    B's Controls prim and the control; declaring blinkW on B as a control DOF (which moves
    nothing) lets the shared keys pass, and B's pose is unchanged by them."""
    shot = two_character_shot(tmp_path, blink_key=True)
    assert load_rig(shot, skel_root="/Shot/A").controls.animation.keys() >= {"blinkW"}
    path = shot.GetRootLayer().identifier
    with pytest.raises(RigError) as info:
        load_rig(shot, skel_root="/Shot/B")
    msg = str(info.value)
    assert msg.startswith(f"{path}: </Shot/B/Controls>: facerender:dof:blinkW keys DOF 'blinkW', which this "
                          "character does not define (facerender:dofs)"), msg
    assert "a 'control' DOF moves nothing" in msg
    (tmp_path / "again").mkdir()
    before = load_rig(two_character_shot(tmp_path / "again"), skel_root="/Shot/B").sample_pose(TIMES).numpy()

    b = simple_rig_stage()
    tb = DofTable(shared_table(SPINE, (0, 0, 1), blink=False).dofs + (Dof("blinkW"),))
    write_controls(b, "/Rig", tb, [RigSpec("face", tb.names)],
                   groups=[make_group("grin", ["smileW", "jawRot"], [0.8, -12.0], {"smileW": "easeOut"})])
    save(b, tmp_path / "char_b.usda")
    shot = Usd.Stage.Open(path)
    shot.Reload()
    after = load_rig(shot, skel_root="/Shot/B").sample_pose(TIMES).numpy()
    for k in before:
        np.testing.assert_array_equal(after[k], before[k], err_msg=k)


def test_one_rig_spec_on_two_characters():
    """A RigSpec (with an expression) from one character binds by name to another."""
    spec = RigSpec("lipsync", ("smileW", "jawRot"), {"jawRot": "30 * smileW"})
    a, b = full_rig_stage(), simple_rig_stage()
    write_controls(a, "/Char", shared_table(JAW, (1, 0, 0)), [spec])
    tb = shared_table(SPINE, (0, 0, 1), blink=False)
    write_controls(b, "/Rig", tb, [RigSpec("face", tb.names)])
    phi = np.array([[0.2, 0.0], [1.5, 0.0]], np.float32)
    for stage, joint in ((a, JAW), (b, SPINE)):
        rig = load_rig(stage, rig=spec)
        env = rig.evaluate_dofs(phi)
        np.testing.assert_allclose(np.array(env["jawRot"]), [6.0, 45.0], rtol=1e-6)  # 30 · 1.5 clamps to 45
        assert joint in rig.joint_names
    lacking = simple_rig_stage()
    write_controls(lacking, "/Rig", DofTable((Dof("smileW", "blendShape", target="smile"),)),
                   [RigSpec("own", ("smileW",))])
    with pytest.raises(RigError, match="rig 'lipsync' needs DOF 'jawRot', which this character does not define"):
        load_rig(lacking, rig=spec)
