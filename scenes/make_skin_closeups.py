"""Author the skin look-development shots over scenes/emotions.usda (run from anywhere):

* ``scenes/macro_cheek.usda``: a macro of the subject's left cheek, a 100 mm lens 12 cm
  from the skin (about 0.1 mm per pixel at 256²), pinhole (no depth of field, so the
  pores read), final quality; frame 1 is neutral, frame 16 joy.
* ``scenes/forehead_surprise.usda``: the forehead, an 85 mm lens 22 cm away, final;
  frame 26 is surprise (brows up: forehead lines), frame 1 neutral.

Both only override the camera and the render settings of the emotions shot (a sublayer):
the character, its performance and the lights are that shot's. Positions come from the
ICT head's rest shape (cm, the character's space, which the emotions shot leaves at the
origin)::

    .venv/bin/python scenes/make_skin_closeups.py
    facerender render scenes/macro_cheek.usda --frames 1,16 --width 256 --height 256
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
from pxr import Gf, Sdf, Usd, UsdGeom

HERE = Path(__file__).resolve().parent
if str(HERE.parent) not in sys.path:
    sys.path.insert(0, str(HERE.parent))

from rig.usd_import import load_character  # noqa: E402

ASSET = HERE / "assets" / "ict_face" / "ict_face.usdc"


def _look_at(eye, target, up=(0.0, 1.0, 0.0)) -> Gf.Matrix4d:
    """USD row-vector camera matrix at ``eye`` looking at ``target`` (the camera's −Z)."""
    eye, target, up = (np.asarray(v, np.float64) for v in (eye, target, up))
    z = eye - target
    z /= np.linalg.norm(z)
    x = np.cross(up, z)
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    m = np.eye(4)
    m[0, :3], m[1, :3], m[2, :3], m[3, :3] = x, y, z, eye
    return Gf.Matrix4d(m.tolist())


def _surface_point(points, normals, near):
    """The rest vertex nearest ``near`` (cm) and its unit normal."""
    i = int(np.argmin(np.linalg.norm(points - np.asarray(near), axis=1)))
    n = normals[i] / np.linalg.norm(normals[i])
    return points[i], n


def _author(path: Path, eye, target, focal_mm: float, doc: str) -> Path:
    stage = Usd.Stage.CreateNew(str(path))
    src = Usd.Stage.Open(str(HERE / "emotions.usda"))
    for key in ("startTimeCode", "endTimeCode", "framesPerSecond", "timeCodesPerSecond", "upAxis",
                "metersPerUnit", "renderSettingsPrimPath"):
        stage.SetMetadata(key, src.GetMetadata(key))
    stage.GetRootLayer().subLayerPaths.append("./emotions.usda")
    cam = UsdGeom.Camera(stage.OverridePrim("/Shot/Camera"))
    xf = UsdGeom.Xformable(cam.GetPrim())
    xf.ClearXformOpOrder()
    xf.AddTransformOp().Set(_look_at(eye, target))
    cam.CreateFocalLengthAttr().Set(float(focal_mm))
    cam.CreateFStopAttr().Set(0.0)  # a pinhole: the skin in focus across the frame
    cam.CreateClippingRangeAttr().Set(Gf.Vec2f(1.0, 1000.0))
    settings = stage.OverridePrim("/Render/Settings")
    settings.CreateAttribute("facerender:quality", Sdf.ValueTypeNames.Token, custom=True).Set("final")
    settings.CreateAttribute("facerender:denoise", Sdf.ValueTypeNames.Bool, custom=True).Set(False)
    stage.GetRootLayer().documentation = doc + " Authored by scenes/make_skin_closeups.py."
    stage.Save()
    return path


def author() -> list[Path]:
    mesh = load_character(ASSET).meshes[0].topology
    points = mesh.rest_points.astype(np.float64)
    normals = np.asarray(mesh.rest_normals, np.float64)
    if len(normals) != len(points):
        raise SystemExit(f"{ASSET}: expected per-point normals")
    cheek, n = _surface_point(points, normals, (3.6, 0.2, 10.5))
    macro = _author(HERE / "macro_cheek.usda", cheek + 12.0 * n, cheek, 100.0,
                    "facerender skin macro: the left cheek, 100 mm lens 12 cm from the skin.")
    brow, n = _surface_point(points, normals, (0.0, 7.5, 11.0))
    forehead = _author(HERE / "forehead_surprise.usda", brow + 22.0 * n + np.array([0, -2.0, 0]), brow, 85.0,
                       "facerender skin: the forehead, 85 mm lens at 22 cm (frame 26: surprise).")
    return [macro, forehead]


if __name__ == "__main__":
    for p in author():
        print(p)
