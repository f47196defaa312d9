"""``facerender bench bake``: a whole-process ``facerender bake`` against UsdSkel's BakeSkinning.

The workload: a shot file (``bake_bench.usda``, written here) referencing the
ICT face (``scenes/assets/ict_face/ict_face.usdc``: 26,719 points with
normals, 67 blend shapes (57 expressions, 10 dense identity shapes), 6 joints) with a
240-frame SkelAnimation driving every joint and every blend shape (:func:`pipeline.bench.bench_rig.build_bench_stage`
with ``num_shapes=None``). Both peers read that file and write a ``.usdc``
holding time-sampled points, normals and extents for every frame:

- ``project``: ``facerender -q bake SHOT -o OUT.usdc`` (the console script of
  this virtualenv);
- ``usdskel``: ``python -c`` :data:`PXR_BAKE_SCRIPT`: ``Usd.Stage.Open``,
  ``UsdSkel.BakeSkinning`` over the stage's time code range, ``Usd.Stage.Export``.

Each run is a fresh child process, so start-up is part of the figure (Python,
imports, libLLVM for drjit, opening the asset, compiling kernels, writing and
closing the file). Wall time: from ``Popen`` to the child's exit; peak memory:
the child's own ``ru_maxrss`` (``os.wait4``), in MB; CPU time: the child's user + system
time (all its threads), which on a machine shared with other jobs says what the work
costs where wall time mostly says how long it waited for a core. One untimed run of each
first (it fills the file cache and writes the bytecode of both: the children
run with ``PYTHONPYCACHEPREFIX`` pointed at the bench's temporary folder and
``PYTHONDONTWRITEBYTECODE`` cleared, as an installed package would run), then
``repeats`` runs alternating the peers; medians are reported, with the ratios
project ÷ usdskel (goal: ≤ 1 for both) and, beside the ratio of the medians, the median of
each round's ratio (the two runs of a round see about the same load), and the load
average at the start and the end. The two outputs are then compared on
the first, middle and last frame (points in stage units against the bounding
box, normals as directions), so that a fast wrong bake cannot pass.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from pipeline.bench.bench_rig import ANIM_PATH, DEFAULT_FRAMES, ICT_ASSET, build_bench_stage

PEERS = ("project", "usdskel")
DEFAULT_REPEATS = 5

# The peer, run as ``python -c PXR_BAKE_SCRIPT SHOT OUT``: what a pxr user writes.
PXR_BAKE_SCRIPT = """\
import sys
from pxr import Gf, Usd, UsdSkel
stage = Usd.Stage.Open(sys.argv[1])
interval = Gf.Interval(stage.GetStartTimeCode(), stage.GetEndTimeCode())
if not UsdSkel.BakeSkinning(stage.Traverse(), interval):
    sys.exit("UsdSkel.BakeSkinning failed")
if not stage.Export(sys.argv[2]):
    sys.exit("Usd.Stage.Export failed")
"""


def write_bake_shot(path: str | Path, asset: str | Path = ICT_ASSET, num_frames: int = DEFAULT_FRAMES) -> Path:
    """Write the bench shot to ``path`` (.usda): ``asset`` referenced, every joint and
    blend shape animated over time codes 1 … num_frames (24 fps). Returns the path."""
    stage = build_bench_stage(asset, num_frames, num_shapes=None)
    path = Path(path)
    if not stage.GetRootLayer().Export(str(path)):
        raise OSError(f"{path}: USD could not write the bench shot")
    return path


def animated_shapes(shot: Path) -> int:
    """How many blend shapes the bench shot's SkelAnimation drives."""
    from pxr import Sdf

    layer = Sdf.Layer.FindOrOpen(str(shot))  # (held: a spec does not keep its layer alive)
    attr = layer.GetAttributeAtPath(f"{ANIM_PATH}.blendShapes")
    return len(attr.default) if attr is not None and attr.default is not None else 0


def peer_commands(shot: Path, out_dir: Path) -> dict[str, tuple[list[str], Path]]:
    """peer -> (argv, the .usdc it writes)."""
    bindir = Path(sys.executable).parent
    facerender = bindir / "facerender"
    ours = [str(facerender)] if facerender.is_file() else [sys.executable, "-m", "pipeline.cli"]
    out_p, out_u = out_dir / "project.usdc", out_dir / "usdskel.usdc"
    return {"project": (ours + ["-q", "bake", str(shot), "-o", str(out_p)], out_p),
            "usdskel": ([sys.executable, "-c", PXR_BAKE_SCRIPT, str(shot), str(out_u)], out_u)}


