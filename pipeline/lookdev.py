"""Lookdev contact sheets: one character under several HDRI environments, beside a grey and
a chrome ball, so that the lighting and the skin can be judged apart.

:func:`lookdev` writes, for a character asset (or a shot), one tile per environment onto
one sheet (``-o SHEET.png``); its working files go to ``SHEET.lookdev/`` beside it:

- ``<name>_turntable.usda``: the character framed from the front, its expressions held
  through its controls (:func:`pipeline.turntable.author_turntable`, one frame);
- ``<name>_<hdri>.usda`` per environment: sublayers that, deactivates every light it has
  (``active = false``) and adds the DomeLight :data:`DOME_PRIM` with the HDRI, at its own
  level (intensity 1) and orientation; the ordinary renderer
  (:func:`pipeline.render.frame_loop.render_shot`) renders it to ``<name>_<hdri>.0001.exr``;
- the balls (:func:`render_balls`): an 18 % grey diffuse ball and a perfect mirror, each
  seen by an orthographic camera turned as the shot's camera is, lit by the same dome
  emitter (:func:`pipeline.scene.emitters.emitter_dicts`), so they show what light reaches
  the face from where. They are rendered in a scene of their own, so they neither shadow
  nor reflect in the face.

A tile is the character (W × H), below it the grey and the chrome ball (W/2 square each),
below them the environment's name; the sheet holds :data:`COLUMNS` tiles a row, in the
order asked, through the display view (:func:`shading.colour.linear_to_display`), and is
written atomically. HDRIs are named as committed (``scenes/assets/hdri/<name>.exr``,
:func:`committed_hdris`) or given as a path; every one is checked
(:func:`pipeline.shot.environment.read_latlong`) before anything is written.
"""

from __future__ import annotations

import os
import tempfile
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from pipeline.output import atomic, image_io
from pipeline.shot.environment import read_latlong
from pipeline.turntable import TurntableOptions, author_turntable, downscale, read_rgb
from shading.colour import DEFAULT_VIEW

#: The committed environments (CC0; SOURCE.md and LICENSE.txt there).
HDRI_DIR = Path(__file__).resolve().parents[1] / "scenes" / "assets" / "hdri"
#: Where each tile shot puts its environment.
DOME_PRIM = "/Lookdev/Environment"
COLUMNS = 3
DEFAULT_RESOLUTION = 256
DEFAULT_SPP = 64
#: The balls: 18 % grey (a photographer's grey card) and a perfect mirror (Mitsuba's
#: ``conductor`` with ``material = "none"``: reflectance 1 at every angle).
GREY_ALBEDO = 0.18
#: Half the width an orthographic ball camera sees, in ball radii (a margin round the ball).
BALL_FRAME = 1.1
BALL_DEPTH = 8  # path depth of the ball renders: the mirror needs one bounce, grey a few


@dataclass(frozen=True)
class LookdevOptions:
    """hdris: environment names or paths (empty: every committed one). resolution:
    (width, height) of the character's render, pixels. spp: samples per pixel of
    character and balls. quality: ``preview`` or ``final`` (None: preview).
    expressions: (control, value) pairs held on the character. view: the sheet's display
    view (None: sRGB). force: re-render tiles already rendered. progress: a progress bar."""

    hdris: tuple[str, ...] = ()
    resolution: tuple[int, int] = (DEFAULT_RESOLUTION, DEFAULT_RESOLUTION)
    spp: int = DEFAULT_SPP
    quality: str | None = None
    expressions: tuple[tuple[str, float], ...] = ()
    view: str | None = None
    force: bool = False
    progress: bool = True


@dataclass(frozen=True)
class LookdevResult:
    sheet: Path
    tiles: tuple[str, ...]  # environment names, in sheet order
    shots: tuple[Path, ...]  # the tile shots


def committed_hdris() -> list[str]:
    """Names of the environments committed under :data:`HDRI_DIR`, sorted."""
    return sorted(p.stem for p in HDRI_DIR.glob("*.exr"))


