"""OIDN denoising (pipeline.scene.denoise) on a real, small Mitsuba render: it brings a
4 spp image closer to a 1024 spp reference, leaves its inputs alone, and is
deterministic."""

from __future__ import annotations

import sys

import numpy as np
import pytest

# Not skipped when mitsuba-oidn is missing: it is pinned in requirements.txt,
# so its absence is a broken install, and denoise() then says what to install.
from pipeline.scene.denoise import DenoiserUnavailable, denoise, prefilter_guides

RES = 96  # at 64 px OIDN has too little context: its gain is closer to 2x and seed-dependent
NOISY_SPP, REFERENCE_SPP = 4, 1024
# Measured RMSE ratio (noisy / denoised) on this scene: 3.4-3.9x over seeds
# 1-6, with or without the auxiliary images. 2x keeps a wide margin for OIDN or
# Mitsuba updates while still failing if the filter does nothing useful
# (denoise returning its input scores 1x). Be gentle raising it.
MIN_GAIN = 2.0


def _scene():
    import mitsuba as mi

    from rig.backend import MITSUBA_VARIANT

    mi.set_variant(MITSUBA_VARIANT)
    T = mi.ScalarTransform4f
    return mi.load_dict({
        "type": "scene",
        # One pass gives the beauty and the guides OIDN wants: channels
        # R G B, albedo.R G B, nn.X Y Z (world-space shading normal).
        "integrator": {"type": "aov", "aovs": "albedo:albedo,nn:sh_normal",
                       "integrator": {"type": "path", "max_depth": 4}},
        "sensor": {"type": "perspective", "fov": 40,
                   "to_world": T().look_at(origin=[0, 1, 4], target=[0, 0, 0], up=[0, 1, 0]),
                   "film": {"type": "hdrfilm", "width": RES, "height": RES, "rfilter": {"type": "box"}},
                   "sampler": {"type": "independent"}},
        "sphere": {"type": "sphere", "radius": 0.8,
                   "bsdf": {"type": "diffuse", "reflectance": {"type": "rgb", "value": [0.7, 0.3, 0.2]}}},
        "floor": {"type": "rectangle", "to_world": T().translate([0, -0.8, 0]).rotate([1, 0, 0], -90).scale(3),
                  "bsdf": {"type": "diffuse", "reflectance": {"type": "rgb", "value": [0.5, 0.5, 0.5]}}},
        "light": {"type": "rectangle", "to_world": T().translate([1, 2.5, 1]).rotate([1, 0, 0], 90),
                  "emitter": {"type": "area", "radiance": {"type": "rgb", "value": [5, 5, 5]}}},
    })


@pytest.fixture(scope="module")
def renders():
    """(beauty, albedo, normal) at 4 spp and (beauty, albedo, normal) at 1024 spp, (RES, RES, 3) float32 each."""
    import mitsuba as mi

    scene = _scene()
    noisy = np.array(mi.render(scene, spp=NOISY_SPP, seed=1))
    reference = np.array(mi.render(scene, spp=REFERENCE_SPP, seed=0))
    return noisy[..., 0:3].copy(), noisy[..., 3:6].copy(), noisy[..., 6:9].copy(), reference[..., :3].copy(), \
        reference[..., 3:6].copy(), reference[..., 6:9].copy()


def _rmse(a, b):
    return float(np.sqrt(np.mean((a.astype(np.float64) - b) ** 2)))


@pytest.mark.parametrize("guides", ["none", "albedo+normal"])
def test_denoising_brings_a_noisy_render_closer_to_the_reference(renders, guides):
    beauty, albedo, normal, reference, *_ = renders
    aux = (albedo, normal) if guides == "albedo+normal" else ()
    out = denoise(beauty, *aux)
    assert out.shape == beauty.shape and out.dtype == np.float32 and np.isfinite(out).all()
    before, after = _rmse(beauty, reference), _rmse(out, reference)
    print(f"\n{guides}: RMSE vs {REFERENCE_SPP} spp: {NOISY_SPP} spp {before:.5f}, denoised {after:.5f}, "
          f"{before / after:.2f}x lower")
    assert before / after >= MIN_GAIN, f"RMSE {before:.5f} -> {after:.5f}: only {before / after:.2f}x lower"
    # The denoiser must not shift the image's overall level (a bias the RMSE could hide).
    assert abs(out.mean() - reference.mean()) < 0.02 * reference.mean()


def test_inputs_are_unchanged_and_not_shared(renders):
    beauty, albedo, normal, *_ = renders
    copies = [a.copy() for a in (beauty, albedo, normal)]
    out = denoise(beauty, albedo, normal)
    for given, copy in zip((beauty, albedo, normal), copies):
        np.testing.assert_array_equal(given, copy)
        assert not np.shares_memory(out, given)
    out[...] = -1  # the result is the caller's: writing it touches nothing else
    np.testing.assert_array_equal(denoise(beauty, albedo, normal), denoise(copies[0], copies[1], copies[2]))


def test_same_input_gives_bit_identical_output(renders):
    beauty, albedo, normal, *_ = renders
    first = denoise(beauty, albedo, normal)
    denoise(beauty[::2, ::2], albedo[::2, ::2], normal[::2, ::2])  # another size in between (filter cache)
    denoise(beauty)
    again = denoise(beauty.copy(), albedo.copy(), normal.copy())
    assert first.tobytes() == again.tobytes()


