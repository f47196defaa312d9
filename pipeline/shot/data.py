"""The plain data a shot is read into (:mod:`pipeline.shot.reader`), and the
error every reader raises. Nothing here imports ``pxr``'s API or any other
pipeline module: the Mitsuba side (:mod:`pipeline.scene`) and the readers
both build on these types.

Spaces and units: transforms are 4×4 float64 **column-vector** matrices
(``world_from_camera``, ``world_from_light``), one per frame of the shot;
lengths are in the stage's units, except the camera's lens lengths, which keep
USD's tenths of a scene unit (see :mod:`pipeline.scene.sensor`).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from pxr import Usd

    from shading.materials import Material

QUALITY_LEVELS = ("preview", "final")

# AOVs written beside the beauty when the shot names no render product.
DEFAULT_AOVS = ("albedo", "N", "Z", "P", "uv", "objectId", "materialId", "blush", "wrinkle")



class ShotError(ValueError):
    """A shot that cannot be rendered as written; the message names file, prim and value."""


@dataclass(frozen=True)
class Camera:
    """A perspective camera, per frame (F = the shot's frame count). The
    conventions and units are written down in :mod:`pipeline.scene.sensor`.

    world_from_camera: (F, 4, 4) float64 column-vector, USD camera convention
        (looks down -Z, +Y up).
    fov_x: horizontal field of view in degrees at the first frame.
    near, far: clipping range at the first frame, scene units.
    focal_length, horizontal_aperture: (F,) float64, tenths of a scene unit.
    f_stop: (F,) float64, unitless; 0 = no depth of field.
    focus_distance: (F,) float64, scene units; 0 = not set.
    shutter_open, shutter_close: (F,) float64 ``shutter:open`` / ``shutter:close``, time
        codes relative to each frame's own time code (open <= close; equal: closed, no
        motion blur); None: both 0 at every frame.
    """

    path: str
    world_from_camera: np.ndarray
    fov_x: float
    near: float
    far: float
    focal_length: np.ndarray
    horizontal_aperture: np.ndarray
    f_stop: np.ndarray
    focus_distance: np.ndarray
    shutter_open: np.ndarray | None = None
    shutter_close: np.ndarray | None = None


@dataclass(frozen=True)
class Light:
    """One light. ``kind`` is the UsdLux type name; ``rgb`` is
    ``colour * intensity * 2**exposure`` (times the colour temperature's
    colour) in linear Rec.709 at the shot's first frame: radiance for area and
    dome lights, irradiance for a DistantLight. ``inputs:normalize`` is *not*
    applied yet: it depends on the world-space size (:mod:`pipeline.scene.emitters`).

    world_from_light: (F, 4, 4) float64 column-vector, one per frame of the shot.
    params: light-local sizes in scene units at the first frame, by kind:
        all: ``normalize`` (bool);
        DistantLight: ``angle`` (degrees);
        SphereLight: ``radius``, ``treat_as_point`` and, when shaped by a
            ShapingAPI cone under 90°, ``cone_angle`` (degrees off the -Z axis)
            and ``cone_softness`` (0..1);
        RectLight: ``width``, ``height``; DiskLight: ``radius``;
        CylinderLight: ``radius``, ``length`` (along local X);
        DomeLight / DomeLight_1: ``texture`` (resolved file path or None),
        ``texture_format``, ``pole_axis`` ("Y" or "Z").
    """

    path: str
    kind: str
    world_from_light: np.ndarray
    rgb: tuple[float, float, float]
    params: dict = field(default_factory=dict)

    @property
    def animated(self) -> bool:
        """True when the light's transform changes over the shot."""
        return bool(np.any(self.world_from_light != self.world_from_light[0]))


@dataclass(frozen=True)
class Motion:
    """How the frames whose shutter is open are integrated over it (motion blur,
    :mod:`pipeline.shot.shutter`). F = the shot's frame count, M = samples per frame.

    passes: N, the sub-frame passes of a frame whose shutter is open; pass k is
        sampled at the centre of the k-th of N equal slices of [open, close].
    spp: (N,) samples per pixel of each pass (they add up to the shot's spp).
    centre: index (0..M-1) of the sample at the shutter's centre, (open + close) / 2:
        a pass when N is odd, else one more sample, M = N + 1, that renders no beauty.
    time_codes: (F, M) float64 stage time codes of each frame's samples (the passes,
        then the centre when it is not one of them); a row of a closed frame is unused.
    blurred: (F,) bool, the frames whose shutter is open.
    camera, lights: the shot's camera and lights sampled at every one of
        ``time_codes`` (F · M per-frame entries, frame i's sample j at i · M + j).
    """

    passes: int
    spp: tuple[int, ...]
    centre: int
    time_codes: np.ndarray
    blurred: np.ndarray
    camera: Camera
    lights: tuple[Light, ...]

    @property
    def samples(self) -> int:
        """M, the samples per frame (N passes and, for even N, the centre)."""
        return int(self.time_codes.shape[1])


