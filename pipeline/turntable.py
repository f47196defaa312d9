"""Turntables: one full turn around a character's head, for look development.

:func:`turntable` authors a small USD shot beside the frames
(``<out>/<name>.usda``) that sublayers the input shot, or references the input
asset, and adds what a turntable needs; the normal renderer
(:func:`pipeline.render.frame_loop.render_shot`) renders it, then a contact sheet and an
MP4 are made from the frames. Nothing here renders pixels itself.

What the authored layer says:

- **input**: a *shot* (it has a camera or render settings) is sublayered, its
  time shifted so that turntable frame 1 is the shot's first frame; its
  lights, materials and render settings are kept (the shot's own animation
  plays along). An *asset* (a SkelRoot, no camera) is referenced at
  ``/Turntable/Character`` and lit by :func:`author_lights`.
- **orbit mode**: ``/Turntable/Camera`` circles the head centre once over the
  N frames (frame f at ``360° · (f - 1) / N``, so the sequence loops), at the
  distance where the head fills :data:`FRAMING` of the frame height.
- **head mode**: the camera stays (the shot's, or the orbit camera's frame 1
  for an asset) and the head swings left and right through the rig's own
  head-turn controls (:func:`head_turn_keys`): a rig turns a head tens of
  degrees, not 360°.
- **expressions**: ``NAME[=VALUE]`` holds a control of the character at VALUE
  (default 1) on every frame: keys on ``facerender:dof:NAME`` of its Controls.
- **render settings**: the resolution, the samples per pixel if given, the
  turntable camera, and ``facerender:quality = "preview"`` when the renderer
  knows that setting (:data:`pipeline.shot.settings.SETTING_DEFAULTS`).

Geometry: the head's extent is the rest-pose bound of the meshes under the
SkelRoot (``UsdGeom.BBoxCache``), in world space, stage units. The stage must
be Y-up (the face looks down +Z, as the ICT asset and the default shot do).

Rerun: the layer is authored again; if its text is unchanged the renderer
resumes (finished frames are skipped); if it changed (another expression,
frame count, resolution), the old frames of this turntable are deleted first
so that no stale frame survives into the new sequence.
"""

from __future__ import annotations

import math
import os
import re
import tempfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from pipeline.output import atomic, image_io
from pipeline.shot.data import ShotError
from pipeline.shot.settings import SETTING_DEFAULTS
from shading.colour import DEFAULT_VIEW

MODES = ("orbit", "head")
#: Fraction of the frame height the head's rest extent fills (orbit camera).
FRAMING = 0.7
#: The head's widest horizontal footprint never exceeds this fraction of the frame width.
FRAMING_WIDTH = 0.9
# A portrait lens, as the default shot's: 85 mm on a 36 mm wide aperture.
FOCAL_LENGTH = 85.0
HORIZONTAL_APERTURE = 36.0
DEFAULT_FRAMES = 48
DEFAULT_RESOLUTION = 512
DEFAULT_FPS = 24.0
CONTACT_COLUMNS = 8
#: Longest side of a contact-sheet tile, pixels (frames are only ever shrunk).
CONTACT_TILE = 128
#: Largest head swing in head mode, degrees (a rig DOF's own range may be smaller).
HEAD_SWING = 45.0
# H.264 constant rate factor: visually lossless for a preview.
MP4_CRF = 18


@dataclass(frozen=True)
class TurntableOptions:
    """What to author and render.

    frames: N, the turn's frame count (frames 1..N). resolution: (width,
    height) pixels. spp: samples per pixel (None: the shot's, or facerender's
    default for an asset). mode: ``orbit`` or ``head``. expressions: (DOF name,
    value) pairs held on every frame. force: re-render finished frames.
    progress: the renderer's progress bar. movie: write the MP4 (when an
    encoder is installed). columns, tile: contact-sheet layout (tiles per
    row, longest tile side in pixels). view: the display view of the previews,
    the contact sheet and the MP4 (:func:`shading.colour.display_views`; None:
    the shot's ``facerender:view``).
    """

    frames: int = DEFAULT_FRAMES
    resolution: tuple[int, int] = (DEFAULT_RESOLUTION, DEFAULT_RESOLUTION)
    spp: int | None = None
    mode: str = "orbit"
    expressions: tuple[tuple[str, float], ...] = ()
    force: bool = False
    progress: bool = True
    movie: bool = True
    columns: int = CONTACT_COLUMNS
    tile: int = CONTACT_TILE
    view: str | None = None


