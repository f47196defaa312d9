"""Author ``scenes/default.usda``: the ICT character performing a short
sequence of expressions with head and eye motion, a camera, a portrait
light rig (key, fill and rim softboxes, an HDRI dome), and render settings.

The keys below are the performance; the joint rest transforms come from the
asset, so the shot stays valid if the importer places joints differently.
Run from the repository root after re-importing the character:

    .venv/bin/python scenes/make_default_shot.py
"""

from __future__ import annotations

import math
from pathlib import Path

from pxr import Gf, Sdf, Usd, UsdGeom, UsdLux, UsdRender, UsdSkel, Vt

HERE = Path(__file__).resolve().parent
# The most realistic character the project has: the ICT rig fitted to the Lee Perry-Smith scan
# (facerender fit-scan), with its groom (rig/ict/groom.py); ./assets/ict_face/ is the unfitted ICT head.
ASSET = "./assets/lee_perry_smith/lee_perry_smith_groomed.usda"
FIRST, LAST = 1, 48

# Blend-shape keys: name -> [(frame, weight)], linearly interpolated by USD.
SHAPE_KEYS = {
    # joy: lip corners up, cheeks raised, eyes narrowed (AU6 + AU12)
    "mouthSmile_L": [(1, 0), (8, 0), (16, 0.9), (24, 0.9), (30, 0)],
    "mouthSmile_R": [(1, 0), (8, 0), (16, 0.85), (24, 0.85), (30, 0)],
    "cheekSquint_L": [(1, 0), (8, 0), (16, 0.6), (24, 0.6), (30, 0)],
    "cheekSquint_R": [(1, 0), (8, 0), (16, 0.6), (24, 0.6), (30, 0)],
    "eyeSquint_L": [(1, 0), (8, 0), (16, 0.4), (24, 0.4), (30, 0)],
    "eyeSquint_R": [(1, 0), (8, 0), (16, 0.4), (24, 0.4), (30, 0)],
    # a blink in the middle of the smile
    "eyeBlink_L": [(1, 0), (19, 0), (21, 1), (23, 0)],
    "eyeBlink_R": [(1, 0), (19, 0), (21, 1), (23, 0)],
    # surprise: brows up, eyes wide, jaw dropped (AU1 + AU2 + AU5 + AU26)
    "browInnerUp_L": [(1, 0), (28, 0), (36, 1), (42, 1), (48, 0.2)],
    "browInnerUp_R": [(1, 0), (28, 0), (36, 1), (42, 1), (48, 0.2)],
    "browOuterUp_L": [(1, 0), (28, 0), (36, 0.8), (42, 0.8), (48, 0.1)],
    "browOuterUp_R": [(1, 0), (28, 0), (36, 0.8), (42, 0.8), (48, 0.1)],
    "eyeWide_L": [(1, 0), (28, 0), (34, 0.8), (42, 0.8), (48, 0)],
    "eyeWide_R": [(1, 0), (28, 0), (34, 0.8), (42, 0.8), (48, 0)],
    "jawOpen": [(1, 0), (28, 0), (35, 0.45), (42, 0.45), (48, 0.05)],
    "mouthFunnel": [(1, 0), (30, 0), (36, 0.3), (42, 0.3), (48, 0)],
}

# Joint keys: joint name -> [(frame, (x, y, z) degrees)] applied on top of the
# rest rotation, XYZ order: x = nod (positive tips the chin down), y = turn.
JOINT_KEYS = {
    "root/neck": [(1, (0, 0, 0)), (16, (0, 6, 0)), (30, (0, 2, 0)), (40, (-4, -4, 0)), (48, (0, 0, 0))],
    "root/neck/head": [(1, (0, 0, 0)), (16, (4, 10, -3)), (30, (0, 4, 0)), (40, (-8, -8, 2)), (48, (0, 0, 0))],
    "root/neck/head/eye_L": [(1, (0, 0, 0)), (10, (0, 8, 0)), (26, (0, 8, 0)), (32, (-6, 0, 0)), (44, (-6, -12, 0)), (48, (0, 0, 0))],
    "root/neck/head/eye_R": [(1, (0, 0, 0)), (10, (0, 8, 0)), (26, (0, 8, 0)), (32, (-6, 0, 0)), (44, (-6, -12, 0)), (48, (0, 0, 0))],
}


def _interp(keys, frame):
    """Piecewise-linear value of keys at frame (scalars or tuples)."""
    if frame <= keys[0][0]:
        return keys[0][1]
    for (f0, v0), (f1, v1) in zip(keys, keys[1:]):
        if f0 <= frame <= f1:
            a = (frame - f0) / (f1 - f0)
            if isinstance(v0, tuple):
                return tuple(x0 + a * (x1 - x0) for x0, x1 in zip(v0, v1))
            return v0 + a * (v1 - v0)
    return keys[-1][1]


