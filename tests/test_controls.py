"""rig.dof + rig.controls: DOF rules, USD round trip, the push model, SkelAnimation layering,
and a DOF-driven rig against pxr.UsdSkel given the same weights and rotations directly."""

from __future__ import annotations

import numpy as np
import pytest
from pxr import Gf, Sdf, Usd, UsdSkel, Vt

from rig.controls import (ControlledRig, RigSpec, key_dofs, load_rig, read_controls,
                          write_controls)
from rig.dof import Dof, DofTable
from rig.errors import RigError
from rig.rig import Rig
from rig.transforms import quat_multiply
from synthetic_rigs import assert_matches_usdskel, full_rig_stage, save, simple_rig_stage

JAW = "Hips/Spine/Head/Jaw"
HEAD = "Hips/Spine/Head"
SPINE = "Hips/Spine"
TIMES = np.array([1.0, 2.5, 4.0, 7.25, 10.5, 11.0])

# The full synthetic rig: a jaw control drives a joint rotation and a shape (grouping), a
# combination shape is the product of two others (corrective), smile goes below 0 and above 1
# (the shape has in-betweens at -0.5, 0.4, 0.75), a translation DOF is keyed directly.
FULL_DOFS = DofTable((
    Dof("jaw", doc="jaw control"),
    Dof("smileCtl", minimum=-1, maximum=1),
    Dof("jawOpenW", "blendShape", minimum=-1, maximum=2, clamp=False, target="jawOpen"),
    Dof("smileW", "blendShape", minimum=-1, maximum=2, clamp=False, target="smile"),
    Dof("corr", "blendShape", minimum=-4, maximum=4, target="unused"),
    Dof("jawRot", "rotate", minimum=-45, maximum=45, target=JAW, axis=(1, 0, 0)),
    Dof("headTurn", "rotate", minimum=-90, maximum=90, target=HEAD, axis=(0, 2, 0)),
    Dof("headTilt", "rotate", minimum=-90, maximum=90, target=HEAD, axis=(0, 0, 1)),
    Dof("spineShift", "translate", minimum=-1, maximum=1, target=SPINE, axis=(0, 0, 1)),
    Dof("blush", "attribute", target="blush"),
))
FULL_EXPR = {
    "jawOpenW": "1.2 * jaw",
    "smileW": "smileCtl * 1.4 - 0.3",
    "corr": "jawOpenW * smileW",
    "jawRot": "20 * jaw",
    "headTurn": "30 * sin(smileCtl * pi)",
    "headTilt": "jaw > 0.5 ? -10 : 5 * jaw",
    "blush": "0.5 * max(smileCtl, 0)",
}
FULL_KEYS = {"jaw": [(1, 0), (4, 0.8), (10, 0.3), (11, 1.0)],
             "smileCtl": [(1, -0.2), (5, 1.0), (11, 0.5)],
             "spineShift": [(2, 0.1), (9, -0.3)]}


def controlled_full_stage():
    stage = full_rig_stage()
    write_controls(stage, "/Char", FULL_DOFS, [RigSpec("main", FULL_DOFS.names, FULL_EXPR),
                                               RigSpec("raw", ("smileW", "jawRot"), {})])
    key_dofs(stage, "/Char/Controls", FULL_KEYS)
    return stage


@pytest.fixture(scope="module")
def full_controlled():
    return controlled_full_stage()


# ------------------------------------------------------------------------------ DOFs

@pytest.mark.parametrize("kwargs, words", [
    (dict(name="1x"), "not an identifier"),
    (dict(name="sin"), "reserved"),
    (dict(name="DOF"), "reserved"),
    (dict(name="a", kind="blendshape", target="s"), "did you mean 'blendShape'"),
    (dict(name="a", minimum=1, maximum=0), "empty"),
    (dict(name="a", default=2), "outside its clamped range"),
    (dict(name="a", default=float("nan")), "finite"),
    (dict(name="a", kind="rotate", axis=(1, 0, 0)), "needs a target"),
    (dict(name="a", kind="rotate", target="j"), "needs an axis"),
    (dict(name="a", kind="translate", target="j", axis=(0, 0, 0)), "non-zero"),
    (dict(name="a", target="j"), "no target"),
    (dict(name="a", kind="blendShape", target="s", axis=(1, 0, 0)), "takes no axis"),
])
def test_dof_rules(kwargs, words):
    with pytest.raises(RigError, match=words):
        Dof(**kwargs)


