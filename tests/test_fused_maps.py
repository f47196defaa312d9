"""The fused per-frame skin maps (shading.fused_maps) against the per-texel reference.

The reference is :func:`shading.maps.blend_frame` (every texel rasterised, map by map), on
the real ICT face and its procedural texture set (:func:`shading.skin_appearance.face_maps`),
small maps. Bounds, and why:

* at ``L = R`` (coarse = fine) the only departures are the packing (12-bit masks: 2/4095 of
  blush; the table's 11/11/10-bit RGB), the float16 static inputs (2⁻¹¹ relative) and the
  table's nearest melanin row for the blush's ratio (≤ 1.5e-3 over the skin's range at
  full blush): albedo ≤ 1/255, the decoded normal ≤ 2e-3, roughness ≤ 1e-3;
* with coarser fields each fine texel takes the nearest coarse texel's: the error is the
  field's change over half a coarse texel (and, along the charts' borders, over the
  padding a coarse texel outside the chart holds). At R = 256, L = 128 (a coarse texel
  ~2.3 mm on the cheek, 8 × film's 1024² for 4096²) 99.9 % of the face's texels stay within
  1/255 in albedo (measured 0.002), the largest 0.008; ``facerender bench maps`` reports
  the same at film resolution (under 3e-3 at 1024²).
"""

from __future__ import annotations

import numpy as np
import pytest

from rig.backend import Float, TensorXf, dr
from shading import fused_maps
from shading.maps import blend_frame, blush_tint

R = 256


@pytest.fixture(scope="module")
def head(ict_asset):
    from rig.rig import Rig

    return Rig.from_usd(str(ict_asset)).meshes[0]


@pytest.fixture(scope="module")
def face(head):
    from shading.skin_appearance import face_maps
    from shading.uv_layout import UVLayout

    layout = UVLayout.build(head, R, faces="M_Face")
    return layout, face_maps(head, layout)


@pytest.fixture(scope="module")
def frame_inputs(head):
    """A frame's blush, wrinkle (smooth fields) and strain (a smooth stretch of up to ~15 %)."""
    from pipeline.bench.bench_maps import frame_points, frame_values
    from rig.strain import StrainLayout, vertex_strain

    values, points = frame_values(head, 2), frame_points(head, 2)
    layout = StrainLayout.build(head)
    strain = [vertex_strain(layout, TensorXf(points[f][None])).array for f in range(2)]
    return values, strain


def _reference(layout, maps, values, strain):
    out = blend_frame(layout, maps.to_device(), Float(values[0]), Float(values[1]), blush_tint(), strain=strain)
    return {k: out[k].numpy() for k in ("albedo", "normal", "roughness")}


def _errors(fast, ref, texels):
    got = {"albedo": fast["albedo"].numpy(), "normal": fast["normal"].numpy() * 2 - 1,
           "roughness": fast["roughness"].numpy()[..., 0]}
    return {k: np.abs(got[k] - ref[k]).reshape(R * R, -1).max(axis=1)[texels.ravel()] for k in got}


def test_fused_equals_the_reference_when_the_fields_are_not_coarser(head, face, frame_inputs):
    layout, maps = face
    values, strain = frame_inputs
    fused = fused_maps.FusedMaps.build(head, layout, maps.arrays(), mask_res=R)
    assert fused.mask_layout is layout
    err = _errors(fused.frame(Float(values[0, 0]), Float(values[0, 1]), strain[0]),
                  _reference(layout, maps, values[0], strain[0]), layout.filled_np)
    assert err["albedo"].max() <= 1 / 255, err["albedo"].max()
    assert err["normal"].max() <= 2e-3, err["normal"].max()
    assert err["roughness"].max() <= 1e-3, err["roughness"].max()
    # the frame moves the maps far more than that (the bound is not vacuous)
    rest = fused.frame(Float(np.zeros_like(values[0, 0])), Float(np.zeros_like(values[0, 1])))
    assert np.abs(rest["albedo"].numpy() - _reference(layout, maps, values[0], strain[0])["albedo"]).max() > 0.03


