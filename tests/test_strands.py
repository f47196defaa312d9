"""Strands bound to the skin (rig/strands.py through the scene handle): under a blend shape and a
joint rotation each root stays on its triangle of the deformed surface — checked against the
surface pxr.UsdSkel evaluates — each strand keeps its shape in the triangle's tangent frame, and
the per-frame control points compile no kernel after the first frame."""

from __future__ import annotations

import numpy as np
from pxr import Gf, Sdf, Usd, UsdGeom, UsdLux, UsdRender, UsdSkel, Vt

from rig.strands import root_points, tangent_frames
from synthetic_rigs import usdskel_reference

FRAMES = (1, 3)
RNG = np.random.default_rng(3)


def _grid():
    xs, ys = np.linspace(-1.0, 1.0, 4), np.linspace(-1.0, 1.0, 4)
    points = np.array([(x, y, 0.0) for y in ys for x in xs])
    faces = [(r * 4 + c, r * 4 + c + 1, (r + 1) * 4 + c + 1, (r + 1) * 4 + c) for r in range(3) for c in range(3)]
    return points, np.array(faces)


def bent_face_shot(path, strands: int = 24):
    """A SkelRoot /Face: a 3 × 3 quad grid bound to a joint that turns 0 → 50° about Y over frames
    1-3, with a blend shape ``bulge`` (weight 0 → 1) pushing the inner points forward and sideways;
    ``strands`` linear strands (4 points each) bound to random faces, fan triangles and barycentrics,
    each leaning out of its triangle. A camera on +Z, one light."""
    stage = Usd.Stage.CreateNew(str(path))
    stage.SetStartTimeCode(FRAMES[0])
    stage.SetEndTimeCode(FRAMES[1])
    stage.SetFramesPerSecond(24)
    UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.y)
    UsdSkel.Root.Define(stage, "/Face")
    skel = UsdSkel.Skeleton.Define(stage, "/Face/Skel")
    skel.CreateJointsAttr(Vt.TokenArray(["j"]))
    skel.CreateBindTransformsAttr(Vt.Matrix4dArray([Gf.Matrix4d(1)]))
    skel.CreateRestTransformsAttr(Vt.Matrix4dArray([Gf.Matrix4d(1)]))
    anim = UsdSkel.Animation.Define(stage, "/Face/Anim")
    anim.CreateJointsAttr(Vt.TokenArray(["j"]))
    anim.CreateTranslationsAttr(Vt.Vec3fArray([Gf.Vec3f(0, 0, 0)]))
    anim.CreateScalesAttr(Vt.Vec3hArray([Gf.Vec3h(1, 1, 1)]))
    anim.CreateBlendShapesAttr(Vt.TokenArray(["bulge"]))
    rot, weights = anim.CreateRotationsAttr(), anim.CreateBlendShapeWeightsAttr()
    for f in range(FRAMES[0], FRAMES[1] + 1):
        a = np.radians(25.0 * (f - FRAMES[0])) / 2
        rot.Set(Vt.QuatfArray([Gf.Quatf(float(np.cos(a)), 0, float(np.sin(a)), 0)]), f)
        weights.Set(Vt.FloatArray([0.5 * (f - FRAMES[0])]), f)
    UsdSkel.BindingAPI.Apply(skel.GetPrim()).CreateAnimationSourceRel().SetTargets([anim.GetPath()])
    points, faces = _grid()
    mesh = UsdGeom.Mesh.Define(stage, "/Face/Skin")
    mesh.CreatePointsAttr(Vt.Vec3fArray.FromNumpy(points.astype(np.float32)))
    mesh.CreateFaceVertexCountsAttr(Vt.IntArray([4] * len(faces)))
    mesh.CreateFaceVertexIndicesAttr(Vt.IntArray(faces.ravel().tolist()))
    binding = UsdSkel.BindingAPI.Apply(mesh.GetPrim())
    binding.CreateSkeletonRel().SetTargets([skel.GetPath()])
    binding.CreateJointIndicesPrimvar(constant=True, elementSize=1).Set(Vt.IntArray([0]))
    binding.CreateJointWeightsPrimvar(constant=True, elementSize=1).Set(Vt.FloatArray([1.0]))
    binding.CreateGeomBindTransformAttr(Gf.Matrix4d(1))
    bulge = UsdSkel.BlendShape.Define(stage, "/Face/Skin/Bulge")
    bulge.CreateOffsetsAttr(Vt.Vec3fArray([(0.2, 0.1, 0.6), (-0.1, 0.2, 0.4), (0.1, -0.2, 0.5), (0.0, 0.0, 0.7)]))
    bulge.CreatePointIndicesAttr(Vt.IntArray([5, 6, 9, 10]))
    binding.CreateBlendShapesAttr(Vt.TokenArray(["bulge"]))
    binding.CreateBlendShapeTargetsRel().SetTargets([bulge.GetPath()])

    face = RNG.integers(0, len(faces), strands)
    tri = RNG.integers(0, 2, strands)
    bary = RNG.dirichlet((1, 1, 1), strands)[:, 1:]
    corners = np.stack([faces[face, 0], faces[face, tri + 1], faces[face, tri + 2]], axis=1)
    roots = root_points(points, corners, bary)
    lean = RNG.normal(size=(strands, 3)) * 0.05 + [0, 0, 0.1]
    curve = np.stack([roots + k * lean + [0, 0.02 * k * k, 0] for k in range(4)], axis=1).reshape(-1, 3)
    hair = UsdGeom.BasisCurves.Define(stage, "/Face/Hair")
    hair.CreateTypeAttr("linear")
    hair.CreateCurveVertexCountsAttr(Vt.IntArray([4] * strands))
    hair.CreatePointsAttr(Vt.Vec3fArray.FromNumpy(curve.astype(np.float32)))
    hair.CreateWidthsAttr(Vt.FloatArray([0.01]))
    hair.SetWidthsInterpolation("constant")
    hair.GetPrim().CreateRelationship("facerender:bindMesh").SetTargets([mesh.GetPath()])
    api = UsdGeom.PrimvarsAPI(hair)
    api.CreatePrimvar("facerender:rootFace", Sdf.ValueTypeNames.IntArray, "uniform").Set(face.tolist())
    api.CreatePrimvar("facerender:rootTriangle", Sdf.ValueTypeNames.IntArray, "uniform").Set(tri.tolist())
    api.CreatePrimvar("facerender:rootBarycentric", Sdf.ValueTypeNames.Float2Array, "uniform").Set(
        Vt.Vec2fArray.FromNumpy(bary.astype(np.float32)))

    cam = UsdGeom.Camera.Define(stage, "/Cam")
    cam.CreateFocalLengthAttr(50.0)
    cam.CreateHorizontalApertureAttr(36.0)
    UsdGeom.Xformable(cam).AddTranslateOp().Set(Gf.Vec3d(0, 0, 8))
    UsdLux.DistantLight.Define(stage, "/Sun").CreateIntensityAttr(2.0)
    settings = UsdRender.Settings.Define(stage, "/Render/Settings")
    settings.CreateResolutionAttr(Gf.Vec2i(32, 32))
    settings.CreateCameraRel().SetTargets([cam.GetPath()])
    settings.GetPrim().CreateAttribute("facerender:samplesPerPixel", Sdf.ValueTypeNames.Int).Set(2)
    stage.Save()
    return path, corners, bary, curve