@dataclass(frozen=True)
class TurntableResult:
    """What a turntable wrote. movie is None when it was skipped; movie_note says why."""

    shot: Path
    frames: tuple[Path, ...]
    rendered: int
    skipped: int
    contact_sheet: Path
    movie: Path | None
    movie_note: str = ""


def parse_expression(text: str) -> tuple[str, float]:
    """``"joy"`` → ("joy", 1.0); ``"joy=0.7"`` → ("joy", 0.7)."""
    name, sep, value = text.partition("=")
    name = name.strip()
    if not name:
        raise ValueError(f"--expression {text!r}: give a control name, e.g. joy or joy=0.7")
    if not sep:
        return name, 1.0
    try:
        v = float(value)
    except ValueError:
        raise ValueError(f"--expression {text!r}: {value!r} is not a number") from None
    if not math.isfinite(v):
        raise ValueError(f"--expression {text!r}: the value must be finite")
    return name, v


def parse_resolution(text: str) -> tuple[int, int]:
    """``"512"`` → (512, 512); ``"640x360"`` → (640, 360)."""
    parts = text.lower().split("x")
    try:
        w, h = (int(parts[0]), int(parts[0])) if len(parts) == 1 else (int(parts[0]), int(parts[1]))
    except (ValueError, IndexError):
        raise ValueError(f"--resolution {text!r}: expected N or WxH, e.g. 512 or 640x360") from None
    if len(parts) > 2 or w < 1 or h < 1:
        raise ValueError(f"--resolution {text!r}: expected N or WxH with positive sizes")
    return w, h


# ----------------------------------------------------------------------------
# geometry: head bound, camera distance, orbit
# ----------------------------------------------------------------------------

def head_bound(stage, skel_root: str, time: float = 1.0) -> tuple[np.ndarray, np.ndarray]:
    """(centre (3,), size (3,)) float64 of the rest-pose meshes under ``skel_root``,
    world space, stage units. Mesh bounds, not the SkelRoot's: UsdSkel's extent of
    a SkelRoot pads for skinning, and the rest points are what the face is."""
    from pxr import Usd, UsdGeom

    cache = UsdGeom.BBoxCache(Usd.TimeCode(time), [UsdGeom.Tokens.default_, UsdGeom.Tokens.render],
                              useExtentsHint=False)
    lo, hi = np.full(3, np.inf), np.full(3, -np.inf)
    for prim in Usd.PrimRange(stage.GetPrimAtPath(skel_root)):
        if prim.IsA(UsdGeom.Mesh):
            box = cache.ComputeWorldBound(prim).ComputeAlignedRange()
            if not box.IsEmpty():
                lo = np.minimum(lo, np.array(box.GetMin()))
                hi = np.maximum(hi, np.array(box.GetMax()))
    if not np.all(np.isfinite(lo)):
        raise ShotError(f"{skel_root}: the character has no mesh with points to frame")
    return (lo + hi) / 2, hi - lo


def camera_distance(size, fov_x: float, aspect: float) -> float:
    """Distance from the head centre that frames a head of ``size`` (3,) (x, y, z):
    its height fills :data:`FRAMING` of the frame height, and its widest
    horizontal footprint (the x-z diagonal, reached somewhere on the turn)
    at most :data:`FRAMING_WIDTH` of the width. fov_x: horizontal field of view,
    degrees; aspect: width / height."""
    tan_x = math.tan(math.radians(fov_x) / 2)
    tan_y = tan_x / aspect
    by_height = size[1] / (2 * FRAMING * tan_y)
    by_width = math.hypot(size[0], size[2]) / (2 * FRAMING_WIDTH * tan_x)
    return max(by_height, by_width)


