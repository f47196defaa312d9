"""The shot's camera, read from ``UsdGeom.Camera`` at every frame of the shot.

Lens lengths stay in USD's tenths of a scene unit; how they become a Mitsuba
sensor (and every convention on the way) is :mod:`pipeline.scene.sensor`'s.
"""

from __future__ import annotations

import warnings
from pathlib import Path

import numpy as np
from pxr import Sdf, Usd, UsdGeom

from pipeline.shot.data import Camera, shot_error
from pipeline.shot.settings import named_or_first
from rig.transforms import from_usd_matrix

def horizontal_fov(focal_length, horizontal_aperture):
    """Horizontal field of view in degrees. Both inputs in the same unit (USD:
    tenths of a scene unit), scalars or (F,) arrays."""
    return np.degrees(2.0 * np.arctan(0.5 * np.asarray(horizontal_aperture) / np.asarray(focal_length)))

def read_camera(path: Path, stage: Usd.Stage, wanted: Sdf.Path | None, frames: np.ndarray) -> Camera:
    prim = named_or_first(path, stage, wanted, UsdGeom.Camera, "the render settings' camera")
    if prim is None:
        raise shot_error(path, "/", "no UsdGeom.Camera in the shot")
    where = prim.GetPath()
    cam = UsdGeom.Camera(prim)
    if cam.GetProjectionAttr().Get() not in (None, UsdGeom.Tokens.perspective):
        raise shot_error(path, where, f"projection '{cam.GetProjectionAttr().Get()}' is not supported")
    for attr in (cam.GetHorizontalApertureOffsetAttr(), cam.GetVerticalApertureOffsetAttr()):
        if attr.Get():
            warnings.warn(f"{path}: {where}: {attr.GetName()} = {attr.Get()} (lens shift) is not rendered; "
                          "the image stays centred")
    times = [Usd.TimeCode(float(t)) for t in frames]
    xf_cache = UsdGeom.XformCache()
    world_from_camera = []
    for t in times:
        xf_cache.SetTime(t)
        world_from_camera.append(from_usd_matrix(xf_cache.GetLocalToWorldTransform(prim)))

    def per_frame(attr, fallback: float) -> np.ndarray:
        values = [attr.Get(t) for t in times]
        return np.array([fallback if v is None else v for v in values], dtype=np.float64)

    # Lens lengths stay in USD's tenths of a scene unit; pipeline/scene/sensor.py converts.
    focal = per_frame(cam.GetFocalLengthAttr(), 50.0)
    h_ap = per_frame(cam.GetHorizontalApertureAttr(), 20.955)
    f_stop = per_frame(cam.GetFStopAttr(), 0.0)
    focus = per_frame(cam.GetFocusDistanceAttr(), 0.0)
    if not (np.all(focal > 0) and np.all(h_ap > 0)):
        raise shot_error(path, where, f"focalLength {focal.min()} and horizontalAperture {h_ap.min()} must be positive")
    if not (np.all(np.isfinite(f_stop)) and np.all(f_stop >= 0)):
        raise shot_error(path, where, f"fStop {f_stop.min()} must be 0 (no depth of field) or positive")
    if not (np.all(np.isfinite(focus)) and np.all(focus >= 0)):
        raise shot_error(path, where, f"focusDistance {focus.min()} must be 0 (unset) or positive")
    if np.any((f_stop > 0) & (focus <= 0)):
        warnings.warn(f"{path}: {where}: fStop is set but focusDistance is 0 on some frames; "
                      "those frames render without depth of field")
    gf = cam.GetCamera(times[0])
    near, far = gf.clippingRange.min, gf.clippingRange.max
    fov_x = float(horizontal_fov(focal[0], h_ap[0]))
    return Camera(str(where), np.stack(world_from_camera), fov_x, float(near), float(far),
                  focal, h_ap, f_stop, focus)



__all__ = ["read_camera", "horizontal_fov"]
