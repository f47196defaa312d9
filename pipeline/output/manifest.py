"""The per-output-folder manifest: what was rendered, how, where and by whom.

``<output folder>/facerender.manifest.json`` records, per shot and per frame:
status (``done`` / ``failed`` / ``pending``), attempts, the worker that
rendered it, render seconds, the settings it was rendered with, the EXR's
SHA-256 and the frame's log file; and a short history of the jobs that wrote
into the folder. :func:`summarise` is what ``facerender status OUTDIR`` prints.

The EXR files stay the truth about what is done (a rerun checks that each one
decodes completely); the manifest is the record of how they came to be. Only
the job's driver process writes it (workers send results back), always
atomically (temporary name in the same folder, fsync, rename), so a killed
job leaves the previous complete manifest, never half a JSON file.

Layout (``format`` names the version)::

    {"format": "facerender-manifest/1",
     "updated": "2026-12-13T01:40:00Z",
     "jobs": [{"id", "started", "finished", "mode", "workers", "threads", "frames", "failed", ...}],
     "shots": {"<shot name>": {"shot": "/abs/shot.usda", "settings": {...},
                               "frames": {"<frame>": {"status", "attempts", "worker", "seconds",
                                                      "settings", "checksum", "file", "log",
                                                      "error", "finished", "job"}}}}}
"""

from __future__ import annotations

import json
import time
import warnings
from collections import Counter
from dataclasses import dataclass
from pathlib import Path

from pipeline.output.atomic import write_text
from pipeline.shot.frames import format_frames

MANIFEST_NAME = "facerender.manifest.json"
FORMAT = "facerender-manifest/1"
STATUSES = ("done", "failed", "pending")
# Jobs kept in the history (the newest ones).
MAX_JOBS = 50


class ManifestError(ValueError):
    """A manifest that cannot be read; the message names the file."""


def manifest_path(out_dir: str | Path) -> Path:
    return Path(out_dir) / MANIFEST_NAME


def utc_now() -> str:
    return time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())


def write_json_atomic(path: Path, data: dict) -> None:
    """Write JSON under ``path`` only once it is complete and on disk."""
    write_text(path, json.dumps(data, indent=1, sort_keys=False) + "\n")


class Manifest:
    """The manifest of one output folder, loaded (or started) and saved by the driver."""

    def __init__(self, out_dir: str | Path, data: dict | None = None):
        self.out_dir = Path(out_dir)
        self.path = manifest_path(out_dir)
        self.data = data or {"format": FORMAT, "updated": utc_now(), "jobs": [], "shots": {}}
        self._last_save = 0.0
        self._dirty = False

    @classmethod
    def load(cls, out_dir: str | Path, *, strict: bool = False) -> "Manifest":
        """The folder's manifest; a new empty one when there is none. An
        unreadable one is a :class:`ManifestError` when ``strict`` (``status``),
        else a warning and a fresh start (a render must not fail for it: the
        EXRs are the truth)."""
        path = manifest_path(out_dir)
        if not path.is_file():
            if strict:
                raise ManifestError(f"{path}: no manifest here (is this a facerender output folder?)")
            return cls(out_dir)
        try:
            data = json.loads(path.read_text(encoding="utf-8"))
            if not isinstance(data, dict) or data.get("format") != FORMAT or not isinstance(data.get("shots"), dict):
                raise ValueError(f"format is {data.get('format') if isinstance(data, dict) else None!r}, "
                                 f"expected {FORMAT!r}")
        except (OSError, ValueError) as exc:
            if strict:
                raise ManifestError(f"{path}: unreadable manifest: {exc}") from None
            warnings.warn(f"{path}: unreadable manifest ({exc}); starting a new one")
            return cls(out_dir)
        return cls(out_dir, data)

    # -- records ------------------------------------------------------------

    def shot(self, name: str, shot_path: str | Path, settings: dict) -> dict:
        """The record of one shot, created or updated with its current settings."""
        rec = self.data["shots"].setdefault(name, {"frames": {}})
        rec["shot"] = str(Path(shot_path).resolve())
        rec["settings"] = dict(settings)
        self._dirty = True
        return rec

    def frame(self, shot: str, frame: int) -> dict | None:
        return self.data["shots"].get(shot, {}).get("frames", {}).get(str(int(frame)))

    def set_frame(self, shot: str, frame: int, **fields) -> dict:
        """Update the record of one frame (fields: status, attempts, worker, seconds,
        settings, checksum, file, log, error, job)."""
        if "status" in fields and fields["status"] not in STATUSES:
            raise ValueError(f"{self.path}: frame {frame}: status {fields['status']!r} not in {STATUSES}")
        frames = self.data["shots"].setdefault(shot, {"frames": {}})["frames"]
        rec = frames.setdefault(str(int(frame)), {"status": "pending", "attempts": 0})
        rec.update(fields)
        rec["updated"] = utc_now()
        self._dirty = True
        return rec

    def begin_job(self, job: dict) -> None:
        jobs = self.data.setdefault("jobs", [])
        jobs.append(dict(job, started=utc_now()))
        del jobs[:-MAX_JOBS]
        self._dirty = True

    def end_job(self, job_id: str, **fields) -> None:
        for job in reversed(self.data.get("jobs", [])):
            if job.get("id") == job_id:
                job.update(fields, finished=utc_now())
        self._dirty = True

    # -- disk -----------------------------------------------------------------

    def save(self, *, at_most_every: float = 0.0) -> bool:
        """Write the manifest atomically; with ``at_most_every`` seconds, skip the
        write when the last one was more recent (the final save passes 0)."""
        if not self._dirty:
            return False
        now = time.monotonic()
        if at_most_every and now - self._last_save < at_most_every:
            return False
        self.data["updated"] = utc_now()
        self.out_dir.mkdir(parents=True, exist_ok=True)
        write_json_atomic(self.path, self.data)
        self._last_save = now
        self._dirty = False
        return True