def _control_points(renderer, frames):
    """{frame: (P, 3) the hair's Mitsuba control points} after set_frame of each of ``frames``."""
    renderer._ensure_scene()
    geometry = renderer.evaluate(list(frames))
    handle = renderer._handle
    (hair,) = handle.hair
    out = {}
    for i, f in enumerate(frames):
        handle.set_frame(geometry, i, f - FRAMES[0])
        out[f] = np.array(handle.params[f"{hair.key}.control_points"]).reshape(-1, 4)[:, :3]
    return out


def test_roots_stay_on_their_triangles_under_a_blend_shape_and_a_joint_rotation(tmp_path):
    from pipeline.render.frame_loop import RenderOptions, ShotRenderer

    path, corners, bary, rest = bent_face_shot(tmp_path / "face.usda")
    renderer = ShotRenderer(path, RenderOptions(progress=False))
    frames = list(range(FRAMES[0], FRAMES[1] + 1))
    ours = _control_points(renderer, frames)
    stage = Usd.Stage.Open(str(path))
    surface = usdskel_reference(stage, [float(f) for f in frames], space="world")["/Face/Skin"][0]
    rest = rest.reshape(len(corners), 4, 3)
    rest_frames = tangent_frames(*(_grid()[0][corners[:, i]] for i in range(3)))
    rest_local = np.einsum("sij,skj->ski", rest_frames, rest - rest[:, :1])
    moved = 0.0
    for i, f in enumerate(frames):
        strands = ours[f].reshape(len(corners), 4, 3)
        expected_roots = root_points(surface[i], corners, bary)
        np.testing.assert_allclose(strands[:, 0], expected_roots, atol=2e-5)
        # The strand keeps its shape in the deformed triangle's frame (pxr's surface).
        frames_now = tangent_frames(*(surface[i][corners[:, k]] for k in range(3)))
        local = np.einsum("sij,skj->ski", frames_now, strands - strands[:, :1])
        np.testing.assert_allclose(local, rest_local, atol=2e-5)
        moved = max(moved, float(np.abs(strands - rest).max()))
    assert moved > 0.3  # the pose really moved them (50° and the bulge)


