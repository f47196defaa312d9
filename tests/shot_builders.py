"""Small USD shots for renderer and CLI tests, authored with pxr."""

from __future__ import annotations

from pathlib import Path

from pxr import Gf, Sdf, Usd, UsdGeom, UsdLux, UsdRender, UsdShade, UsdSkel, Vt


def one_joint_skeleton(stage, root: str):
    """``root``/Skel with one joint ``j`` (identity bind and rest) and ``root``/Anim animating
    ``j`` (its attributes left to the caller): (Skeleton, Animation)."""
    skel = UsdSkel.Skeleton.Define(stage, f"{root}/Skel")
    skel.CreateJointsAttr(Vt.TokenArray(["j"]))
    skel.CreateBindTransformsAttr(Vt.Matrix4dArray([Gf.Matrix4d(1)]))
    skel.CreateRestTransformsAttr(Vt.Matrix4dArray([Gf.Matrix4d(1)]))
    anim = UsdSkel.Animation.Define(stage, f"{root}/Anim")
    anim.CreateJointsAttr(Vt.TokenArray(["j"]))
    return skel, anim


def tiny_shot(path: Path, *, quad_x: float = 2.0, rise: float = 2.0, extra_setting: str | None = None,
               frames: tuple[int, int] = (1, 3), second_quad: bool = False,
               time_codes_per_second: float | None = None, moving: bool = False,
               time_range: bool = True) -> Path:
    """A one-joint character: a 2×2 quad at x = quad_x, rigidly bound to a joint
    that rises by `rise` per frame; a camera on +Z looking down -Z; one light.

    second_quad: also /Char/Front, a 2×2 quad at x = quad_x - 1.5, one unit nearer
    the camera (z = 1), hiding the first one's left quarter; each quad then binds
    its own material (/Looks/Back, /Looks/Front).
    frames are shot frames at 24 fps; time_codes_per_second (default: unauthored,
    i.e. 24) puts frame f at time code f · tcps / 24, and the animation is keyed on
    every time code of the range (values a function of the time in seconds, so that
    shots at different tcps show the same motion). moving: the camera dollies and the
    light turns over the shot too. time_range False: no startTimeCode/endTimeCode."""
    fps = 24.0
    tcps = fps if time_codes_per_second is None else float(time_codes_per_second)
    per = tcps / fps
    stage = Usd.Stage.CreateNew(str(path))
    if time_range:
        stage.SetStartTimeCode(frames[0] * per)
        stage.SetEndTimeCode(frames[1] * per)
    stage.SetFramesPerSecond(fps)
    if time_codes_per_second is not None:
        stage.SetTimeCodesPerSecond(tcps)
    codes = range(int(round(frames[0] * per)), int(round(frames[1] * per)) + 1)
    UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.y)
    UsdSkel.Root.Define(stage, "/Char")
    skel, anim = one_joint_skeleton(stage, "/Char")
    anim.CreateRotationsAttr(Vt.QuatfArray([Gf.Quatf(1, 0, 0, 0)]))
    anim.CreateScalesAttr(Vt.Vec3hArray([Gf.Vec3h(1, 1, 1)]))
    tr = anim.CreateTranslationsAttr()
    for t in codes:  # rise per frame: at time code t it is frame t / per
        tr.Set(Vt.Vec3fArray([Gf.Vec3f(0, rise * (t / per - frames[0]), 0)]), t)
    UsdSkel.BindingAPI.Apply(skel.GetPrim()).CreateAnimationSourceRel().SetTargets([anim.GetPath()])
    quads = [("/Char/Quad", quad_x, 0.0)] + ([("/Char/Front", quad_x - 1.5, 1.0)] if second_quad else [])
    for prim_path, x, z in quads:
        mesh = UsdGeom.Mesh.Define(stage, prim_path)
        mesh.CreatePointsAttr(Vt.Vec3fArray([(x - 1, -1, z), (x + 1, -1, z), (x + 1, 1, z), (x - 1, 1, z)]))
        mesh.CreateFaceVertexCountsAttr(Vt.IntArray([4]))
        mesh.CreateFaceVertexIndicesAttr(Vt.IntArray([0, 1, 2, 3]))
        mesh.CreateNormalsAttr(Vt.Vec3fArray([(0, 0, 1)] * 4))
        mesh.SetNormalsInterpolation(UsdGeom.Tokens.vertex)
        binding = UsdSkel.BindingAPI.Apply(mesh.GetPrim())
        binding.CreateSkeletonRel().SetTargets([skel.GetPath()])
        binding.CreateJointIndicesPrimvar(constant=True, elementSize=1).Set(Vt.IntArray([0]))
        binding.CreateJointWeightsPrimvar(constant=True, elementSize=1).Set(Vt.FloatArray([1.0]))
        binding.CreateGeomBindTransformAttr(Gf.Matrix4d(1))
        if second_quad:
            material = UsdShade.Material.Define(stage, "/Looks/" + ("Front" if z else "Back"))
            UsdShade.MaterialBindingAPI.Apply(mesh.GetPrim()).Bind(material)
    cam = UsdGeom.Camera.Define(stage, "/Cam")
    cam.CreateFocalLengthAttr(50.0)
    cam.CreateHorizontalApertureAttr(36.0)
    cam.CreateClippingRangeAttr(Gf.Vec2f(0.1, 100.0))
    cam_op = UsdGeom.Xformable(cam).AddTranslateOp()
    cam_op.Set(Gf.Vec3d(0, 0, 12))
    light = UsdLux.DistantLight.Define(stage, "/Sun")
    if moving:
        turn = UsdGeom.Xformable(light).AddRotateXOp()
        for t in codes:
            cam_op.Set(Gf.Vec3d(0.3 * (t / per - frames[0]), 0, 12 + 0.5 * (t / per - frames[0])), t)
            turn.Set(-20.0 * (t / per - frames[0]), t)
    light.CreateIntensityAttr(2.0)
    light.CreateEnableColorTemperatureAttr(True)
    light.CreateColorTemperatureAttr(6500.0)
    settings = UsdRender.Settings.Define(stage, "/Render/Settings")
    settings.CreateResolutionAttr(Gf.Vec2i(32, 24))
    settings.CreateCameraRel().SetTargets([cam.GetPath()])
    settings.GetPrim().CreateAttribute("facerender:samplesPerPixel", Sdf.ValueTypeNames.Int).Set(4)
    if extra_setting:
        settings.GetPrim().CreateAttribute(extra_setting, Sdf.ValueTypeNames.Int).Set(1)
    stage.Save()
    return path


