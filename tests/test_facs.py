"""rig.facs on the ICT character: every required AU moves the face, emotions are their AU
sums, the emotion axes blend continuously, the emotions shot loads and evaluates."""

from __future__ import annotations

import numpy as np
import pytest
from pxr import Usd

from conftest import REPO
from rig.controls import ControlledRig, load_rig, read_controls
from rig.facs import (ACTION_UNITS, EMOTION_ANGLES, EMOTION_AUS, EMOTIONS, JOINT_DOFS, emotion_au_values,
                      facs_dofs, facs_rigs)
from rig.ict.identity_shapes import is_identity, with_identity_dofs
from rig.rig import Rig

REQUIRED_AUS = (1, 2, 4, 5, 6, 7, 9, 10, 12, 14, 15, 16, 17, 20, 23, 24, 25, 26, 27, 28, 43, 45, 61, 62, 63, 64)
EMOTIONS_SHOT = REPO / "scenes" / "emotions.usda"
DEFAULT_SHOT = REPO / "scenes" / "default.usda"


@pytest.fixture(scope="module")
def ict(ict_asset):
    rig = load_rig(ict_asset)
    assert isinstance(rig, ControlledRig) and rig.spec.name == "facs"
    return rig


def phi_with(rig, rows):
    """Φ (len(rows), D) of defaults with each row's {name: value} set."""
    phi = np.repeat(rig.dofs.defaults()[None], len(rows), axis=0)
    for i, row in enumerate(rows):
        for n, v in row.items():
            phi[i, rig.dofs.index(n)] = v
    return phi


def test_the_asset_carries_what_author_facs_writes(ict, ict_asset):
    """The committed asset is up to date with rig/facs.py (else: facerender import-ict)."""
    stage = Usd.Stage.Open(str(ict_asset))
    c = read_controls(stage, "/ICTFace", str(ict_asset))
    shapes = [s for s in ict.blend_shape_names if not is_identity(s)]
    identities = [s for s in ict.blend_shape_names if is_identity(s)]  # rig/ict/identity_shapes.py
    table, (facs, raw) = with_identity_dofs(facs_dofs(shapes), facs_rigs(shapes), identities)
    assert c.table == table
    assert list(c.rigs) == ["facs", "shapes"] and c.rigs["facs"] == facs and c.rigs["shapes"] == raw
    assert c.animation == {}  # the asset keys nothing


def test_every_required_au_exists_and_moves_the_face(ict):
    controls = []
    for n in REQUIRED_AUS:
        assert f"AU{n}" in ict.dofs, n
        controls.append(f"AU{n}")
        au = next((a for a in ACTION_UNITS if a.number == n), None)
        if au is not None and au.sided:
            controls += [f"AU{n}_L", f"AU{n}_R"]
    rows = [{}] + [{c: 1.0} for c in controls]
    frames = ict.evaluate_pose(ict.pose_from_dofs(phi_with(ict, rows)))
    points, _ = frames[0].numpy()
    rest = points[0]
    moved = np.linalg.norm(points[1:] - rest, axis=2)  # (controls, N) cm
    for c, m in zip(controls, moved):
        assert m.max() > 0.1, f"{c} moves the face by only {m.max():.3g} cm"
    x = rest[:, 0]
    # one-sided AUs move their side (AU23 also rolls the lips, shared by both sides)
    one_sided = {f"AU{a.number}" for a in ACTION_UNITS if a.sided and all("{s}" in t for t, _ in a.shapes)}
    for c, m in zip(controls, moved):
        if c.rsplit("_", 1)[0] not in one_sided:
            continue
        if c.endswith("_L"):  # the character's left is +X
            assert m[x > 0.5].sum() > 5 * m[x < -0.5].sum(), c
        if c.endswith("_R"):
            assert m[x < -0.5].sum() > 5 * m[x > 0.5].sum(), c


def test_gaze_and_head_turn_joints_and_never_the_jaw(ict):
    targets = {d.name: d.target for d in ict.dofs if d.kind == "rotate"}
    assert set(targets) == set(JOINT_DOFS)
    assert "root/neck/head/jaw" not in targets.values()  # the jaw opens by its shapes only
    g = ict.expressions
    eye_dofs = {n for n, t in targets.items() if t.endswith(("eye_L", "eye_R"))}
    for side in ("_L", "_R"):
        for look in ("Up", "Down", "In", "Out"):
            e = g.by_target[f"eyeLook{look}{side}"]
            assert set(e.inputs) <= eye_dofs, e  # lid shapes are correctives of the gaze DOFs
    pose = ict.pose_from_dofs(phi_with(ict, [{"AU61": 1.0}, {"AU63": 1.0}, {"AU51": 1.0}])).numpy()
    j = {n: i for i, n in enumerate(ict.joint_names)}
    rot = pose["rotations"]
    # AU61 turns both eyes 30 deg about +Y (toward +X, the character's left)
    np.testing.assert_allclose(rot[0, j["root/neck/head/eye_L"]], [np.cos(np.radians(15)), 0, np.sin(np.radians(15)), 0],
                               atol=1e-6)
    np.testing.assert_allclose(rot[0, j["root/neck/head/eye_R"]], rot[0, j["root/neck/head/eye_L"]])
    assert rot[1, j["root/neck/head/eye_L"], 1] < 0  # up is -X
    assert rot[2, j["root/neck/head"], 2] > 0 and rot[2, j["root/neck"], 2] > 0
    np.testing.assert_array_equal(rot[:, j["root/neck/head/jaw"]], [[1, 0, 0, 0]] * 3)
    w = pose["blend_shape_weights"]
    ch = {c: i for i, c in enumerate(ict.blend_shape_names)}
    assert w[0, ch["eyeLookOut_L"]] == pytest.approx(1) and w[0, ch["eyeLookIn_R"]] == pytest.approx(1)
    assert w[1, ch["eyeLookUp_L"]] == pytest.approx(1) and w[0, ch["eyeLookIn_L"]] == 0