def resolve_hdri(text: str) -> tuple[str, Path]:
    """(name, file) of ``--hdri text``: a committed name, else a path to a latlong image.
    A name that is neither is a FileNotFoundError listing the committed ones."""
    committed = HDRI_DIR / f"{text}.exr"
    if committed.is_file():
        return text, committed
    path = Path(text)
    if path.is_file():
        return path.stem, path
    raise FileNotFoundError(f"--hdri {text!r}: no such environment; give a file or one of "
                            f"{', '.join(committed_hdris()) or '(none committed)'} ({HDRI_DIR})")


def _relative(target: Path, start: Path) -> str:
    rel = os.path.relpath(Path(target).resolve(), Path(start).resolve())
    return rel if rel.startswith("..") else f"./{rel}"


def author_tile_shot(base: Path, out: Path, hdri: Path) -> bool:
    """Write ``out``: a layer over the shot ``base`` with its lights off and the latlong
    ``hdri`` as the DomeLight :data:`DOME_PRIM` (intensity 1, unrotated). Returns whether
    the file changed (an unchanged one keeps its rendered frame)."""
    from pxr import Sdf, Usd, UsdLux

    source = Usd.Stage.Open(str(base))
    lights = [p.GetPath() for p in source.Traverse() if p.HasAPI(UsdLux.LightAPI)]
    fd, tmp_name = tempfile.mkstemp(dir=out.parent, prefix=f".{out.stem}.tmp", suffix=".usda")
    os.close(fd)
    os.unlink(tmp_name)  # Sdf wants to create it
    try:
        layer = Sdf.Layer.CreateNew(tmp_name)
        root = source.GetRootLayer().pseudoRoot
        for key in ("startTimeCode", "endTimeCode", "framesPerSecond", "timeCodesPerSecond", "upAxis",
                    "metersPerUnit", "defaultPrim", "renderSettingsPrimPath"):
            if root.HasInfo(key):  # stage metadata is read from the root layer only
                layer.pseudoRoot.SetInfo(key, root.GetInfo(key))
        layer.subLayerPaths.append(_relative(base, out.parent))
        for path in lights:  # the environment alone lights a lookdev tile
            Sdf.CreatePrimInLayer(layer, path).active = False
        scope = Sdf.CreatePrimInLayer(layer, DOME_PRIM.rsplit("/", 1)[0])
        scope.specifier, scope.typeName = Sdf.SpecifierDef, "Scope"
        dome = Sdf.CreatePrimInLayer(layer, DOME_PRIM)
        dome.specifier, dome.typeName = Sdf.SpecifierDef, "DomeLight"
        Sdf.AttributeSpec(dome, "inputs:texture:file", Sdf.ValueTypeNames.Asset).default = \
            Sdf.AssetPath(_relative(hdri, out.parent))
        Sdf.AttributeSpec(dome, "inputs:texture:format", Sdf.ValueTypeNames.Token).default = "latlong"
        Sdf.AttributeSpec(dome, "inputs:intensity", Sdf.ValueTypeNames.Float).default = 1.0
        text = layer.ExportToString()
    finally:
        Path(tmp_name).unlink(missing_ok=True)
    if out.exists() and out.read_text(encoding="utf-8") == text:
        return False
    atomic.write_text(out, text)
    cached = Sdf.Layer.Find(str(out))
    if cached is not None:  # an earlier call in this process opened the old text
        cached.Reload(force=True)
    return True


def _ball_sensor(mi, world_from_camera: np.ndarray, centre: np.ndarray, size: int, spp: int) -> dict:
    """An orthographic Mitsuba camera looking at the unit ball at ``centre`` along the
    shot camera's view axis (its world rotation from ``world_from_camera``, USD convention),
    seeing ±:data:`BALL_FRAME` radii; ``size`` pixels square."""
    from pipeline.scene.sensor import MITSUBA_FROM_USD_CAMERA

    u, _, vt = np.linalg.svd(world_from_camera[:3, :3])
    rotation = np.eye(4)
    rotation[:3, :3] = u @ vt
    to_world = rotation @ np.asarray(MITSUBA_FROM_USD_CAMERA, np.float64) @ np.diag(
        [BALL_FRAME, BALL_FRAME, 1.0, 1.0])
    to_world[:3, 3] = centre + rotation[:3, 2] * 3.0  # 3 radii back along the camera's +Z
    return {"type": "orthographic", "to_world": mi.ScalarTransform4f(to_world),
            "film": {"type": "hdrfilm", "width": size, "height": size, "pixel_format": "rgb",
                     "rfilter": {"type": "box"}},
            "sampler": {"type": "independent", "sample_count": spp}}