def test_pallor_follows_the_reference_blood(head, face, frame_inputs):
    """Fear's pallor lowers the blood the fused path packs with the blush: with a pallor
    field beside the blush the maps equal the reference's (blush and pallor blood together,
    :func:`shading.maps.blend_albedo_blood`) to the same bounds, and the pale texels are
    lighter and less red than without it (the bound is not vacuous)."""
    layout, maps = face
    values, strain = frame_inputs
    pallor = np.clip(1.0 - values[0, 0], 0.0, 1.0).astype(np.float32)  # pale where the blush is low
    fused = fused_maps.FusedMaps.build(head, layout, maps.arrays(), mask_res=R)
    got = fused.frame(Float(values[0, 0]), Float(values[0, 1]), strain[0], pallor=Float(pallor))
    out = blend_frame(layout, maps.to_device(), Float(values[0, 0]), Float(values[0, 1]), blush_tint(),
                      strain=strain[0], pallor=Float(pallor))
    ref = {k: out[k].numpy() for k in ("albedo", "normal", "roughness")}
    err = _errors(got, ref, layout.filled_np)
    assert err["albedo"].max() <= 1 / 255, err["albedo"].max()
    flushed = fused.frame(Float(values[0, 0]), Float(values[0, 1]), strain[0])["albedo"].numpy()
    pale = got["albedo"].numpy()
    face_texels = layout.filled_np & (pallor.max() > 0)
    redness = (pale[..., 0] - pale[..., 1]) - (flushed[..., 0] - flushed[..., 1])
    assert np.median(redness[face_texels]) < 0 and np.median((pale - flushed).sum(-1)[face_texels]) > 0


