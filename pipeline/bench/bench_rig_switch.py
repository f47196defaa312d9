"""``python -m pipeline.bench.bench_rig_switch NAME``: one of the rig's fast paths off and on, in one process.

The rig keeps each fast path of its deformation kernel behind a module switch of
:mod:`rig.rig` (``PAIRED_STORES``, ``PACKET_GATHERS``, ``FREEZE``), its slow twin kept
as the reference the tests hold it to. This A/B evaluates the bench stage
(:func:`pipeline.bench.bench_rig.build_bench_stage`) with the switch off and on, and
UsdSkel's C++ beside them, their samples interleaved (:func:`interleaved_samples`), so
that all three see the same machine: on a shared machine single runs swing by tens
of per cent and only ratios from one run say what a change did. It reports, per F,
median wall and process CPU ms per frame of each, on / off, UsdSkel / each, and
the JIT kernels' own run time per frame of each setting (drjit's kernel history), and
whether both settings give the same bits (points and normals).
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys

import numpy as np

from pipeline.bench import bench_rig
from pipeline.bench.bench_args import positive_int_list

SWITCHES = ("PAIRED_STORES", "PACKET_GATHERS", "FREEZE")


class _Switched:
    """A peer: the project's rig with ``rig.rig.<switch>`` set to ``value`` for each call;
    ``kernel_ms`` collects each call's JIT kernel time (drjit's kernel history: the
    kernels' own run time, without the host work and the waits around them)."""

    def __init__(self, project, switch: str, value: bool):
        self.project, self.switch, self.value = project, switch, value
        self.kernel_ms: list[float] = []

    def evaluate(self, times):
        import rig.rig as rig_mod
        from rig.backend import dr

        saved = getattr(rig_mod, self.switch)
        setattr(rig_mod, self.switch, self.value)
        dr.kernel_history()  # (clears it)
        dr.set_flag(dr.JitFlag.KernelHistory, True)
        try:
            return self.project.evaluate(times)
        finally:
            dr.set_flag(dr.JitFlag.KernelHistory, False)
            setattr(rig_mod, self.switch, saved)
            self.kernel_ms.append(sum(k.get("execution_time", 0.0) for k in dr.kernel_history()
                                      if str(k["type"]).endswith("JIT")))


def measure_switch(switch: str, frame_counts, repeats: int, asset) -> dict:
    """``{"switch", "load", "repeats", "<F>": {"off", "on", "usdskel"} (wall ms per frame,
    medians), "cpu_ms": {"<F>": the same in process CPU time}, "kernel_ms": {"<F>": {"off", "on"}
    (the JIT kernels' run time per frame, median over the timed and untimed calls)},
    "same_bits": {"<F>": bool}}``.
    Raises ValueError for a switch not in :data:`SWITCHES`."""
    if switch not in SWITCHES:
        raise ValueError(f"unknown switch {switch!r}; known: {', '.join(SWITCHES)}")
    if repeats < 1:
        raise ValueError(f"repeats must be >= 1, got {repeats}")
    num_frames = max(bench_rig.DEFAULT_FRAMES, max(frame_counts))
    result = {"switch": switch, "repeats": repeats, "cpu_ms": {}, "kernel_ms": {}, "same_bits": {},
              "load": list(os.getloadavg()) if hasattr(os, "getloadavg") else None}
    stage = bench_rig.build_bench_stage(asset, num_frames)
    project = bench_rig.ProjectPeer(stage)
    peers = {"off": _Switched(project, switch, False), "on": _Switched(project, switch, True),
             "usdskel": bench_rig.UsdSkelPeer(stage)}
    for f_count in frame_counts:
        def times_for(r):
            start = 1 + (r * 37) % max(1, num_frames - f_count + 1)
            return np.arange(start, start + f_count, dtype=np.float64)

        outputs = [bench_rig.ProjectPeer.to_numpy(peers[k].evaluate(times_for(0))) for k in ("off", "on")]
        result["same_bits"][str(f_count)] = all(
            (a is None and b is None) or (a is not None and b is not None and np.array_equal(a, b))
            for mesh_off, mesh_on in zip(*outputs) for a, b in zip(mesh_off, mesh_on))
        calls = max(1, bench_rig.INNER_FRAMES // f_count)
        for k in ("off", "on"):
            peers[k].kernel_ms.clear()
        wall, cpu = bench_rig.interleaved_samples(peers, repeats, calls, f_count, times_for)
        result[str(f_count)] = {k: statistics.median(v) for k, v in wall.items()}
        result["cpu_ms"][str(f_count)] = {k: statistics.median(v) for k, v in cpu.items()}
        result["kernel_ms"][str(f_count)] = {k: statistics.median(peers[k].kernel_ms) / f_count
                                             for k in ("off", "on")}
    return result


def format_switch(result: dict, frame_counts) -> str:
    lines = [f"bench_rig_switch {result['switch']}: the bench stage, points + normals, "
             f"ms per frame (median of {result['repeats']} interleaved samples; wall / process CPU)"]
    if result.get("load"):
        lines.append("load average at start: " + ", ".join(f"{x:.1f}" for x in result["load"]))
    for f in frame_counts:
        w, c = result[str(f)], result["cpu_ms"][str(f)]
        lines.append(f"F={f}: off {w['off']:.3f} / {c['off']:.3f}, on {w['on']:.3f} / {c['on']:.3f}, "
                     f"usdskel {w['usdskel']:.3f} / {c['usdskel']:.3f}; on/off {w['on'] / w['off']:.2f} "
                     f"(CPU {c['on'] / c['off']:.2f}); usdskel/off {w['usdskel'] / w['off']:.2f}, "
                     f"usdskel/on {w['usdskel'] / w['on']:.2f}; kernel {result['kernel_ms'][str(f)]['off']:.3f} -> "
                     f"{result['kernel_ms'][str(f)]['on']:.3f} ms/frame; same bits: {result['same_bits'][str(f)]}")
    return "\n".join(lines)


def main(argv=None) -> int:
    """``python -m pipeline.bench.bench_rig_switch NAME [--json] [--frames 1,240] [--repeats N] [--asset PATH]``."""
    parser = argparse.ArgumentParser(prog="python -m pipeline.bench.bench_rig_switch",
                                     description=__doc__.split("\n")[0])
    parser.add_argument("switch", help=f"the rig.rig switch ({', '.join(SWITCHES)})")
    parser.add_argument("--json", action="store_true", help="print exactly one JSON object")
    parser.add_argument("--frames", type=positive_int_list("--frames"), default=(1, bench_rig.DEFAULT_FRAMES),
                        help="comma-separated frame counts F (default 1,240)")
    parser.add_argument("--repeats", type=int, default=15, help="samples of each (median)")
    parser.add_argument("--asset", default=str(bench_rig.ICT_ASSET), help="the character asset")
    args = parser.parse_args(argv)
    try:
        result = measure_switch(args.switch, tuple(args.frames), args.repeats, args.asset)
    except (FileNotFoundError, ValueError) as err:
        print(f"bench_rig_switch: {err}", file=sys.stderr)
        return 2
    print(json.dumps(result) if args.json else format_switch(result, args.frames))
    return 0


if __name__ == "__main__":
    sys.exit(main())