def render_balls(shot, size: int, spp: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """(grey, chrome): (size, size, 3) float32 linear renders of the grey and the chrome
    ball (radius 1) under the shot's DomeLight, seen as the shot's camera sees at its
    first frame; black outside the balls (the environment is hidden from camera rays,
    as in the shot's own frames). Each ball is alone in its scene: neither reflects the
    other. ``shot``: a :class:`pipeline.shot.data.Shot`."""
    from pipeline.scene.emitters import emitter_dicts, mitsuba_form

    emitters = emitter_dicts(shot)
    envs = {key: d for (key, d), light in zip(emitters.items(), shot.lights) if mitsuba_form(light) == "envmap"}
    if not envs:
        raise ValueError(f"{shot.path}: no DomeLight to light the lookdev balls")
    import mitsuba as mi

    camera = shot.camera.world_from_camera[0]
    bsdfs = ({"type": "diffuse", "reflectance": {"type": "rgb", "value": [GREY_ALBEDO] * 3}},
             {"type": "conductor", "material": "none"})
    images = []
    for bsdf in bsdfs:
        scene = mi.load_dict({
            "type": "scene", **envs,
            "integrator": {"type": "path", "max_depth": BALL_DEPTH, "hide_emitters": True},
            "ball": {"type": "sphere", "center": [0.0, 0.0, 0.0], "radius": 1.0, "bsdf": bsdf},
            "view": _ball_sensor(mi, camera, np.zeros(3), size, spp),
        })
        images.append(np.array(mi.render(scene, seed=seed, spp=spp), dtype=np.float32)[..., :3])
    return images[0], images[1]


def _label(text: str, width: int, height: int) -> np.ndarray:
    """(height, width, 3) float32: ``text`` in white on black (OpenImageIO's own font)."""
    import OpenImageIO as oiio

    buf = oiio.ImageBuf(oiio.ImageSpec(width, height, 3, "float"))
    oiio.ImageBufAlgo.render_text(buf, max(1, width // 2), height - max(1, height // 4), text,
                                  max(6, int(height * 0.75)), "", (1.0, 1.0, 1.0), alignx="center")
    return np.asarray(buf.get_pixels(oiio.FLOAT), np.float32).reshape(height, width, 3)


def compose_tile(face: np.ndarray, grey: np.ndarray, chrome: np.ndarray, name: str) -> np.ndarray:
    """(H + W/2 + label, W, 3) float32 linear: the character over the two balls over the name."""
    w = face.shape[1]
    ball = w // 2
    balls = np.zeros((ball, w, 3), np.float32)
    for i, img in enumerate((grey, chrome)):
        balls[:, i * ball:(i + 1) * ball] = img if img.shape[0] == ball else downscale(img, (ball, ball))
    label_h = max(8, w // 12)
    return np.concatenate([face[..., :3], balls, _label(name, w, label_h)], axis=0)


def sheet_layout(count: int, columns: int = COLUMNS) -> tuple[int, int]:
    """(rows, columns) of a sheet of ``count`` tiles."""
    cols = max(1, min(columns, count))
    return -(-count // cols), cols


def write_sheet(tiles: list[np.ndarray], out: Path, view: str = DEFAULT_VIEW) -> Path:
    """The tiles (equal sizes, linear) on one 8-bit PNG through ``view``, atomically; unused cells black."""
    from shading.colour import linear_to_display

    rows, cols = sheet_layout(len(tiles))
    th, tw = tiles[0].shape[:2]
    sheet = np.zeros((rows * th, cols * tw, 3), np.uint8)
    for i, tile in enumerate(tiles):
        r, c = divmod(i, cols)
        sheet[r * th:(r + 1) * th, c * tw:(c + 1) * tw] = linear_to_display(tile, view=view)
    return image_io.write_png(out, sheet)


def _environments(options: LookdevOptions) -> list[tuple[str, Path]]:
    """The (name, file) of every environment asked for, each checked as a latlong image."""
    names = options.hdris or tuple(committed_hdris())
    if not names:
        raise FileNotFoundError(f"no HDRI given and none committed in {HDRI_DIR}")
    envs = [resolve_hdri(n) for n in names]
    seen = [n for n, _ in envs]
    if len(set(seen)) != len(seen):
        raise ValueError(f"--hdri: the environments {', '.join(seen)} name one twice")
    for text, (_, path) in zip(names, envs):
        read_latlong(f"--hdri {text}", DOME_PRIM, path)  # a bad HDRI is refused before anything renders
    return envs


def lookdev(source: str | Path, sheet: str | Path, options: LookdevOptions = LookdevOptions()) -> LookdevResult:
    """Render ``source`` (a character asset or a shot) under each environment of
    ``options.hdris`` and write the contact sheet ``sheet`` (see the module doc)."""
    from tqdm import tqdm

    from pipeline.render.frame_loop import RenderOptions, render_shot
    from pipeline.shot.reader import read_shot
    from shading.colour import check_view

    source, sheet = Path(source), Path(sheet)
    view = check_view(options.view) if options.view is not None else DEFAULT_VIEW
    if options.spp < 1:
        raise ValueError(f"--spp must be at least 1, got {options.spp}")
    envs = _environments(options)
    work = sheet.parent / f"{sheet.stem}.lookdev"
    base, base_changed = author_turntable(source, work, TurntableOptions(
        frames=1, resolution=options.resolution, spp=options.spp, expressions=options.expressions))
    render = RenderOptions(force=False, preview=False, progress=False, aovs=(), denoise=False,
                           quality=options.quality or "preview")
    tiles, shots = [], []
    bar = tqdm(total=len(envs), desc=f"lookdev {source.stem}", unit="tile", disable=not options.progress,
               dynamic_ncols=True)
    try:
        for name, path in envs:
            shot_path = work / f"{base.stem.removesuffix('_turntable')}_{name}.usda"
            changed = author_tile_shot(base, shot_path, path)
            # a changed layer (or base: another expression, size) must not resume an old frame
            (result,) = render_shot(shot_path, work, replace(render, force=options.force or base_changed or changed))
            shot = read_shot(shot_path)
            ball = max(1, options.resolution[0] // 2)
            grey, chrome = render_balls(shot, ball, options.spp, seed=shot.seed)
            tiles.append(compose_tile(read_rgb(result.path), grey, chrome, name))
            shots.append(shot_path)
            bar.update(1)
    finally:
        bar.close()
    return LookdevResult(write_sheet(tiles, sheet, view), tuple(n for n, _ in envs), tuple(shots))


def parse_hdris(values) -> tuple[str, ...]:
    """``--hdri`` values, each a name, a path, or a comma-separated list of them. A value that
    names nothing (``--hdri ""``, ``--hdri ,``: an empty shell variable) is a ValueError, not
    the default of every committed environment."""
    out = []
    for v in values or ():
        parts = [part.strip() for part in v.split(",") if part.strip()]
        if not parts:
            raise ValueError(f"--hdri {v!r} names no environment")
        out += parts
    return tuple(out)


__all__ = ["LookdevOptions", "LookdevResult", "lookdev", "committed_hdris", "resolve_hdri", "author_tile_shot",
           "render_balls", "compose_tile", "write_sheet", "sheet_layout", "parse_hdris", "HDRI_DIR", "DOME_PRIM",
           "GREY_ALBEDO", "BALL_FRAME", "COLUMNS"]
