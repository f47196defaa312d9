"""``facerender bench volume`` on a small frame of the emotions shot."""

import json
from pathlib import Path

from pipeline.bench import bench_volume
from pipeline.cli import main as cli_main

EMOTIONS = Path(__file__).resolve().parents[1] / "scenes" / "emotions.usda"


def test_bench_volume_compares_both_media(capsys):
    assert cli_main(["bench", "volume", "--shot", str(EMOTIONS), "--frame", "16", "--width", "16", "--height", "16",
                     "--spp", "1", "--repeats", "1", "--texture-resolution", "256", "--json"]) == 0
    r = json.loads(capsys.readouterr().out)
    assert set(r["render_ms"]) == {"maps", "homogeneous"} and min(r["render_ms"].values()) > 0
    assert abs(r["render_ratio_maps_to_homogeneous"] - r["render_ms"]["maps"] / r["render_ms"]["homogeneous"]) < 1e-9
    # only the map-coloured volume builds a grid in set_frame
    assert r["set_frame_maps_ms"]["maps"] > r["set_frame_maps_ms"]["homogeneous"]
    assert all(0.8 < c < 1.25 for c in r["colour_ratio_maps_to_homogeneous"])  # same tone on average
    assert "ratio maps / homogeneous" in bench_volume.format_report(r)


def test_bench_volume_bad_arguments(capsys):
    assert bench_volume.main(["--shot", str(EMOTIONS), "--frame", "9999"]) == 2
    assert bench_volume.main(["--shot", str(EMOTIONS), "--repeats", "0"]) == 2
    assert "facerender bench volume:" in capsys.readouterr().err