def product_shot(path: Path, name: str, sources: tuple[str, ...]) -> Path:
    """tiny_shot with a UsdRender.Product ``name`` whose render vars are ``sources``."""
    tiny_shot(path)
    stage = Usd.Stage.Open(str(path))
    product = UsdRender.Product.Define(stage, "/Render/Beauty")
    product.CreateProductNameAttr(name)
    targets = []
    for source in sources:
        var = UsdRender.Var.Define(stage, f"/Render/Vars/{source}")
        var.CreateSourceNameAttr(source)
        targets.append(var.GetPath())
    product.CreateOrderedVarsRel().SetTargets(targets)
    UsdRender.Settings(stage.GetPrimAtPath("/Render/Settings")).CreateProductsRel().SetTargets([product.GetPath()])
    stage.Save()
    return path


def write_png(path: Path, rgba8) -> Path:
    """An 8-bit image file (a texture for a shot's material), written with OpenImageIO."""
    import numpy as np
    import OpenImageIO as oiio

    img = np.ascontiguousarray(rgba8, np.uint8)
    out = oiio.ImageOutput.create(str(path))
    assert out.open(str(path), oiio.ImageSpec(img.shape[1], img.shape[0], img.shape[2], "uint8"))
    assert out.write_image(img) and out.close()
    return path


def add_quad(stage, path: str, center=(0.0, 0.0, 0.0), half: float = 1.0, color=None, *,
             double_sided: bool = False) -> UsdGeom.Mesh:
    """A square Mesh in the XY plane facing +Z (towards tiny_shot's camera), 2·half across,
    with vertex normals; with ``color``, a UsdPreviewSurface of that diffuseColor bound
    (``<path>_Look``)."""
    x, y, z = center
    mesh = UsdGeom.Mesh.Define(stage, path)
    mesh.CreatePointsAttr(Vt.Vec3fArray([(x - half, y - half, z), (x + half, y - half, z),
                                         (x + half, y + half, z), (x - half, y + half, z)]))
    mesh.CreateFaceVertexCountsAttr(Vt.IntArray([4]))
    mesh.CreateFaceVertexIndicesAttr(Vt.IntArray([0, 1, 2, 3]))
    mesh.CreateNormalsAttr(Vt.Vec3fArray([(0, 0, 1)] * 4))
    mesh.SetNormalsInterpolation(UsdGeom.Tokens.vertex)
    if double_sided:
        mesh.CreateDoubleSidedAttr(True)
    if color is not None:
        bind_colour(stage, mesh.GetPrim(), f"{path}_Look", color)
    return mesh