def test_strands_compile_no_kernel_after_the_first_frame(tmp_path):
    from pipeline.bench import bench_render

    path, *_ = bent_face_shot(tmp_path / "face.usda")
    r = bench_render.measure(path, "1-3", "preview", width=16, height=16, spp=1)
    assert r["kernels_compiled_after_first"] == 0 and r["kernels_new_after_first"] == 0, r["new_kernels"]


def test_hides_removes_the_subset_the_curves_replace(tmp_path):
    """``facerender:hides`` on the curves takes the named GeomSubset (a lash card) out of the render."""
    from pipeline.render.frame_loop import RenderOptions, ShotRenderer

    path, *_ = bent_face_shot(tmp_path / "face.usda")
    stage = Usd.Stage.Open(str(path))
    subset = UsdGeom.Subset.Define(stage, "/Face/Skin/Cards")
    subset.CreateElementTypeAttr("face")
    subset.CreateIndicesAttr(Vt.IntArray([0, 1, 2]))
    subset.CreateFamilyNameAttr("materialBind")
    stage.GetPrimAtPath("/Face/Hair").CreateRelationship("facerender:hides").SetTargets([subset.GetPath()])
    stage.Save()
    renderer = ShotRenderer(path, RenderOptions(progress=False))
    renderer._ensure_scene()
    names = [p.name for p in renderer._handle.parts]
    assert "Cards" not in names and "_unassigned" in names


def test_curves_skinned_through_usdskel_match_pxr(tmp_path):
    """Curves with their own joint influences (no root binding) are skinned by the rig like a mesh's
    points: their control points every frame against pxr.UsdSkel's skinning of the same prim."""
    from pipeline.render.frame_loop import RenderOptions, ShotRenderer

    path, *_ = bent_face_shot(tmp_path / "face.usda", strands=2)
    stage = Usd.Stage.Open(str(path))
    stage.RemovePrim("/Face/Hair")
    whiskers = UsdGeom.BasisCurves.Define(stage, "/Face/Whiskers")
    whiskers.CreateTypeAttr("linear")
    whiskers.CreateCurveVertexCountsAttr(Vt.IntArray([3, 3]))
    whiskers.CreatePointsAttr(Vt.Vec3fArray([(0.5, 0, 0.1), (0.8, 0.1, 0.3), (1.0, 0.3, 0.4),
                                             (-0.5, 0, 0.1), (-0.8, 0.1, 0.3), (-1.0, 0.3, 0.4)]))
    whiskers.CreateWidthsAttr(Vt.FloatArray([0.02]))
    whiskers.SetWidthsInterpolation("constant")
    binding = UsdSkel.BindingAPI.Apply(whiskers.GetPrim())
    binding.CreateSkeletonRel().SetTargets(["/Face/Skel"])
    binding.CreateJointIndicesPrimvar(constant=True, elementSize=1).Set(Vt.IntArray([0]))
    binding.CreateJointWeightsPrimvar(constant=True, elementSize=1).Set(Vt.FloatArray([1.0]))
    binding.CreateGeomBindTransformAttr(Gf.Matrix4d().SetTranslate(Gf.Vec3d(0.2, -0.1, 0.3)))
    stage.Save()
    renderer = ShotRenderer(path, RenderOptions(progress=False))
    frames = list(range(FRAMES[0], FRAMES[1] + 1))
    ours = _control_points(renderer, frames)
    reference = usdskel_reference(Usd.Stage.Open(str(path)), [float(f) for f in frames], space="world")
    theirs = reference["/Face/Whiskers"][0]
    for i, f in enumerate(frames):
        np.testing.assert_allclose(ours[f], theirs[i], atol=1e-5)
    assert np.abs(theirs[-1] - theirs[0]).max() > 0.3  # the joint turned them