def orbit_positions(centre, radius: float, frames: int) -> np.ndarray:
    """(N, 3) camera positions: a circle in the horizontal plane through ``centre``,
    starting in front of the face (+Z) and turning towards +X, one turn over N
    frames without repeating frame 1 (so the sequence loops)."""
    angle = 2 * np.pi * np.arange(frames) / frames
    offset = np.stack([np.sin(angle), np.zeros(frames), np.cos(angle)], axis=-1) * radius
    return np.asarray(centre, np.float64) + offset


def fov_x() -> float:
    """The turntable lens' horizontal field of view, degrees."""
    return math.degrees(2 * math.atan(0.5 * HORIZONTAL_APERTURE / FOCAL_LENGTH))


# ----------------------------------------------------------------------------
# authoring the turntable layer
# ----------------------------------------------------------------------------

def _look_at(eye, target):
    """USD (row-vector) local-to-world matrix of a camera at ``eye`` looking at ``target``, +Y up."""
    from pxr import Gf

    return Gf.Matrix4d().SetLookAt(Gf.Vec3d(*map(float, eye)), Gf.Vec3d(*map(float, target)),
                                   Gf.Vec3d(0, 1, 0)).GetInverse()


def author_lights(stage, root: str, centre, metres: float) -> None:
    """A default portrait rig under ``root``: a warm key high camera-left, a cool
    fill camera-right, a rim behind and a dim blue dome, placed around ``centre``
    (stage units) as the default shot placed them before its portrait rig
    (``scenes/make_default_shot.py`` now has softboxes and an HDRI dome; this
    rig is kept so that turntables stay comparable with earlier ones).
    ``metres``: stage units per metre (1 / metersPerUnit)."""
    from pxr import Gf, UsdGeom, UsdLux

    c = np.asarray(centre, np.float64)

    def at(offset_m):
        return c + np.asarray(offset_m, np.float64) * metres

    def aim(light, offset_m):
        UsdGeom.Xformable(light).AddTransformOp().Set(_look_at(at(offset_m), c))

    def square_light(name, side_m, intensity, kelvin, offset_m):
        light = UsdLux.RectLight.Define(stage, f"{root}/{name}")
        light.CreateWidthAttr(side_m * metres)
        light.CreateHeightAttr(side_m * metres)
        light.CreateIntensityAttr(intensity)
        light.CreateEnableColorTemperatureAttr(True)
        light.CreateColorTemperatureAttr(kelvin)
        aim(light, offset_m)

    square_light("Key", 0.30, 6.0, 5200.0, (-0.55, 0.45, 0.70))
    square_light("Fill", 0.40, 1.2, 7000.0, (0.70, 0.10, 0.60))
    rim = UsdLux.SphereLight.Define(stage, f"{root}/Rim")
    rim.CreateRadiusAttr(0.06 * metres)
    rim.CreateIntensityAttr(25.0)
    UsdGeom.Xformable(rim).AddTranslateOp().Set(Gf.Vec3d(*map(float, at((0.35, 0.40, -0.45)))))
    dome = UsdLux.DomeLight.Define(stage, f"{root}/Dome")
    dome.CreateIntensityAttr(0.15)
    dome.CreateColorAttr(Gf.Vec3f(0.8, 0.85, 1.0))


def _skel_root(stage, file) -> str:
    """The one character's SkelRoot; a source with several is an error (which one would
    the camera frame?), naming them."""
    from rig.usd_import import find_skel_roots

    roots = find_skel_roots(stage)
    if not roots:
        raise ShotError(f"{file}: no UsdSkel SkelRoot (character) to turn around")
    if len(roots) > 1:
        raise ShotError(f"{file}: {len(roots)} characters ({', '.join(roots)}); a turntable turns one: "
                        "give it an asset or a shot holding one character")
    return roots[0]


def _is_shot(stage) -> bool:
    from pxr import UsdGeom, UsdRender

    return any(p.IsA(UsdGeom.Camera) or p.IsA(UsdRender.Settings) for p in stage.Traverse())


def _controls(stage, skel_root: str, file):
    """(Controls, active RigSpec) of the character, or (None, None)."""
    from rig.controls import read_controls

    controls = read_controls(stage, skel_root, str(file))
    if controls is None:
        return None, None
    return controls, controls.rigs[controls.active]