def test_dof_table_order_and_lookup():
    t = DofTable((Dof("b"), Dof("a"), Dof("c", default=0.5)))
    assert t.names == ("b", "a", "c") and t.index("c") == 2 and t["a"].name == "a"
    np.testing.assert_array_equal(t.defaults(), [0, 0, 0.5])
    with pytest.raises(RigError, match="unknown DOF 'cc'.*did you mean 'c'"):
        t.index("cc")
    with pytest.raises(RigError, match="listed twice"):
        DofTable((Dof("a"), Dof("a")))
    d = Dof("r", "rotate", minimum=-10, maximum=10, target="j", axis=(0, 3, 4))
    assert d.axis == (0.0, 0.6, 0.8) and d.clamped(20.0) == 10.0 and d.unit == "deg"


# ------------------------------------------------------------------------ USD round trip

def test_usd_round_trip(tmp_path, full_controlled):
    path = save(full_controlled, tmp_path / "char.usda")
    stage = Usd.Stage.Open(path)
    c = read_controls(stage, "/Char", path)
    assert c.prim == "/Char/Controls" and c.table == FULL_DOFS
    assert list(c.rigs) == ["main", "raw"] and c.active == "main"
    assert c.rigs["main"] == RigSpec("main", FULL_DOFS.names, FULL_EXPR)
    assert c.rigs["raw"].dofs == ("smileW", "jawRot") and c.rigs["raw"].expressions == {}
    assert set(c.animation) == set(FULL_KEYS)
    rig = load_rig(path)
    assert isinstance(rig, ControlledRig) and rig.time_range == (1.0, 11.0)
    # keys sample as pxr's attr.Get(t) does, at fractional times too
    times = np.array([0.0, 1.0, 1.5, 3.3, 4.0, 9.99, 10.5, 12.0])
    phi = rig.sample_dofs(times)
    prim = stage.GetPrimAtPath("/Char/Controls")
    for name in FULL_KEYS:
        want = [prim.GetAttribute(f"facerender:dof:{name}").Get(float(t)) for t in times]
        np.testing.assert_allclose(phi[:, rig.dofs.index(name)], want, rtol=1e-6, atol=1e-7)
    np.testing.assert_array_equal(phi[:, rig.dofs.index("smileW")], 0.0)  # not keyed: the default


def test_held_interpolation(tmp_path):
    stage = controlled_full_stage()
    stage.SetInterpolationType(Usd.InterpolationTypeHeld)
    rig = load_rig(stage)
    prim = stage.GetPrimAtPath("/Char/Controls")
    t = np.array([2.0, 3.9, 4.0, 10.9])
    want = [prim.GetAttribute("facerender:dof:jaw").Get(float(x)) for x in t]
    np.testing.assert_allclose(rig.sample_dofs(t)[:, 0], want)


def _with(stage_fn, edit):
    stage = stage_fn()
    edit(stage, stage.GetPrimAtPath("/Char/Controls"))
    return stage


