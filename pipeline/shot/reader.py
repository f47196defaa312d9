"""Read a USD shot once into plain Python data (:mod:`pipeline.shot.data`):
frame range, render settings and product (:mod:`pipeline.shot.settings`),
camera (:mod:`pipeline.shot.camera`), lights (:mod:`pipeline.shot.lights`)
the meshes outside the characters (:mod:`pipeline.shot.props`: props, sets, instances), the
curves, hair bound to the characters' skin too (:mod:`pipeline.shot.curves`), the
characters' SkelRoots, and the materials (:mod:`shading.material_reading`).

Nothing here is called per frame; after :func:`read_shot` the frame loop never
touches ``pxr``. Everything the shot asks for that facerender cannot do yet is
reported with a warning naming the prim, never dropped silently. How the
camera and the lights become Mitsuba objects is :mod:`pipeline.scene.sensor`'s and
:mod:`pipeline.scene.emitters`' business; this package only reads and validates.

Spaces and units: transforms are 4×4 float64 **column-vector** matrices
(``world_from_camera``, ``world_from_light``), one per frame of the shot,
converted from USD's row-vector form by :func:`rig.transforms.from_usd_matrix`;
lengths are in the stage's units, except the camera's lens lengths, which keep
USD's tenths of a scene unit (see :mod:`pipeline.scene.sensor`).
"""

from __future__ import annotations

import math
import warnings
from pathlib import Path

import numpy as np
from pxr import Usd

from pipeline.shot.camera import read_camera
from pipeline.shot.curves import read_curves
from pipeline.shot.data import DEFAULT_AOVS, Shot, ShotError, shot_error
from pipeline.shot.lights import read_lights
from pipeline.shot.limits import MAX_SEED
from pipeline.shot.props import read_props
from pipeline.shot.settings import read_render_product, read_render_settings
from rig.usd_import import find_skel_roots, open_stage
from shading.material_reading import MaterialError, read_materials


def read_shot(path: str | Path) -> Shot:
    """Resolve a shot file. Raises :class:`ShotError` for anything unrenderable."""
    path = Path(path)
    stage, _ = open_stage(path)
    fps, tcps = _rates(path, stage)
    first, last = _frame_range(path, stage, fps, tcps)
    frames = np.arange(first, last + 1, dtype=np.float64)
    times = frames * tcps / fps  # each frame's time code (Shot.time_codes)

    settings = read_render_settings(path, stage)
    product = read_render_product(path, stage, settings["product"], len(frames))
    width, height = product.get("resolution", settings["resolution"])
    origin = dict(settings["origin"])
    if "origin" in product:
        origin["width"] = origin["height"] = product["origin"]
    seed = settings["facerender:seed"]
    if seed + last > MAX_SEED:  # each frame renders with seed + frame, a 32-bit unsigned seed in Mitsuba
        raise shot_error(path, "/", f"facerender:seed {seed} + the last frame {last} is more than {MAX_SEED}")
    camera = read_camera(path, stage, product.get("camera", settings["camera"]), frames, times)
    lights = tuple(read_lights(path, stage, frames, times))
    if not lights:
        warnings.warn(f"{path}: the shot has no UsdLux lights; rendering with a dim grey environment")
    characters = find_skel_roots(stage)
    props = read_props(path, stage, times)
    curves = read_curves(path, stage, times)
    if not characters and not props and not curves:
        raise shot_error(path, "/", "nothing to render: no UsdSkel SkelRoot (character), no Mesh and no "
                         "BasisCurves in the shot")
    try:
        materials = read_materials(path, stage)
    except MaterialError as exc:  # shading does not know pipeline's error: the same message, as a ShotError
        raise ShotError(str(exc)) from None

    return Shot(
        path=path, name=path.stem, stage=stage,
        frame_start=first, frame_end=last, fps=fps, time_codes_per_second=tcps,
        width=width, height=height,
        spp=settings["facerender:samplesPerPixel"],
        max_depth=settings["facerender:maxDepth"],
        seed=seed, origin=origin,
        camera=camera, lights=lights, materials=materials, characters=characters, props=props, curves=curves,
        product_pattern=product.get("pattern"), aovs=product.get("aovs", DEFAULT_AOVS),
        quality=settings["facerender:quality"], denoise=settings["facerender:denoise"],
        view=settings["facerender:view"],
        subdivision_level=settings["facerender:subdivisionLevel"],
        motion_samples=settings["facerender:motionSamples"],
    )


def _rates(path: Path, stage: Usd.Stage) -> tuple[float, float]:
    """(framesPerSecond, timeCodesPerSecond) as the stage resolves them (an unauthored
    timeCodesPerSecond falls back to framesPerSecond, then 24); both must be positive."""
    fps, tcps = float(stage.GetFramesPerSecond()), float(stage.GetTimeCodesPerSecond())
    for name, value in (("framesPerSecond", fps), ("timeCodesPerSecond", tcps)):
        if not (math.isfinite(value) and value > 0):
            raise shot_error(path, "/", f"{name} = {value:g} must be a positive number")
    return fps, tcps


def _frame_range(path: Path, stage: Usd.Stage, fps: float, tcps: float) -> tuple[int, int]:
    """(first, last) frame of the shot: startTimeCode / endTimeCode in frames (time code ·
    fps / tcps), each a whole frame (a range end between two frames is an error: which of
    them was meant is a guess). No authored range: frame 1 alone, with a warning."""
    if not stage.HasAuthoredTimeCodeRange():
        warnings.warn(f"{path}: the stage has no startTimeCode/endTimeCode; rendering frame 1 only "
                      f"(time code {tcps / fps:g}); author the shot's range to render more")
        return 1, 1
    start, end = stage.GetStartTimeCode(), stage.GetEndTimeCode()
    if not (math.isfinite(start) and math.isfinite(end)) or end < start:
        raise shot_error(path, "/", f"time code range {start}..{end} makes no sense")
    ends = []
    for name, code in (("startTimeCode", start), ("endTimeCode", end)):
        frame = code * fps / tcps
        if abs(frame - round(frame)) > 1e-6 * max(1.0, abs(frame)):
            per = "" if tcps == fps else (f" (at timeCodesPerSecond {tcps:g} and framesPerSecond {fps:g} a frame "
                                          f"is every {tcps / fps:g} time codes, frame f at time code f·{tcps / fps:g})")
            raise shot_error(path, "/", f"{name} {code:g} is not on a whole frame{per}; "
                             f"start/end time codes must be whole frames, got {start:g}..{end:g}")
        ends.append(int(round(frame)))
    return ends[0], ends[1]


__all__ = ["read_shot"]