def _check_holds(holds, controls, spec, where: dict) -> None:
    """Every held name is a free input of the active rig and its value is in range.
    where: file= and prim= of the input's Controls prim, for the RigError."""
    import difflib

    from rig.dof import suggest
    from rig.errors import RigError

    if not holds:
        return
    if controls is None:
        raise RigError(f"--expression {holds[0][0]}: the character has no controls (facerender:dofs)",
                       file=where["file"])
    inputs = [n for n in spec.dofs if n not in spec.expressions]
    for name, value in holds:
        if name not in controls.table:
            hint = suggest(name, inputs)
            close = [c for c in difflib.get_close_matches(name, inputs, n=6, cutoff=0.5) if repr(c) not in hint]
            more = f"; other close names: {', '.join(close)}" if close else ""
            raise RigError(f"--expression {name!r}: the character has no control {name!r}{hint}{more} "
                           "(`facerender info` lists them)", **where)
        if name in spec.expressions:
            raise RigError(f"--expression {name!r}: rig {spec.name!r} computes {name!r} by the expression "
                           f"{spec.expressions[name]!r}; hold one of its inputs instead", **where)
        if name not in spec.dofs:
            raise RigError(f"--expression {name!r}: the active rig {spec.name!r} does not drive {name!r}", **where)
        d = controls.table[name]
        if d.clamp and not d.minimum <= value <= d.maximum:  # an unclamped range is only advice
            raise RigError(f"--expression {name}={value:g} is outside the control's range "
                           f"[{d.minimum:g}, {d.maximum:g}]", **where)


def head_turn_keys(controls, spec, frames: int, file) -> dict:
    """Keys {DOF: [(frame, value)]} swinging the head left, back, right and back
    over frames 1..N (a sine), through the active rig's head-turn control:
    a free ``rotate`` DOF about +Y on the ``head`` joint (±:data:`HEAD_SWING`
    within its range), else FACS AU51 / AU52 (head turn left / right, 0..1).
    No such control is a ShotError saying orbit mode is what is left."""
    if controls is not None:
        free = [n for n in spec.dofs if n not in spec.expressions]
        # rounded so the layer holds 0 rather than 1.2e-16 or -0
        phase = np.round(np.sin(2 * np.pi * np.arange(frames) / frames), 6) + 0.0
        for n in free:
            d = controls.table[n]
            if (d.kind == "rotate" and str(d.target).rsplit("/", 1)[-1] == "head"
                    and np.allclose(np.abs(d.axis), (0, 1, 0))):
                amp = min(HEAD_SWING, abs(d.minimum), abs(d.maximum))
                return {n: [(f + 1, float(amp * s)) for f, s in enumerate(phase)]}
        if {"AU51", "AU52"} <= set(free):
            return {"AU51": [(f + 1, float(max(s, 0.0))) for f, s in enumerate(phase)],
                    "AU52": [(f + 1, float(max(-s, 0.0) + 0.0)) for f, s in enumerate(phase)]}
    raise ShotError(f"{file}: --mode head: the character's rig has no head-turn control (a rotate DOF "
                    "about Y on the head joint, or AU51/AU52); use --mode orbit")


def turntable_name(source: Path, mode: str) -> str:
    return f"{source.stem}_{'turntable' if mode == 'orbit' else 'headturn'}"


def _relative(target: Path, start: Path) -> str:
    """An asset path to ``target`` anchored at the layer in ``start`` ("./" or "../" first)."""
    rel = os.path.relpath(target.resolve(), start.resolve())
    return rel if rel.startswith("..") else f"./{rel}"