def test_prefiltered_guides_are_closer_to_clean_ones_and_denoise_with_clean_aux(renders):
    """OIDN's two-pass mode: the 4-spp albedo and normal, filtered on their own, come closer to
    the 1024-spp guides (edges and the floor's antialiasing are what the 4-spp guides miss);
    denoising with them as clean guides still brings the beauty towards the reference."""
    beauty, albedo, normal, reference, ref_albedo, ref_normal = renders
    clean_albedo, clean_normal = prefilter_guides(albedo, normal)
    assert clean_albedo.shape == albedo.shape and clean_albedo.dtype == np.float32
    assert _rmse(clean_albedo, ref_albedo) < 0.8 * _rmse(albedo, ref_albedo)
    assert _rmse(clean_normal, ref_normal) < 0.8 * _rmse(normal, ref_normal)
    out = denoise(beauty, clean_albedo, clean_normal, clean_aux=True)
    assert _rmse(beauty, reference) / _rmse(out, reference) >= MIN_GAIN
    np.testing.assert_array_equal(prefilter_guides(albedo, normal)[0], clean_albedo)  # deterministic
    # prefilter=True (the frame loop's way) is exactly that two-pass mode
    assert denoise(beauty, albedo, normal, prefilter=True).tobytes() == out.tobytes()
    assert prefilter_guides(albedo, None)[1] is None


def test_ldr_mode_denoises_an_srgb_encoded_frame_and_refuses_hdr_values(renders):
    """LDR, sRGB-encoded input (OIDN's ``srgb``): decoded back, the frame is closer to the
    reference; values above 1 are refused in LDR mode (OIDN would clip them unsaid)."""
    import colour

    beauty, albedo, normal, reference, *_ = renders
    encoded = colour.cctf_encoding(np.clip(beauty, 0, 1), function="sRGB").astype(np.float32)
    out = denoise(encoded, albedo, normal, hdr=False, srgb=True)
    decoded = colour.cctf_decoding(np.clip(out, 0, 1), function="sRGB")
    assert _rmse(np.clip(beauty, 0, 1), reference) / _rmse(decoded, reference) >= MIN_GAIN
    with pytest.raises(ValueError, match=r"LDR mode .* values in \[0, 1\]; beauty has \d+ above 1"):
        denoise(np.full((8, 8, 3), 1.5, np.float32), hdr=False)


def test_bad_inputs_are_refused_with_a_reason():
    img = np.full((8, 10, 3), 0.5, np.float32)
    with pytest.raises(ValueError, match=r"beauty must be \(H, W, 3\), got shape \(8, 10, 4\)"):
        denoise(np.zeros((8, 10, 4), np.float32))
    with pytest.raises(ValueError, match=r"albedo has shape \(8, 9, 3\) but beauty has \(8, 10, 3\)"):
        denoise(img, img[:, :9], img[:, :9])
    with pytest.raises(ValueError, match=r"normal has shape \(10, 8, 3\) but beauty has \(8, 10, 3\)"):
        denoise(img, img, np.zeros((10, 8, 3), np.float32))
    with pytest.raises(ValueError, match="normal image only together with an albedo"):
        denoise(img, normal=img)
    bad = img.copy()
    bad[2, 3, 1] = np.nan
    with pytest.raises(ValueError, match="beauty has 1 non-finite values"):
        denoise(bad)
    with pytest.raises(ValueError, match="albedo has 1 non-finite values"):
        denoise(img, bad)
    negative = img.copy()
    negative[0, 0, 0] = -1e-3
    with pytest.raises(ValueError, match="beauty has 1 negative values"):
        denoise(negative)


def test_missing_package_names_what_to_install(monkeypatch):
    monkeypatch.setitem(sys.modules, "mitsuba_oidn", None)  # makes `import mitsuba_oidn` fail
    with pytest.raises(DenoiserUnavailable, match=r"pip install mitsuba-oidn==0\.1\.2"):
        denoise(np.zeros((4, 4, 3), np.float32))


def test_input_scale_reaches_oidn_and_auto_is_oidns_own(renders):
    """``input_scale`` reaches OIDN: the scale OIDN's auto-exposure would pick
    (bench_denoise.oidn_auto_exposure, computed here) gives its default result to float
    rounding, a scale 4x off changes it visibly; bad scales are refused."""
    from pipeline.bench.bench_denoise import oidn_auto_exposure

    beauty, albedo, normal, *_ = renders
    auto = oidn_auto_exposure(beauty)
    default = denoise(beauty, albedo, normal)
    same = denoise(beauty, albedo, normal, input_scale=auto)
    off = denoise(beauty, albedo, normal, input_scale=4 * auto)
    assert np.abs(same - default).max() < 1e-4 * default.max()
    assert np.abs(off - default).max() > 1e-2 * default.max()
    assert abs(oidn_auto_exposure(3 * beauty) * 3 / auto - 1) < 1e-6  # an exposure, inverse to the image's level
    for bad in (0.0, -1.0, float("nan"), float("inf")):
        with pytest.raises(ValueError, match=r"input_scale must be a finite number > 0 .*got"):
            denoise(beauty, input_scale=bad)