def _euler_quat(deg) -> Gf.Quatf:
    rot = (Gf.Rotation(Gf.Vec3d(1, 0, 0), deg[0]) * Gf.Rotation(Gf.Vec3d(0, 1, 0), deg[1])
           * Gf.Rotation(Gf.Vec3d(0, 0, 1), deg[2]))
    return Gf.Quatf(rot.GetQuat())


def author(out_path: Path = HERE / "default.usda") -> Path:
    joints, rest = _character_skeleton()
    stage = Usd.Stage.CreateNew(str(out_path))
    stage.SetStartTimeCode(FIRST)
    stage.SetEndTimeCode(LAST)
    stage.SetFramesPerSecond(24)
    stage.SetTimeCodesPerSecond(24)
    UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.y)
    UsdGeom.SetStageMetersPerUnit(stage, 0.01)
    shot = UsdGeom.Xform.Define(stage, "/Shot")
    stage.SetDefaultPrim(shot.GetPrim())

    _author_performance(stage, joints, rest)
    cam = _author_camera(stage)
    _author_lights(stage)
    _author_settings(stage, cam)
    stage.GetRootLayer().documentation = (
        "facerender default shot: the ICT rig fitted to the Lee Perry-Smith scan (ICT-FaceKit, MIT, USC ICT; "
        "scan CC BY 3.0, Lee Perry-Smith, triplegangers.com), smile, blink, surprise, "
        "with head and eye motion. Authored by scenes/make_default_shot.py")
    stage.Save()
    return out_path


def _character_skeleton():
    """(joint names, rest transforms) of the character; its blend shapes must include SHAPE_KEYS."""
    asset_stage = Usd.Stage.Open(str(HERE / ASSET))
    skel = UsdSkel.Skeleton(asset_stage.GetPrimAtPath("/ICTFace/Skeleton"))
    joints = list(skel.GetJointsAttr().Get())
    rest = skel.GetRestTransformsAttr().Get()
    shapes = set(UsdSkel.BindingAPI(asset_stage.GetPrimAtPath("/ICTFace/Head")).GetBlendShapesAttr().Get())
    missing = sorted(set(SHAPE_KEYS) - shapes)
    if missing:
        raise SystemExit(f"{HERE / ASSET}: the character has no blend shapes {missing}")
    return joints, rest


def _author_performance(stage, joints, rest) -> None:
    """The character referenced under /Shot/Character and its SkelAnimation: JOINT_KEYS
    (rotations over the rest pose) and SHAPE_KEYS, sampled on every frame."""
    char = stage.DefinePrim("/Shot/Character")
    char.GetReferences().AddReference(ASSET, "/ICTFace")
    anim = UsdSkel.Animation.Define(stage, "/Shot/Character/Performance")
    UsdSkel.BindingAPI.Apply(char).CreateAnimationSourceRel().SetTargets([anim.GetPath()])
    anim.CreateJointsAttr(Vt.TokenArray(joints))
    anim.CreateBlendShapesAttr(Vt.TokenArray(sorted(SHAPE_KEYS)))
    rest_t = [Gf.Vec3f(Gf.Transform(m).GetTranslation()) for m in rest]
    rest_q = [Gf.Quatf(Gf.Transform(m).GetRotation().GetQuat()) for m in rest]
    anim.CreateTranslationsAttr(Vt.Vec3fArray(rest_t))
    anim.CreateScalesAttr(Vt.Vec3hArray([Gf.Vec3h(1, 1, 1)] * len(joints)))
    rot_attr = anim.CreateRotationsAttr()
    w_attr = anim.CreateBlendShapeWeightsAttr()
    for frame in range(FIRST, LAST + 1):
        quats = []
        for j, name in enumerate(joints):
            keys = JOINT_KEYS.get(name)
            delta = _euler_quat(_interp(keys, frame)) if keys else Gf.Quatf(1, 0, 0, 0)
            quats.append(rest_q[j] * delta)
        rot_attr.Set(Vt.QuatfArray(quats), frame)
        w_attr.Set(Vt.FloatArray([float(_interp(SHAPE_KEYS[s], frame)) for s in sorted(SHAPE_KEYS)]), frame)


def _author_camera(stage):
    """An 85 mm portrait lens at eye height, 75 cm from the face."""
    cam = UsdGeom.Camera.Define(stage, "/Shot/Camera")
    cam.CreateFocalLengthAttr(85.0)
    cam.CreateHorizontalApertureAttr(36.0)
    cam.CreateVerticalApertureAttr(36.0)
    cam.CreateClippingRangeAttr(Gf.Vec2f(1.0, 1000.0))
    cam_xf = UsdGeom.Xformable(cam)
    cam_xf.AddTranslateOp().Set(Gf.Vec3d(0.0, 1.5, 80.0))
    cam_xf.AddRotateXOp().Set(-1.0)
    return cam


