"""``facerender bench farm``: frames per minute of the in-process path and of
Dask farms of different shapes, from one run on this machine.

Each configuration renders the same frames of the default shot through the
real command line (a fresh process, as a user would run it) into a scratch
folder. Reported per configuration: wall time, the time to the first finished
frame (start-up: imports, cluster, scene build) and the steady rate measured
from the per-frame log files' modification times, which leaves start-up out.

    facerender bench farm [--frames 16] [--width 256 --height 256 --spp 16] [--json]
"""

from __future__ import annotations

import argparse
import glob
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]
DEFAULT_SHOT = REPO / "scenes" / "default.usda"

# name -> extra `facerender render` arguments
CONFIGS = {
    "in-process, 2 threads": ["--threads", "2"],
    "farm, 1 worker x 2 threads": ["--workers", "1", "--threads", "2"],
    "farm, 2 workers x 1 thread": ["--workers", "2", "--threads", "1"],
}


def measure(name: str, extra: list[str], frames: int, width: int, height: int, spp: int) -> dict:
    out = Path(tempfile.mkdtemp(prefix="facerender-bench-farm-"))
    try:
        cmd = [sys.executable, "-m", "pipeline.cli", "-q", "render", str(DEFAULT_SHOT), "-o", str(out),
               "--frames", f"1-{frames}", "--width", str(width), "--height", str(height), "--spp", str(spp),
               "--no-preview", *extra]
        t0 = time.time()
        proc = subprocess.run(cmd, capture_output=True, text=True, cwd=REPO)
        wall = time.time() - t0
        if proc.returncode:
            raise RuntimeError(f"{name}: render failed ({proc.returncode}): {proc.stderr[-800:]}")
        done = sorted(os.path.getmtime(f) for f in glob.glob(str(out / "logs" / "*.log")))
        steady = (len(done) - 1) / (done[-1] - done[0]) * 60 if len(done) > 1 else float("nan")
        return {"config": name, "wall_s": wall, "first_frame_s": done[0] - t0,
                "steady_frames_per_min": steady, "overall_frames_per_min": frames / wall * 60,
                "load": float(open("/proc/loadavg").read().split()[0])}
    finally:
        shutil.rmtree(out, ignore_errors=True)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="facerender bench farm", description=__doc__.split("\n\n")[0])
    p.add_argument("--frames", type=int, default=16)
    p.add_argument("--width", type=int, default=256)
    p.add_argument("--height", type=int, default=256)
    p.add_argument("--spp", type=int, default=16)
    p.add_argument("--json", action="store_true", help="print one JSON object")
    args = p.parse_args(argv)
    rows = []
    for name, extra in CONFIGS.items():
        rows.append(measure(name, extra, args.frames, args.width, args.height, args.spp))
        if not args.json:
            r = rows[-1]
            print(f"{name:28s} wall {r['wall_s']:6.1f} s  first frame {r['first_frame_s']:5.1f} s  "
                  f"steady {r['steady_frames_per_min']:6.1f} frames/min  "
                  f"overall {r['overall_frames_per_min']:6.1f} frames/min  (load {r['load']:.1f})", flush=True)
    base = rows[0]["steady_frames_per_min"]
    result = {"settings": vars(args) | {"cpus": os.cpu_count()},
              "configs": rows,
              "steady_ratio_to_in_process": {r["config"]: r["steady_frames_per_min"] / base for r in rows}}
    if args.json:
        print(json.dumps(result))
    else:
        for r in rows[1:]:
            print(f"{r['config']}: {result['steady_ratio_to_in_process'][r['config']]:.2f}x the in-process steady rate")
    return 0


if __name__ == "__main__":
    sys.exit(main())
