"""``facerender import-capture``: a performance-capture CSV becomes a shot that renders.

:mod:`rig.capture` reads the file and turns it into keys on the character's
DOFs; this module writes the shot around them (:func:`import_capture`):

- ``/Shot/Character`` references the asset (path relative to the shot's folder,
  as ``scenes/emotions.usda`` does); its ``over "Controls"`` holds the keys
  (time samples on ``facerender:dof:<n>``, one per frame) and, when the capture
  needs another rig than the asset's active one (ICT: ``shapes``, not ``facs``),
  ``facerender:activeRig``;
- ``/Shot/Camera``: a front view of the rest head framed as the turntable frames
  it (:func:`pipeline.turntable.head_bound`, :func:`~pipeline.turntable.camera_distance`,
  its lens), ``/Shot/Lights``: the turntable's portrait rig
  (:func:`pipeline.turntable.author_lights`), ``/Render/Settings``: resolution and camera;
- the stage's start/end time codes (``start`` … the last captured frame),
  framesPerSecond = timeCodesPerSecond = ``fps``, the asset's up axis and units.

The layer is composed at a temporary name in the shot's folder (so the
relative reference resolves for the head bound) and written atomically
(:mod:`pipeline.output.atomic`): a failed import leaves the previous shot, or nothing.
"""

from __future__ import annotations

import os
import tempfile
from dataclasses import dataclass
from pathlib import Path

from pipeline.output import atomic
from pipeline.shot.data import ShotError
from pipeline.turntable import (DEFAULT_FPS, DEFAULT_RESOLUTION, FOCAL_LENGTH, HORIZONTAL_APERTURE,
                                author_lights, camera_distance, fov_x, head_bound)

SHOT_ROOT = "/Shot"
CHARACTER = "/Shot/Character"
SETTINGS = "/Render/Settings"


@dataclass(frozen=True)
class CaptureOptions:
    """fps: the shot's frames per second. start: its first frame. smooth: Gaussian σ in
    seconds before resampling (None: none). timecode_rate: the CSV timecode's rate
    (None: read from the file). resolution: (width, height) pixels of the render settings."""

    fps: float = DEFAULT_FPS
    start: int = 1
    smooth: float | None = None
    timecode_rate: float | None = None
    resolution: tuple[int, int] = (DEFAULT_RESOLUTION, DEFAULT_RESOLUTION)


@dataclass(frozen=True)
class CaptureResult:
    """What was written: the shot, its frame range, the rig it selects, the keys (rig.capture.CaptureKeys)."""

    shot: Path
    first: int
    last: int
    fps: float
    rig: str
    keys: object


def import_capture(csv_path: str | Path, character: str | Path, out: str | Path,
                   options: CaptureOptions = CaptureOptions()) -> CaptureResult:
    """Write the shot ``out`` (.usda) animating ``character`` (an asset file) with the
    capture ``csv_path``. Errors: :class:`rig.capture.CaptureError` for the CSV,
    ShotError/RigError for the character, ValueError for options."""
    from pxr import Usd, UsdGeom

    from rig.capture import capture_keys, free_dofs, read_capture
    from rig.controls import read_controls
    from rig.usd_import import open_stage

    csv_path, character, out = Path(csv_path), Path(character), Path(out)
    for p, what in ((csv_path, "capture file"), (character, "character asset")):
        if not p.is_file():
            raise FileNotFoundError(f"{p}: no such {what}")
    if out.suffix not in (".usda", ".usd"):
        raise ValueError(f"-o {out}: the shot is written as USD text; name it .usda")
    width, height = options.resolution
    if int(width) < 1 or int(height) < 1:
        raise ValueError(f"resolution {width}x{height}: sizes must be at least 1")

    capture = read_capture(csv_path, options.timecode_rate)  # the likelier error first, and cheap
    src, file = open_stage(character)
    if UsdGeom.GetStageUpAxis(src) != UsdGeom.Tokens.y:
        raise ShotError(f"{file}: the capture shot's camera needs a Y-up character, got "
                        f"upAxis {UsdGeom.GetStageUpAxis(src)}")
    src_root = _skel_root(src, file)
    controls = read_controls(src, src_root, file)
    if controls is None:
        raise ShotError(f"{file}: <{src_root}>: the character has no controls (facerender:dofs) to key")
    keys = capture_keys(capture, controls, options.fps, int(options.start), options.smooth)
    clash = [n for n in controls.animation if n not in free_dofs(controls.rigs[keys.rig])]
    if clash:  # the shot would not load: the capture's rig ignores or computes them
        raise ShotError(f"{file}: <{controls.prim}>: the character already keys {', '.join(clash[:4])}, which "
                        f"rig {keys.rig!r} (the capture's) does not take as inputs; import onto the bare asset")
    first, last = int(keys.frames[0]), int(round(keys.frames[-1]))

    out.parent.mkdir(parents=True, exist_ok=True)
    # a fresh temporary name per call: USD's layer registry may still hold the last one
    fd, tmp_name = tempfile.mkstemp(dir=out.parent, prefix=f".{out.stem}.tmp", suffix=".usda")
    os.close(fd)
    tmp = Path(tmp_name)
    tmp.unlink()  # Usd.Stage.CreateNew wants to create it
    try:
        stage = Usd.Stage.CreateNew(str(tmp))
        stage.SetStartTimeCode(first)
        stage.SetEndTimeCode(last)
        stage.SetFramesPerSecond(keys.fps)
        stage.SetTimeCodesPerSecond(keys.fps)
        UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.y)
        UsdGeom.SetStageMetersPerUnit(stage, UsdGeom.GetStageMetersPerUnit(src))
        stage.SetDefaultPrim(UsdGeom.Xform.Define(stage, SHOT_ROOT).GetPrim())
        stage.DefinePrim(CHARACTER).GetReferences().AddReference(_relative(character, out.parent), src_root)
        _key_controls(stage, CHARACTER + controls.prim[len(src_root):], keys, controls.active)

        centre, size = head_bound(stage, CHARACTER, first)
        camera = _author_camera(stage, centre, size, width / height)
        author_lights(stage, f"{SHOT_ROOT}/Lights", centre, 1.0 / UsdGeom.GetStageMetersPerUnit(stage))
        _author_settings(stage, camera, (int(width), int(height)))
        stage.GetRootLayer().documentation = (
            f"facerender capture shot: {csv_path.name} ({capture.duration:.2f} s) on {character.name}, "
            f"rig {keys.rig!r}; authored by facerender import-capture (pipeline/capture_shot.py)")
        text = stage.GetRootLayer().ExportToString()
    finally:
        tmp.unlink(missing_ok=True)
    atomic.write_text(out, text)
    _reload(out)
    return CaptureResult(out, first, last, keys.fps, keys.rig, keys)