# The face the lights aim at (cm): between the eyes, a little in front of the head's centre.
FACE = (0.0, 0.0, 5.0)
# HDRI behind the portrait rig: committed under scenes/assets/hdri/ (CC0, SOURCE.md there).
DOME_TEXTURE = "./assets/hdri/courtyard.exr"
# courtyard's bright sky sits behind the face (longitude -157°); turning the dome +110° about
# +Y brings it round to the key's side (longitude -47°), so the ambient agrees with the key.
DOME_ROTATE_Y = 110.0


def _toward(azimuth, elevation, distance, target=FACE):
    """The point ``distance`` cm from ``target`` at ``azimuth`` degrees from the camera
    axis (+Z; positive to camera-left, -X) and ``elevation`` degrees up."""
    a, e = math.radians(azimuth), math.radians(elevation)
    return (target[0] - distance * math.sin(a) * math.cos(e), target[1] + distance * math.sin(e),
            target[2] + distance * math.cos(a) * math.cos(e))


def _aim(light, pos, target=FACE):
    m = Gf.Matrix4d().SetLookAt(Gf.Vec3d(*pos), Gf.Vec3d(*target), Gf.Vec3d(0, 1, 0)).GetInverse()
    UsdGeom.Xformable(light).AddTransformOp().Set(m)


def _softbox(stage, path, width, height, intensity, kelvin, pos):
    """A RectLight softbox, width × height cm, facing the face from ``pos``."""
    box = UsdLux.RectLight.Define(stage, path)
    box.CreateWidthAttr(width)
    box.CreateHeightAttr(height)
    box.CreateIntensityAttr(intensity)
    box.CreateEnableColorTemperatureAttr(True)
    box.CreateColorTemperatureAttr(kelvin)
    _aim(box, pos)
    return box


def _author_lights(stage) -> None:
    """A portrait rig: key, fill and rim softboxes and a dim HDRI dome.

    Irradiance on the face, E ≈ L · A / d² (L the softbox radiance, A its area, d its
    distance): key 1.4 · 80·80 / 110² ≈ 0.74, 45° camera-left and 40° up (Rembrandt-ish
    loop lighting); fill 0.3 · 100·100 / 130² ≈ 0.18, camera-right, low, broad — about
    2 stops under the key; rim, a 60 × 60 cm box behind camera-right, grazing the cheek,
    jaw and hair line. Strobe daylight (5600 K) for key and rim, a touch cooler fill.
    The dome: courtyard at 0.08 of its level (mean radiance ≈ 0.045: a little warm ambient
    in the shadows, no more), turned by an ordinary xform on the prim."""
    _softbox(stage, "/Shot/Lights/Key", 80.0, 80.0, 1.4, 5600.0, _toward(45.0, 40.0, 110.0))
    _softbox(stage, "/Shot/Lights/Fill", 100.0, 100.0, 0.3, 6500.0, _toward(-40.0, 5.0, 130.0))
    # A square rim of a 30 × 120 cm strip's area: with a non-square RectLight, frames rendered
    # in Dask workers differed from in-process ones in the last bits (tests/test_farm.py).
    _softbox(stage, "/Shot/Lights/Rim", 60.0, 60.0, 2.5, 5600.0, _toward(-140.0, 25.0, 120.0))
    dome = UsdLux.DomeLight.Define(stage, "/Shot/Lights/Dome")
    dome.CreateTextureFileAttr(Sdf.AssetPath(DOME_TEXTURE))
    dome.CreateTextureFormatAttr(UsdLux.Tokens.latlong)
    dome.CreateIntensityAttr(0.08)
    UsdGeom.Xformable(dome).AddRotateYOp().Set(DOME_ROTATE_Y)


def _author_settings(stage, cam) -> None:
    """Render settings: 512², 64 spp, preview quality, denoised."""
    settings = UsdRender.Settings.Define(stage, "/Render/Settings")
    settings.CreateResolutionAttr(Gf.Vec2i(512, 512))
    settings.CreateCameraRel().SetTargets([cam.GetPath()])
    prim = settings.GetPrim()
    prim.CreateAttribute("facerender:samplesPerPixel", Sdf.ValueTypeNames.Int).Set(64)
    prim.CreateAttribute("facerender:maxDepth", Sdf.ValueTypeNames.Int).Set(6)
    prim.CreateAttribute("facerender:seed", Sdf.ValueTypeNames.Int).Set(0)
    # Preview at 64 spp leaves specular speckle in the eyes; OIDN (albedo and normal
    # guides) cleans it for ~0.3 s a frame. Explicit preview quality.
    prim.CreateAttribute("facerender:quality", Sdf.ValueTypeNames.Token).Set("preview")
    prim.CreateAttribute("facerender:denoise", Sdf.ValueTypeNames.Bool).Set(True)
    stage.SetMetadata("renderSettingsPrimPath", str(settings.GetPath()))

if __name__ == "__main__":
    print(author())