def _child_env(pycache: Path) -> dict:
    env = dict(os.environ)
    env.pop("PYTHONDONTWRITEBYTECODE", None)
    env["PYTHONPYCACHEPREFIX"] = str(pycache)
    return env


def run_child(argv: list[str], env: dict) -> tuple[float, float, float]:
    """Run ``argv`` to completion: (wall seconds, the child's peak RSS in MB, its CPU
    seconds: user + system, every thread).
    A non-zero exit is a RuntimeError carrying the child's stderr."""
    t0 = time.perf_counter()
    proc = subprocess.Popen(argv, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    stderr = proc.stderr.read()  # (drained before waiting: a full pipe would block the child)
    _pid, status, usage = os.wait4(proc.pid, 0)
    wall = time.perf_counter() - t0
    proc.returncode = os.waitstatus_to_exitcode(status)
    proc.stderr.close()
    if proc.returncode != 0:
        raise RuntimeError(f"{' '.join(argv[:3])} … exited with {proc.returncode}: "
                           f"{stderr.decode(errors='replace').strip()[-2000:]}")
    return wall, usage.ru_maxrss / 1024.0, usage.ru_utime + usage.ru_stime  # ru_maxrss: KB on Linux


def compare_outputs(ours: Path, theirs: Path) -> dict:
    """Max abs difference of baked points (stage units) and unit normals between the two
    files, over every time-sampled mesh at the first, middle and last sample."""
    from pxr import Usd, UsdGeom

    a, b = Usd.Stage.Open(str(ours)), Usd.Stage.Open(str(theirs))
    out = {"points": 0.0, "normals": 0.0, "bbox_diagonal": 0.0, "meshes": 0, "frames": 0}
    for prim in a.Traverse():
        mine = UsdGeom.Mesh(prim)
        if not prim.IsA(UsdGeom.Mesh) or not mine.GetPointsAttr().GetNumTimeSamples():
            continue
        ref = UsdGeom.Mesh(b.GetPrimAtPath(prim.GetPath()))
        times = mine.GetPointsAttr().GetTimeSamples()
        picked = sorted({times[0], times[len(times) // 2], times[-1]})
        for t in picked:
            p, q = np.asarray(mine.GetPointsAttr().Get(t)), np.asarray(ref.GetPointsAttr().Get(t))
            out["points"] = max(out["points"], float(np.abs(p - q).max()))
            out["bbox_diagonal"] = max(out["bbox_diagonal"], float(np.linalg.norm(q.max(0) - q.min(0))))
            n, m = mine.GetNormalsAttr().Get(t), ref.GetNormalsAttr().Get(t)
            if n is not None and m is not None:
                n, m = np.asarray(n, np.float64), np.asarray(m, np.float64)
                n /= np.linalg.norm(n, axis=1, keepdims=True)
                m /= np.linalg.norm(m, axis=1, keepdims=True)
                out["normals"] = max(out["normals"], float(np.abs(n - m).max()))
        out["meshes"] += 1
        out["frames"] = len(times)
    return out


def run(num_frames: int = DEFAULT_FRAMES, repeats: int = DEFAULT_REPEATS, as_json: bool = False,
        asset: str | Path = ICT_ASSET) -> dict:
    """Measure and print; returns the result dict: ``"wall_s"``, ``"peak_rss_mb"`` and
    ``"cpu_s"`` (peer -> median), ``"samples"`` (peer -> [(wall s, MB, CPU s)…] of the timed
    runs), ``"shapes"`` (blend shapes the shot animates), ``"ratio"`` (project ÷ usdskel:
    ``"wall"``, ``"peak_rss"``, ``"cpu"`` of the medians, ``"wall_rounds"`` the median of the
    rounds' wall ratios), ``"load"`` (1-minute load average at the start and the end),
    ``"agreement"`` (:func:`compare_outputs`), ``"frames"``, ``"repeats"``, ``"machine"``."""
    from pipeline.bench.bench_rig import _machine

    if num_frames < 1 or repeats < 1:
        raise ValueError(f"frames and repeats must be >= 1, got {num_frames} and {repeats}")
    with tempfile.TemporaryDirectory(prefix="facerender-bench-bake-") as tmp:
        tmp = Path(tmp)
        shot = write_bake_shot(tmp / "bake_bench.usda", asset, num_frames)
        shapes = animated_shapes(shot)
        commands = peer_commands(shot, tmp)
        env = _child_env(tmp / "pycache")
        for argv, _out in commands.values():  # untimed: file cache, bytecode
            run_child(argv, env)
        samples: dict[str, list] = {p: [] for p in PEERS}
        load = [os.getloadavg()[0]]
        for r in range(repeats):
            order = PEERS if r % 2 == 0 else PEERS[::-1]  # alternate who runs first
            for peer in order:
                argv, out = commands[peer]
                out.unlink(missing_ok=True)
                time.sleep(0.2)  # let the previous child's threads and page cache settle
                samples[peer].append(run_child(argv, env))
        load.append(os.getloadavg()[0])
        agreement = compare_outputs(commands["project"][1], commands["usdskel"][1])
    wall, rss, cpu = ({p: statistics.median(s[i] for s in samples[p]) for p in PEERS} for i in range(3))
    rounds = [a[0] / b[0] for a, b in zip(samples["project"], samples["usdskel"])]
    result = {"frames": num_frames, "shapes": shapes, "repeats": repeats, "wall_s": wall, "peak_rss_mb": rss,
              "cpu_s": cpu,
              "ratio": {"wall": wall["project"] / wall["usdskel"], "wall_rounds": statistics.median(rounds),
                        "peak_rss": rss["project"] / rss["usdskel"], "cpu": cpu["project"] / cpu["usdskel"]},
              "samples": samples, "load": load, "agreement": agreement, "machine": _machine()}
    print(json.dumps(result) if as_json else format_table(result))
    return result


def format_table(result: dict) -> str:
    """The human-readable report of a :func:`run` result."""
    w, m, r, a = result["wall_s"], result["peak_rss_mb"], result["ratio"], result["agreement"]
    c = result["cpu_s"]
    lines = [f"facerender bench bake: whole-process bake of the ICT face, {result['frames']} frames, "
             f"all joints and {result.get('shapes', '?')} shapes animated (median of {result['repeats']}, "
             "fresh process each)", "",
             f"{'peer':>9} {'wall s':>8} {'CPU s':>8} {'peak RSS MB':>12}", "-" * 40,
             f"{'project':>9} {w['project']:>8.2f} {c['project']:>8.2f} {m['project']:>12.0f}",
             f"{'usdskel':>9} {w['usdskel']:>8.2f} {c['usdskel']:>8.2f} {m['usdskel']:>12.0f}", "",
             f"project / usdskel: wall {r['wall']:.2f}x (per round, median {r['wall_rounds']:.2f}x), "
             f"peak RSS {r['peak_rss']:.2f}x (goal <= 1 for both); CPU {r['cpu']:.2f}x",
             f"load average (1 min) at the start and the end: {result['load'][0]:.1f}, {result['load'][1]:.1f}",
             f"agreement (first, middle, last frame): points {a['points']:.3g} (bbox diagonal "
             f"{a['bbox_diagonal']:.3g}), normals {a['normals']:.3g}; {a['meshes']} mesh(es), "
             f"{a['frames']} frames each"]
    mach = result["machine"]
    lines.append(f"machine: {mach['platform']}, {mach['cpus']} CPUs, backend {mach['backend']}")
    return "\n".join(lines)


def main(argv=None) -> int:
    """``facerender bench bake [--json] [--frames 240] [--repeats 5] [--asset PATH]``."""
    parser = argparse.ArgumentParser(prog="facerender bench bake", description=__doc__.split("\n")[0])
    parser.add_argument("--json", action="store_true", help="print exactly one JSON object")
    parser.add_argument("--frames", type=int, default=DEFAULT_FRAMES, help="frames in the shot (default 240)")
    parser.add_argument("--repeats", type=int, default=DEFAULT_REPEATS, help="timed runs per peer (median)")
    parser.add_argument("--asset", default=str(ICT_ASSET), help="the character asset")
    args = parser.parse_args(argv)
    if args.frames < 1 or args.repeats < 1:
        parser.error("--frames and --repeats must be >= 1")
    try:
        run(args.frames, args.repeats, args.json, args.asset)
    except FileNotFoundError as err:
        print(f"facerender bench bake: {err}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
