"""rig.groups: named DOF groups — the USD round trip, keyed groups against pxr.UsdSkel given the
values the groups promise (gains, knot and easing curves, clamping, two groups on one member),
every validation rule as a RigError naming file, prim, group and value, `facerender info`, and
the ICT asset's smile / blink / head groups."""

from __future__ import annotations

import numpy as np
import pytest
from pxr import Sdf, Usd, Vt

from rig.controls import RigSpec, key_dofs, key_groups, load_rig, read_controls, write_controls
from rig.describe import describe
from rig.dof import Dof, DofTable
from rig.errors import RigError
from rig.groups import EASINGS, make_group
from synthetic_rigs import assert_matches_usdskel, full_rig_stage, pose_oracle_stage, save

JAW = "Hips/Spine/Head/Jaw"
HEAD = "Hips/Spine/Head"
TIMES = np.array([1.0, 2.5, 4.0, 6.75, 8.0, 10.5, 11.0])

DOFS = DofTable((
    Dof("ctl"),
    Dof("smileW", "blendShape", minimum=-1, maximum=2, target="smile"),
    Dof("jawOpenW", "blendShape", target="jawOpen"),  # [0, 1] clamped: the sum clamps
    Dof("jawRot", "rotate", minimum=-45, maximum=45, target=JAW, axis=(1, 0, 0)),
    Dof("headTurn", "rotate", minimum=-90, maximum=90, target=HEAD, axis=(0, 1, 0)),
))
RIGS = [RigSpec("anim", ("smileW", "jawOpenW", "jawRot", "headTurn")),
        RigSpec("auto", ("ctl", "smileW", "jawRot"), {"smileW": "0.5 * ctl", "jawRot": "10 * ctl"})]
GRIN_KNOTS = [(0.0, 0.0), (0.5, 0.1), (1.0, 1.0)]
GROUPS = [
    make_group("grin", ["smileW", "jawOpenW", "jawRot"], [0.8, 0.7, 15.0],
               {"smileW": "smoothstep", "jawOpenW": GRIN_KNOTS}, doc="smile with the jaw"),
    make_group("turn", ["headTurn", "jawRot"], [0.6, -0.1], {"jawRot": "easeOut"}, minimum=-60, maximum=60),
]
GROUP_KEYS = {"grin": [(1, 0.0), (4, 0.6), (8, 1.4), (11, 0.3)],   # 1.4: past the range, clamps to 1
              "turn": [(1, -80.0), (6, 20.0), (11, 50.0)]}        # -80 clamps to -60
OWN_KEYS = {"smileW": [(1, 0.2), (11, -0.4)], "jawOpenW": [(1, 0.5), (11, 0.5)]}


def grouped_stage(keys=True):
    stage = full_rig_stage()
    write_controls(stage, "/Char", DOFS, RIGS, groups=GROUPS)
    if keys:
        key_dofs(stage, "/Char/Controls", OWN_KEYS)
        key_groups(stage, "/Char/Controls", GROUP_KEYS)
    return stage


def _ease_signed(name, v, lo, hi):
    e = EASINGS[name]
    return np.where(v >= 0, hi * e(np.clip(v / hi, 0, 1)), lo * e(np.clip(v / lo, 0, 1)))


def expected_members(stage, times):
    """The member DOF values the groups promise, from pxr's Get(t) of the keys (by hand)."""
    prim = stage.GetPrimAtPath("/Char/Controls")

    def get(attr):
        return np.array([prim.GetAttribute(attr).Get(float(t)) for t in times], np.float64)

    grin = np.clip(get("facerender:group:grin"), 0, 1)
    turn = np.clip(get("facerender:group:turn"), -60, 60)
    smooth = grin * grin * (3 - 2 * grin)
    knots = np.array(GRIN_KNOTS)
    return {
        "smileW": np.clip(get("facerender:dof:smileW") + 0.8 * smooth, -1, 2),
        "jawOpenW": np.clip(get("facerender:dof:jawOpenW") + 0.7 * np.interp(grin, knots[:, 0], knots[:, 1]), 0, 1),
        "jawRot": np.clip(15 * grin - 0.1 * _ease_signed("easeOut", turn, -60, 60), -45, 45),
        "headTurn": np.clip(0.6 * turn, -90, 90),
    }


