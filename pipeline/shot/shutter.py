"""Motion blur from the camera's shutter: the time codes a frame is sampled at, and how
its samples per pixel are split across them (:class:`pipeline.shot.data.Motion`).

USD's ``UsdGeom.Camera`` says when the shutter is open: ``shutter:open`` and
``shutter:close`` are offsets in time codes from the frame's own time code (both 0 by
default: closed, a sharp frame). Mitsuba 3 has no deforming motion blur (its sensor's
shutter moves nothing in the scene), so a frame whose shutter is open is rendered as
N sharp *sub-frame passes*: the shutter [open, close] is cut into N equal slices, pass k
is the whole scene (rig, character transforms, camera, lights) at the centre of slice k,
rendered with its share of the frame's samples and a seed of its own, and the passes are
averaged (:mod:`pipeline.scene.motion_blur`). That is the box shutter integrated by the
midpoint rule: exact for motion linear within a slice, and the error of a curved path
falls as 1/N².

Samples: the shot's spp is split over the passes, ``spp // N`` each and one more for the
first ``spp % N`` (the total stays the shot's spp). Each pass still weighs 1/N, its slice's
share of the open time, so the time filter stays a box whatever the remainder (weighting
by samples would lean towards the first slices); with N dividing spp the two are the same.
A frame cannot have more passes than samples: N is at most spp (a warning says so).

Besides the passes, a frame is sampled once at the shutter's centre, (open + close) / 2,
for the layers that must not be averaged (depth, position, ids: see the scene module);
for odd N that is the middle pass itself, for even N one more sample.

Everything here is read once, before the first frame: the camera and the lights are
sampled at every sub-frame time code through :func:`pipeline.shot.camera.read_camera`
and :func:`pipeline.shot.lights.read_lights`, with their checks.
"""

from __future__ import annotations

import warnings
from dataclasses import replace

import numpy as np
from pxr import Sdf

from pipeline.shot.camera import read_camera
from pipeline.shot.data import Camera, Motion, Shot, shot_error
from pipeline.shot.lights import read_lights
from pipeline.shot.settings import MAX_MOTION_SAMPLES

# Sub-frame passes of a frame whose shutter is open when facerender:motionSamples is not set.
DEFAULT_MOTION_SAMPLES = 8
# Pass k of a frame renders with seed (frame seed + k · PASS_SEED_STRIDE) mod 2**32: pass 0
# keeps the frame's own seed, and a pass's seed is another frame's only 2**24 frames away.
PASS_SEED_STRIDE = 1 << 24
SETTING = "facerender:motionSamples"


def pass_offsets(shutter_open: float, shutter_close: float, passes: int) -> np.ndarray:
    """(passes,) float64 time-code offsets from the frame of its sub-frame passes: the
    centres of ``passes`` equal slices of [shutter_open, shutter_close]."""
    k = np.arange(passes, dtype=np.float64)
    return shutter_open + (k + 0.5) / passes * (shutter_close - shutter_open)


def split_samples(total: int, parts: int) -> tuple[int, ...]:
    """``total`` samples over ``parts`` passes: ``total // parts`` each, one more for the
    first ``total % parts``. Sums to ``total``; a pass gets 0 only when total < parts."""
    base, extra = divmod(int(total), int(parts))
    return tuple(base + (1 if k < extra else 0) for k in range(parts))


def pass_seed(frame_seed: int, k: int) -> int:
    """The sampler seed of sub-frame pass ``k`` of a frame rendered with ``frame_seed``."""
    return (int(frame_seed) + int(k) * PASS_SEED_STRIDE) % 2**32


def shutter_angle(shutter_open: float, shutter_close: float, time_codes_per_frame: float) -> float:
    """The shutter as a film camera's angle, degrees: the open share of a frame × 360
    (180° is open for half the frame)."""
    return float((shutter_close - shutter_open) / time_codes_per_frame * 360.0)


def shutter_of(camera: Camera) -> tuple[np.ndarray, np.ndarray]:
    """(open, close), (F,) float64 each: the camera's shutter at every frame (0, 0 when unread)."""
    n = len(camera.focal_length)
    opens = np.zeros(n) if camera.shutter_open is None else np.asarray(camera.shutter_open, np.float64)
    closes = np.zeros(n) if camera.shutter_close is None else np.asarray(camera.shutter_close, np.float64)
    return opens, closes


def motion_passes(shot: Shot, samples: int | None = None) -> int:
    """N, the sub-frame passes of a frame of ``shot`` whose shutter is open: ``samples``
    (``--motion-samples``), else the shot's ``facerender:motionSamples``, else
    :data:`DEFAULT_MOTION_SAMPLES`; at most the shot's spp (warned)."""
    if samples is not None and not 1 <= samples <= MAX_MOTION_SAMPLES:
        raise ValueError(f"--motion-samples {samples}: choose 1..{MAX_MOTION_SAMPLES}")
    wanted = samples if samples is not None else shot.motion_samples
    n = DEFAULT_MOTION_SAMPLES if wanted is None else int(wanted)
    if n > shot.spp:
        warnings.warn(f"{shot.path}: {shot.camera.path}: {n} motion samples but {shot.spp} samples per pixel; "
                      f"rendering {shot.spp} sub-frame passes of 1 sample (a pass needs a sample)")
        n = shot.spp
    return n