def bind_colour(stage, prim, material_path: str, color) -> UsdShade.Material:
    """A UsdPreviewSurface material of diffuseColor ``color`` at ``material_path``, bound to ``prim``."""
    material = UsdShade.Material.Define(stage, material_path)
    shader = UsdShade.Shader.Define(stage, f"{material_path}/Surface")
    shader.CreateIdAttr("UsdPreviewSurface")
    shader.CreateInput("diffuseColor", Sdf.ValueTypeNames.Color3f).Set(Gf.Vec3f(*color))
    shader.CreateInput("roughness", Sdf.ValueTypeNames.Float).Set(1.0)
    material.CreateSurfaceOutput().ConnectToSource(shader.ConnectableAPI(), "surface")
    UsdShade.MaterialBindingAPI.Apply(prim).Bind(material)
    return material


def add_point_instancer(stage, path: str, positions, *, proto_indices=None, orientations=None, scales=None,
                        invisible_ids=None, half: float = 0.3) -> UsdGeom.PointInstancer:
    """A PointInstancer with one prototype, ``<path>/Protos/Tile`` (an Xform nudged by +0.1 in
    y, its prototype-root transform) holding ``Geo``, a quad of ``half`` facing +Z, blue.
    positions: (I, 3); orientations: (I,) Gf.Quath; scales: (I, 3)."""
    inst = UsdGeom.PointInstancer.Define(stage, path)
    tile = UsdGeom.Xform.Define(stage, f"{path}/Protos/Tile")
    tile.AddTranslateOp().Set(Gf.Vec3d(0, 0.1, 0))
    add_quad(stage, f"{path}/Protos/Tile/Geo", half=half, color=(0.1, 0.2, 0.8))
    inst.CreatePrototypesRel().SetTargets([tile.GetPath()])
    inst.CreatePositionsAttr(Vt.Vec3fArray([Gf.Vec3f(*p) for p in positions]))
    inst.CreateProtoIndicesAttr(Vt.IntArray(list(proto_indices) if proto_indices is not None
                                            else [0] * len(positions)))
    if orientations is not None:
        inst.CreateOrientationsAttr(Vt.QuathArray(list(orientations)))
    if scales is not None:
        inst.CreateScalesAttr(Vt.Vec3fArray([Gf.Vec3f(*s) for s in scales]))
    if invisible_ids is not None:
        inst.CreateInvisibleIdsAttr(Vt.Int64Array(list(invisible_ids)))
    return inst


def instanceable_asset(path: Path, color=(0.8, 0.1, 0.1), half: float = 0.4) -> Path:
    """An asset file whose default prim /Rock holds a quad (``Geo``) and its own red material
    (``Looks/Red``): what a shot references with ``instanceable = true``."""
    stage = Usd.Stage.CreateNew(str(path))
    rock = UsdGeom.Xform.Define(stage, "/Rock")
    stage.SetDefaultPrim(rock.GetPrim())
    mesh = add_quad(stage, "/Rock/Geo", half=half)
    bind_colour(stage, mesh.GetPrim(), "/Rock/Looks/Red", color)
    stage.Save()
    return path