# ------------------------------------------------------------------------------ round trip

def test_groups_round_trip_through_usd(tmp_path):
    path = save(grouped_stage(), tmp_path / "char.usda")
    c = read_controls(Usd.Stage.Open(path), "/Char", path)
    assert list(c.groups) == ["grin", "turn"]
    assert c.groups["grin"] == GROUPS[0] and c.groups["turn"] == GROUPS[1]
    assert set(c.group_animation) == {"grin", "turn"}
    assert c.groups["grin"].curves[1].knots == tuple(GRIN_KNOTS)
    assert c.groups["turn"].curves[1].easing == "easeOut" and c.groups["turn"].curves[0].easing == "linear"


# ------------------------------------------------------------------------------ evaluation

def test_keyed_groups_add_to_their_members_then_clamp():
    stage = grouped_stage()
    rig = load_rig(stage)
    assert rig.spec.name == "anim" and rig.time_range == (1.0, 11.0)
    phi = rig.sample_dofs(TIMES)
    want = expected_members(stage, TIMES)
    env = rig.evaluate_dofs(phi)
    for name, values in want.items():
        np.testing.assert_allclose(np.array(env[name]), values, rtol=1e-5, atol=1e-5, err_msg=name)
    # the clamps did act: the group past its range, a member past its own
    groups = rig.sample_groups(TIMES)
    assert groups["grin"].max() == 1.0 and groups["turn"].min() == -60.0
    assert phi[:, rig.dofs.index("jawOpenW")].max() > 1.0 and want["jawOpenW"].max() == 1.0


def test_keyed_groups_pose_equals_usdskel_given_the_promised_values():
    """Gains, a smoothstep and a knot curve on shapes, two groups on one rotation (one of
    them eased), the member's own keys underneath, clamps: pxr.UsdSkel given the values."""
    stage = grouped_stage()
    rig = load_rig(stage)
    want = expected_members(stage, TIMES)
    oracle = pose_oracle_stage(stage, "/Char", TIMES, {"smile": want["smileW"], "jawOpen": want["jawOpenW"]},
                               {JAW: [((1, 0, 0), want["jawRot"])], HEAD: [((0, 1, 0), want["headTurn"])]})
    assert_matches_usdskel(rig, oracle, TIMES, "/Char")


def test_an_unkeyed_group_moves_nothing():
    with_groups = load_rig(grouped_stage(keys=False))
    stage = full_rig_stage()
    write_controls(stage, "/Char", DOFS, RIGS)
    without = load_rig(stage)
    a, b = with_groups.sample_pose(TIMES).numpy(), without.sample_pose(TIMES).numpy()
    for k in a:
        np.testing.assert_array_equal(a[k], b[k], err_msg=k)


def test_a_group_keyed_to_values_equals_its_members_keyed_by_hand():
    stage = grouped_stage()
    by_group = load_rig(stage).sample_pose(TIMES).numpy()
    want = expected_members(stage, TIMES)
    hand = full_rig_stage()
    write_controls(hand, "/Char", DOFS, RIGS)
    key_dofs(hand, "/Char/Controls", {n: list(zip(TIMES, v)) for n, v in want.items()})
    by_hand = load_rig(hand).sample_pose(TIMES).numpy()
    for k in by_group:
        np.testing.assert_allclose(by_group[k], by_hand[k], atol=2e-6, err_msg=k)


# ------------------------------------------------------------------------------ errors

def _set(name, type_name, value):
    def edit(stage, prim):
        prim.CreateAttribute(name, type_name, custom=True, variability=Sdf.VariabilityUniform).Set(value)
    return edit


T = Sdf.ValueTypeNames
G = "facerender:group:grin"