@pytest.mark.parametrize("emotion", EMOTIONS)
def test_emotions_are_their_au_sums(ict, emotion):
    half = {k: 0.5 * v for k, v in emotion_au_values(emotion).items()}
    rows = [{emotion: 1.0}, emotion_au_values(emotion), {emotion: 0.5}, half]
    p = ict.pose_from_dofs(phi_with(ict, rows)).numpy()
    w = p["blend_shape_weights"]
    np.testing.assert_allclose(w[0], w[1], atol=1e-6)
    np.testing.assert_allclose(w[2], w[3], atol=1e-6)
    assert w[0].max() > 0.3 and np.abs(w[0] - w[2]).max() > 0.1  # intensity matters
    np.testing.assert_allclose(p["rotations"][0], p["rotations"][1], atol=1e-7)
    # the lecture's joy: AU1 + AU6 + AU12 + AU14
    assert set(EMOTION_AUS["joy"]) == {1, 6, 12, 14}


def _mixes(rig, valence, arousal):
    phi = phi_with(rig, [{"valence": float(v), "arousal": float(a)} for v, a in zip(valence, arousal)])
    env = rig.evaluate_dofs(phi)
    return np.stack([np.broadcast_to(np.array(env[f"{e}Mix"]), valence.shape) for e in EMOTIONS], axis=-1)


def test_the_emotion_axes_blend_continuously(ict):
    def grid(n):
        v, a = np.meshgrid(np.linspace(-1, 1, n), np.linspace(-1, 1, n), indexing="ij")
        return _mixes(ict, v.ravel(), a.ravel()).reshape(n, n, -1)

    def max_step(m):
        return max(np.abs(np.diff(m, axis=0)).max(), np.abs(np.diff(m, axis=1)).max())

    coarse, fine = grid(21), grid(81)  # spacing 0.1 and 0.025
    # Lipschitz-like: quartering the spacing roughly quarters the largest step (no jumps anywhere)
    assert max_step(fine) <= 0.4 * max_step(coarse) and max_step(fine) < 0.15
    assert fine.min() >= 0 and fine.max() <= 1 + 1e-6
    assert fine.sum(axis=-1).max() <= 1 + 1e-5  # the axes blend neighbours, never add up past 1
    np.testing.assert_allclose(fine[40, 40], 0, atol=1e-7)  # the origin is neutral
    # each emotion is itself, fully, on its own direction
    ang = np.radians([EMOTION_ANGLES[e] for e in EMOTIONS])
    on_axis = _mixes(ict, np.cos(ang), np.sin(ang))
    np.testing.assert_allclose(np.diag(on_axis), 1.0, atol=1e-5)


def test_rest_controls_leave_a_skel_animation_untouched(ict_asset):
    """The default shot's pose is the same through load_rig (the asset's DOFs rest at 0)."""
    if not DEFAULT_SHOT.exists():
        pytest.skip("no default shot")
    stage = Usd.Stage.Open(str(DEFAULT_SHOT))
    rig, plain = load_rig(stage), Rig.from_usd(stage)
    assert isinstance(rig, ControlledRig)
    t = np.array([1.0, 16.0, 21.5, 36.0])
    a, b = rig.sample_pose(t).numpy(), plain.sample_pose(t).numpy()
    for k in a:
        np.testing.assert_array_equal(a[k], b[k], err_msg=k)
    assert rig.time_range == plain.time_range


def test_the_emotions_shot_loads_and_evaluates(ict_asset):
    from pipeline.shot.reader import read_shot
    from rig.describe import describe

    shot = read_shot(EMOTIONS_SHOT)
    assert (shot.frame_start, shot.frame_end) == (1, 48)
    rig = load_rig(shot.stage)
    assert isinstance(rig, ControlledRig) and rig.character.animation is None  # no SkelAnimation
    keyed = set(rig.controls.animation)
    assert keyed and all(rig.dofs[n].kind == "control" for n in keyed)  # only high-level controls
    assert {"joy", "surprise", "valence", "arousal"} <= keyed and any(n.startswith("AU") for n in keyed)
    assert rig.time_range == (1.0, 48.0)
    frames = rig.evaluate(np.array([1.0, 12.0, 26.0, 36.0, 40.0]), space="world")
    p, n = frames[0].numpy()
    assert np.isfinite(p).all() and np.isfinite(n).all()
    moved = np.linalg.norm(p[1:] - p[0], axis=2).max(axis=1)
    assert (moved > 0.2).all(), moved
    # the same camera and lights as the default shot (the generator copies them)
    default = read_shot(DEFAULT_SHOT)
    np.testing.assert_allclose(shot.camera.world_from_camera[0], default.camera.world_from_camera[0])
    assert len(shot.lights) == len(default.lights) and (shot.width, shot.spp) == (default.width, default.spp)
    text = describe(EMOTIONS_SHOT)
    assert "rig 'facs'" in text and "joy -> shapes:" in text and "keyed" in text