def author_turntable(source: str | Path, out_dir: str | Path, options: TurntableOptions = TurntableOptions()
                     ) -> tuple[Path, bool]:
    """Author ``<out_dir>/<name>.usda`` for ``source`` (shot or asset); returns
    (path, changed): changed is False when the file already held this text."""
    from pxr import Usd, UsdGeom

    from rig.usd_import import open_stage

    source, out_dir = Path(source), Path(out_dir)
    _check_options(source, options)
    n = int(options.frames)
    width, height = options.resolution

    src, file = open_stage(source)
    if UsdGeom.GetStageUpAxis(src) != UsdGeom.Tokens.y:
        raise ShotError(f"{file}: the turntable needs a Y-up stage, got upAxis {UsdGeom.GetStageUpAxis(src)}")
    is_shot = _is_shot(src)
    src_root = _skel_root(src, file)
    name = turntable_name(source, options.mode)
    out_dir.mkdir(parents=True, exist_ok=True)

    # Authored at a temporary name in the output folder, so that relative asset
    # paths resolve while the stage is composed (the head bound needs it).
    # A fresh name per call: USD's layer registry may still hold the last one.
    fd, tmp_name = tempfile.mkstemp(dir=out_dir, prefix=f".{name}.tmp", suffix=".usda")
    os.close(fd)
    tmp = Path(tmp_name)
    tmp.unlink()  # Usd.Stage.CreateNew wants to create it
    try:
        stage = Usd.Stage.CreateNew(str(tmp))
        layer = stage.GetRootLayer()
        stage.SetStartTimeCode(1)
        stage.SetEndTimeCode(n)
        UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.y)
        UsdGeom.SetStageMetersPerUnit(stage, UsdGeom.GetStageMetersPerUnit(src))
        skel_root = _bring_in(stage, src, source, out_dir, is_shot, src_root)

        centre, size = head_bound(stage, skel_root)
        aspect = width / height
        radius = camera_distance(size, fov_x(), aspect)
        eyes = orbit_positions(centre, radius, n)
        _key_controls(stage, skel_root, src_root, file, options)

        camera = None
        if options.mode == "orbit" or not is_shot:
            camera = _author_camera(stage, centre, size, radius, eyes, aspect, options.mode)
        if not is_shot:
            author_lights(stage, "/Turntable/Lights", centre, 1.0 / UsdGeom.GetStageMetersPerUnit(stage))
        _author_settings(stage, src, camera, options)
        layer.documentation = (f"facerender turntable ({options.mode}) of {source.name}, {n} frames; "
                               "authored by pipeline/turntable.py")
        text = layer.ExportToString()
    finally:
        tmp.unlink(missing_ok=True)
    return _write_if_changed(out_dir / f"{name}.usda", text, name)


def _check_options(source: Path, options: TurntableOptions) -> None:
    """Refuse a missing source and options out of range, before anything is authored."""
    if not source.is_file():
        raise FileNotFoundError(f"{source}: no such shot or asset file")
    if options.mode not in MODES:
        raise ValueError(f"--mode {options.mode!r}: choose one of {', '.join(MODES)}")
    n = int(options.frames)
    if n < 1:
        raise ValueError(f"--frames must be at least 1, got {n}")
    width, height = options.resolution
    if width < 1 or height < 1:
        raise ValueError(f"--resolution {width}x{height}: sizes must be at least 1")
    if options.spp is not None and options.spp < 1:
        raise ValueError(f"--spp must be at least 1, got {options.spp}")


def _bring_in(stage, src, source: Path, out_dir: Path, is_shot: bool, src_root: str) -> str:
    """Bring ``source`` into the turntable ``stage``: a shot as a sublayer (its frame 1
    on the turntable's frame 1, its lights and settings with it), an asset as a
    reference under ``/Turntable/Character``. Returns the character's SkelRoot path."""
    from pxr import Sdf, UsdGeom

    layer = stage.GetRootLayer()
    if is_shot:
        start = src.GetStartTimeCode() if src.HasAuthoredTimeCodeRange() else 1.0
        fps = src.GetFramesPerSecond() or DEFAULT_FPS
        # One time code per frame here (its range and keys are frames 1..N); USD scales a
        # sublayer of another timeCodesPerSecond by fps / tcps itself.
        stage.SetFramesPerSecond(fps)
        stage.SetTimeCodesPerSecond(fps)
        layer.subLayerPaths.append(_relative(source, out_dir))
        # turntable frame 1 shows the shot's first frame (its lights are read there too)
        layer.subLayerOffsets[0] = Sdf.LayerOffset(1.0 - start * fps / src.GetTimeCodesPerSecond())
        if src.GetDefaultPrim():
            stage.SetDefaultPrim(stage.GetPrimAtPath(src.GetDefaultPrim().GetPath()))
        return src_root
    stage.SetFramesPerSecond(DEFAULT_FPS)
    stage.SetTimeCodesPerSecond(DEFAULT_FPS)
    top = UsdGeom.Xform.Define(stage, "/Turntable")
    stage.SetDefaultPrim(top.GetPrim())
    skel_root = "/Turntable/Character"
    stage.DefinePrim(skel_root).GetReferences().AddReference(_relative(source, out_dir), src_root)
    return skel_root


