"""pipeline.bench.bench_rig: the JSON shape and that the three peers agree (no timing claims here)."""

from __future__ import annotations

import json
import statistics
import time

import numpy as np
import pytest

from pipeline.bench import bench_rig


def test_bench_json_shape_and_agreement(ict_asset, capsys):
    from rig.backend import dr

    threads = dr.thread_count()
    result = bench_rig.run(frame_counts=(1, 4), repeats=1, as_json=True, asset=ict_asset)
    printed = capsys.readouterr().out
    assert json.loads(printed) == json.loads(json.dumps(result))  # exactly one JSON object
    assert printed.count("\n") == 1
    for f in ("1", "4"):
        assert set(result[f]) == {"project", "usdskel", "numpy"}
        assert all(isinstance(v, float) and v > 0 for v in result[f].values())
        assert result["cold_ms"][f] > 0
        assert result["write_floor"][f] > 0  # the same outputs written by NumPy alone
        assert set(result["cpu_ms"][f]) == {"project", "usdskel", "numpy"}
        assert all(v > 0 for v in result["cpu_ms"][f].values())
        for pair in ("project_vs_usdskel", "numpy_vs_usdskel"):
            a = result["agreement"][f][pair]
            # points: 1e-5 × bbox diagonal (float32); normals are unit vectors
            assert a["points"] <= 1e-5 * a["bbox_diagonal"], (f, pair, a)
            assert a["normals"] <= 1e-5, (f, pair, a)
    assert result["repeats"] == 1 and result["machine"]["cpus"] >= 1
    assert len(result["load"]) == 3
    if result["machine"]["backend"] == "llvm":  # F = 1 with one thread each
        assert set(result["one_thread"]) == {"project", "usdskel"} and min(result["one_thread"].values()) > 0
    assert dr.thread_count() == threads  # the pool is given back its size


def test_bench_table_and_cli_arguments(ict_asset, capsys):
    assert bench_rig.main(["--frames", "2", "--repeats", "1", "--asset", str(ict_asset)]) == 0
    table = capsys.readouterr().out
    assert "usdskel/project" in table and "numpy/project" in table and "usdskel/floor" in table
    with pytest.raises(SystemExit):
        bench_rig.main(["--frames", "0,x"])
    assert bench_rig.main(["--asset", str(ict_asset.parent / "missing.usdc")]) == 2


def test_bench_reports_the_expression_overhead(ict_asset, capsys):
    """The expression layer is measured beside the rig (no timing claim: CI machines vary;
    ``facerender bench rig`` shows the figure at F = 240, goal <= 10 %)."""
    result = bench_rig.run(frame_counts=(3,), repeats=1, as_json=True, asset=ict_asset)
    capsys.readouterr()
    ex = result["expressions"]
    assert ex["frames"] == 3 and ex["goal"] == bench_rig.EXPRESSION_GOAL == 0.10
    assert ex["controlled"] > 0 and ex["direct"] > 0 and ex["controls_ms"] > 0
    assert ex["overhead"] == ex["controlled"] / ex["direct"] - 1.0
    assert 0 < ex["controls_share"] and ex["repeats"] >= bench_rig.EXPRESSION_REPEATS
    assert ex["expressions"] >= 100 and ex["dofs"] > ex["expressions"]
    table = bench_rig.format_table(result, (3,))
    assert "expressions (F=3" in table and "overhead" in table and "goal <= 10 %" in table


class _SleepingPeer:
    """A peer whose evaluate takes a known wall time (sleeping: no CPU) and logs its calls."""

    def __init__(self, name, seconds, log):
        self.name, self.seconds, self.log = name, seconds, log

    def evaluate(self, times):
        self.log.append((self.name, float(times[0])))
        time.sleep(self.seconds)


def test_interleaved_samples_alternate_the_peers_and_time_them():
    """The bench's timing loop takes one sample of each peer in turn (the first one
    rotating), each (of several calls) after one untimed call of that peer, the same number
    of samples each,
    and measures what a call costs: 8 ms against 2 ms per call of sleep (ratio 4), no CPU;
    a sample of a single call has no untimed call before it."""
    log = []
    peers = {"slow": _SleepingPeer("slow", 0.008, log), "fast": _SleepingPeer("fast", 0.002, log)}
    wall, cpu = bench_rig.interleaved_samples(peers, repeats=4, calls=3, f_count=2,
                                             times_for=lambda i: np.array([float(i)]), pause=0.0)
    assert [len(v) for v in wall.values()] == [4, 4] and [len(v) for v in cpu.values()] == [4, 4]
    order = [name for name, _ in log]
    # per sample: one untimed call, then 3 timed ones; the first peer alternates
    assert order == ["slow"] * 4 + ["fast"] * 4 + ["fast"] * 4 + ["slow"] * 4 + \
        ["slow"] * 4 + ["fast"] * 4 + ["fast"] * 4 + ["slow"] * 4
    assert [t for name, t in log[:4]] == [3.0, 0.0, 1.0, 2.0]  # untimed call on other frames
    ratio = statistics.median(wall["slow"]) / statistics.median(wall["fast"])
    assert 2.5 < ratio < 4.5, ratio  # ms per frame: 8/2 and 2/2 over F = 2
    assert 3.9 < statistics.median(wall["slow"]) < 8.0
    assert max(max(v) for v in cpu.values()) < 1.0  # sleeping costs (almost) no CPU time
    log.clear()  # a sample of one (long) call: no untimed call before it
    bench_rig.interleaved_samples(peers, repeats=2, calls=1, f_count=1, times_for=lambda i: np.array([float(i)]),
                                  pause=0.0)
    assert log == [("slow", 0.0), ("fast", 0.0), ("fast", 1.0), ("slow", 1.0)]


def test_switch_ab_reports_both_settings_and_their_bits(ict_asset, capsys):
    """bench_rig_switch: a rig.rig fast path off and on with UsdSkel beside, interleaved in one
    process; the paired stores give the same bits (F = 2: an even F·N); an unknown switch is
    refused naming the known ones."""
    from pipeline.bench import bench_rig_switch

    import rig.rig as rig_mod

    before = rig_mod.PAIRED_STORES
    assert bench_rig_switch.main(["PAIRED_STORES", "--frames", "2", "--repeats", "1", "--json",
                                  "--asset", str(ict_asset)]) == 0
    result = json.loads(capsys.readouterr().out)
    assert rig_mod.PAIRED_STORES == before  # put back after every call
    assert result["switch"] == "PAIRED_STORES" and result["same_bits"] == {"2": True}
    assert set(result["2"]) == set(result["cpu_ms"]["2"]) == {"off", "on", "usdskel"}
    assert all(v > 0 for v in result["2"].values()) and min(result["kernel_ms"]["2"].values()) > 0
    assert bench_rig_switch.main(["PAIRED_STORE", "--asset", str(ict_asset)]) == 2
    assert "known: PAIRED_STORES" in capsys.readouterr().err
