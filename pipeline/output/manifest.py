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

A manifest is checked against the layout below when it is read
(:func:`read_manifest`): a key of the wrong kind (``"frames": null``) is a
:class:`ManifestError` naming the file, the key and the value. ``status``
stops there (exit 2); a render reports it, moves the file aside to
``facerender.manifest.json.corrupt-<UTC time>`` and starts a new manifest in
which the frames on disk are recorded again from their EXR headers.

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
import math
import os
import re
import time
import warnings
from collections import Counter
from dataclasses import dataclass
from pathlib import Path, PurePosixPath

from pipeline.output.atomic import write_text
from pipeline.shot.frames import format_frames

MANIFEST_NAME = "facerender.manifest.json"
FORMAT = "facerender-manifest/1"
STATUSES = ("done", "failed", "pending")
# Jobs kept in the history (the newest ones).
MAX_JOBS = 50


class ManifestError(ValueError):
    """A manifest that cannot be read; the message names the file (and the key, when one is wrong)."""


class ManifestWarning(UserWarning):
    """A render found a corrupt manifest and moved it aside (the message says where)."""


def manifest_path(out_dir: str | Path) -> Path:
    return Path(out_dir) / MANIFEST_NAME


def utc_now() -> str:
    return time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())


def write_json_atomic(path: Path, data: dict) -> None:
    """Write JSON under ``path`` only once it is complete and on disk."""
    write_text(path, json.dumps(data, indent=1, sort_keys=False) + "\n")


# -- reading and checking -------------------------------------------------------
#
# Everything the readers of a manifest touch is checked once, here, so that
# ``status`` and a rerun never meet a null, a list or a string where the layout
# above has an object or a number: they get one message naming the key instead.

_STR, _INT, _NUM, _OBJ = "a string", "an integer", "a number", "an object"
# Fields of a job record and of a frame record with the kind each must have (None
# allowed where ``| None``). Unknown fields are kept: a later version may add some.
JOB_FIELDS = {"id": _STR, "mode": _STR, "started": _STR, "finished": _STR, "frames": _STR, "failed": _STR,
              "interrupted": _STR, "workers": _INT + " | None", "threads": _INT + " | None",
              "chunk": _INT + " | None", "retries": _INT + " | None", "rendered": _INT + " | None"}
FRAME_FIELDS = {"status": _STR, "attempts": _INT, "job": _STR, "updated": _STR, "worker": _STR,
                "seconds": _NUM, "settings": _OBJ, "file": _STR, "log": _STR, "checksum": _STR,
                "error": _STR, "finished": _STR}


def _shown(value) -> str:
    """``value`` as the file spells it (null, not None), cut short."""
    text = json.dumps(value, allow_nan=True)
    return text if len(text) <= 60 else text[:57] + "..."


def _key(where: str, key) -> str:
    return f"{where}[{json.dumps(key)}]" if where else str(key)


def _is(value, kind: str) -> bool:
    if value is None:
        return kind.endswith("| None")
    kind = kind.removesuffix(" | None")
    if kind == _STR:
        return isinstance(value, str)
    if kind == _INT:  # JSON true/false are not counts
        return isinstance(value, int) and not isinstance(value, bool)
    if kind == _NUM:
        return isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)
    return isinstance(value, dict)


def _inside_folder(name: str) -> bool:
    """A path relative to the output folder that stays in it (``file``, ``log``)."""
    p = PurePosixPath(name)
    return bool(name) and not p.is_absolute() and ".." not in p.parts and "\\" not in name


def _problem(data) -> str | None:
    """The first thing in ``data`` that the layout above does not allow, as
    ``"<key> is <value>, expected <what>"``; None when it is a good manifest."""
    def wrong(where, value, what):
        return f"{where} is {_shown(value)}, expected {what}"

    if not isinstance(data, dict):
        return f"the file holds {_shown(data)}, expected a JSON object"
    if "format" not in data:
        return f"no \"format\" key (expected {FORMAT!r})"
    if data["format"] != FORMAT:
        return wrong("format", data["format"], json.dumps(FORMAT))
    if not _is(data.get("updated", ""), _STR):
        return wrong("updated", data["updated"], _STR)
    jobs = data.get("jobs", [])
    if not isinstance(jobs, list):
        return wrong("jobs", jobs, "a list of job records")
    for i, job in enumerate(jobs):
        where = f"jobs[{i}]"
        if not isinstance(job, dict):
            return wrong(where, job, "a job record (an object)")
        for k, kind in JOB_FIELDS.items():
            if k in job and not _is(job[k], kind):
                return wrong(_key(where, k), job[k], kind.replace(" | None", " or null"))
        shots = job.get("shots", [])
        if not isinstance(shots, list) or not all(isinstance(s, str) for s in shots):
            return wrong(_key(where, "shots"), shots, "a list of shot paths")
    if "shots" not in data:
        return "no \"shots\" key"
    if not isinstance(data["shots"], dict):
        return wrong("shots", data["shots"], "an object {shot name: shot record}")
    for name, rec in data["shots"].items():
        where = _key("shots", name)
        if not isinstance(rec, dict):
            return wrong(where, rec, "a shot record (an object)")
        for k, kind in (("shot", _STR), ("settings", _OBJ)):
            if k in rec and not _is(rec[k], kind):
                return wrong(_key(where, k), rec[k], kind)
        frames = rec.get("frames", {})
        where = _key(where, "frames")
        if not isinstance(frames, dict):
            return wrong(where, frames, "an object {frame number: frame record}")
        for f, frec in frames.items():
            if not re.fullmatch(r"-?[0-9]+", f):
                return f"{where} has the key {json.dumps(f)}, expected frame numbers"
            fwhere = _key(where, f)
            if not isinstance(frec, dict):
                return wrong(fwhere, frec, "a frame record (an object)")
            for k, kind in FRAME_FIELDS.items():
                if k in frec and not _is(frec[k], kind):
                    return wrong(_key(fwhere, k), frec[k], kind)
            if frec.get("status", "pending") not in STATUSES:
                return wrong(_key(fwhere, "status"), frec["status"], " or ".join(map(json.dumps, STATUSES)))
            if frec.get("seconds", 0) < 0 or frec.get("attempts", 0) < 0:
                k = "seconds" if frec.get("seconds", 0) < 0 else "attempts"
                return wrong(_key(fwhere, k), frec[k], "a count of at least 0")
            for k in ("file", "log"):
                if frec.get(k) and not _inside_folder(frec[k]):
                    return wrong(_key(fwhere, k), frec[k], "a path inside the output folder")
    return None