def smile_character(path: Path) -> Path:
    """A character asset (default prim /Face, a SkelRoot): a 2 × 1.5 grid ``Geo`` of 4 × 3
    quads at z = 0 facing +Z, rigidly bound to its one joint, with a blend shape ``smile``
    that lifts the two top corners by 0.8, and a SkelAnimation ``Anim`` holding it at 0."""
    import numpy as np

    stage = Usd.Stage.CreateNew(str(path))
    UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.y)
    root = UsdSkel.Root.Define(stage, "/Face")
    stage.SetDefaultPrim(root.GetPrim())
    skel, anim = one_joint_skeleton(stage, "/Face")
    anim.CreateTranslationsAttr(Vt.Vec3fArray([Gf.Vec3f(0, 0, 0)]))
    anim.CreateRotationsAttr(Vt.QuatfArray([Gf.Quatf(1, 0, 0, 0)]))
    anim.CreateScalesAttr(Vt.Vec3hArray([Gf.Vec3h(1, 1, 1)]))
    anim.CreateBlendShapesAttr(Vt.TokenArray(["smile"]))
    anim.CreateBlendShapeWeightsAttr(Vt.FloatArray([0.0]))
    UsdSkel.BindingAPI.Apply(skel.GetPrim()).CreateAnimationSourceRel().SetTargets([anim.GetPath()])
    xs, ys = np.linspace(-1.0, 1.0, 5), np.linspace(-0.75, 0.75, 4)
    points = [(x, y, 0.0) for y in ys for x in xs]
    faces = [(r * 5 + c, r * 5 + c + 1, (r + 1) * 5 + c + 1, (r + 1) * 5 + c) for r in range(3) for c in range(4)]
    mesh = UsdGeom.Mesh.Define(stage, "/Face/Geo")
    mesh.CreatePointsAttr(Vt.Vec3fArray(points))
    mesh.CreateFaceVertexCountsAttr(Vt.IntArray([4] * len(faces)))
    mesh.CreateFaceVertexIndicesAttr(Vt.IntArray([i for f in faces for i in f]))
    binding = UsdSkel.BindingAPI.Apply(mesh.GetPrim())
    binding.CreateSkeletonRel().SetTargets([skel.GetPath()])
    binding.CreateJointIndicesPrimvar(constant=True, elementSize=1).Set(Vt.IntArray([0]))
    binding.CreateJointWeightsPrimvar(constant=True, elementSize=1).Set(Vt.FloatArray([1.0]))
    binding.CreateGeomBindTransformAttr(Gf.Matrix4d(1))
    smile = UsdSkel.BlendShape.Define(stage, "/Face/Geo/Smile")
    smile.CreateOffsetsAttr(Vt.Vec3fArray([(0, 0.8, 0), (0, 0.8, 0)]))
    smile.CreatePointIndicesAttr(Vt.IntArray([15, 19]))  # the top row's two ends
    binding.CreateBlendShapesAttr(Vt.TokenArray(["smile"]))
    binding.CreateBlendShapeTargetsRel().SetTargets([smile.GetPath()])
    stage.Save()
    return path


def two_character_shot(path: Path, frames: tuple[int, int] = (1, 3)) -> Path:
    """Two references to :func:`smile_character` side by side, /Shot/Left at x = -1.6 and
    /Shot/Right at x = +1.6, each with its own keys: Left holds smile 0, Right's
    ``over Anim`` keys smile from 0 (first frame) to 1 (last frame). A camera on +Z, one
    light, 64 × 48 at 4 spp."""
    asset = smile_character(path.parent / "smile_face.usda")
    stage = Usd.Stage.CreateNew(str(path))
    UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.y)
    stage.SetStartTimeCode(frames[0])
    stage.SetEndTimeCode(frames[1])
    stage.SetFramesPerSecond(24.0)
    for name, x in (("Left", -1.6), ("Right", 1.6)):
        char = stage.DefinePrim(f"/Shot/{name}")  # typeless: the reference makes it a SkelRoot
        char.GetReferences().AddReference(str(asset))
        UsdGeom.Xformable(char).AddTranslateOp().Set(Gf.Vec3d(x, 0, 0))
    weights = stage.OverridePrim("/Shot/Right/Anim").CreateAttribute("blendShapeWeights",
                                                                     Sdf.ValueTypeNames.FloatArray)
    weights.Set(Vt.FloatArray([0.0]), frames[0])
    weights.Set(Vt.FloatArray([1.0]), frames[1])
    cam = UsdGeom.Camera.Define(stage, "/Cam")
    cam.CreateFocalLengthAttr(50.0)
    cam.CreateHorizontalApertureAttr(36.0)
    cam.CreateClippingRangeAttr(Gf.Vec2f(0.1, 100.0))
    UsdGeom.Xformable(cam).AddTranslateOp().Set(Gf.Vec3d(0, 0, 10))
    UsdLux.DistantLight.Define(stage, "/Sun").CreateIntensityAttr(2.0)
    settings = UsdRender.Settings.Define(stage, "/Render/Settings")
    settings.CreateResolutionAttr(Gf.Vec2i(64, 48))
    settings.CreateCameraRel().SetTargets([cam.GetPath()])
    settings.GetPrim().CreateAttribute("facerender:samplesPerPixel", Sdf.ValueTypeNames.Int).Set(4)
    stage.Save()
    return path


def render_through_handle(path, frames, options, render):
    """(scene handle, [render(handle) per frame]): ``path`` loaded once by a ShotRenderer with
    ``options``, its rig evaluated for ``frames``, each frame set on the handle and drawn by
    ``render`` (e.g. ``lambda h: h.render_beauty(seed, spp)``), as the frame loop does."""
    from pipeline.render.frame_loop import ShotRenderer

    renderer = ShotRenderer(path, options)
    renderer._ensure_scene(frames)
    handle = renderer._handle
    geometry = renderer.evaluate(list(frames))
    out = []
    for i, frame in enumerate(frames):
        handle.set_frame(geometry, i, frame - renderer.shot.frame_start)
        out.append(render(handle))
    return handle, out
