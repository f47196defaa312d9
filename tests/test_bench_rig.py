"""pipeline.bench.bench_rig: the JSON shape and that the three peers agree (no timing claims here)."""

from __future__ import annotations

import json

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
        for pair in ("project_vs_usdskel", "numpy_vs_usdskel"):
            a = result["agreement"][f][pair]
            # points: 1e-5 × bbox diagonal (float32); normals are unit vectors
            assert a["points"] <= 1e-5 * a["bbox_diagonal"], (f, pair, a)
            assert a["normals"] <= 1e-5, (f, pair, a)
    assert result["repeats"] == 1 and result["machine"]["cpus"] >= 1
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
