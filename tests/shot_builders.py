"""Small USD shots for renderer and CLI tests, authored with pxr."""

from __future__ import annotations

from pathlib import Path

from pxr import Gf, Sdf, Usd, UsdGeom, UsdLux, UsdRender, UsdShade, UsdSkel, Vt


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
    skel = UsdSkel.Skeleton.Define(stage, "/Char/Skel")
    skel.CreateJointsAttr(Vt.TokenArray(["j"]))
    skel.CreateBindTransformsAttr(Vt.Matrix4dArray([Gf.Matrix4d(1)]))
    skel.CreateRestTransformsAttr(Vt.Matrix4dArray([Gf.Matrix4d(1)]))
    anim = UsdSkel.Animation.Define(stage, "/Char/Anim")
    anim.CreateJointsAttr(Vt.TokenArray(["j"]))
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
