"""The shot's USD camera as a Mitsuba sensor, and its per-frame parameter writes.

Conventions (the only place they are written down):

- **Frame.** USD cameras look down -Z with +Y up and +X to the image's right;
  Mitsuba's look down +Z with +Y up and +X to the image's *left*. The two differ
  by a half turn about Y, :data:`MITSUBA_FROM_USD_CAMERA`, applied on the right:
  ``to_world = world_from_camera @ MITSUBA_FROM_USD_CAMERA``.
- **Lens units** (UsdGeom, "Units of Measure for Camera Properties"):
  ``focalLength`` and ``horizontalAperture`` are in *tenths of a scene unit*
  (mm on a cm stage; GfCamera's ``FOCAL_LENGTH_UNIT``), ``focusDistance`` and
  ``clippingRange`` in scene units, ``fStop`` is unitless.
- **Field of view**: ``fov_x = 2 atan(horizontalAperture / (2 focalLength))``
  (a ratio, so the tenths cancel), fitted to the image width (``fov_axis="x"``):
  with the horizontal aperture kept, the vertical one follows the image aspect.
- **Depth of field**: a thin lens when ``fStop > 0`` and ``focusDistance > 0``,
  with ``aperture_radius = (focalLength / 10) / (2 fStop)`` in scene units (the
  entrance pupil's radius) and ``focus_distance = focusDistance``. Otherwise a
  pinhole (``perspective``).

Mitsuba 3.9.1 parameter keys (from ``mi.traverse`` of a loaded scene):
``sensor.to_world``, ``sensor.x_fov`` (degrees), ``sensor.focus_distance``,
``sensor.aperture_radius`` (the last two only on ``thinlens``).
"""

from __future__ import annotations

import numpy as np

from pipeline.shot.camera import horizontal_fov
from pipeline.shot.data import Camera, Shot
from rig import backend

# Half turn about Y: Mitsuba camera local frame -> USD's (see module docstring).
MITSUBA_FROM_USD_CAMERA = np.diag([-1.0, 1.0, -1.0, 1.0])

# USD lens lengths are in tenths of a scene unit.
LENS_UNIT = 0.1

# Mitsuba's thinlens rejects a zero aperture (it warns and clamps): frames of
# an animated fStop that pass through 0 get this radius, in scene units.
MIN_APERTURE_RADIUS = 1e-7

KEY_TO_WORLD = "sensor.to_world"
KEY_FOV = "sensor.x_fov"
KEY_FOCUS_DISTANCE = "sensor.focus_distance"
KEY_APERTURE_RADIUS = "sensor.aperture_radius"


def _mitsuba():
    """mitsuba, with the project's variant if none is set yet (so these dicts
    can be built and checked outside :func:`pipeline.scene.build.build_scene`)."""
    import mitsuba as mi

    if mi.variant() is None:
        mi.set_variant(backend.MITSUBA_VARIANT)
    return mi


def has_depth_of_field(camera: Camera) -> bool:
    """True when any frame asks for a thin lens (fStop > 0 and focusDistance > 0)."""
    return bool(np.any(_dof_frames(camera)))


def _dof_frames(camera: Camera) -> np.ndarray:
    return (camera.f_stop > 0) & (camera.focus_distance > 0)


def aperture_radius(camera: Camera) -> np.ndarray:
    """(F,) float64 thin-lens aperture radius, scene units; MIN_APERTURE_RADIUS
    where a frame has no depth of field."""
    dof = _dof_frames(camera)
    radius = np.full(len(camera.f_stop), MIN_APERTURE_RADIUS)
    radius[dof] = camera.focal_length[dof] * LENS_UNIT / (2.0 * camera.f_stop[dof])
    return np.maximum(radius, MIN_APERTURE_RADIUS)


def focus_distance(camera: Camera) -> np.ndarray:
    """(F,) float64 focus distance, scene units. Frames without a focus distance
    keep the largest one of the shot (their aperture is closed, so it is moot)."""
    dist = camera.focus_distance.astype(np.float64).copy()
    fallback = float(dist.max()) if dist.max() > 0 else 1.0
    dist[dist <= 0] = fallback
    return dist


def sensor_to_world(camera: Camera, frame_index: int) -> np.ndarray:
    """(4, 4) float64 Mitsuba ``to_world`` of frame ``frame_index`` (0 = the shot's first frame)."""
    return camera.world_from_camera[frame_index] @ MITSUBA_FROM_USD_CAMERA


def sensor_dict(shot: Shot) -> dict:
    """The Mitsuba sensor for the shot's camera at its first frame, *without*
    ``film`` and ``sampler`` (the caller adds those): ``perspective``, or
    ``thinlens`` when the camera has depth of field on any frame."""
    mi = _mitsuba()
    cam = shot.camera
    out = {
        "type": "perspective",
        "fov": float(horizontal_fov(cam.focal_length[0], cam.horizontal_aperture[0])),
        "fov_axis": "x",
        "near_clip": cam.near, "far_clip": cam.far,
        "to_world": mi.ScalarTransform4f(sensor_to_world(cam, 0)),
    }
    if has_depth_of_field(cam):
        out.update(type="thinlens", aperture_radius=float(aperture_radius(cam)[0]),
                   focus_distance=float(focus_distance(cam)[0]))
    return out


def _varies(values: np.ndarray) -> bool:
    return bool(np.any(values != values[0]))


def camera_updates(shot: Shot, frame_index: int) -> dict[str, np.ndarray | float]:
    """The sensor's ``mi.traverse`` values for frame ``frame_index`` (0 = the
    shot's first frame): ``sensor.to_world`` always ((4, 4) float64 matrix), and
    ``sensor.x_fov`` (degrees) / ``sensor.focus_distance`` /
    ``sensor.aperture_radius`` (scene units) only when they change over the
    shot. Plain numbers; the scene handle converts and writes only what changed."""
    cam = shot.camera
    out: dict[str, np.ndarray | float] = {KEY_TO_WORLD: sensor_to_world(cam, frame_index)}
    fov = horizontal_fov(cam.focal_length, cam.horizontal_aperture)
    if _varies(fov):
        out[KEY_FOV] = float(fov[frame_index])
    if has_depth_of_field(cam):
        for key, values in ((KEY_FOCUS_DISTANCE, focus_distance(cam)), (KEY_APERTURE_RADIUS, aperture_radius(cam))):
            if _varies(values):
                out[key] = float(values[frame_index])
    return out


__all__ = ["MITSUBA_FROM_USD_CAMERA", "sensor_dict", "camera_updates", "horizontal_fov", "aperture_radius",
           "focus_distance", "has_depth_of_field", "sensor_to_world"]
