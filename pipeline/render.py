"""Render a shot: build the Mitsuba scene once, then per frame write the rig's
vertex positions and normals through ``mi.traverse`` parameters, ``update()``
once, render with ``seed = shot seed + frame`` and write the EXR atomically.

Frames whose EXR already decodes completely are skipped (a rerun resumes);
``force`` re-renders them.
"""

from __future__ import annotations

import socket
import time
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from rig import backend
from rig.rig import Rig
from pipeline import image_io
from pipeline.scene import build_scene
from pipeline.shot import Shot, ShotError, read_shot
from shading.colour import linear_to_display, working_chromaticities

# Frames evaluated by the rig in one batch: large enough to amortise the
# kernel launch, small enough that (F, N, 3) stays a few MB.
RIG_BATCH = 16


@dataclass(frozen=True)
class RenderOptions:
    """Overrides of the shot's own settings (None = keep the shot's)."""

    frames: tuple[int, int] | None = None
    width: int | None = None
    height: int | None = None
    spp: int | None = None
    force: bool = False
    preview: bool = True
    progress: bool = True


@dataclass(frozen=True)
class FrameResult:
    frame: int
    path: Path
    skipped: bool
    seconds: float


def parse_frame_range(text: str) -> tuple[int, int]:
    """'12' or '1-48' → (first, last) inclusive; nonsense is a ValueError."""
    parts = text.strip().split("-")
    try:
        if len(parts) == 1:
            first = last = int(parts[0])
        elif len(parts) == 2:
            first, last = int(parts[0]), int(parts[1])
        else:
            raise ValueError
    except ValueError:
        raise ValueError(f"frame range '{text}' is not 'N' or 'FIRST-LAST'") from None
    if last < first:
        raise ValueError(f"frame range '{text}' ends before it starts")
    return first, last


def frame_path(out_dir: Path, shot_name: str, frame: int, ext: str = "exr") -> Path:
    return out_dir / f"{shot_name}.{frame:04d}.{ext}"


def apply_options(shot: Shot, opts: RenderOptions) -> Shot:
    changes = {}
    if opts.frames is not None:
        first, last = opts.frames
        if first < shot.frame_start or last > shot.frame_end:
            raise ShotError(f"{shot.path}: frames {first}-{last} are outside the shot's range "
                            f"{shot.frame_start}-{shot.frame_end}")
        # Camera samples are per shot frame; keep the slice that matches.
        cam = shot.camera
        sl = slice(first - shot.frame_start, last - shot.frame_start + 1)
        changes.update(frame_start=first, frame_end=last,
                       camera=replace(cam, world_from_camera=cam.world_from_camera[sl]))
    for name in ("width", "height", "spp"):
        value = getattr(opts, name)
        if value is not None:
            if value < 1:
                raise ValueError(f"--{name} must be at least 1, got {value}")
            changes[name] = value
    return replace(shot, **changes) if changes else shot


def render_shot(shot_path: str | Path, output_dir: str | Path | None = None,
                options: RenderOptions = RenderOptions()) -> list[FrameResult]:
    """Render every frame of a shot (or ``options.frames``) to
    ``output_dir/<shot>.####.exr`` (+ ``.png`` previews). Returns one result per frame."""
    shot = apply_options(read_shot(shot_path), options)
    out_dir = Path(output_dir) if output_dir is not None else Path("renders") / shot.name
    out_dir.mkdir(parents=True, exist_ok=True)

    frames = shot.frames
    todo = [f for f in frames if options.force or not image_io.image_is_complete(frame_path(out_dir, shot.name, f))]
    results = [FrameResult(f, frame_path(out_dir, shot.name, f), True, 0.0) for f in frames if f not in todo]
    if not todo:
        return results

    rig = Rig.from_usd(shot.stage)
    handle = build_scene(shot, rig)
    bar = _progress(len(todo), shot.name, options.progress)
    try:
        for start in range(0, len(todo), RIG_BATCH):
            batch = todo[start:start + RIG_BATCH]
            geometry = rig.evaluate(np.asarray(batch, dtype=np.float64), space="world")
            for i, frame in enumerate(batch):
                t0 = time.perf_counter()
                handle.set_frame(geometry, i, frame - shot.frame_start)
                rgba = handle.render(seed=shot.seed + frame)
                path = frame_path(out_dir, shot.name, frame)
                seconds = time.perf_counter() - t0
                image_io.write_exr(path, rgba, _metadata(shot, frame, seconds))
                if options.preview:
                    image_io.write_png(frame_path(out_dir, shot.name, frame, "png"),
                                       linear_to_display(rgba[..., :3]))
                results.append(FrameResult(frame, path, False, seconds))
                bar.update(1)
    finally:
        bar.close()
    return sorted(results, key=lambda r: r.frame)


def _metadata(shot: Shot, frame: int, seconds: float) -> dict:
    import mitsuba as mi

    from pipeline import __version__

    return {
        "framesPerSecond": shot.fps,
        "chromaticities": working_chromaticities(),
        "capDate": time.strftime("%Y:%m:%d %H:%M:%S"),
        "Software": f"facerender {__version__} (Mitsuba {mi.__version__}, {backend.MITSUBA_VARIANT})",
        "HostComputer": socket.gethostname(),
        "facerender:shot": str(shot.path),
        "facerender:frame": int(frame),
        "facerender:spp": int(shot.spp),
        "facerender:seed": int(shot.seed + frame),
        "facerender:renderSeconds": float(round(seconds, 4)),
    }


class _NoProgress:
    def update(self, n):
        pass

    def close(self):
        pass


def _progress(total: int, name: str, enabled: bool):
    if not enabled:
        return _NoProgress()
    from tqdm import tqdm

    return tqdm(total=total, desc=f"render {name}", unit="frame", dynamic_ncols=True)


__all__ = ["RenderOptions", "FrameResult", "render_shot", "parse_frame_range", "frame_path"]