def _key_controls(stage, skel_root: str, src_root: str, file, options: TurntableOptions) -> None:
    """Key the held expressions (``--expression``) on the first and last frame and,
    in ``head`` mode, the head turn, on the character's controls."""
    from rig.controls import key_dofs

    n = int(options.frames)
    controls, spec = _controls(stage, skel_root, file)
    # errors name the Controls prim as the input file spells it
    where = dict(file=file, prim=src_root + controls.prim[len(skel_root):] if controls else src_root)
    _check_holds(options.expressions, controls, spec, where)
    keys = {name_: [(1, value), (n, value)] for name_, value in options.expressions}
    if options.mode == "head":
        turn = head_turn_keys(controls, spec, n, file)
        clash = sorted(set(turn) & set(keys))
        if clash:
            raise ValueError(f"--expression {clash[0]}: the head turn keys it in --mode head")
        keys.update(turn)
    if keys:
        key_dofs(stage, controls.prim, keys)


def _author_camera(stage, centre, size, radius: float, eyes, aspect: float, mode: str):
    """``/Turntable/Camera`` framing the head (bound ``centre``, ``size``) from ``radius``
    away: orbiting through ``eyes`` (one per frame) in ``orbit`` mode, at the first eye otherwise."""
    from pxr import UsdGeom

    UsdGeom.Xform.Define(stage, "/Turntable")
    camera = UsdGeom.Camera.Define(stage, "/Turntable/Camera")
    camera.CreateFocalLengthAttr(FOCAL_LENGTH)
    camera.CreateHorizontalApertureAttr(HORIZONTAL_APERTURE)
    camera.CreateVerticalApertureAttr(HORIZONTAL_APERTURE / aspect)
    reach = float(np.linalg.norm(size))
    camera.CreateClippingRangeAttr((max(radius - reach, radius * 0.05), radius + reach * 4))
    op = UsdGeom.Xformable(camera).AddTransformOp()
    if mode == "orbit":
        for f, eye in enumerate(eyes, start=1):
            op.Set(_look_at(eye, centre), f)
    else:
        op.Set(_look_at(eyes[0], centre))
    return camera


def _author_settings(stage, src, camera, options: TurntableOptions) -> None:
    """The render settings: the shot's own prim overridden where there is one (its
    samples, depth and seed kept), else a new one; resolution, camera, spp, preview."""
    from pxr import Gf, Sdf, UsdRender

    width, height = options.resolution
    settings_path = _settings_path(src)
    if settings_path is None:
        settings = UsdRender.Settings.Define(stage, "/Render/Turntable")
    else:  # keep the shot's samples, depth and seed; override what the turntable changes
        settings = UsdRender.Settings(stage.OverridePrim(settings_path))
    settings.CreateResolutionAttr().Set(Gf.Vec2i(int(width), int(height)))
    if camera is not None:
        settings.CreateCameraRel().SetTargets([camera.GetPath()])
    if options.spp is not None:
        settings.GetPrim().CreateAttribute("facerender:samplesPerPixel", Sdf.ValueTypeNames.Int).Set(
            int(options.spp))
    if "facerender:quality" in SETTING_DEFAULTS:  # a renderer that knows the setting gets a preview
        settings.GetPrim().CreateAttribute("facerender:quality", Sdf.ValueTypeNames.Token).Set("preview")
    stage.SetMetadata("renderSettingsPrimPath", str(settings.GetPath()))


