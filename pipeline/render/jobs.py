"""What every job does wherever its frames render (in this process or on Dask
workers): its id, the fault hook, and the removal of a killed process's
temporary files. Imports nothing from pipeline, so that both the in-process
job (:mod:`pipeline.render.frame_loop`) and the farm (:mod:`pipeline.farm.cluster`) use it.

Test hook (documented, real; no mocks): ``FACERENDER_FAULT`` in the rendering
process's environment injects faults mid-frame, after the render and before
the EXR is written. Its value is a comma-separated list of ``KIND:FRAME[:N]``:

- ``raise:7:2``  raise RuntimeError on the first 2 attempts of frame 7;
- ``exit:7``     end the process (``os._exit(70)``) on the first attempt of frame 7,
  after writing half a temporary EXR, as a kill during the write would leave it;
- ``sleep:7:30`` sleep 30 s in the first attempt of frame 7 (to interrupt a job at a known place).

Attempts are counted with marker files in the directory ``FACERENDER_FAULT_STATE``
(needed for ``exit``: a rescheduled task does not know it is a rerun); without
it ``raise`` counts the job's own attempt numbers. Both the in-process path
and Dask workers read it; workers inherit the variable from the process that
starts a LocalCluster.
"""

from __future__ import annotations

import glob
import os
import time
import uuid
from dataclasses import dataclass
from pathlib import Path

FAULT_ENV = "FACERENDER_FAULT"
FAULT_STATE_ENV = "FACERENDER_FAULT_STATE"
FAULT_EXIT_STATUS = 70


def new_job_id() -> str:
    return time.strftime("%Y%m%dT%H%M%S", time.gmtime()) + "-" + uuid.uuid4().hex[:8]


# ----------------------------------------------------------------------------
# Fault injection (the documented test hook)
# ----------------------------------------------------------------------------

@dataclass(frozen=True)
class Fault:
    kind: str  # "raise", "exit" or "sleep"
    frame: int
    times: int = 1  # attempts that fail ("raise", "exit"); seconds ("sleep")


FAULT_KINDS = ("raise", "exit", "sleep")


def parse_faults(text: str) -> list[Fault]:
    faults = []
    for item in filter(None, (s.strip() for s in text.split(","))):
        parts = item.split(":")
        try:
            if parts[0] not in FAULT_KINDS or len(parts) not in (2, 3):
                raise ValueError
            faults.append(Fault(parts[0], int(parts[1]), int(parts[2]) if len(parts) == 3 else 1))
        except ValueError:
            raise ValueError(f"{FAULT_ENV}={text!r}: '{item}' is KIND:FRAME[:N] with KIND one of "
                             f"{', '.join(FAULT_KINDS)}") from None
    return faults


def fault_hook_from_env():
    """The FACERENDER_FAULT hook of this process, or None when the variable is unset."""
    text = os.environ.get(FAULT_ENV, "")
    if not text.strip():
        return None
    faults = parse_faults(text)
    state = os.environ.get(FAULT_STATE_ENV)

    def fires(f: Fault, shot: str, attempt: int) -> bool:
        times = 1 if f.kind == "sleep" else f.times
        if state is None:
            return attempt <= times
        for i in range(times):  # claim the first free marker: one firing per marker, across processes
            try:
                os.close(os.open(os.path.join(state, f"{shot}.{f.kind}.{f.frame}.{i}"),
                                 os.O_CREAT | os.O_EXCL | os.O_WRONLY))
                return True
            except FileExistsError:
                continue
        return False

    def hook(shot: str, frame: int, attempt: int, path: Path) -> None:
        for f in faults:
            if f.frame == frame and fires(f, shot, attempt):
                if f.kind == "sleep":
                    time.sleep(f.times)
                    continue
                if f.kind == "exit":
                    # What a kill during the EXR write leaves: a partial file under the temporary name.
                    with open(path.with_name(f".{path.stem}.tmp{os.getpid()}{path.suffix}"), "wb") as fh:
                        fh.write(b"\x76\x2f\x31\x01" + b"\0" * 100)
                    os._exit(FAULT_EXIT_STATUS)
                raise RuntimeError(f"{FAULT_ENV}: injected failure of {shot} frame {frame} (attempt {attempt})")

    return hook



def remove_stale_temporaries(out_dir: Path) -> list[Path]:
    """Temporary image files (``.<shot>.####.tmp<pid>.exr``) a killed process
    left behind. Only called when the job that owns the folder has finished."""
    gone = []
    for p in glob.glob(str(Path(out_dir) / ".*.tmp*.*")):
        if Path(p).suffix in (".exr", ".png"):
            Path(p).unlink(missing_ok=True)
            gone.append(Path(p))
    return gone



__all__ = ["new_job_id", "parse_faults", "fault_hook_from_env", "remove_stale_temporaries", "Fault",
           "FAULT_ENV", "FAULT_STATE_ENV", "FAULT_EXIT_STATUS", "FAULT_KINDS"]