def with_motion(shot: Shot, samples: int | None = None) -> Shot:
    """``shot`` with :attr:`Shot.motion` for its current spp and ``samples`` (see
    :func:`motion_passes`): the sub-frame time codes of every frame and the camera and
    lights sampled at them (pxr, once). None when every frame's shutter is closed; a shot
    whose motion already holds these samples is returned as it is."""
    opens, closes = shutter_of(shot.camera)
    blurred = closes > opens
    if not blurred.any():
        return shot if shot.motion is None else replace(shot, motion=None)
    n = motion_passes(shot, samples)
    offsets = np.stack([pass_offsets(o, c, n) for o, c in zip(opens, closes)])
    centre = n // 2 if n % 2 else n
    if centre == n:  # even N: no pass sits at the centre of the shutter
        offsets = np.concatenate([offsets, 0.5 * (opens + closes)[:, None]], axis=1)
    frame_codes = shot.time_codes(shot.frames)
    time_codes = frame_codes[:, None] + offsets
    spp = split_samples(shot.spp, n)
    old = shot.motion
    if old is not None and old.spp == spp and np.array_equal(old.time_codes, time_codes):
        return shot
    flat = time_codes.reshape(-1)
    sub_frames = flat / shot.time_codes_per_frame  # for messages: "at frame 3.125"
    with warnings.catch_warnings():
        # The frames' own read has said what it had to say about these prims.
        warnings.simplefilter("ignore")
        camera = read_camera(shot.path, shot.stage, Sdf.Path(shot.camera.path), sub_frames, flat)
        lights = tuple(read_lights(shot.path, shot.stage, sub_frames, flat))
    if [light.path for light in lights] != [light.path for light in shot.lights]:
        raise shot_error(shot.path, "/", "the lights at the sub-frame time codes are not the frames' lights")
    return replace(shot, motion=Motion(n, spp, centre, time_codes, blurred, camera, lights))


def motion_timeline(shot: Shot) -> Shot:
    """``shot`` with a camera and lights that hold the frames' samples followed by the
    sub-frames' (:func:`timeline_index`), so one index addresses either; ``shot`` itself
    when it has no motion."""
    m = shot.motion
    if m is None:
        return shot
    a, b = shot.camera, m.camera
    joined = {name: np.concatenate([getattr(a, name), getattr(b, name)])
              for name in ("world_from_camera", "focal_length", "horizontal_aperture", "f_stop", "focus_distance")}
    opens, closes = shutter_of(a)
    camera = replace(a, **joined, shutter_open=np.concatenate([opens, shutter_of(b)[0]]),
                     shutter_close=np.concatenate([closes, shutter_of(b)[1]]))
    lights = tuple(replace(la, world_from_light=np.concatenate([la.world_from_light, lb.world_from_light]))
                   for la, lb in zip(shot.lights, m.lights))
    return replace(shot, camera=camera, lights=lights)


def timeline_index(shot: Shot, frame_index: int, sample: int | None = None) -> int:
    """Index into :func:`motion_timeline`'s per-frame data: frame ``frame_index`` (0 = the
    shot's first frame) itself, or its sub-frame ``sample`` (0..M-1)."""
    if sample is None:
        return int(frame_index)
    return len(shot.frames) + int(frame_index) * shot.motion.samples + int(sample)


def shutter_header(shot: Shot, frame_index: int) -> dict:
    """EXR header attributes of frame ``frame_index``'s shutter (see pipeline.output.image_io)."""
    opens, closes = shutter_of(shot.camera)
    o, c = float(opens[frame_index]), float(closes[frame_index])
    blurred = shot.motion is not None and bool(shot.motion.blurred[frame_index])
    out = {"facerender:shutterOpen": o, "facerender:shutterClose": c,
           "facerender:shutterAngle": shutter_angle(o, c, shot.time_codes_per_frame),
           "facerender:motionSamples": shot.motion.passes if blurred else 1}
    if blurred:  # OpenEXR's standard expTime (OIIO's name for it), seconds
        out["ExposureTime"] = (c - o) / shot.time_codes_per_second
    return out


__all__ = ["with_motion", "motion_timeline", "timeline_index", "pass_offsets", "split_samples", "pass_seed",
           "shutter_angle", "shutter_of", "shutter_header", "motion_passes", "DEFAULT_MOTION_SAMPLES",
           "MAX_MOTION_SAMPLES", "PASS_SEED_STRIDE"]
