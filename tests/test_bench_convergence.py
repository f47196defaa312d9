"""``facerender bench convergence``: its noise estimate, its fit, and a small run of it."""

from __future__ import annotations

import json
import time
from pathlib import Path

import numpy as np
import pytest

from pipeline.bench import bench_convergence as bc
from pipeline.cli import main as cli_main

DEFAULT_SHOT = Path(__file__).resolve().parents[1] / "scenes" / "default.usda"


def test_the_reference_noise_is_taken_out():
    """Gaussian 'renders' of a known image with a known deviation: the estimate finds the
    deviation of one render although the reference itself is noisy."""
    rng = np.random.default_rng(7)
    truth = np.full((64, 64, 3), 0.5)
    mask = np.ones((64, 64), bool)
    mask[:8] = False

    def render(sigma):
        return truth + rng.normal(0.0, sigma, truth.shape[:2])[..., None]  # grey noise: luminance σ

    ref = bc.Reference(render(0.05), render(0.05), mask)
    assert ref.noise == pytest.approx(0.05 / np.sqrt(2) / 0.5, rel=0.05)
    assert ref.noise_of([render(0.2), render(0.2)]) == pytest.approx(0.2 / 0.5, rel=0.05)
    # without taking it out, the estimate would be sqrt(0.2² + 0.05²/2) / 0.5: 1.6 % high
    assert ref.noise_of([truth]) == pytest.approx(0.0, abs=0.02)


def test_the_bright_share_tells_fireflies_from_even_noise():
    """Gaussian noise leaves about 1 % of the squared error in the brightest 0.1 % of pixels
    (their errors are the largest positive ones); a few bright outliers carry most of it."""
    rng = np.random.default_rng(3)
    truth = np.full((100, 100, 3), 0.5)
    mask = np.ones((100, 100), bool)
    ref = bc.Reference(truth, truth, mask)
    even = truth + rng.normal(0.0, 0.05, truth.shape[:2])[..., None]
    assert ref.bright_share([even]) < 0.05
    fireflies = even.copy()
    fireflies.reshape(-1, 3)[rng.choice(10000, 10, replace=False)] = 20.0  # 0.1 % of the pixels
    assert ref.bright_share([fireflies]) > 0.9


def test_the_fit_finds_a_power_law_and_the_cost_leaves_the_fixed_part_out():
    spp = np.array([1, 4, 16, 64])
    k, b = bc.fit_power_law(spp, 0.8 * spp ** -0.62)
    assert k == pytest.approx(0.8) and b == pytest.approx(0.62)
    assert bc.sample_cost(spp, 1.5 + 0.01 * spp) == pytest.approx(0.01)


@pytest.mark.slow
def test_a_small_run_measures_both_recipes_and_says_why_cycles_is_missing(capsys, tmp_path):
    """32², preview: the current recipe is less noisy per sample than the previous one and
    its noise falls faster; without a bpy Python, Cycles is skipped and the report says how
    to get it."""
    code = cli_main(["bench", "convergence", "--size", "32", "--qualities", "preview", "--json",
                     "--cycles-python", str(tmp_path / "no-such-python"), "--images", str(tmp_path)])
    assert code == 0
    r = json.loads(capsys.readouterr().out)
    assert r["cycles"].startswith("skipped") and "bpy==4.5.0" in r["cycles"]
    previous, current = r["qualities"]["preview"]["rows"]
    assert previous["renderer"].endswith(r["recipes"]["previous"]) and current["renderer"].endswith(r["recipes"]["current"])
    assert current["sampler"] == "MultijitterSampler" and previous["sampler"] == "IndependentSampler"
    assert current["noise"][-1] < 0.8 * previous["noise"][-1]  # at 16 spp
    assert 0.35 < previous["exponent"] < 0.65  # independent samples: about 1/2
    assert current["exponent"] > previous["exponent"]
    for row in (previous, current):
        assert row["ns_per_sample_per_pixel"] > 0 and row["seconds_to_goal"] > 0
        assert row["flip_denoised"] is None or 0.0 <= row["flip_denoised"] < 1.0
    assert (tmp_path / "convergence_preview.png").is_file()
    assert "current / previous" in bc.format_table(r)