def _write_if_changed(final: Path, text: str, name: str) -> tuple[Path, bool]:
    """Write the turntable layer ``final`` unless it already holds ``text``; a changed
    layer removes the frames rendered from the old one. Returns (path, changed)."""
    from pxr import Sdf

    old = final.read_text(encoding="utf-8") if final.exists() else None
    if old == text:
        return final, False
    for p in final.parent.iterdir():  # frames of another turntable under this name would be stale
        if re.fullmatch(rf"{re.escape(name)}\.\d+\.(exr|png)", p.name):
            p.unlink()
    atomic.write_text(final, text)
    cached = Sdf.Layer.Find(str(final))
    if cached is not None:  # an earlier call in this process opened the old text
        cached.Reload(force=True)
    return final, True


def _settings_path(stage) -> str | None:
    from pxr import UsdRender

    named = stage.GetMetadata("renderSettingsPrimPath")
    if named:
        return str(named)
    return next((str(p.GetPath()) for p in stage.Traverse() if p.IsA(UsdRender.Settings)), None)


# ----------------------------------------------------------------------------
# contact sheet and movie
# ----------------------------------------------------------------------------

def tile_size(width: int, height: int, tile: int = CONTACT_TILE) -> tuple[int, int]:
    """(w, h) of a contact-sheet tile: the frame shrunk so its longest side is at most ``tile``."""
    scale = min(1.0, tile / max(width, height))
    return max(1, round(width * scale)), max(1, round(height * scale))