@dataclass(frozen=True)
class Shot:
    """Everything the renderer needs from a shot file, resolved once.

    product_pattern: the render product's ``productName`` (frame tokens as in
        :func:`format_product`), or None when the shot names no product.
    aovs: AOV names to write beside the beauty, in the product's order
        (:data:`DEFAULT_AOVS` without a product).
    quality: one of :data:`QUALITY_LEVELS`; denoise: run the denoiser.
    view: the display view of the PNG previews (:func:`shading.colour.display_views`).
    subdivision_level: times each mesh is refined by its ``subdivisionScheme`` at render
        time (``facerender:subdivisionLevel``; 0: the control cage, as authored).
    characters: the SkelRoot paths, one rig each (:func:`rig.controls.load_rig`), in stage order.
    props: the meshes outside them (:mod:`pipeline.shot.props`), static or animated.
    curves: every BasisCurves prim (:mod:`pipeline.shot.curves`), hair bound to a character's skin too.
    motion_samples: ``facerender:motionSamples`` (sub-frame passes of a frame whose shutter
        is open), None when not authored (8).
    motion: the sub-frame samples of the frames whose camera shutter is open, once the
        job's spp and motion samples are known (:func:`pipeline.shot.shutter.with_motion`,
        which the renderer's ``apply_options`` calls; ``read_shot`` leaves it None);
        None when every frame's shutter is closed: every frame renders as one sharp pass.
    origin: where width, height and spp were set ("file: prim: attribute", or
        the option that overrode it), for messages about them.

    Frames and time (USD's rule: a time code is seconds × timeCodesPerSecond):
    frame ``f`` of the shot is the instant ``f / fps`` seconds, time code
    ``f · time_codes_per_second / fps`` (:meth:`time_code`); with
    timeCodesPerSecond = framesPerSecond (the common case) frame f is time code f.
    frame_start / frame_end are the stage's startTimeCode / endTimeCode in frames
    (the reader refuses a range whose ends fall between frames). The render loop's
    frame numbers, the EXR names, the seeds (seed + frame) and the rig, camera and
    light samples (at :meth:`time_code`) all follow this rule.
    """

    path: Path
    name: str
    stage: Usd.Stage  # kept for the rig's own one-time resolve step
    frame_start: int
    frame_end: int
    fps: float
    width: int
    height: int
    spp: int
    max_depth: int
    seed: int
    camera: Camera
    lights: tuple[Light, ...]
    materials: dict[str, Material]
    product_pattern: str | None = None
    aovs: tuple[str, ...] = DEFAULT_AOVS
    quality: str = "preview"
    denoise: bool = False
    view: str = "sRGB"
    subdivision_level: int = 0
    origin: dict[str, str] = field(default_factory=dict)
    time_codes_per_second: float = 24.0
    characters: tuple[str, ...] = ()
    props: tuple = ()  # of pipeline.shot.props.Prop (not imported: that reader imports this module)
    curves: tuple = ()  # of pipeline.shot.curves.Curves (likewise)
    motion_samples: int | None = None
    motion: Motion | None = None

    @property
    def frames(self) -> list[int]:
        return list(range(self.frame_start, self.frame_end + 1))

    @property
    def time_codes_per_frame(self) -> float:
        """timeCodesPerSecond / framesPerSecond: the time codes one frame spans."""
        return self.time_codes_per_second / self.fps

    def time_code(self, frame: float) -> float:
        """The stage time code of shot frame ``frame``."""
        return float(frame) * self.time_codes_per_second / self.fps  # (not · (tcps / fps): f · 24 / 30 rounds once)

    def time_codes(self, frames) -> np.ndarray:
        """(F,) float64 stage time codes of ``frames`` (shot frames)."""
        return np.asarray(frames, dtype=np.float64) * self.time_codes_per_second / self.fps



def shot_error(path, prim, what) -> ShotError:
    """The error for ``what`` is wrong with ``prim`` of the shot file ``path``."""
    return ShotError(f"{path}: {prim}: {what}")


__all__ = ["Shot", "Camera", "Light", "Motion", "ShotError", "shot_error", "QUALITY_LEVELS", "DEFAULT_AOVS"]
