"""Which shots a job renders, with which frames and options, into which folders:
the shots named on the command line and TOML job files (:func:`read_job_file`)
become :class:`ShotJob` s (:func:`plan_jobs`), whichever way they are rendered.
"""

from __future__ import annotations

import tomllib
from collections.abc import Sequence
from dataclasses import dataclass, replace
from pathlib import Path

from pipeline.render.frame_loop import RenderOptions


@dataclass(frozen=True)
class ShotJob:
    """One shot of a job: where it is, where its frames go, with what options."""

    shot: Path
    out_dir: Path
    options: RenderOptions = RenderOptions()


_JOB_KEYS = {"output", "frames", "width", "height", "spp"}
_SHOT_KEYS = {"path", "output", "frames", "width", "height", "spp"}


def read_job_file(path: str | Path) -> list[dict]:
    """A TOML job file → per-shot dicts (path, output, frames, width, height, spp).

        output = "renders"              # optional: each shot goes to <output>/<shot name>
        frames = "1-48"                 # optional defaults for every shot
        spp = 16
        [[shot]]
        path = "scenes/default.usda"    # relative to the job file
        frames = "1-48x2"               # per-shot values win over the defaults
        output = "renders/default"      # this shot's exact folder

    Unknown keys are errors naming the file and the key."""
    path = Path(path)
    try:
        data = tomllib.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise FileNotFoundError(f"{path}: job file not found") from None
    except tomllib.TOMLDecodeError as exc:
        raise ValueError(f"{path}: not a valid TOML job file: {exc}") from None
    base = path.parent
    unknown = set(data) - _JOB_KEYS - {"shot"}
    if unknown:
        raise ValueError(f"{path}: unknown key(s) {', '.join(sorted(unknown))} (known: "
                         f"{', '.join(sorted(_JOB_KEYS | {'shot'}))})")
    shots = data.get("shot")
    if not isinstance(shots, list) or not shots:
        raise ValueError(f"{path}: no [[shot]] entries")
    defaults = {k: v for k, v in data.items() if k != "shot"}
    out = []
    for i, entry in enumerate(shots):
        unknown = set(entry) - _SHOT_KEYS
        if unknown:
            raise ValueError(f"{path}: shot {i + 1}: unknown key(s) {', '.join(sorted(unknown))} "
                             f"(known: {', '.join(sorted(_SHOT_KEYS))})")
        if "path" not in entry:
            raise ValueError(f"{path}: shot {i + 1} has no 'path'")
        spec = {k: v for k, v in defaults.items() if k != "output"}
        spec.update({k: v for k, v in entry.items() if k != "output"})
        for k in ("width", "height", "spp"):
            if k in spec and (not isinstance(spec[k], int) or isinstance(spec[k], bool)):
                raise ValueError(f"{path}: shot {i + 1}: {k} = {spec[k]!r} is not a whole number")
        if "frames" in spec and not isinstance(spec["frames"], str):
            raise ValueError(f"{path}: shot {i + 1}: frames = {spec['frames']!r} must be a string like '1-48'")
        spec["path"] = base / entry["path"]
        if "output" in entry:
            spec["output"] = base / entry["output"]
        elif "output" in defaults:
            spec["output"] = base / defaults["output"] / Path(entry["path"]).stem
        out.append(spec)
    return out


def plan_jobs(inputs: Sequence[str | Path], output: str | Path | None, options: RenderOptions) -> list[ShotJob]:
    """Shots named on the command line (USD files and/or TOML job files) → ShotJobs.

    Folders: one shot and ``-o DIR``: DIR; several shots: DIR/<shot>; no -o:
    renders/<shot>. Options given on the command line (not None) win over a
    job file's values."""
    entries = []
    for item in inputs:
        item = Path(item)
        if item.suffix == ".toml":
            entries.extend(read_job_file(item))
        else:
            entries.append({"path": item})
    jobs, seen = [], {}
    for e in entries:
        shot = Path(e["path"])
        if "output" in e:
            out = Path(e["output"])
        elif output is not None:
            out = Path(output) if len(entries) == 1 else Path(output) / shot.stem
        else:
            out = Path("renders") / shot.stem
        key = (out.resolve(), shot.stem)
        if key in seen:
            raise ValueError(f"{shot} and {seen[key]} would both write {out}/{shot.stem}.####.exr")
        seen[key] = shot
        changes = {k: e[k] for k in ("frames", "width", "height", "spp") if k in e and getattr(options, k) is None}
        jobs.append(ShotJob(shot, out, replace(options, **changes)))
    return jobs


__all__ = ["ShotJob", "read_job_file", "plan_jobs"]