def downscale(rgb: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    """(H, W, C) float32 linear → (h, w, C) at ``size`` = (w, h): a box filter
    (area average, no ringing at the silhouette), by OIIO."""
    import OpenImageIO as oiio

    src = oiio.ImageBuf(np.ascontiguousarray(rgb, dtype=np.float32))
    w, h = size
    out = oiio.ImageBufAlgo.resize(src, filtername="box", roi=oiio.ROI(0, w, 0, h, 0, 1, 0, rgb.shape[2]))
    if out.has_error:
        raise RuntimeError(f"downscale failed: {out.geterror()}")
    return np.asarray(out.get_pixels(oiio.FLOAT)).reshape(h, w, rgb.shape[2])


def contact_sheet(exr_paths, out_path: str | Path, columns: int = CONTACT_COLUMNS,
                  tile: int = CONTACT_TILE, view: str = DEFAULT_VIEW) -> Path:
    """A grid of the frames, ``columns`` per row in frame order, each shrunk to
    :func:`tile_size` in linear light and then display-encoded through ``view``
    (:func:`shading.colour.linear_to_display`); unused cells black.
    Written atomically as an 8-bit PNG."""
    from shading.colour import check_view, linear_to_display

    check_view(view)

    paths = list(exr_paths)
    if not paths:
        raise ValueError(f"{out_path}: no frames for a contact sheet")
    first = read_rgb(paths[0])
    tw, th = tile_size(first.shape[1], first.shape[0], tile)
    cols = max(1, min(columns, len(paths)))
    rows = -(-len(paths) // cols)
    sheet = np.zeros((rows * th, cols * tw, 3), np.uint8)
    for i, p in enumerate(paths):
        r, c = divmod(i, cols)
        sheet[r * th:(r + 1) * th, c * tw:(c + 1) * tw] = linear_to_display(downscale(read_rgb(p), (tw, th)),
                                                                            view=view)
    return image_io.write_png(out_path, sheet)


def read_rgb(path) -> np.ndarray:
    """(H, W, 3) float32: the R, G, B channels of an image found by name
    (a frame EXR may carry AOV channels beside them)."""
    pixels, spec = image_io.read_image(path)
    names = list(spec.channelnames)
    try:
        return pixels[..., [names.index(c) for c in ("R", "G", "B")]]
    except ValueError:
        raise ValueError(f"{path}: no R, G, B channels (has {', '.join(names)})") from None


def encoder():
    """The imageio-ffmpeg module when it and its ffmpeg binary are there, else (None, why)."""
    try:
        import imageio_ffmpeg
    except ImportError:
        return None, ("imageio-ffmpeg is not installed: pip install 'facerender[turntable]' "
                      "(or pip install -r requirements.txt)")
    try:
        imageio_ffmpeg.get_ffmpeg_exe()
    except RuntimeError as exc:
        return None, f"imageio-ffmpeg finds no ffmpeg binary ({exc})"
    return imageio_ffmpeg, ""


def write_mp4(exr_paths, out_path: str | Path, fps: float, view: str = DEFAULT_VIEW) -> Path:
    """Encode frames as H.264 / yuv420p MP4 at ``fps``, atomically. The frames
    are display-encoded from the EXRs through ``view``, as the PNG previews are (not
    read from the PNGs: a frame resumed after a crash may have its EXR but no PNG).
    Odd sizes get a black row/column (4:2:0 chroma needs even dimensions)."""
    from shading.colour import check_view, linear_to_display

    check_view(view)

    ffmpeg, why = encoder()
    if ffmpeg is None:
        raise RuntimeError(why)
    out_path = Path(out_path)
    frames = list(exr_paths)
    h, w = read_rgb(frames[0]).shape[:2]
    size = (w + w % 2, h + h % 2)
    with atomic.replacing(out_path) as tmp:
        writer = ffmpeg.write_frames(str(tmp), size, fps=fps, codec="libx264", pix_fmt_out="yuv420p",
                                     quality=None, macro_block_size=1,
                                     output_params=["-crf", str(MP4_CRF), "-movflags", "+faststart"])
        writer.send(None)
        for p in frames:
            rgb8 = np.pad(linear_to_display(read_rgb(p), view=view), ((0, size[1] - h), (0, size[0] - w), (0, 0)))
            writer.send(np.ascontiguousarray(rgb8))
        writer.close()
    return out_path


# ----------------------------------------------------------------------------
# the job
# ----------------------------------------------------------------------------

def shot_view(shot_path: Path) -> str:
    """The display view the turntable shot's render settings ask for (``facerender:view``,
    kept from a source shot's settings), else the default."""
    from pxr import Usd

    from pipeline.shot.settings import read_render_settings

    stage = Usd.Stage.Open(str(shot_path), Usd.Stage.LoadNone)
    return read_render_settings(Path(shot_path), stage)["facerender:view"]


def turntable(source: str | Path, output_dir: str | Path | None = None,
              options: TurntableOptions = TurntableOptions()) -> TurntableResult:
    """Author the turntable shot for ``source`` (a shot or an asset), render it
    with :func:`pipeline.render.frame_loop.render_shot` into ``output_dir`` (default
    ``renders/<name>``), then write ``<name>.contact.png`` and ``<name>.mp4``
    (skipped, with a note, when no encoder is installed)."""
    from pxr import Sdf

    from pipeline.render.frame_loop import RenderOptions, render_shot

    source = Path(source)
    out_dir = Path(output_dir) if output_dir is not None else Path("renders") / turntable_name(source, options.mode)
    shot_path, _ = author_turntable(source, out_dir, options)
    # An unchanged layer resumes: the renderer skips the frames that are complete.
    results = render_shot(shot_path, out_dir, RenderOptions(force=options.force, preview=True,
                                                             progress=options.progress, view=options.view))
    name = shot_path.stem
    exrs = tuple(r.path for r in results)
    view = options.view if options.view is not None else shot_view(shot_path)
    sheet = contact_sheet(exrs, out_dir / f"{name}.contact.png", options.columns, options.tile, view)
    movie, note = None, ""
    if options.movie:
        ffmpeg, note = encoder()
        if ffmpeg is not None:
            movie = write_mp4(exrs, out_dir / f"{name}.mp4", Sdf.Layer.FindOrOpen(str(shot_path)).framesPerSecond,
                              view)
    else:
        note = "not asked for"
    return TurntableResult(shot_path, exrs, sum(1 for r in results if not r.skipped),
                           sum(1 for r in results if r.skipped), sheet, movie, note)


__all__ = ["TurntableOptions", "TurntableResult", "turntable", "author_turntable", "author_lights",
           "head_turn_keys", "head_bound", "camera_distance", "orbit_positions", "contact_sheet",
           "downscale", "tile_size", "read_rgb", "write_mp4", "encoder", "parse_expression", "parse_resolution",
           "turntable_name", "shot_view", "MODES", "FRAMING"]
