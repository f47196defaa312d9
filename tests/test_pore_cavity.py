"""Pores read as dots (shading.skin_appearance.with_pore_cavities): the pit bottoms darker in
the static shade, the face's mean albedo kept, the skin between the pores barely moved."""

from __future__ import annotations

import numpy as np

from shading.skin_appearance import PORE_CAVITY_DARKENING, AppearanceMaps, with_pore_cavities


def test_pore_bottoms_darken_and_the_mean_albedo_stays():
    R = 64
    pores = np.zeros((R, R), np.float32)
    pores[::8, ::8] = -0.005  # the deepest pits
    pores[4::8, 4::8] = -0.0025  # half as deep
    maps = AppearanceMaps(melanin=np.full((R, R), 0.05, np.float32), blood=np.full((R, R), 0.02, np.float32),
                          shade=np.ones((R, R, 3), np.float32), base=(0.05, 0.02), regions={})
    filled = np.ones((R, R), bool)
    out = with_pore_cavities(maps, pores, filled)
    a0, a1 = maps.albedo(), out.albedo()
    np.testing.assert_allclose(a1[filled].mean(axis=0), a0[filled].mean(axis=0), rtol=5e-4)  # float32 sums
    skin = pores == 0
    deep, half = pores == pores.min(), pores == -0.0025
    ratio = lambda m: float((a1[m] / a0[m]).mean())  # noqa: E731
    assert abs(ratio(deep) / ratio(skin) - (1 - PORE_CAVITY_DARKENING)) < 1e-4
    assert abs(ratio(half) / ratio(skin) - (1 - PORE_CAVITY_DARKENING * 0.25)) < 1e-4  # c² falls off fast
    assert abs(ratio(skin) - 1.0) < 0.01  # the renormalisation is small
    np.testing.assert_array_equal(out.melanin, maps.melanin)  # chromophores untouched: the blush still works
