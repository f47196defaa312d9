"""The shot's camera, read from ``UsdGeom.Camera`` at every frame of the shot.

Lens lengths stay in USD's tenths of a scene unit; how they become a Mitsuba
sensor (and every convention on the way) is :mod:`pipeline.scene.sensor`'s.
"""

from __future__ import annotations

import math
import warnings
from pathlib import Path

import numpy as np
from pxr import Sdf, Usd, UsdGeom

from pipeline.shot.data import Camera, shot_error
from pipeline.shot.settings import named_or_first
from pipeline.shot.values import finite_number, typed_value, world_transforms

def horizontal_fov(focal_length, horizontal_aperture):
    """Horizontal field of view in degrees. Both inputs in the same unit (USD:
    tenths of a scene unit), scalars or (F,) arrays."""
    return np.degrees(2.0 * np.arctan(0.5 * np.asarray(horizontal_aperture) / np.asarray(focal_length)))

def read_camera(path: Path, stage: Usd.Stage, wanted: Sdf.Path | None, frames: np.ndarray,
                times: np.ndarray | None = None) -> Camera:
    """The camera at each of ``frames`` (shot frames, for messages), sampled at ``times``
    (their stage time codes, :meth:`pipeline.shot.data.Shot.time_codes`; default: the frames)."""
    prim = named_or_first(path, stage, wanted, UsdGeom.Camera, "the render settings' camera")
    if prim is None:
        raise shot_error(path, "/", "no UsdGeom.Camera in the shot")
    where = prim.GetPath()
    cam = UsdGeom.Camera(prim)
    if typed_value(path, prim, cam.GetProjectionAttr()) not in (None, UsdGeom.Tokens.perspective):
        raise shot_error(path, where, f"projection '{cam.GetProjectionAttr().Get()}' is not supported")
    for attr in (cam.GetHorizontalApertureOffsetAttr(), cam.GetVerticalApertureOffsetAttr()):
        if typed_value(path, prim, attr):
            warnings.warn(f"{path}: {where}: {attr.GetName()} = {attr.Get()} (lens shift) is not rendered; "
                          "the image stays centred")
    times = [Usd.TimeCode(float(t)) for t in (frames if times is None else times)]
    world_from_camera = world_transforms(path, prim, times)

    def per_frame(attr, fallback: float) -> np.ndarray:
        return np.array([finite_number(path, prim, attr, t, fallback) for t in times], dtype=np.float64)

    # Lens lengths stay in USD's tenths of a scene unit; pipeline/scene/sensor.py converts.
    focal = per_frame(cam.GetFocalLengthAttr(), 50.0)
    h_ap = per_frame(cam.GetHorizontalApertureAttr(), 20.955)
    f_stop = per_frame(cam.GetFStopAttr(), 0.0)
    focus = per_frame(cam.GetFocusDistanceAttr(), 0.0)
    for name, values, ok, rule in (
            ("focalLength", focal, focal > 0, "must be positive"),
            ("horizontalAperture", h_ap, h_ap > 0, "must be positive"),
            ("fStop", f_stop, f_stop >= 0, "must be 0 (no depth of field) or positive"),
            ("focusDistance", focus, focus >= 0, "must be 0 (unset) or positive")):
        if not np.all(ok):
            i = int(np.argmin(ok))
            raise shot_error(path, where, f"{name} = {values[i]:g} at frame {frames[i]:g} {rule}")
    # Mitsuba's perspective sensors take 0 < fov < 180 degrees, in float32.
    fov = np.float32(horizontal_fov(focal, h_ap))
    bad = ~((fov > 0) & (fov < 180))
    if np.any(bad):
        i = int(np.argmax(bad))
        raise shot_error(path, where, f"focalLength {focal[i]:g} and horizontalAperture {h_ap[i]:g} at frame "
                                      f"{frames[i]:g} give a field of view of {float(fov[i]):g}°; it must be "
                                      "between 0° and 180°")
    if np.any((f_stop > 0) & (focus <= 0)):
        warnings.warn(f"{path}: {where}: fStop is set but focusDistance is 0 on some frames; "
                      "those frames render without depth of field")
    clip_attr = cam.GetClippingRangeAttr()
    clips = []
    for f, t in zip(frames, times):
        clip = typed_value(path, prim, clip_attr, t)
        near, far = (0.1, 1e6) if clip is None else (float(clip[0]), float(clip[1]))  # UsdGeom's fallback
        if not (math.isfinite(near) and math.isfinite(far) and 0 < near < far):
            raise shot_error(path, where, f"clippingRange = ({near:g}, {far:g}) at frame {f:g} must be "
                                          "(near, far) with 0 < near < far, both finite")
        clips.append((near, far))
    if len(set(clips)) > 1:
        warnings.warn(f"{path}: {where}: an animated clippingRange is not supported; the first frame's is used")
    near, far = clips[0]
    fov_x = float(horizontal_fov(focal[0], h_ap[0]))
    shutter_open, shutter_close = read_shutter(path, prim, frames, times)
    return Camera(str(where), np.stack(world_from_camera), fov_x, float(near), float(far),
                  focal, h_ap, f_stop, focus, shutter_open, shutter_close)


def read_shutter(path: Path, prim: Usd.Prim, frames, times: list) -> tuple[np.ndarray, np.ndarray]:
    """``shutter:open`` and ``shutter:close`` of camera ``prim`` at each of ``times``
    (``Usd.TimeCode``s of ``frames``, shot frames for messages): (F,) float64 each, time codes
    relative to the frame's own (UsdGeom's fallbacks 0 and 0: closed). Each must be finite
    and close >= open (ShotError naming the value and the frame)."""
    cam = UsdGeom.Camera(prim)
    opens = np.array([finite_number(path, prim, cam.GetShutterOpenAttr(), t, 0.0) for t in times], np.float64)
    closes = np.array([finite_number(path, prim, cam.GetShutterCloseAttr(), t, 0.0) for t in times], np.float64)
    bad = closes < opens
    if np.any(bad):
        i = int(np.argmax(bad))
        raise shot_error(path, prim.GetPath(), f"shutter:close = {closes[i]:g} is before shutter:open = "
                                               f"{opens[i]:g} at frame {frames[i]:g}; the shutter closes after "
                                               "it opens (offsets in time codes from the frame)")
    return opens, closes



__all__ = ["read_camera", "read_shutter", "horizontal_fov"]