@pytest.mark.parametrize("edit, words", [
    (_set(f"{G}:members", T.TokenArray, Vt.TokenArray(["smileW", "jawOpn", "jawRot"])),
     ["group 'grin' lists 'jawOpn'", "did you mean 'jawOpenW'"]),
    (_set(f"{G}:members", T.TokenArray, Vt.TokenArray(["smileW", "turn", "jawRot"])),
     ["lists group 'turn' as a member", "nested groups are not supported"]),
    (_set(f"{G}:members", T.TokenArray, Vt.TokenArray(["smileW", "smileW", "jawRot"])), ["lists member 'smileW' twice"]),
    (_set(f"{G}:members", T.TokenArray, Vt.TokenArray([])), ["group 'grin' has no members"]),
    (_set(f"{G}:gains", T.DoubleArray, Vt.DoubleArray([0.8, 0.7])), ["3 members", "2 gains"]),
    (_set(f"{G}:gains", T.DoubleArray, Vt.DoubleArray([0.8, float("nan"), 15])), ["gain of member 'jawOpenW' is nan"]),
    (_set(f"{G}:curve:jawOpenW", T.Double2Array, Vt.Vec2dArray([(0, 0), (0.6, 0.1), (0.5, 1)])),
     ["curve of member 'jawOpenW'", "strictly increase", "0.6 is followed by 0.5"]),
    (_set(f"{G}:curve:jawOpenW", T.Double2Array, Vt.Vec2dArray([(0, 0), (float("nan"), 1)])), ["not finite"]),
    (_set(f"{G}:curve:jawOpenW", T.Double2Array, Vt.Vec2dArray([(0, 0.2), (1, 1)])),
     ["the knots map 0 to 0.2", "move nothing"]),
    (_set(f"{G}:curve:jawOpenW", T.Double2Array, Vt.Vec2dArray([(0, 0)])), ["1 knot(s)"]),
    (_set(f"{G}:curve:smileW", T.Token, "smoothStep"), ["unknown easing 'smoothStep'", "did you mean 'smoothstep'"]),
    (_set(f"{G}:curve:headTurn", T.Token, "linear"), ["curve for 'headTurn', which it does not list"]),
    (_set(f"{G}:min", T.Double, 0.5), ["range [0.5, 1]", "contain 0"]),
    (_set(f"{G}:max", T.Double, float("inf")), ["range [0, inf]"]),
    (_set("facerender:groups", T.TokenArray, Vt.TokenArray(["grin", "turn", "grin"])), ["lists group 'grin' twice"]),
    (_set("facerender:groups", T.TokenArray, Vt.TokenArray(["grin", "turn", "extra"])),
     ["has no facerender:group:extra:members"]),
    (_set("facerender:groups", T.TokenArray, Vt.TokenArray(["grin", "bad name"])), ["'bad name' is not an identifier"]),
    (lambda s, p: p.GetAttribute(G).Set(float("nan"), 5.0), ["facerender:group:grin has a non-finite key"]),
    (lambda s, p: p.CreateAttribute("facerender:group:grim", T.Float).Set(0.5, 1.0),
     ["keys group 'grim', which this character does not define", "did you mean 'grin'"]),
    (lambda s, p: p.CreateAttribute(f"{G}:gian", T.DoubleArray).Set(Vt.DoubleArray([1.0])),
     ["unknown attribute 'facerender:group:grin:gian'", "did you mean 'facerender:group:grin:gains'"]),
    (lambda s, p: (p.CreateAttribute("facerender:activeRig", T.Token).Set("auto"),
                   [p.RemoveProperty(f"facerender:dof:{n}") for n in OWN_KEYS]),
     ["facerender:group:grin is keyed", "rig 'auto' computes its member 'smileW'", "'0.5 * ctl'"]),
])
def test_bad_groups_are_clear_errors(tmp_path, edit, words):
    stage = grouped_stage()
    edit(stage, stage.GetPrimAtPath("/Char/Controls"))
    path = save(stage, tmp_path / "grouped.usda")
    with pytest.raises(RigError) as info:
        load_rig(path)
    msg = str(info.value)
    assert msg.startswith(f"{path}: </Char/Controls>: "), msg
    for w in words:
        assert w in msg, msg