@pytest.mark.parametrize("edit, words", [
    (lambda s, p: p.CreateAttribute("facerender:dof:jaw:defualt", Sdf.ValueTypeNames.Double).Set(0.0),
     ["unknown attribute 'facerender:dof:jaw:defualt'", "did you mean 'facerender:dof:jaw:default'"]),
    (lambda s, p: p.GetAttribute("facerender:dof:corr:kind").Set("blendshape"), ["did you mean 'blendShape'"]),
    (lambda s, p: p.GetAttribute("facerender:dof:jaw:max").Set(-1.0), ["range"]),
    (lambda s, p: p.GetAttribute("facerender:rig:main:expr:corr").Set("(jawOpenW * smileW"), ["expected ')'"]),
    (lambda s, p: p.GetAttribute("facerender:rig:main:expr:corr").Set("jawOpenW.x"), ["attribute access"]),
    (lambda s, p: p.GetAttribute("facerender:rig:main:expr:smileW").Set("corr + 1"), ["cycle among DOFs smileW, corr", "smileW -> corr -> smileW"]),
    (lambda s, p: p.GetAttribute("facerender:rig:main:expr:corr").Set("jawOpen * 2"),
     ["unknown DOF 'jawOpen'", "did you mean 'jawOpenW'"]),
    (lambda s, p: p.CreateAttribute("facerender:rig:raw:expr:jaw", Sdf.ValueTypeNames.String).Set("1"),
     ["rig 'raw' does not list DOF 'jaw'"]),
    (lambda s, p: p.GetAttribute("facerender:rigs").Set(Vt.TokenArray(["main", "rwa"])), ["no facerender:rig:rwa:dofs"]),
    (lambda s, p: p.CreateAttribute("facerender:activeRig", Sdf.ValueTypeNames.Token).Set("mian"),
     ["did you mean 'main'"]),
    (lambda s, p: p.GetAttribute("facerender:rig:raw:dofs").Set(Vt.TokenArray(["smileW", "jawrot"])),
     ["did you mean 'jawRot'"]),
    (lambda s, p: key_dofs(s, "/Char/Controls", {"corr": [(1, 0.5)]}),
     ["facerender:dof:corr is keyed", "computes 'corr' by the expression"]),
    (lambda s, p: p.GetAttribute("facerender:dof:corr:target").Set("unusde"),
     ["blend shape 'unusde'", "did you mean 'unused'"]),
    (lambda s, p: p.GetAttribute("facerender:dof:jawRot:target").Set("Hips/Spine/Head/Jaww"),
     ["joint 'Hips/Spine/Head/Jaww'", "did you mean 'Hips/Spine/Head/Jaw'"]),
    (lambda s, p: p.GetAttribute("facerender:dof:jaw").Set(float("nan"), 3.0), ["non-finite key"]),
])
def test_bad_controls_are_clear_errors(edit, words):
    stage = _with(controlled_full_stage, edit)
    with pytest.raises(RigError) as info:
        load_rig(stage)
    msg = str(info.value)
    assert "</Char/Controls>" in msg, msg
    for w in words:
        assert w in msg, msg


def test_key_on_a_dof_the_active_rig_does_not_drive():
    stage = controlled_full_stage()
    stage.GetPrimAtPath("/Char/Controls").CreateAttribute(
        "facerender:activeRig", Sdf.ValueTypeNames.Token).Set("raw")
    with pytest.raises(RigError, match="rig 'raw' does not drive 'jaw'.*rigs that do: main"):
        load_rig(stage)
    with pytest.raises(RigError, match="cannot key unknown DOF 'jwa'.*did you mean 'jaw'"):
        key_dofs(stage, "/Char/Controls", {"jwa": [(1, 0)]})


def test_no_controls_gives_the_plain_rig():
    rig = load_rig(simple_rig_stage())
    assert type(rig) is Rig
    with pytest.raises(RigError, match="no controls prim"):
        load_rig(simple_rig_stage(), rig="main")


# --------------------------------------------------------------------------- push model

