"""pipeline.bench.bench_transfer: the JSON shape, the CLI, and figures that must hold (no timing claims)."""

from __future__ import annotations

import json

import pytest

from pipeline.bench import bench_transfer


def test_bench_json_shape_and_figures(capsys):
    if not (bench_transfer.SCAN_DIR / "LeePerrySmith.obj").is_file():
        pytest.skip("../shared/assets/lee-perry-smith is not beside the repository")
    from pipeline.cli import main as cli_main

    assert cli_main(["bench", "transfer", "--resolutions", "64", "--json"]) == 0
    printed = capsys.readouterr().out
    assert printed.count("\n") == 1  # exactly one JSON object
    r = json.loads(printed)["64"]
    assert r["total_s"] > 0 and r["project_us_per_texel"] > 0 and r["numpy_nearest_us_per_texel"] > 0
    assert r["covered"] > 0.9 * r["texels"]
    # the 9-landmark alignment puts the ICT face within a few mm of the scan
    assert r["distance_cm"]["median"] < 0.5 and r["distance_cm"]["p95"] < 1.5
    # the scan's colour map has light from above baked in; after de-lighting it is gone
    before, after = r["delight"]["before"], r["delight"]["after"]
    assert before["up_down"] > 1.1 and before["light_direction"][1] > 0.5
    assert after["directional"] < 0.2 * before["directional"]


def test_bench_needs_the_shared_assets(monkeypatch, tmp_path, capsys):
    monkeypatch.setattr(bench_transfer, "SCAN_DIR", tmp_path / "nowhere")
    assert bench_transfer.main(["--resolutions", "8"]) == 2
    assert "LeePerrySmith.obj: missing" in capsys.readouterr().err