def test_a_keyed_group_the_active_rig_cannot_drive():
    stage = grouped_stage()
    spec = RigSpec("mouth", ("smileW", "jawOpenW", "jawRot"))  # lacks headTurn, a member of "turn"
    with pytest.raises(RigError, match="facerender:group:turn is keyed, but rig 'mouth' does not drive its "
                                       "member 'headTurn'"):
        load_rig(stage, rig=spec)


def test_a_member_no_rig_leaves_free_is_refused():
    stage = full_rig_stage()
    only = [RigSpec("auto", ("ctl", "smileW", "jawRot"), {"smileW": "0.5 * ctl", "jawRot": "10 * ctl"})]
    with pytest.raises(RigError, match="group 'g' lists 'smileW', which every rig that lists it computes by an "
                                       "expression"):
        write_controls(stage, "/Char", DOFS, only, groups=[make_group("g", ["smileW"])])
    with pytest.raises(RigError, match="group 'smileW' has the name of a DOF"):
        write_controls(stage, "/Char", DOFS, RIGS)
        _set("facerender:groups", T.TokenArray, Vt.TokenArray(["smileW"]))(stage, stage.GetPrimAtPath("/Char/Controls"))
        _set("facerender:group:smileW:members", T.TokenArray, Vt.TokenArray(["jawRot"]))(
            stage, stage.GetPrimAtPath("/Char/Controls"))
        load_rig(stage)
    with pytest.raises(RigError, match="cannot key unknown group 'grn'.*did you mean 'grin'"):
        key_groups(grouped_stage(keys=False), "/Char/Controls", {"grn": [(1, 0.0)]})


# ------------------------------------------------------------------------------ info

def test_info_lists_groups_with_members_gains_and_curves():
    text = describe(grouped_stage())
    assert "groups (2; a keyed group adds gain · curve(value)" in text
    lines = text.splitlines()
    grin = lines.index(next(ln for ln in lines if ln.strip().startswith("grin ")))
    assert "[0, 1]  keyed  rigs: anim  (smile with the jaw)" in lines[grin]
    assert lines[grin + 1].split() == ["smileW", "gain", "0.8", "smoothstep"]
    assert lines[grin + 2].split() == ["jawOpenW", "gain", "0.7", "knots", "(0,", "0)", "(0.5,", "0.1)", "(1,", "1)"]
    assert lines[grin + 3].split() == ["jawRot", "gain", "15", "linear"]
    assert any(ln.strip().startswith("turn  [-60, 60]  keyed  rigs: anim") for ln in lines), text
    unkeyed = describe(grouped_stage(keys=False))
    assert "grin  [0, 1]  not keyed" in unkeyed
    assert "groups (" not in describe(full_rig_stage())


# ------------------------------------------------------------------------------ the ICT asset

@pytest.fixture(scope="module")
def ict_shot(ict_asset):
    """The ICT asset in a shot that picks the ``shapes`` rig and keys its smile and head turn."""
    stage = Usd.Stage.CreateInMemory("ict_groups.usda")
    stage.GetRootLayer().subLayerPaths.append(str(ict_asset))
    ctl = stage.OverridePrim("/ICTFace/Controls")
    ctl.CreateAttribute("facerender:activeRig", T.Token).Set("shapes")
    key_groups(stage, "/ICTFace/Controls", {"smile": [(1, 0.0), (5, 0.3), (9, 1.0)],
                                            "headTurn": [(1, -30.0), (9, 45.0)]})
    key_dofs(stage, "/ICTFace/Controls", {"mouthSmile_L": [(1, 0.1)]})
    return stage