def test_push_model_and_layering_on_the_skel_animation(full_controlled):
    rig = load_rig(full_controlled)
    plain = Rig.from_usd(full_controlled)
    base = plain.sample_pose(TIMES).numpy()
    phi = rig.sample_dofs(TIMES)
    got = rig.sample_pose(TIMES).numpy()
    col = {n: phi[:, i].astype(np.float64) for i, n in enumerate(rig.dofs.names)}
    jaw, smile, shift = np.clip(col["jaw"], 0, 1), np.clip(col["smileCtl"], -1, 1), col["spineShift"]
    # blend shapes add to the animation's weights
    ch = {c: i for i, c in enumerate(plain.blend_shape_names)}
    w = base["blend_shape_weights"].copy()
    w[:, ch["jawOpen"]] += 1.2 * jaw
    w[:, ch["smile"]] += smile * 1.4 - 0.3
    w[:, ch["unused"]] += np.clip(1.2 * jaw * (smile * 1.4 - 0.3), -4, 4)
    np.testing.assert_allclose(got["blend_shape_weights"], w, rtol=1e-5, atol=1e-6)
    # rotations compose after the animation's, in DOF order; translations add along the axis
    j = {n: i for i, n in enumerate(plain.joint_names)}

    def about(axis, deg):
        h = np.radians(deg) / 2
        a = np.asarray(axis, float) / np.linalg.norm(axis)
        return np.stack([np.cos(h), *(a[:, None] * np.sin(h))], axis=-1)

    ro = base["rotations"].astype(np.float64)
    want_jaw = quat_multiply(ro[:, j[JAW]], about((1, 0, 0), 20 * jaw))
    tilt = np.where(jaw > 0.5, -10.0, 5 * jaw)
    want_head = quat_multiply(quat_multiply(ro[:, j[HEAD]], about((0, 1, 0), 30 * np.sin(smile * np.pi))),
                              about((0, 0, 1), tilt))
    np.testing.assert_allclose(got["rotations"][:, j[JAW]], want_jaw, atol=2e-6)
    np.testing.assert_allclose(got["rotations"][:, j[HEAD]], want_head, atol=2e-6)
    others = [i for n, i in j.items() if n not in (JAW, HEAD)]
    np.testing.assert_array_equal(got["rotations"][:, others], base["rotations"][:, others])
    tr = base["translations"].copy()
    tr[:, j[SPINE], 2] += np.clip(shift, -1, 1)
    np.testing.assert_allclose(got["translations"], tr, atol=1e-6)
    np.testing.assert_array_equal(got["scales"], base["scales"])
    # attributes
    np.testing.assert_allclose(rig.sample_attributes(TIMES)["blush"], 0.5 * np.maximum(smile, 0), atol=1e-6)
    # Φ columns of expression-driven DOFs are ignored; free ones clamp
    phi2 = phi.copy()
    phi2[:, rig.dofs.index("corr")] = 3.0
    phi2[:, rig.dofs.index("jaw")] = 5.0
    p2 = rig.pose_from_dofs(phi2).numpy()
    np.testing.assert_allclose(p2["blend_shape_weights"][:, ch["jawOpen"]], 1.2, rtol=1e-6)


def test_rest_dofs_add_nothing():
    stage = full_rig_stage()  # no keys
    spec = RigSpec("quiet", ("jaw", "jawOpenW", "jawRot", "spineShift"), {"jawOpenW": "1.2 * jaw", "jawRot": "20 * jaw"})
    write_controls(stage, "/Char", FULL_DOFS, [spec])
    rig = load_rig(stage)
    plain = Rig.from_usd(stage)
    p = rig.sample_pose([1.0, 2.0, 3.5]).numpy()
    b = plain.sample_pose([1.0, 2.0, 3.5]).numpy()
    for k in p:
        np.testing.assert_array_equal(p[k], b[k], err_msg=k)
    with pytest.raises(RigError, match=r"Φ has shape \(3, 2\)"):
        rig.pose_from_dofs(np.zeros((3, 2)))