def check_manifest(data, path: str | Path) -> dict:
    """``data`` (a parsed manifest) if it has the layout above, else a
    :class:`ManifestError` naming ``path``, the key and its value."""
    problem = _problem(data)
    if problem is not None:
        raise ManifestError(f"{path}: {problem}")
    return data


def read_manifest(path: str | Path) -> dict:
    """The checked contents of the manifest at ``path`` (:class:`ManifestError` if it
    cannot be read, is not JSON or has a key of the wrong kind)."""
    try:
        text = Path(path).read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise ManifestError(f"{path}: cannot read the manifest: {exc}") from None
    try:
        data = json.loads(text)
    except ValueError as exc:  # also a nesting too deep for the parser
        raise ManifestError(f"{path}: not JSON: {exc}") from None
    except RecursionError:
        raise ManifestError(f"{path}: not a manifest: JSON nested too deeply") from None
    return check_manifest(data, path)


def _move_aside(path: Path, why: ManifestError) -> Path:
    """Rename a corrupt manifest to ``<name>.corrupt-<UTC time>[-n]`` (never over
    another file) and return the new path; a ManifestError when that fails, since
    the only other choice would be to overwrite it."""
    stamp = time.strftime("%Y%m%dT%H%M%SZ", time.gmtime())
    for n in range(1, 1000):
        aside = path.with_name(f"{path.name}.corrupt-{stamp}" + (f"-{n}" if n > 1 else ""))
        if aside.exists() or aside.is_symlink():
            continue
        try:
            os.rename(path, aside)
        except OSError as exc:
            raise ManifestError(f"{why}; cannot move it aside to {aside.name}: {exc}") from None
        return aside
    raise ManifestError(f"{why}; cannot move it aside: too many {path.name}.corrupt-{stamp}* files")


class Manifest:
    """The manifest of one output folder, loaded (or started) and saved by the driver."""

    def __init__(self, out_dir: str | Path, data: dict | None = None):
        self.out_dir = Path(out_dir)
        self.path = manifest_path(out_dir)
        self.data = data or {"format": FORMAT, "updated": utc_now(), "jobs": [], "shots": {}}
        self._last_save = 0.0
        self._dirty = False
        self.recovered_from: Path | None = None  # where a corrupt manifest was moved (see load)

    @classmethod
    def load(cls, out_dir: str | Path, *, strict: bool = False) -> "Manifest":
        """The folder's manifest; a new empty one when there is none.

        An unreadable or malformed one (:func:`check_manifest`) is a
        :class:`ManifestError` naming the file and the key when ``strict``
        (``status``). Otherwise (a render: it must not fail for it, the EXRs
        are the truth) it is reported as a :class:`ManifestWarning`, moved aside
        to ``facerender.manifest.json.corrupt-<UTC time>`` (kept, never
        overwritten) and a new manifest starts, with ``recovered_from`` set to
        the moved file so that the caller records the frames on disk again."""
        path = manifest_path(out_dir)
        if not path.exists() and not path.is_symlink():
            if strict:
                raise ManifestError(f"{path}: no manifest here (is this a facerender output folder?)")
            return cls(out_dir)
        try:
            data = read_manifest(path)
        except ManifestError as exc:
            if strict:
                raise
            aside = _move_aside(path, exc)
            warnings.warn(f"{exc}; moved it aside to {aside.name} and starting a new manifest "
                          "(frames on disk are recorded again from their EXR headers)", ManifestWarning)
            man = cls(out_dir)
            man.recovered_from = aside
            man._dirty = True  # the folder must not keep the corrupt one's name empty or corrupt
            return man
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
    aside = sorted(p.name for p in man.out_dir.glob(f"{MANIFEST_NAME}.corrupt-*"))
    if aside:  # what a render found corrupt and rebuilt: the history before it is there
        lines.append(f"  earlier manifest(s) moved aside as corrupt: {', '.join(aside)}")
    return "\n".join(lines)


__all__ = ["Manifest", "ManifestError", "ManifestWarning", "MANIFEST_NAME", "manifest_path", "summarise",
           "format_summary", "ShotSummary", "write_json_atomic", "utc_now", "check_manifest", "read_manifest"]