@dataclass(frozen=True)
class ShotSummary:
    name: str
    shot: str
    counts: dict[str, int]
    failed: tuple[int, ...]
    pending: tuple[int, ...]
    missing: tuple[int, ...]  # recorded done, but the file is gone
    render_seconds: float
    workers: tuple[str, ...]
    settings: dict


def summarise(out_dir: str | Path) -> list[ShotSummary]:
    """Per-shot summary of a folder's manifest (raises ManifestError if there is none)."""
    man = Manifest.load(out_dir, strict=True)
    out = []
    for name, rec in sorted(man.data["shots"].items()):
        frames = rec.get("frames", {})
        counts = Counter(f.get("status", "pending") for f in frames.values())
        by_status = {s: tuple(sorted(int(k) for k, f in frames.items() if f.get("status") == s)) for s in STATUSES}
        missing = tuple(sorted(int(k) for k, f in frames.items()
                               if f.get("status") == "done" and f.get("file")
                               and not (man.out_dir / f["file"]).is_file()))
        seconds = sum(float(f.get("seconds") or 0.0) for f in frames.values() if f.get("status") == "done")
        workers = tuple(sorted({f["worker"] for f in frames.values() if f.get("worker")}))
        out.append(ShotSummary(name, rec.get("shot", ""), {s: counts.get(s, 0) for s in STATUSES},
                               by_status["failed"], by_status["pending"], missing, seconds, workers,
                               rec.get("settings", {})))
    return out


def format_summary(out_dir: str | Path, summaries: list[ShotSummary]) -> str:
    """The text ``facerender status`` prints."""
    man = Manifest.load(out_dir, strict=True)
    lines = [f"{man.path}"]
    last = man.data.get("jobs", [])[-1:] or [None]
    if last[0]:
        job = last[0]
        lines.append(f"  last job {job.get('id', '?')}: {job.get('mode', '?')}, started {job.get('started', '?')}, "
                     f"finished {job.get('finished', 'never (interrupted?)')}")
    for s in summaries:
        total = sum(s.counts.values())
        st = s.settings
        lines.append(f"  {s.name} ({s.shot}): {total} frame(s): {s.counts['done']} done, {s.counts['failed']} failed, "
                     f"{s.counts['pending']} pending; {st.get('width', '?')}x{st.get('height', '?')}, "
                     f"{st.get('spp', '?')} spp")
        done = s.counts["done"]
        if done:
            lines.append(f"    render time {s.render_seconds:.1f} s ({s.render_seconds / done:.2f} s/frame) "
                         f"on {len(s.workers)} worker(s)")
        if s.failed:
            lines.append(f"    failed: {format_frames(s.failed)} (logs in {man.out_dir / 'logs'})")
        if s.pending:
            lines.append(f"    pending: {format_frames(s.pending)}")
        if s.missing:
            lines.append(f"    recorded done but missing on disk: {format_frames(s.missing)}")
    return "\n".join(lines)


__all__ = ["Manifest", "ManifestError", "MANIFEST_NAME", "manifest_path", "summarise", "format_summary",
           "ShotSummary", "write_json_atomic", "utc_now"]