def _oracle_stage(stage, rig, times):
    """The same character with a SkelAnimation holding, at each time, what the DOFs give:
    joint-local transforms from UsdSkel (rest / animation), the DOF rotations composed with
    Gf, the weights added — computed here from pxr's Get(t) of the keys, by hand."""
    oracle = Usd.Stage.CreateInMemory("oracle.usda")
    oracle.GetRootLayer().subLayerPaths.append(stage.GetRootLayer().identifier)
    cache = UsdSkel.Cache()
    root = UsdSkel.Root(stage.GetPrimAtPath("/Char"))
    cache.Populate(root, Usd.PrimDefaultPredicate)
    skel = UsdSkel.Skeleton(stage.GetPrimAtPath("/Char/Skel"))
    sq = cache.GetSkelQuery(skel)
    joints = [str(j) for j in skel.GetJointsAttr().Get()]
    aq = sq.GetAnimQuery()
    anim_channels = [str(c) for c in aq.GetBlendShapeOrder()]
    channels = anim_channels + ["unused"]
    controls = stage.GetPrimAtPath("/Char/Controls")
    anim = UsdSkel.Animation.Define(oracle, "/Char/OracleAnim")
    anim.CreateJointsAttr(joints)
    anim.CreateBlendShapesAttr(channels)
    for t in times:
        t = float(t)
        jaw = min(max(controls.GetAttribute("facerender:dof:jaw").Get(t), 0.0), 1.0)
        smile = controls.GetAttribute("facerender:dof:smileCtl").Get(t)
        shift = controls.GetAttribute("facerender:dof:spineShift").Get(t)
        jaw_w, smile_w = 1.2 * jaw, smile * 1.4 - 0.3
        extra_rot = {JAW: [Gf.Rotation(Gf.Vec3d(1, 0, 0), 20 * jaw)],
                     HEAD: [Gf.Rotation(Gf.Vec3d(0, 1, 0), 30 * np.sin(smile * np.pi)),
                            Gf.Rotation(Gf.Vec3d(0, 0, 1), -10.0 if jaw > 0.5 else 5 * jaw)]}
        tr, ro, sc = [], [], []
        for name, m in zip(joints, sq.ComputeJointLocalTransforms(t)):
            tt, rr, ss = UsdSkel.DecomposeTransform(m)
            q = Gf.Quatd(rr)
            for r in extra_rot.get(name, []):
                q = q * r.GetQuat()  # Hamilton product: the DOF turn applied in the joint's frame
            if name == SPINE:
                tt = Gf.Vec3d(tt) + Gf.Vec3d(0, 0, shift)
            tr.append(Gf.Vec3f(tt))
            ro.append(Gf.Quatf(q))
            sc.append(Gf.Vec3h(ss))
        w = list(aq.ComputeBlendShapeWeights(t))
        w[anim_channels.index("jawOpen")] += jaw_w
        w[anim_channels.index("smile")] += smile_w
        w.append(min(max(jaw_w * smile_w, -4.0), 4.0))
        anim.CreateTranslationsAttr().Set(Vt.Vec3fArray(tr), t)
        anim.CreateRotationsAttr().Set(Vt.QuatfArray(ro), t)
        anim.CreateScalesAttr().Set(Vt.Vec3hArray(sc), t)
        anim.CreateBlendShapeWeightsAttr().Set(Vt.FloatArray(w), t)
    UsdSkel.BindingAPI.Apply(oracle.GetPrimAtPath("/Char/Skel")).CreateAnimationSourceRel().SetTargets(
        [anim.GetPath()])
    return oracle


def test_dof_driven_rig_equals_usdskel_given_the_same_values(full_controlled):
    """Grouping (jaw -> rotation + shape), a product corrective, in-betweens underneath,
    weights outside [0, 1], a keyed translation, two rotations composed on one joint."""
    rig = load_rig(full_controlled)
    frames = assert_matches_usdskel(rig, _oracle_stage(full_controlled, rig, TIMES), TIMES, "/Char")
    # and the DOFs did something: the plain rig differs
    plain = {m.path: m.numpy() for m in Rig.from_usd(full_controlled).evaluate(TIMES)}
    assert max(np.abs(plain[p][0] - frames[p][0]).max() for p in frames) > 0.05


# ------------------------------------------------------------------- several rigs, several characters