def _skel_root(stage, file) -> str:
    from pxr import Usd, UsdSkel

    for prim in Usd.PrimRange.Stage(stage, Usd.TraverseInstanceProxies()):
        if prim.IsA(UsdSkel.Root):
            return str(prim.GetPath())
    raise ShotError(f"{file}: no UsdSkel SkelRoot (character) to animate")


def _relative(target: Path, start: Path) -> str:
    """An asset path to ``target`` anchored at a layer in ``start`` ("./" or "../" first)."""
    rel = os.path.relpath(target.resolve(), start.resolve())
    return rel if rel.startswith("..") else f"./{rel}"


def _key_controls(stage, controls_prim: str, keys, active: str) -> None:
    """The keys as time samples on the character's Controls (an ``over``), and the rig they need."""
    from pxr import Sdf

    from rig.controls import NS, key_dofs

    frames = [float(f) for f in keys.frames]
    key_dofs(stage, controls_prim, {d: list(zip(frames, v.tolist())) for d, v in keys.keys.items()})
    if keys.rig != active:
        stage.OverridePrim(controls_prim).CreateAttribute(
            f"{NS}:activeRig", Sdf.ValueTypeNames.Token, custom=True,
            variability=Sdf.VariabilityUniform).Set(keys.rig)


def _author_camera(stage, centre, size, aspect: float):
    """``/Shot/Camera`` in front of the face (+Z), the turntable's lens, framing the head."""
    import numpy as np
    from pxr import Gf, UsdGeom

    radius = camera_distance(size, fov_x(), aspect)
    eye = np.asarray(centre, np.float64) + (0.0, 0.0, radius)
    camera = UsdGeom.Camera.Define(stage, f"{SHOT_ROOT}/Camera")
    camera.CreateFocalLengthAttr(FOCAL_LENGTH)
    camera.CreateHorizontalApertureAttr(HORIZONTAL_APERTURE)
    camera.CreateVerticalApertureAttr(HORIZONTAL_APERTURE / aspect)
    reach = float(np.linalg.norm(size))
    camera.CreateClippingRangeAttr((max(radius - reach, radius * 0.05), radius + reach * 4))
    look = Gf.Matrix4d().SetLookAt(Gf.Vec3d(*map(float, eye)), Gf.Vec3d(*map(float, centre)), Gf.Vec3d(0, 1, 0))
    UsdGeom.Xformable(camera).AddTransformOp().Set(look.GetInverse())
    return camera


def _author_settings(stage, camera, resolution: tuple[int, int]) -> None:
    from pxr import Gf, UsdRender

    settings = UsdRender.Settings.Define(stage, SETTINGS)
    settings.CreateResolutionAttr().Set(Gf.Vec2i(*resolution))
    settings.CreateCameraRel().SetTargets([camera.GetPath()])
    stage.SetMetadata("renderSettingsPrimPath", SETTINGS)


def _reload(path: Path) -> None:
    """An earlier open of ``path`` in this process would otherwise keep the old text."""
    from pxr import Sdf

    cached = Sdf.Layer.Find(str(path))
    if cached is not None:
        cached.Reload(force=True)


__all__ = ["CaptureOptions", "CaptureResult", "import_capture"]
