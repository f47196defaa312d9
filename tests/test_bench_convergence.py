"""``facerender bench convergence``: its noise estimate, its fit, and a small run of it."""

from __future__ import annotations

import json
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


@pytest.mark.slow
@pytest.mark.skipif(bc.bpy_python() is None, reason="no Python with bpy (see facerender bench convergence)")
def test_cycles_renders_the_same_frame():
    """The exported frame in Cycles: the same pixels are covered, its noise falls with spp."""
    plan = {"ladder": {"preview": (1, 4)}, "reference": {"preview": 16}, "denoise": {"preview": 4}}
    figures, mask, handle = bc.measure_facerender(DEFAULT_SHOT, "preview", bc_current(), plan, size=32)
    cycles = bc.measure_cycles(handle, "preview", plan, mask, bc.bpy_python(), threads=2)
    covered = cycles["images"]["reference"][..., 3] > 0.5
    assert (covered == mask).mean() > 0.95  # the same camera and geometry
    assert cycles["noise"][1] < cycles["noise"][0]
    ours = figures["images"]["reference"][..., :3][mask].mean()
    theirs = cycles["images"]["reference"][..., :3][mask].mean()
    assert 0.5 < theirs / ours < 2.0  # the same lights, within what the two shaders differ by


def bc_current() -> str:
    from pipeline.scene.sampling import CURRENT

    return CURRENT
