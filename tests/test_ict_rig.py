"""The project's own rig on the ICT character: one blend-shape weight at 1
reproduces that ICT OBJ, and a head turn goes through skinning.

The asset tests (test_ict_asset.py) check the same with pxr's BlendShapeQuery;
here the numbers come from rig.rig.Rig (Dr.Jit), so the OBJ files are a second,
independent oracle beside pxr.UsdSkel.
"""

from __future__ import annotations

import numpy as np
import pytest

from rig.ict import EPSILON_CM
from rig.rig import Pose, Rig
from test_ict_asset import ASSET, F32_SLACK_CM, SOURCES, needs_sources, obj_points

EYEBALLS = np.arange(21451, 24591)  # sclera + iris, both eyes (SOURCE.md)


@pytest.fixture(scope="module")
def ict_rig():
    return Rig.from_usd(ASSET)


@needs_sources
@pytest.mark.parametrize("name", ["jawOpen", "mouthSmile_L", "browInnerUp_R", "cheekPuff_L", "eyeLookIn_L"])
def test_one_weight_reproduces_the_obj(ict_rig, name):
    pose = ict_rig.rest_pose(1).numpy()
    pose["blend_shape_weights"][:] = 0.0
    pose["blend_shape_weights"][0, ict_rig.blend_shape_names.index(name)] = 1.0
    points, _ = ict_rig.evaluate_pose(Pose(**pose), space="mesh")[0].numpy()
    err = np.linalg.norm(points[0] - obj_points(SOURCES / f"{name}.obj"), axis=1)
    if name.startswith("eyeLook"):  # the eye joints turn the eyeballs instead (ATTRIBUTION.md)
        err[EYEBALLS] = 0.0
    assert err.max() <= EPSILON_CM + F32_SLACK_CM, f"{name}: {err.max():.3g} cm at vertex {err.argmax()}"


def test_head_turn_goes_through_skinning(ict_rig):
    """Turning the head joint 30° about Y moves the nose tip around the head
    joint's axis; the base of the neck (weighted to root) stays put."""
    pose = ict_rig.rest_pose(1).numpy()
    head = ict_rig.joint_names.index("root/neck/head")
    half = np.radians(30.0) / 2
    turn = np.array([np.cos(half), 0.0, np.sin(half), 0.0], np.float32)  # (real, i, j, k) about +Y
    q = pose["rotations"][0, head]
    w1, v1 = turn[0], turn[1:]
    w2, v2 = q[0], q[1:]
    pose["rotations"][0, head] = np.concatenate([[w1 * w2 - v1 @ v2], w1 * v2 + w2 * v1 + np.cross(v1, v2)])
    rest = ict_rig.meshes[0].rest_points
    points, _ = ict_rig.evaluate_pose(Pose(**pose), space="mesh")[0].numpy()
    nose = int(np.argmax(rest[:9409, 2]))  # the face's most forward vertex
    moved = points[0, nose] - rest[nose]
    assert moved[0] > 2.0, moved  # a +Y turn swings the nose towards +X
    base = int(np.argmin(rest[:, 1]))
    np.testing.assert_allclose(points[0, base], rest[base], atol=1e-4)
