"""The procedural groom of the ICT character (rig/ict/groom.py, scenes/assets/ict_face/groom.usdc):
brows, lashes and vellus where a face has them, in the numbers the issue asks; lashes longer at the
centre, clumped, never inside the eyeball — at rest and with the lids closed (the rig's blink, the
strands carried by rig/strands.py); brow-raise and frown shapes move the brows."""

from __future__ import annotations

import numpy as np
import pytest
from pxr import Usd, UsdSkel, Vt

from rig.ict.groom import EYE_SUBSETS, POINTS_PER_STRAND, eye_sphere, groom, read_head
from conftest import REPO

GROOMED = REPO / "scenes" / "assets" / "ict_face" / "ict_face_groomed.usda"


@pytest.fixture(scope="module")
def ict_groom(ict_asset):
    head, _ = read_head(ict_asset)
    return head, {s.name: s for s in groom(head)}


def test_the_shipped_groom_is_the_generator_s(ict_asset, ict_groom):
    """groom.usdc holds what the generator makes of the asset now (regrown with `make groom`)."""
    _, sets = ict_groom
    stage = Usd.Stage.Open(str(GROOMED))
    for name, s in sets.items():
        prim = stage.GetPrimAtPath(f"/ICTFace/Groom/{name}")
        assert prim, name
        points = np.asarray(prim.GetAttribute("points").Get())
        np.testing.assert_allclose(points, s.points, atol=1e-5)
        faces = np.asarray(prim.GetAttribute("primvars:facerender:rootFace").Get())
        np.testing.assert_array_equal(faces, s.face)


def test_brows_lashes_and_vellus_where_a_face_has_them(ict_groom):
    head, sets = ict_groom
    for side in ("Left", "Right"):
        centre, radius = eye_sphere(head, EYE_SUBSETS[side])
        brow = sets[f"Brow{side}"]
        assert 1000 <= brow.count <= 3000
        roots = brow.points[::POINTS_PER_STRAND]
        lift = roots[:, 1] - centre[1]
        assert 1.0 < lift.min() and lift.max() < 3.5  # above the eye, below the forehead
        assert np.all(np.sign(roots[:, 0]) == np.sign(centre[0]))
        # head, body and tail: the medial strands grow upwards, the tail's sideways
        strands = brow.points.reshape(-1, POINTS_PER_STRAND, 3)
        tip = strands[:, -1] - strands[:, 0]
        medial = np.abs(roots[:, 0]) < np.percentile(np.abs(roots[:, 0]), 15)
        lateral = np.abs(roots[:, 0]) > np.percentile(np.abs(roots[:, 0]), 85)
        assert np.mean(tip[medial, 1] > np.abs(tip[medial, 0])) > 0.6
        assert np.mean(np.abs(tip[lateral, 0]) > np.abs(tip[lateral, 1])) > 0.8
        assert brow.eumelanin[lateral].mean() < brow.eumelanin[~medial & ~lateral].mean()
        for lid in ("Upper", "Lower"):
            lashes = sets[f"Lashes{lid}{side}"]
            strands = lashes.points.reshape(-1, POINTS_PER_STRAND, 3)
            seg = np.linalg.norm(np.diff(strands, axis=1), axis=2).sum(axis=1)
            third = len(seg) // 3
            assert seg[third:2 * third].mean() > 1.2 * seg[:third].mean()  # longer at the centre
            assert seg[third:2 * third].mean() > 1.2 * seg[2 * third:].mean()
            up = strands[:, -1, 1] - strands[:, 0, 1]
            assert np.all(up > 0) if lid == "Upper" else np.all(up < 0)  # curled up / down
            d = np.linalg.norm(strands - centre, axis=2)
            assert d.min() >= radius, f"{lid} {side} lashes cross the eyeball"
            tips = strands[:, -1]
            spread = np.linalg.norm(np.diff(tips, axis=0), axis=1)
            # clumps of 4: tips within a clump are nearer each other than to the next clump's
            within = np.array([spread[i] for i in range(len(spread)) if i % 4 != 3])
            between = np.array([spread[i] for i in range(len(spread)) if i % 4 == 3])
            assert within.mean() < between.mean()
    assert sets["VellusForehead"].count > 1000 and sets["VellusCheeks"].count > 1000
    assert sets["VellusCheeks"].widths.max() < 0.2 * sets["BrowLeft"].widths.max() * 2