@pytest.mark.parametrize("coarse, max_run, run, mode", [(R // 4, 4, 4, "blood"), (R // 4, 8, 8, "blood"),
                                                        (R // 2, 8, 8, "blood"), (R, 8, 8, "blood"),
                                                        (R // 4, 2, 2, "tint"), (R // 4, 8, 8, "tint")])
def test_runs_of_texels_give_the_maps_of_one_lane_per_texel(head, face, frame_inputs, coarse, max_run, run, mode):
    """The combine's lanes computing runs of texels (2 to 8 a lane: inside one coarse texel,
    or over 2 or 8 whole ones read with one packet gather; the statics read and the maps
    written as packets) write the same bits as one lane per texel: the runs' loads, indices
    and stores lose and move no texel (with pallor and an albedo gain; also without the
    appearance model, the blush a tint, where the NumPy peer agrees too)."""
    layout, maps = face
    values, strain = frame_inputs
    arrays = maps.arrays()
    if mode == "tint":
        arrays = {k: v for k, v in arrays.items() if k not in ("melanin", "blood", "shade")}
    kw = dict(mask_res=coarse, tint=blush_tint(), gain=(0.9, 1.0, 1.1))
    runs = fused_maps.FusedMaps.build(head, layout, arrays, max_run=max_run, **kw)
    single = fused_maps.FusedMaps.build(head, layout, arrays, max_run=1, **kw)
    assert (runs.run, single.run, runs.mode) == (run, 1, mode)
    np.testing.assert_array_equal(runs.static_map("shade_g"), single.static_map("shade_g"))
    pallor = Float(np.clip(1.0 - values[0, 0], 0.0, 1.0).astype(np.float32))
    a = runs.frame(Float(values[0, 0]), Float(values[0, 1]), strain[0], pallor=pallor)
    b = single.frame(Float(values[0, 0]), Float(values[0, 1]), strain[0], pallor=pallor)
    for name in ("albedo", "normal", "roughness", "blush_mask", "wrinkle_mask"):
        np.testing.assert_array_equal(a[name].numpy(), b[name].numpy(), err_msg=name)
    assert np.ptp(a["albedo"].numpy()[layout.filled_np], axis=0).min() > 0.05  # maps with detail, not a constant
    if mode == "tint":
        from pipeline.bench.bench_maps import frame_points
        from rig.strain import StrainLayout, strain_np

        ref = fused_maps.frame_np(runs, fused_maps.static_arrays(arrays, kw["gain"]), values[0, 0], values[0, 1],
                                  strain=strain_np(StrainLayout.build(head), frame_points(head, 1)[0]))
        assert np.abs(a["albedo"].numpy() - ref["albedo"]).max() <= 2e-3


def test_coarse_fields_stay_within_a_level_of_the_reference(head, face, frame_inputs):
    layout, maps = face
    values, strain = frame_inputs
    fused = fused_maps.FusedMaps.build(head, layout, maps.arrays(), mask_res=R // 2)
    assert fused.mask_layout.resolution == R // 2
    out = fused.frame(Float(values[0, 0]), Float(values[0, 1]), strain[0])
    assert tuple(out["albedo"].shape) == (R, R, 3) and tuple(out["blush_mask"].shape) == (R // 2, R // 2)
    err = _errors(out, _reference(layout, maps, values[0], strain[0]), layout.covered_np)
    q = {k: float(np.quantile(v, 0.999)) for k, v in err.items()}
    assert q["albedo"] <= 1 / 255 and q["normal"] <= 0.01 and q["roughness"] <= 1 / 255, q
    assert err["albedo"].max() <= 0.015 and err["normal"].max() <= 0.02 and err["roughness"].max() <= 0.01


def test_the_numpy_peer_does_the_same_work(head, face, frame_inputs):
    from rig.strain import StrainLayout, strain_np

    from pipeline.bench.bench_maps import frame_points

    layout, maps = face
    values, strain = frame_inputs
    fused = fused_maps.FusedMaps.build(head, layout, maps.arrays(), mask_res=R // 4)
    got = fused.frame(Float(values[0, 0]), Float(values[0, 1]), strain[0])
    ref = fused_maps.frame_np(fused, fused_maps.static_arrays(maps.arrays()), values[0, 0], values[0, 1],
                              strain=strain_np(StrainLayout.build(head), frame_points(head, 1)[0]))
    for name, value in ref.items():
        assert tuple(got[name].shape) == value.shape, name
        assert np.abs(got[name].numpy() - value).max() <= 2e-3, name


def test_no_kernel_is_compiled_after_the_first_frame(head, face, frame_inputs):
    layout, maps = face
    values, strain = frame_inputs
    fused = fused_maps.FusedMaps.build(head, layout, maps.arrays(), mask_res=R // 4)
    fused.frame(Float(values[0, 0]), Float(values[0, 1]), strain[0])
    dr.sync_thread()
    dr.set_flag(dr.JitFlag.KernelHistory, True)
    try:
        dr.kernel_history()
        fused.frame(Float(values[1, 0]), Float(values[1, 1]), strain[1])
        dr.sync_thread()
        kernels = dr.kernel_history([dr.KernelType.JIT])
    finally:
        dr.set_flag(dr.JitFlag.KernelHistory, False)
    assert len(kernels) >= 2  # the coarse pass and the combine
    assert all(k.get("cache_hit", False) for k in kernels), [k.get("operation_count") for k in kernels]
    # the combine is one kernel over the texels (one scatter a map: a second would split it)
    assert [k["size"] for k in kernels].count(R * R // fused.run) == 1, [k["size"] for k in kernels]


def test_bad_input_is_rejected(head, face):
    layout, maps = face
    with pytest.raises(ValueError, match="must divide"):
        fused_maps.FusedMaps.build(head, layout, maps.arrays(), mask_res=100)
    fused = fused_maps.FusedMaps.build(head, layout, maps.arrays(), mask_res=R // 4)
    bad = np.zeros(head.num_points, np.float32)
    bad[7] = np.nan
    with pytest.raises(ValueError, match="NaN"):
        fused.frame(bad, np.zeros_like(bad))
    with pytest.raises(ValueError, match="per-vertex values"):
        fused.frame(np.zeros(5, np.float32), np.zeros(5, np.float32))


def test_mask_resolution_divides_and_coarsens_only_film_maps():
    assert fused_maps.mask_resolution(4096) == 1024
    assert fused_maps.mask_resolution(2048) == 512
    assert fused_maps.mask_resolution(1024) == 512
    assert fused_maps.mask_resolution(256) == 256
    assert fused_maps.mask_resolution(3000) == 750
    assert fused_maps.mask_resolution(1000) == 1000  # 512 does not divide 1000


def test_run_length_keeps_runs_in_a_row_and_on_whole_coarse_texels():
    assert fused_maps.run_length(4096, 1024) == fused_maps.MAX_RUN == 8  # two coarse texels a run
    assert fused_maps.run_length(4096, 1024, max_run=4) == 4  # one coarse texel
    assert fused_maps.run_length(4096, 1024, max_run=6) == 4  # powers of two (packets)
    assert fused_maps.run_length(1000, 1000) == 8  # eight coarse texels
    assert fused_maps.run_length(3000, 1000) == 1  # 3 fine texels a coarse one: 2 or 4 would straddle
    assert fused_maps.run_length(12, 12) == 4  # 8 does not divide the row
    assert fused_maps.run_length(4096, 1024, max_run=64) == fused_maps.PACKET_MAX


def test_packed_table_is_the_table_to_its_bits():
    from shading.skin_spectral import appearance_lut

    lut = np.clip(appearance_lut(), 0, 1)
    err = np.abs(fused_maps.unpacked_table() - lut)
    assert err[..., :2].max() <= 0.5 / 2047 + 1e-7 and err[..., 2].max() <= 0.5 / 1023 + 1e-7


# --------------------------------------------------------------------------
# The face maps' disk cache (shading.map_cache)
# --------------------------------------------------------------------------

def test_face_maps_cache_is_reused_and_invalidated(head, tmp_path, monkeypatch):
    import dataclasses

    from shading import map_cache
    from shading.uv_layout import UVLayout

    monkeypatch.setenv("FACERENDER_CACHE_DIR", str(tmp_path))
    layout = UVLayout.build(head, 64, faces="M_Face")
    tone = (0.45, 0.3, 0.25)
    built = map_cache.cached_face_maps(head, layout, 7, tone, min_resolution=64)
    (entry,) = tmp_path.iterdir()
    assert entry.name.startswith("face_maps-64-") and not list(tmp_path.glob("*.tmp"))
    loaded = map_cache.cached_face_maps(head, layout, 7, tone, min_resolution=64)
    for name in ("albedo", "normal", "wrinkle_normal", "roughness", "wrinkle_roughness", "sharp_lobe"):
        np.testing.assert_array_equal(getattr(loaded, name), getattr(built, name))
    np.testing.assert_array_equal(loaded.arrays()["blood"], built.arrays()["blood"])
    # the second call read the entry: what is on disk is what comes back
    np.save(entry / "albedo.npy", built.albedo * np.float32(0.5))
    np.testing.assert_array_equal(map_cache.cached_face_maps(head, layout, 7, tone, min_resolution=64).albedo,
                                  built.albedo * np.float32(0.5))
    # another seed is another entry; so is another tone, rest shape, layout or region factor
    map_cache.cached_face_maps(head, layout, 8, tone, min_resolution=64)
    assert len(list(tmp_path.iterdir())) == 2
    key = map_cache.cache_key(head, layout, 7, tone, None, "M_Face")
    moved = dataclasses.replace(head, rest_points=head.rest_points * np.float32(1.01))
    others = [map_cache.cache_key(head, layout, 7, (0.5, 0.3, 0.25), None, "M_Face"),
              map_cache.cache_key(moved, layout, 7, tone, None, "M_Face"),
              map_cache.cache_key(head, UVLayout.build(head, 64, faces="M_Face", pad_texels=2), 7, tone, None, "M_Face"),
              map_cache.cache_key(head, layout, 7, tone, {"lips": (0.8, 4.0, 1.0)}, "M_Face")]
    assert key not in others and len(set(others)) == 4
    # a truncated entry is rebuilt and replaced
    (entry / "normal.npy").write_bytes(b"\x93NUMPY")
    again = map_cache.cached_face_maps(head, layout, 7, tone, min_resolution=64)
    np.testing.assert_array_equal(again.normal, built.normal)
    assert np.load(entry / "normal.npy").shape == (64, 64, 3)


def test_small_maps_are_not_cached(head, tmp_path, monkeypatch):
    from shading import map_cache
    from shading.uv_layout import UVLayout

    monkeypatch.setenv("FACERENDER_CACHE_DIR", str(tmp_path))
    map_cache.cached_face_maps(head, UVLayout.build(head, 64, faces="M_Face"), 7, (0.45, 0.3, 0.25))
    assert not tmp_path.exists() or not list(tmp_path.iterdir())
