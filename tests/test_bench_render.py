"""pipeline.bench.bench_render: the JSON shape, that the steps add up to the frame, that the kernel
counter tells a compiled kernel from a cached one, and that a steady frame of the default
shot compiles nothing (no timing claims here: CI machines vary)."""

from __future__ import annotations

import json

import pytest

from pipeline.bench import bench_render
from pipeline.cli import main as cli_main
from rig.backend import Float, dr
from shot_builders import tiny_shot

# Stages are timed inside the frame's own clock; the sum may exceed the total only by
# timer rounding (perf_counter, ms).
SLACK_MS = 0.5
TINY = dict(width=48, height=48, spp=1, texture_resolution=64)


def _check_frames(r: dict, positive=bench_render.STAGES) -> None:
    for row in [*r["per_frame"], r["first_frame"]]:
        for s in bench_render.STAGES:
            assert row[s] >= 0, (s, row)
        for s in positive:
            assert row[s] > 0, (s, row)
        assert sum(row[s] for s in bench_render.STAGES) <= row["total"] + SLACK_MS, row
        assert row["other"] >= 0
    med = r["ms_per_frame"]
    assert set(bench_render.STAGES) <= set(med) and med["total"] > 0
    assert sum(med[s] for s in bench_render.STAGES) <= med["total"] + SLACK_MS * len(bench_render.STAGES)
    assert isinstance(r["kernels_compiled_after_first"], int)
    assert isinstance(r["kernels_new_after_first"], int)
    assert r["kernels_launched_after_first"] > 0 and r["kernels_first_frame"] > 0


def test_default_shot_at_tiny_size_json(ict_asset, capsys):
    """The default shot (the ICT face, skin maps), 48x48, 1 spp, 64-texel maps, frames 2-4."""
    result = bench_render.run(bench_render.DEFAULT_SHOT, "2-4", ("preview",), as_json=True, **TINY)
    printed = capsys.readouterr().out
    assert json.loads(printed) == json.loads(json.dumps(result))  # exactly one JSON object
    assert printed.count("\n") == 1
    r = result["qualities"]["preview"]
    assert r["frames"] == [2, 3, 4] and r["warmup_frame"] == 2 and len(r["per_frame"]) == 2
    assert (r["width"], r["height"], r["spp"]) == (48, 48, 1)
    _check_frames(r)
    # A steady frame reuses the first frame's kernels: nothing compiled, nothing even loaded from disk.
    assert r["kernels_compiled_after_first"] == 0, r["new_kernels"]
    assert r["kernels_new_after_first"] == 0, r["new_kernels"]
    o = result["overhead"]
    assert o["goal"] == bench_render.OVERHEAD_GOAL and o["met"] == (o["share"] < o["goal"])
    m = r["ms_per_frame"]
    assert o["share"] == pytest.approx(sum(m[s] for s in bench_render.OVERHEAD_STAGES) / m["total"])
    assert result["machine"]["cores"] >= 1 and result["machine"]["cpu_model"]
    assert result["settings"]["texture_resolution"] == 64 and result["settings"]["spp"] == {"preview": 1}


def test_tiny_shot_through_the_cli(tmp_path, capsys):
    """``facerender bench render`` is forwarded to the bench's own parser; the table names the goal."""
    shot = tiny_shot(tmp_path / "tiny.usda")
    assert cli_main(["bench", "render", "--shot", str(shot), "--frames", "1-3", "--qualities", "preview",
                     "--json"]) == 0
    result = json.loads(capsys.readouterr().out)
    r = result["qualities"]["preview"]
    _check_frames(r, positive=("rig", "update", "render", "write"))  # no skin: no maps
    assert r["ms_per_frame"]["maps"] == 0
    table = bench_render.format_table(result)
    assert "goal met" in table or "goal not met" in table
    assert "kernels compiled after frame 1 (preview): 0" in table and "machine:" in table
    assert "should be 0" not in table
    # A recompiling frame is listed with what to look for.
    r.update(kernels_compiled_after_first=1, kernels_new_after_first=1,
             new_kernels=[{"frame": 3, "step": "set_frame", "hash": "ab" * 16, "size": 12, "operation_count": 7,
                           "cache": "compiled", "ir_difference": "vs abab (frame 1): - 0x1 | + 0x2"}])
    table = bench_render.format_table(result)
    assert "should be 0" in table and "frame 3 set_frame: " + "ab" * 16 in table and "+ 0x2" in table


def test_bad_arguments(tmp_path, capsys):
    shot = tiny_shot(tmp_path / "tiny.usda")
    assert bench_render.main(["--shot", str(shot), "--frames", "2"]) == 2  # no frame after the warm-up
    assert bench_render.main(["--shot", str(shot), "--qualities", "draft"]) == 2
    assert bench_render.main(["--shot", str(tmp_path / "missing.usda")]) == 2
    assert bench_render.main(["--shot", str(shot), "--final-spp", "0"]) == 2
    assert "facerender bench render:" in capsys.readouterr().err


def test_kernel_counter_tells_compiled_from_cached():
    """The instrument itself: a kernel with a literal never seen before is compiled; the same
    kernel again is a memory-cache hit; the IR difference names the literal."""
    import random

    literal = random.Random().uniform(1e3, 2e3)  # a fresh literal: not in any cache
    was = dr.flag(dr.JitFlag.KernelHistory)
    dr.set_flag(dr.JitFlag.KernelHistory, True)
    try:
        dr.kernel_history_clear()
        dr.eval(Float(1, 2, 3) * 2.5 + 1.0)
        first = bench_render._kernels("test", 1, True)
        dr.eval(Float(1, 2, 3) * 2.5 + 1.0)
        again = bench_render._kernels("test", 2, False)
        dr.eval(Float(1, 2, 3) * literal + 1.0)
        fresh = bench_render._kernels("test", 3, False)
    finally:
        dr.set_flag(dr.JitFlag.KernelHistory, was)
    assert [k["cache"] for k in again] == ["memory"] and "ir" not in again[0]
    assert [k["cache"] for k in fresh] == ["compiled"] and fresh[0]["hash"] != first[0]["hash"]
    diff = bench_render._ir_difference(fresh[0], first)
    assert diff.startswith(f"vs {first[0]['hash'][:12]}") and "+" in diff and "-" in diff


def test_motion_blur_beside_the_closed_shutter(tmp_path):
    """The motion-blur line: the same frames with the shutter open (4 sub-frames of 2 spp) and closed
    (8 spp), their ratio, and no kernel compiled after the first blurred frame."""
    shot = tiny_shot(tmp_path / "tiny.usda", moving=True)
    result = bench_render.run(shot, "1-3", ("preview",), width=32, height=24, spp=8, motion_samples=4, out=open(
        tmp_path / "table.txt", "w"))
    mb = result["motion_blur"]
    assert mb["frames"] == [1, 2, 3] and (mb["width"], mb["height"]) == (32, 24)
    assert (mb["open"]["passes"], mb["open"]["pass_spp"], mb["open"]["spp"]) == (4, [2, 2, 2, 2], 8)
    assert (mb["closed"]["passes"], mb["closed"]["pass_spp"]) == (1, [8])
    assert mb["ratio"] == pytest.approx(mb["open"]["ms_per_frame"] / mb["closed"]["ms_per_frame"])
    assert mb["kernels_compiled_after_first"] == 0 and mb["kernels_new_after_first"] == 0
    table = bench_render.format_table(result)
    assert "4 sub-frames of 2 spp (8 in all)" in table and "open / closed = " in table
    assert "kernels compiled after frame 1 (motion blur): 0" in table