def test_ict_asset_carries_the_facs_groups(ict_asset):
    from rig.facs import facs_groups

    c = read_controls(Usd.Stage.Open(str(ict_asset)), "/ICTFace", str(ict_asset))
    assert list(c.groups) == ["smile", "blink", "headTurn", "headNod", "headTilt"]
    assert list(c.groups.values()) == facs_groups()  # up to date with rig/facs.py (else: import-ict)
    smile = c.groups["smile"]
    assert smile.members == ("mouthSmile_L", "mouthSmile_R", "cheekSquint_L", "cheekSquint_R")
    assert smile.gains == (1.0, 1.0, 0.5, 0.5) and smile.curves[2].knots
    assert c.groups["headTurn"].gains == (0.6, 0.4) and c.groups["headTurn"].members == ("headYaw", "neckYaw")


def test_ict_smile_and_head_turn_groups(ict_shot):
    times = np.array([1.0, 3.0, 5.0, 7.0, 9.0])
    rig = load_rig(ict_shot)
    assert rig.spec.name == "shapes"
    prim = ict_shot.GetPrimAtPath("/ICTFace/Controls")
    smile = np.array([prim.GetAttribute("facerender:group:smile").Get(float(t)) for t in times], np.float64)
    turn = np.array([prim.GetAttribute("facerender:group:headTurn").Get(float(t)) for t in times], np.float64)
    cheek = 0.5 * np.interp(smile, [0, 0.4, 1], [0, 0.1, 1])
    want = {"mouthSmile_L": np.clip(0.1 + smile, 0, 1), "mouthSmile_R": smile,
            "cheekSquint_L": cheek, "cheekSquint_R": cheek, "headYaw": 0.6 * turn, "neckYaw": 0.4 * turn}
    env = rig.evaluate_dofs(rig.sample_dofs(times))
    for name, values in want.items():
        np.testing.assert_allclose(np.array(env[name]), values, atol=1e-6, err_msg=name)
    # on the pose: the weights of those channels, and the joints turned about +Y
    pose = rig.sample_pose(times).numpy()
    w = pose["blend_shape_weights"]
    for name in ("mouthSmile_L", "mouthSmile_R", "cheekSquint_L"):
        np.testing.assert_allclose(w[:, rig.blend_shape_names.index(name)], want[name], atol=1e-6)
    for joint, deg in (("root/neck/head", want["headYaw"]), ("root/neck", want["neckYaw"])):
        q = pose["rotations"][:, rig.joint_names.index(joint)]
        half = np.radians(deg) / 2
        np.testing.assert_allclose(q, np.stack([np.cos(half), 0 * half, np.sin(half), 0 * half], 1), atol=1e-6)
    assert "smile  [0, 1]  keyed  rigs: shapes  (lip corners, then the cheeks)" in describe(ict_shot)


def test_ict_groups_refused_with_the_facs_rig(ict_shot):
    stage = Usd.Stage.CreateInMemory("ict_facs.usda")
    stage.GetRootLayer().subLayerPaths.append(ict_shot.GetRootLayer().subLayerPaths[0])
    key_groups(stage, "/ICTFace/Controls", {"blink": [(1, 1.0)]})
    with pytest.raises(RigError, match="facerender:group:blink is keyed, but rig 'facs' computes its member "
                                       "'eyeBlink_L' by the expression 'net_AU43_L"):
        load_rig(stage)


def test_bench_rig_measures_the_groups(ict_asset):
    """`facerender bench rig`'s groups line: both sides evaluate the same Φ (no timing claim)."""
    from pipeline.bench.bench_rig import build_bench_stage
    from pipeline.bench.bench_rig_groups import format_groups, measure_groups

    g = measure_groups(lambda: build_bench_stage(ict_asset, 8), 8, 8, 1)
    assert g["groups"] == 5 and g["members"] == 12 and g["frames"] == 8
    assert g["phi_max_diff"] <= 1e-6 and g["grouped"] > 0 and g["direct"] > 0
    assert g["ratio"] == g["grouped"] / g["direct"] and g["repeats"] >= 9
    assert "groups (F=8, 5 groups over 12 members" in format_groups(g)
