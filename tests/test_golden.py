"""Golden renders of the default character, and proof that the gate works.

The golden test renders neutral (frame 1), joy (16) and a head turn (40) of
``scenes/default.usda`` at the golden settings (tests/golden.py: 128×128,
128 spp) and compares them with ``tests/data/golden/`` using ``facerender
diff`` semantics and the thresholds there. On failure the renders, references,
difference EXRs and an HTML report are left in ``tests/artifacts/golden/``.
Regenerate the references after an intended change with one command:

    .venv/bin/python tests/golden.py --bless

The gate tests render variants of the neutral frame built as shot layers over
the default shot: the same seed must match bit for bit, another seed must stay
inside the default thresholds, a 5 % darker face (at the same seed and at
another) or a moved key light must fail; a render of another size exits 3, a
truncated one 4. Eight small renders in all (~10 s here).
"""

from __future__ import annotations

from pathlib import Path

import pytest

import golden
from pipeline.review.diff import DEFAULT_THRESHOLDS, FAIL, PASS, WARN, compare, format_table
from pipeline.review.diff_cli import main_diff

pytestmark = pytest.mark.slow

NEUTRAL = golden.CASES["neutral"]


@pytest.fixture(scope="module")
def fresh(tmp_path_factory) -> Path:
    """The golden frames rendered now, in a folder of their own."""
    out = tmp_path_factory.mktemp("golden_render")
    golden.render_frames(out)
    return out


def _render_variant(tmp_path: Path, name: str, **changes) -> Path:
    shot = golden.shot_variant(tmp_path / f"{name}.usda", **changes)
    (path,) = golden.render_frames(tmp_path / name, shot, frames=(NEUTRAL,))
    return path


def _neutral(fresh: Path) -> Path:
    return fresh / f"default.{NEUTRAL:04d}.exr"


def test_golden_renders_match_the_references(fresh):
    if not (golden.GOLDEN_DIR / "manifest.json").is_file():
        pytest.fail("no golden references: run `.venv/bin/python tests/golden.py --bless` and commit tests/data/golden")
    result = compare(golden.GOLDEN_DIR, fresh)
    if result.code != PASS:
        index = golden.save_artifacts(result, fresh)
        pytest.fail(f"golden renders differ from tests/data/golden (exit {result.code}); artefacts in "
                    f"{golden.ARTIFACTS} (report {index}). If the change is intended: "
                    f"`.venv/bin/python tests/golden.py --bless`.\n{format_table(result)}")
    assert sorted(f.frame for f in result.frames) == sorted(golden.CASES.values())


def test_same_scene_same_seed_passes_exactly(fresh, tmp_path):
    (again,) = golden.render_frames(tmp_path, frames=(NEUTRAL,))
    result = compare(_neutral(fresh), again)
    (s,) = result.frames[0].sets
    assert result.code == PASS and s.max_error == 0.0 and s.rms == 0.0, format_table(result)


def test_other_seed_stays_within_the_default_thresholds(fresh, tmp_path):
    other = _render_variant(tmp_path, "seed", seed=1000)
    result = compare(_neutral(fresh), other)
    (s,) = result.frames[0].sets
    margin = DEFAULT_THRESHOLDS.fail / s.cell_max_error
    print(f"other seed: worst cell {s.cell_max_error:.4f}, fail {DEFAULT_THRESHOLDS.fail} "
          f"-> margin {margin:.2f}x; per-pixel max {s.max_error:.3f}")
    assert s.max_error > 0.01, "the seed did not change the noise: the test proves nothing"
    assert any("facerender:seed" in n for n in result.frames[0].notes)
    # the gate (fail) must not trip on seed noise; a warn on a cell or two is seed noise at 128 spp
    # (the scanned face's silhouette: one cell of 64 at 0.0042 against warn 0.004, thresholds.toml)
    assert result.code <= WARN, format_table(result)
    assert s.cells_over_warn <= 2, format_table(result)
    assert margin > 1.3, f"seed noise is within {margin:.2f}x of the fail threshold: too close"


def test_five_percent_albedo_change_fails(fresh, tmp_path):
    darker = _render_variant(tmp_path, "albedo", albedo_scale=0.95)
    assert main_diff([str(_neutral(fresh)), str(darker), "-q"]) == FAIL
    (s,) = compare(_neutral(fresh), darker).frames[0].sets
    assert s.cells_over_fail >= 5, f"only {s.cells_over_fail} cells over fail: the gate barely sees 5 %"


def test_five_percent_albedo_change_fails_at_another_seed_too(fresh, tmp_path):
    """The gate sees the change through the noise, not only through identical noise."""
    darker = _render_variant(tmp_path, "albedo_seed", albedo_scale=0.95, seed=1000)
    assert main_diff([str(_neutral(fresh)), str(darker), "-q"]) == FAIL


def test_moved_key_light_fails(fresh, tmp_path):
    moved = _render_variant(tmp_path, "light", key_light_offset=(10.0, 0.0, 0.0))
    assert main_diff([str(_neutral(fresh)), str(moved), "-q"]) == FAIL


def test_real_render_of_another_size_or_truncated_is_refused(fresh, tmp_path):
    """Exit 3 for a render of another size, 4 for a truncated one (renders, not synthetic files)."""
    import OpenImageIO as oiio

    small = tmp_path / "small.exr"
    src = oiio.ImageBuf(str(_neutral(fresh)))
    half_size = oiio.ImageBufAlgo.resize(src, roi=oiio.ROI(0, golden.WIDTH // 2, 0, golden.HEIGHT // 2, 0, 1, 0, 4))
    assert half_size.write(str(small), oiio.HALF)
    assert main_diff([str(_neutral(fresh)), str(small), "-q"]) == 3
    data = _neutral(fresh).read_bytes()
    cut = tmp_path / "cut.exr"
    cut.write_bytes(data[: len(data) * 2 // 3])
    assert main_diff([str(_neutral(fresh)), str(cut), "-q"]) == 4