def test_interleaved_timing_takes_turns_and_gives_a_ratio_per_round():
    """Two stand-in workloads of known cost per sample (sleeps: 2 and 6 ms a sample, 1 ms a
    call, so that the test holds under any load): each round runs both at spp and at 1 in
    turns, the first of a round last in the next; the cost leaves the fixed part out, the
    ratio is per round and its median is the figure."""
    calls = []

    def worker(name, ms_per_sample):
        def render(spp, seed):
            calls.append((name, spp))
            t0 = time.perf_counter()
            time.sleep(1e-3 * (1 + ms_per_sample * spp))
            return time.perf_counter() - t0
        return render

    timing = bc.interleaved_costs({"ours": worker("ours", 2), "peer": worker("peer", 6)}, spp=8, rounds=3, pixels=100)
    assert calls[:4] == [("ours", 8), ("peer", 8), ("ours", 1), ("peer", 1)]
    assert calls[4:8] == [("peer", 8), ("ours", 8), ("peer", 1), ("ours", 1)]  # turns swap each round
    assert len(timing["rounds"]) == 3 and timing["order"] == ["ours", "peer"]
    for r in timing["rounds"]:
        assert r["ratio"] == pytest.approx(r["ours"] / r["peer"])
        assert r["ours"] == pytest.approx(1e9 * (r["seconds"]["ours"][0] - r["seconds"]["ours"][1]) / 7 / 100)
        assert r["load_1min"] >= 0
    assert timing["ratio"] == pytest.approx(np.median([r["ratio"] for r in timing["rounds"]]))
    assert 0.2 < timing["ratio"] < 0.5  # a third of the peer's cost per sample
    rows = {"ours": {"spp_to_goal": 500.0}, "peer": {"spp_to_goal": 1000.0}}
    ratios = bc.apply_interleaved(rows, timing, pixels=100)
    assert ratios["time_ratio"] == pytest.approx(0.5 * timing["ratio"])
    assert len(ratios["time_ratio_by_round"]) == 3
    assert rows["ours"]["seconds_to_goal_interleaved"] == pytest.approx(
        500 * timing["ns_per_sample_per_pixel"]["ours"] * 100 * 1e-9)
    with pytest.raises(ValueError, match="spp >= 2"):
        bc.interleaved_costs({"ours": worker("ours", 2)}, spp=1, rounds=1, pixels=1)


@pytest.mark.slow
@pytest.mark.skipif(bc.bpy_python() is None, reason="no Python with bpy (see facerender bench convergence)")
def test_cycles_renders_the_same_frame_and_is_timed_in_turns_with_ours():
    """The exported frame in Cycles: the same pixels are covered, its noise falls with spp;
    then both renderers' per-sample costs timed in turns, each round with its own ratio."""
    plan = {"ladder": {"preview": (1, 4)}, "reference": {"preview": 16}, "denoise": {"preview": 4},
            "interleave": {"spp": {"preview": 256}, "rounds": 2}}
    # 256 spp (~0.5 s here): far above a call's fixed cost, so a round keeps its figure while
    # another test worker shares the cores (at 64, t(64) ≤ t(1) happened once with two workers)
    figures, mask, handle = bc.measure_facerender(DEFAULT_SHOT, "preview", bc_current(), plan, size=32)
    with bc.CyclesSession(handle, bc.bpy_python(), threads=2) as session:
        cycles = bc.measure_cycles(session, "preview", plan, mask, 32 * 32)
        timing = bc._interleave(handle, session, figures, cycles, plan, "preview", 32)
    covered = cycles["images"]["reference"][..., 3] > 0.5
    assert (covered == mask).mean() > 0.95  # the same camera and geometry
    assert cycles["noise"][1] < cycles["noise"][0]
    ours = figures["images"]["reference"][..., :3][mask].mean()
    theirs = cycles["images"]["reference"][..., :3][mask].mean()
    assert 0.5 < theirs / ours < 2.0  # the same lights, within what the two shaders differ by
    assert len(timing["rounds"]) == 2 and all(r["ratio"] > 0 for r in timing["rounds"])
    for row in (figures, cycles):
        assert row["interleaved_ns_per_sample_per_pixel"] > 0
        assert row["seconds_to_goal_interleaved"] > 0 and row["seconds_to_goal"] > 0  # the ladder's figure stays
    assert timing["time_ratio"] == pytest.approx(timing["spp_ratio"] * timing["ratio"])


def bc_current() -> str:
    from pipeline.scene.sampling import CURRENT

    return CURRENT
