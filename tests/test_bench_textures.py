"""``facerender bench textures``: the smaller map sets it swaps in are the built maps averaged down."""

from __future__ import annotations

import numpy as np
import pytest

from pipeline.bench.bench_textures import box_down


def test_box_down_averages_blocks_and_keeps_the_mean():
    rng = np.random.default_rng(5)
    texels = rng.random((64, 64, 3)).astype(np.float32)
    small = box_down(texels, 16)
    assert small.shape == (16, 16, 3) and small.dtype == np.float32
    np.testing.assert_allclose(small[2, 5], texels[8:12, 20:24].mean(axis=(0, 1)), rtol=1e-6)
    assert small.mean() == pytest.approx(texels.mean(), rel=1e-6)
    np.testing.assert_array_equal(box_down(texels, 64), texels)
    with pytest.raises(ValueError, match="maps of 64² cannot be box-averaged to 48²"):
        box_down(texels, 48)