POSES = {1.0: {"eyeBlink_L": 1.0}, 2.0: {"browInnerUp_L": 1.0}, 3.0: {"browDown_L": 1.0}}  # time 0: rest


@pytest.fixture(scope="module")
def posed(ict_asset):
    """{prim name: (strand points (4, C, K, 3) at times 0-3 on the posed skin)} and the skin's points
    (4, N, 3): the groomed character under a SkelAnimation keying :data:`POSES` (rig evaluated once)."""
    from pipeline.shot.curves import read_curves
    from rig.backend import UInt32, dr
    from rig.rig import Rig
    from rig.strands import StrandBinding

    stage = Usd.Stage.CreateInMemory()
    char = stage.DefinePrim("/Char")
    char.GetReferences().AddReference(str(GROOMED), "/ICTFace")
    anim = UsdSkel.Animation.Define(stage, "/Char/Pose")
    shapes = sorted({k for pose in POSES.values() for k in pose})
    anim.CreateBlendShapesAttr(Vt.TokenArray(shapes))
    attr = anim.CreateBlendShapeWeightsAttr()
    attr.Set(Vt.FloatArray([0.0] * len(shapes)), 0)
    for t, pose in POSES.items():
        attr.Set(Vt.FloatArray([pose.get(k, 0.0) for k in shapes]), t)
    UsdSkel.BindingAPI.Apply(char).CreateAnimationSourceRel().SetTargets([anim.GetPath()])
    times = [0.0, *POSES]
    rig = Rig.from_usd(stage)
    (head,) = [m for m in rig.evaluate(times, space="world") if m.path == "/Char/Head"]
    cage = next(m for m in rig.meshes if m.path == "/Char/Head")
    out = {}
    for curves in read_curves("groomed", stage, np.array(times)):
        if not curves.path.endswith(("LashesUpperLeft", "BrowLeft")):
            continue
        binding = StrandBinding.at_rest(cage.rest_points.astype(np.float64), curves.binding.corners,
                                        curves.binding.barycentric, curves.world_points, curves.counts)
        out[curves.path.rsplit("/", 1)[1]] = np.stack([
            np.array(binding.carry(head.points.array, dr.opaque(UInt32, i))).T.reshape(-1, POINTS_PER_STRAND, 3)
            for i in range(len(times))])  # ((3, P) per time -> strands)
    return out, np.array(head.points)


def test_a_blink_carries_the_lashes_with_the_lids_and_never_into_the_eyeball(ict_asset, posed):
    strands, skin = posed[0]["LashesUpperLeft"], posed[1]
    head, _ = read_head(ict_asset)
    ids = np.unique(np.concatenate([head.face_points(f) for f in head.subsets["M_ScleraLeft"]]))
    for f in (0, 1):  # the eyeball where the rig puts it, open and closed (eyeBlink_L at time 1)
        p = skin[f][ids]
        a = np.column_stack([2 * p, np.ones(len(p))])
        sol, *_ = np.linalg.lstsq(a, (p ** 2).sum(axis=1), rcond=None)
        centre, radius = sol[:3], np.sqrt(sol[3] + sol[:3] @ sol[:3])
        assert np.linalg.norm(strands[f] - centre, axis=-1).min() >= radius - 1e-3, f"time {f}: inside the eyeball"
    drop = strands[0, :, 0, 1] - strands[1, :, 0, 1]
    assert np.median(drop) > 0.4  # the upper lid came down, and its lashes with it (cm)


@pytest.mark.parametrize("time,sign", [(2, 1.0), (3, -1.0)], ids=["browInnerUp_L", "browDown_L"])
def test_brow_shapes_move_the_brows(posed, time, sign):
    strands = posed[0]["BrowLeft"]
    rise = strands[time, :, 0, 1] - strands[0, :, 0, 1]
    medial = np.abs(strands[0, :, 0, 0]) < np.percentile(np.abs(strands[0, :, 0, 0]), 25)
    assert sign * np.median(rise[medial]) > 0.15  # cm