def test_several_rigs_per_character_and_one_rig_on_several_characters():
    stage = controlled_full_stage()
    main = load_rig(stage)
    assert main.spec.name == "main"
    with pytest.raises(RigError, match="no rig 'rwa'.*did you mean 'raw'"):
        load_rig(stage, rig="rwa")
    # keys on DOFs the chosen rig does not drive are refused (see above), so drop them for "raw"
    for n in FULL_KEYS:
        stage.GetPrimAtPath("/Char/Controls").RemoveProperty(f"facerender:dof:{n}")
    raw = load_rig(stage, rig="raw")
    assert raw.dofs.names == ("smileW", "jawRot") and len(raw.expressions) == 0
    p = raw.pose_from_dofs(np.array([[0.7, 15.0]], np.float32)).numpy()
    assert p["blend_shape_weights"][0, raw.blend_shape_names.index("smile")] == pytest.approx(0.7)

    # a second character (the simple rig) with DOFs of the same names, other targets
    other = simple_rig_stage()
    table = DofTable((Dof("jaw"), Dof("smileCtl", minimum=-1, maximum=1),
                      Dof("smileW", "blendShape", minimum=-1, maximum=2, clamp=False, target="smile"),
                      Dof("jawRot", "rotate", minimum=-45, maximum=45, target="Hips/Spine", axis=(0, 0, 1))))
    write_controls(other, "/Rig", table, [RigSpec("own", ("jaw",), {})])
    spec = RigSpec("shared", ("smileCtl", "smileW", "jawRot", "jaw"),
                   {"smileW": "smileCtl * 2", "jawRot": "jaw * 10"})
    a = load_rig(other, rig=spec)
    pose = a.pose_from_dofs(np.array([[0.25, 0.0, 0.0, 0.5]], np.float32)).numpy()
    assert pose["blend_shape_weights"][0, 0] == pytest.approx(0.5)
    q = pose["rotations"][0, a.joint_names.index("Hips/Spine")]
    rest = Rig.from_usd(other).rest_pose(1).numpy()["rotations"][0, a.joint_names.index("Hips/Spine")]
    turn = np.array([np.cos(np.radians(2.5)), 0, 0, np.sin(np.radians(2.5))])
    np.testing.assert_allclose(q, quat_multiply(rest.astype(np.float64), turn), atol=1e-6)
    b = full_rig_stage()
    write_controls(b, "/Char", FULL_DOFS, [RigSpec("main", FULL_DOFS.names, FULL_EXPR)])
    b = load_rig(b, rig=spec)  # the same spec on the full rig: other joints, other shapes
    assert b.dofs.names == spec.dofs
    pb = b.pose_from_dofs(np.array([[0.25, 0.0, 0.0, 0.5]], np.float32)).numpy()
    assert pb["blend_shape_weights"][0, b.blend_shape_names.index("smile")] == pytest.approx(0.5)
    with pytest.raises(RigError, match="needs DOF 'smileCtl'"):
        load_rig(simple_rig_stage_with(DofTable((Dof("x"),))), rig=spec)


def simple_rig_stage_with(table):
    stage = simple_rig_stage()
    write_controls(stage, "/Rig", table, [RigSpec("own", table.names, {})])
    return stage


def test_repr_and_describe(full_controlled):
    from rig.describe import describe

    rig = load_rig(full_controlled)
    assert "ControlledRig(rig 'main'" in repr(rig) and "7 expressions" in repr(rig)
    text = describe(full_controlled)
    assert "expressions in evaluation order (7):" in text
    lines = text.splitlines()
    order = [ln.split(". ", 1)[1].split(" =")[0] for ln in lines if ln.strip()[:3].strip().rstrip(".").isdigit()]
    assert order.index("jawOpenW") < order.index("corr") and order.index("smileW") < order.index("corr")
    assert any(ln.strip().startswith("jaw -> shapes: jawOpenW, corr; joints: jawRot, headTilt") for ln in lines), text
    assert "[-45, 45] deg clamped" in text and "spineShift" in text and "keyed" in text
    assert "controls: none" in describe(simple_rig_stage())
