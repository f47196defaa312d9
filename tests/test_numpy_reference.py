"""rig.numpy_reference against pxr.UsdSkel (BakeSkinning is the oracle), plus its kernels."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

import rig.backend  # noqa: F401  (libLLVM before drjit)
from pxr import Gf, Sdf, Usd, UsdGeom, UsdSkel, Vt

from rig import numpy_reference as nr
from rig.errors import RigError


def build_skinned_stage(num_frames: int = 4, *, seed: int = 0, path: str | None = None):
    """A small UsdSkel stage exercising every mapping the reference handles.

    SkelRoot /Char (translated) → Skeleton /Char/Skel (3-joint chain, bound
    with SkelAnimation /Char/Skel/Anim over time codes 1..num_frames) and Mesh
    /Char/Geo/Mesh under a rotated Xform, with: a non-identity
    geomBindTransform, mesh-local ``skel:joints`` (reversed order), 2
    influences per point, vertex normals, two sparse blend shapes (one with an
    in-between at 0.5, both with normal offsets) whose order differs from the
    animation's ``blendShapes``.
    """
    rng = np.random.default_rng(seed)
    stage = Usd.Stage.CreateNew(path) if path else Usd.Stage.CreateInMemory()
    stage.SetStartTimeCode(1)
    stage.SetEndTimeCode(num_frames)
    stage.SetTimeCodesPerSecond(24)
    stage.SetFramesPerSecond(24)
    root = UsdSkel.Root.Define(stage, "/Char")
    stage.SetDefaultPrim(root.GetPrim())
    UsdGeom.Xformable(root).AddTranslateOp().Set(Gf.Vec3d(1, 2, 3))
    skel = UsdSkel.Skeleton.Define(stage, "/Char/Skel")
    joints = ["a", "a/b", "a/b/c"]
    rest = [Gf.Matrix4d(1).SetTranslate(Gf.Vec3d(0, 1, 0)) for _ in joints]
    bind, acc = [], Gf.Matrix4d(1)
    for r in rest:
        acc = r * acc
        bind.append(Gf.Matrix4d(acc))
    skel.CreateJointsAttr(joints)
    skel.CreateBindTransformsAttr(bind)
    skel.CreateRestTransformsAttr(rest)

    geo = UsdGeom.Xform.Define(stage, "/Char/Geo")
    geo.AddRotateXOp().Set(30.0)
    mesh = UsdGeom.Mesh.Define(stage, "/Char/Geo/Mesh")
    n = 36
    pts = (rng.normal(size=(n, 3)) + [0, 2, 0]).astype(np.float32)
    nrm = rng.normal(size=(n, 3))
    nrm /= np.linalg.norm(nrm, axis=1, keepdims=True)
    mesh.CreatePointsAttr(Vt.Vec3fArray.FromNumpy(pts))
    mesh.CreateNormalsAttr(Vt.Vec3fArray.FromNumpy(nrm.astype(np.float32)))
    mesh.SetNormalsInterpolation(UsdGeom.Tokens.vertex)
    mesh.CreateFaceVertexCountsAttr(Vt.IntArray([3] * (n // 3)))
    mesh.CreateFaceVertexIndicesAttr(Vt.IntArray(list(range(n))))
    binding = UsdSkel.BindingAPI.Apply(mesh.GetPrim())
    binding.CreateSkeletonRel().SetTargets([skel.GetPath()])
    binding.CreateJointsAttr(list(reversed(joints)))  # mesh-local joint order
    ji = rng.integers(0, 3, size=(n, 2)).astype(np.int32)
    jw = rng.random(size=(n, 2)).astype(np.float32)
    jw /= jw.sum(1, keepdims=True)
    binding.CreateJointIndicesPrimvar(False, 2).Set(Vt.IntArray.FromNumpy(ji.ravel()))
    binding.CreateJointWeightsPrimvar(False, 2).Set(Vt.FloatArray.FromNumpy(jw.ravel()))
    binding.CreateGeomBindTransformAttr(
        Gf.Matrix4d(1).SetRotate(Gf.Rotation(Gf.Vec3d(0, 0, 1), 20)).SetTranslateOnly(
            Gf.Vec3d(0.1, 0.2, 0.3)))
    names, targets = ["smile", "blink"], []
    for k, name in enumerate(names):
        shape = UsdSkel.BlendShape.Define(stage, f"/Char/Geo/Mesh/{name}")
        idx = rng.choice(n, size=10, replace=False).astype(np.int32)
        shape.CreatePointIndicesAttr(Vt.IntArray.FromNumpy(idx))
        shape.CreateOffsetsAttr(Vt.Vec3fArray.FromNumpy((rng.normal(size=(10, 3)) * .3).astype(np.float32)))
        shape.CreateNormalOffsetsAttr(
            Vt.Vec3fArray.FromNumpy((rng.normal(size=(10, 3)) * .3).astype(np.float32)))
        if k == 0:
            inbetween = shape.CreateInbetween("half")
            inbetween.SetWeight(0.5)
            inbetween.SetOffsets(
                Vt.Vec3fArray.FromNumpy((rng.normal(size=(10, 3)) * .3).astype(np.float32)))
        targets.append(shape.GetPath())
    binding.CreateBlendShapesAttr(names)
    binding.CreateBlendShapeTargetsRel().SetTargets(targets)

    anim = UsdSkel.Animation.Define(stage, "/Char/Skel/Anim")
    anim.CreateJointsAttr(joints)
    anim.CreateBlendShapesAttr(["blink", "smile"])
    anim.CreateScalesAttr(Vt.Vec3hArray([Gf.Vec3h(1, 1, 1)] * 3))
    anim.CreateTranslationsAttr(Vt.Vec3fArray([Gf.Vec3f(0, 1, 0)] * 3))
    for f in range(1, num_frames + 1):
        t = f / num_frames
        quats = [Gf.Quatf(Gf.Rotation(Gf.Vec3d(0, 0, 1), 40 * t * (j + 1)).GetQuat()) for j in range(3)]
        anim.CreateRotationsAttr().Set(Vt.QuatfArray(quats), f)
        # smile runs past its in-between and beyond 1 (extrapolation) over the frames
        anim.CreateBlendShapeWeightsAttr().Set(Vt.FloatArray([1 - 0.7 * t, 1.2 * t]), f)
    UsdSkel.BindingAPI.Apply(skel.GetPrim()).CreateAnimationSourceRel().SetTargets([anim.GetPath()])
    return stage


def baked_by_usdskel(stage, times, mesh_path):
    """UsdSkel.BakeSkinning on a copy of ``stage``: per time (points, normals) float32."""
    copy = Usd.Stage.Open(stage.Flatten())
    roots = [p for p in copy.Traverse() if p.IsA(UsdSkel.Root)]
    for root in roots:
        assert UsdSkel.BakeSkinning(UsdSkel.Root(root), Gf.Interval(min(times), max(times)))
    mesh = UsdGeom.Mesh(copy.GetPrimAtPath(mesh_path))
    return [(np.asarray(mesh.GetPointsAttr().Get(t), np.float32),
             np.asarray(mesh.GetNormalsAttr().Get(t), np.float32)) for t in times]


def _assert_matches(ours, oracle, what):
    """Points within 1e-5 × bbox diagonal; unit normals within 1e-5 (float32 rounding)."""
    for f, (p_ref, n_ref) in enumerate(oracle):
        diag = float(np.linalg.norm(p_ref.max(0) - p_ref.min(0)))
        err_p = float(np.abs(ours[0][f] - p_ref).max())
        err_n = float(np.abs(ours[1][f] - n_ref).max())
        assert err_p <= 1e-5 * diag, f"{what} frame {f}: points off by {err_p} (diag {diag})"
        assert err_n <= 1e-5, f"{what} frame {f}: normals off by {err_n}"


def test_matches_bake_skinning_on_synthetic_rig():
    stage = build_skinned_stage(num_frames=4)
    times = [1.0, 2.0, 3.0, 4.0]
    rig, pose = nr.read_reference_rig(stage, times)
    (ours,) = nr.evaluate(rig, pose)
    oracle = baked_by_usdskel(stage, times, "/Char/Geo/Mesh")
    _assert_matches(ours, oracle, "synthetic")
    # and it really moved: not the rest pose
    assert np.abs(ours[0][-1] - rig.meshes[0].rest_points).max() > 0.1


def test_batched_equals_one_frame_at_a_time():
    stage = build_skinned_stage(num_frames=4)
    reader = nr.UsdReader(stage)
    (batched,) = nr.evaluate(reader.rig, reader.sample([1, 2, 3, 4]), chunk_frames=3)
    for f, t in enumerate([1, 2, 3, 4]):
        (single,) = nr.evaluate(reader.rig, reader.sample([t]))
        np.testing.assert_allclose(single[0][0], batched[0][f], atol=1e-6)
        np.testing.assert_allclose(single[1][0], batched[1][f], atol=1e-6)


def test_rest_pose_and_zero_weights_give_rest_points():
    stage = build_skinned_stage(num_frames=2)
    reader = nr.UsdReader(stage)
    rig = reader.rig
    f = 2
    rest_local = np.broadcast_to(np.asarray(UsdSkel.Skeleton(stage.GetPrimAtPath("/Char/Skel"))
                                            .GetRestTransformsAttr().Get()), (f, 3, 4, 4))
    pose = nr.ReferencePose(times=np.zeros(f), joint_local=np.array(rest_local),
                            blend_shape_weights=np.zeros((f, 2), np.float32),
                            skel_to_mesh=reader.sample([1, 1]).skel_to_mesh)
    (out,) = nr.evaluate(rig, pose)
    # Bind pose = rest pose here, so skinning is the identity in bind space:
    # p_mesh = p · G · skel_to_mesh.
    mesh = rig.meshes[0]
    g = mesh.geom_bind
    expect = (mesh.rest_points @ g[:3, :3] + g[3, :3]) @ pose.skel_to_mesh[0, 0, :3, :3] \
        + pose.skel_to_mesh[0, 0, 3, :3]
    np.testing.assert_allclose(out[0][0], expect, atol=1e-5)
    np.testing.assert_allclose(np.linalg.norm(out[1], axis=-1), 1.0, atol=1e-5)


def test_sub_shape_coefficients_known_values():
    # no in-betweens: [null, primary] = [1 - w, w], extrapolating linearly
    c = nr.sub_shape_coefficients(np.array([0.0, 1.0]), np.array([0.0, 0.25, 1.0, 1.5, -0.5]))
    np.testing.assert_allclose(c, [[1, 0], [.75, .25], [0, 1], [-.5, 1.5], [1.5, -.5]])
    # in-between at 0.5: bracketing pair, outermost pair beyond the ends
    c = nr.sub_shape_coefficients(np.array([0.0, 0.5, 1.0]), np.array([0.25, 0.75, 1.5, -0.5]))
    np.testing.assert_allclose(c, [[.5, .5, 0], [0, .5, .5], [0, -1, 2], [2, -1, 0]])


def test_forward_kinematics_row_vector_chain():
    rng = np.random.default_rng(3)
    local = np.tile(np.eye(4), (2, 3, 1, 1))
    local[..., 3, :3] = rng.normal(size=(2, 3, 3))  # translations only: they add up
    out = nr.forward_kinematics(np.array([-1, 0, 1]), local)
    np.testing.assert_allclose(out[:, 2, 3, :3], local[:, :, 3, :3].sum(axis=1))
    with pytest.raises(RigError, match="parents must precede"):
        nr.forward_kinematics(np.array([-1, 2, 0]), local)


def test_bad_blend_shape_names_file_prim_and_value(tmp_path):
    path = tmp_path / "bad.usda"
    stage = build_skinned_stage(num_frames=2, path=str(path))
    UsdSkel.BlendShape(stage.GetPrimAtPath("/Char/Geo/Mesh/blink")).GetPointIndicesAttr().Set(
        Vt.IntArray([0, 1, 2, 3, 4, 5, 6, 7, 8, 99]))
    stage.Save()
    with pytest.raises(RigError) as err:
        nr.UsdReader(str(path))
    text = str(err.value)
    assert "bad.usda" in text and "/Char/Geo/Mesh/blink" in text and "99" in text


def test_matches_bake_skinning_on_ict_face(ict_asset):
    stage = ict_animated_stage(ict_asset, num_frames=3)
    times = [1.0, 2.0, 3.0]
    rig, pose = nr.read_reference_rig(stage, times)
    (ours,) = nr.evaluate(rig, pose)
    oracle = baked_by_usdskel(stage, times, "/ICTFace/Head")
    _assert_matches(ours, oracle, "ICT")
    assert len(rig.meshes[0].shapes) == 57 + 10  # the expressions and the identity basis's first 10
    assert np.abs(ours[0][-1] - rig.meshes[0].rest_points).max() > 0.5  # cm: it moved


def ict_animated_stage(asset: Path, num_frames: int = 3):
    """The ICT face referenced in memory with a short authored animation.

    Frames 1..num_frames: head turning (yaw up to 30°) and nodding, jaw
    opening, three blend-shape weights (first, middle, last of the mesh's
    ``skel:blendShapes``) ramping 0 → 1.
    """
    stage = Usd.Stage.CreateInMemory("ict_anim.usda")
    stage.SetStartTimeCode(1)
    stage.SetEndTimeCode(num_frames)
    stage.SetFramesPerSecond(24)
    stage.SetTimeCodesPerSecond(24)
    prim = stage.DefinePrim("/ICTFace")
    prim.GetReferences().AddReference(str(asset), "/ICTFace")
    skel = UsdSkel.Skeleton(stage.GetPrimAtPath("/ICTFace/Skeleton"))
    joints = list(skel.GetJointsAttr().Get())
    rest = list(skel.GetRestTransformsAttr().Get())
    names = list(UsdSkel.BindingAPI(stage.GetPrimAtPath("/ICTFace/Head")).GetBlendShapesAttr().Get())
    shapes = [names[0], names[len(names) // 2], names[-1]]
    anim = UsdSkel.Animation.Define(stage, "/ICTFace/TestAnim")
    anim.CreateJointsAttr(joints)
    anim.CreateBlendShapesAttr(shapes)
    decomposed = [UsdSkel.DecomposeTransform(m) for m in rest]
    anim.CreateTranslationsAttr(Vt.Vec3fArray([Gf.Vec3f(t) for t, _, _ in decomposed]))
    anim.CreateScalesAttr(Vt.Vec3hArray([Gf.Vec3h(s) for _, _, s in decomposed]))
    for f in range(1, num_frames + 1):
        u = (f - 1) / max(1, num_frames - 1)
        quats = []
        for name, (_, q, _) in zip(joints, decomposed):
            q = Gf.Quatd(q)
            leaf = name.split("/")[-1]
            if leaf == "head":
                q = (Gf.Rotation(Gf.Vec3d(0, 1, 0), 30 * u) * Gf.Rotation(Gf.Vec3d(1, 0, 0), 10 * u)
                     ).GetQuat() * q
            elif leaf == "jaw":
                q = Gf.Rotation(Gf.Vec3d(1, 0, 0), 12 * u).GetQuat() * q
            quats.append(Gf.Quatf(q))
        anim.CreateRotationsAttr().Set(Vt.QuatfArray(quats), f)
        anim.CreateBlendShapeWeightsAttr().Set(Vt.FloatArray([u, 0.5 * u, 1 - u]), f)
    UsdSkel.BindingAPI.Apply(skel.GetPrim()).CreateAnimationSourceRel().SetTargets(
        [Sdf.Path("/ICTFace/TestAnim")])
    return stage


def _dual_quaternion(stage, *, scales: bool):
    """primvars:skel:skinningMethod = dualQuaternion on every mesh; scales: animate
    non-uniform joint scales too (UsdSkel's scaled DQS branch)."""
    for prim in stage.Traverse():
        if prim.IsA(UsdGeom.Mesh):
            UsdSkel.BindingAPI(prim).CreateSkinningMethodAttr().Set(UsdSkel.Tokens.dualQuaternion)
        if scales and prim.IsA(UsdSkel.Animation):
            attr = UsdSkel.Animation(prim).GetScalesAttr()
            for f in range(1, 5):
                attr.Set(Vt.Vec3hArray([Gf.Vec3h(1, 1 + 0.2 * f, 1), Gf.Vec3h(1.1, 1, 0.8),
                                        Gf.Vec3h(1, 1, 1 + 0.1 * f)]), f)
    return stage


@pytest.mark.parametrize("scales", [False, True], ids=["rigid", "scaled"])
def test_dual_quaternion_matches_bake_skinning(scales):
    stage = _dual_quaternion(build_skinned_stage(num_frames=4), scales=scales)
    times = [1.0, 2.0, 3.0, 4.0]
    rig, pose = nr.read_reference_rig(stage, times)
    assert rig.meshes[0].skinning_method == "dualQuaternion"
    (ours,) = nr.evaluate(rig, pose)
    _assert_matches(ours, baked_by_usdskel(stage, times, "/Char/Geo/Mesh"), "dual quaternion")
    (lbs,) = nr.evaluate(nr.read_reference_rig(build_skinned_stage(num_frames=4), times)[0], pose)
    assert np.abs(lbs[0] - ours[0]).max() > 1e-3  # not LBS under another name


def test_dual_quaternion_matches_usdskel_on_ict_face(ict_asset):
    import sys

    sys.path.insert(0, str(Path(__file__).parent))
    from synthetic_rigs import usdskel_reference, with_random_animation

    stage = _dual_quaternion(with_random_animation(ict_asset, times=(0.0, 1.0), seed=11, max_angle=120.0),
                             scales=False)
    times = [0.0, 0.3, 1.0]
    rig, pose = nr.read_reference_rig(stage, times)
    (ours,) = nr.evaluate(rig, pose)
    rp, rn = usdskel_reference(stage, times)[rig.meshes[0].path]
    diag = float(np.linalg.norm(rp.reshape(-1, 3).max(0) - rp.reshape(-1, 3).min(0)))
    assert np.abs(ours[0] - rp).max() <= 1e-5 * diag
    assert np.abs(ours[1] - rn).max() <= 1e-5
