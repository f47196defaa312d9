"""UV layout, mask baking and map blending (shading.uv_layout / maps / skin_textures), bench maps.

The battery of STYLE.md §12 for the texture kernels: known values (the mask
at a vertex is the vertex's value), zero / identity cases (bit-identical base
maps), clamping, NaN input, batched vs one-at-a-time, the drjit path against
the NumPy reference, seams, colour round trips. Real ICT asset, small maps.
"""

from __future__ import annotations

import json

import numpy as np
import pytest

from rig.backend import Float, TensorXf, dr
from rig.character import MeshTopology
from shading import maps
from shading.colour import display_to_linear, linear_to_display
from shading.skin_textures import (SKIN_TONE_SRGB, WRINKLE_REGIONS, Landmarks, base_maps, skin_maps,
                                   wrinkle_heights)
from shading.uv_layout import EMPTY, UVLayout, face_corner_uvs, mitsuba_texcoords

R = 256  # test map resolution: ~64 k texels, the ICT face's charts a few texels apart at the seams


@pytest.fixture(scope="module")
def head(ict_asset):
    from rig.rig import Rig

    return Rig.from_usd(str(ict_asset)).meshes[0]


@pytest.fixture(scope="module")
def layout(head):
    return UVLayout.build(head, R, faces="M_Face")


@pytest.fixture(scope="module")
def skin(head, layout):
    return skin_maps(head, layout)


def _values(n, seed=0, lo=0.0, hi=1.0):
    return np.random.default_rng(seed).uniform(lo, hi, n).astype(np.float32)


# --------------------------------------------------------------------------
# UV layout
# --------------------------------------------------------------------------

def test_layout_covers_the_face_tile_and_stores_convex_weights(head, layout):
    assert layout.tile == (0, 0)  # ICT's face skin is the first unit tile
    cov = layout.covered_np.ravel()
    assert 0.9 < cov.mean() < 1.0  # M_Face fills most of its tile
    w = layout.weights_np.astype(np.float64)  # w1, w2
    w0 = 1.0 - w.sum(axis=1)
    filled = layout.filled_np.ravel()
    assert (w[filled] >= 0).all() and (w0[filled] >= -1e-6).all()
    assert (layout.points_np[filled] < head.num_points).all()
    assert (layout.points_np[~filled, 0] == EMPTY).all() and (w[~filled] == 0).all()
    assert layout.padded_np.any() and not (layout.padded_np & layout.covered_np).any()
    assert "M_Face" in repr(layout) and f"{R}x{R}" in repr(layout)


def test_layout_arguments_are_checked(head):
    with pytest.raises(ValueError, match="tiles"):
        UVLayout.build(head, 16)  # every face: parts in tiles 0..6
    with pytest.raises(KeyError, match="M_Fcae"):
        UVLayout.build(head, 16, faces="M_Fcae")
    with pytest.raises(ValueError, match="resolution"):
        UVLayout.build(head, 0, faces="M_Face")
    lashes = UVLayout.build(head, 32, faces="M_EyeLashes")
    assert lashes.tile == (6, 0)


def _grid_mesh(R: int, n: int) -> MeshTopology:
    """An n × n-vertex quad grid whose UVs sit exactly on texel centres of an R × R map
    (vertex (i, j) at column 2 + 3 i, row 2 + 3 j); faceVarying indexed st like ICT's."""
    cols = 2 + 3 * np.arange(n)
    u = (cols + 0.5) / R
    v = 1.0 - (cols + 0.5) / R
    uv = np.stack(np.meshgrid(u, v, indexing="xy"), axis=-1).reshape(-1, 2)  # vertex id = row * n + col
    pts = np.concatenate([uv, np.zeros((len(uv), 1))], axis=1).astype(np.float32)
    q = np.arange(n * n).reshape(n, n)
    quads = np.stack([q[1:, :-1], q[1:, 1:], q[:-1, 1:], q[:-1, :-1]], axis=-1).reshape(-1, 4)
    fvi = quads.ravel().astype(np.int32)
    return MeshTopology(path="/Grid", face_vertex_counts=np.full(len(quads), 4, np.int32),
                        face_vertex_indices=fvi, rest_points=pts, rest_normals=None,
                        normals_interpolation=None, st=uv.astype(np.float32), st_indices=fvi.copy(),
                        st_interpolation="faceVarying", subsets={}, subset_materials={}, material=None,
                        world_from_mesh=np.eye(4))


def test_mask_at_a_vertex_texel_centre_is_the_vertex_value():
    """Known values: vertices placed on texel centres; the mask there is their value."""
    size, n = 64, 12
    mesh = _grid_mesh(size, n)
    lay = UVLayout.build(mesh, size, pad_texels=2)
    vals = _values(mesh.num_points, seed=3)
    mask = maps.bake_mask(lay, vals).numpy()
    rc = lay.texel_of_uv(mesh.st)
    np.testing.assert_allclose(mask[rc[:, 0], rc[:, 1]], vals, atol=1e-6)
    np.testing.assert_allclose(maps.bake_mask_np(lay, vals)[rc[:, 0], rc[:, 1]], vals, atol=1e-6)
    # and a texel half-way between two neighbours along a row carries neither value alone
    mid = mask[rc[0, 0], rc[0, 1] + 1]
    assert min(vals[0], vals[1]) - 1e-6 <= mid <= max(vals[0], vals[1]) + 1e-6


def test_mask_follows_the_vertices_on_the_ict_face(head, layout):
    """An affine field over rest positions is reproduced at every filled texel, and the texel
    under an interior vertex's UV lies next to that vertex on the head and carries its value
    (a flipped row order or wrong tile would put it elsewhere on the face)."""
    a = np.array([0.02, 0.015, -0.01])
    vals = (0.5 + (head.rest_points.astype(np.float64) - head.rest_points.mean(0)) @ a).astype(np.float32)
    assert 0.0 < vals.min() and vals.max() < 1.0  # no clamping involved
    mask = maps.bake_mask(layout, vals).numpy()
    pos = layout.interpolate_np(head.rest_points)
    expect = 0.5 + (pos.astype(np.float64) - head.rest_points.mean(0)) @ a
    filled = layout.filled_np
    np.testing.assert_allclose(mask[filled], expect[filled], atol=2e-5)
    assert (mask[~filled] == 0).all()

    # interior vertices: all incident faces in M_Face, one st index on all corners (no seam)
    fvi, st_idx = head.face_vertex_indices, head.st_indices
    uv_of_corner = face_corner_uvs(head)
    face_of_corner = np.repeat(np.arange(head.num_faces), head.face_vertex_counts)
    in_face = np.zeros(head.num_faces, bool)
    in_face[head.subsets["M_Face"]] = True
    ok = np.ones(head.num_points, bool)
    np.logical_and.at(ok, fvi, in_face[face_of_corner])
    lo = np.full(head.num_points, np.iinfo(np.int64).max)
    hi = np.full(head.num_points, -1)
    np.minimum.at(lo, fvi, st_idx)
    np.maximum.at(hi, fvi, st_idx)
    interior = np.flatnonzero(ok & (lo == hi))[::40]
    assert len(interior) > 100
    corner = np.zeros(head.num_points, np.int64)
    corner[fvi] = np.arange(len(fvi))  # any corner of each point (all share one UV here)
    uv = uv_of_corner[corner[interior]]
    rc = layout.texel_of_uv(uv)
    texel_pos = pos[rc[:, 0], rc[:, 1]]
    dist = np.linalg.norm(texel_pos - head.rest_points[interior], axis=1)
    # within a texel's footprint on the surface of the vertex (the texel's span to its neighbours)
    r1 = np.clip(rc[:, 0] + 1, 0, R - 1)
    c1 = np.clip(rc[:, 1] + 1, 0, R - 1)
    span = (np.linalg.norm(pos[r1, rc[:, 1]] - texel_pos, axis=1)
            + np.linalg.norm(pos[rc[:, 0], c1] - texel_pos, axis=1))
    assert (dist <= span + 1e-4).all(), float((dist - span).max())
    assert np.median(dist) < 0.1  # cm; a texel is ~18 cm / 256 across on most of the face
    got = mask[rc[:, 0], rc[:, 1]]
    # |mask - value| = |a . (texel position - vertex position)| <= |a| dist
    assert (np.abs(got - vals[interior]) <= np.linalg.norm(a) * dist + 2e-5).all()


def test_mitsuba_reads_the_maps_at_the_texcoords_we_give_it(head, layout):
    """The renderer's contract: a mask in image order, sampled by Mitsuba's bitmap texture at
    :func:`mitsuba_texcoords` of a vertex's st, is the mask texel under that st."""
    import mitsuba as mi

    from rig.backend import MITSUBA_VARIANT

    mi.set_variant(MITSUBA_VARIANT)
    vals = _values(head.num_points, seed=9)
    mask = maps.bake_mask(layout, vals)
    tex = mi.load_dict({"type": "bitmap", "data": TensorXf(mask.numpy()[..., None]), "raw": True,
                        "filter_type": "nearest"})
    starts = np.concatenate([[0], np.cumsum(head.face_vertex_counts)[:-1]])
    st = face_corner_uvs(head)[starts[np.asarray(head.subsets["M_Face"])[::50]] + 1]  # a corner of each
    st = st + 0.25 / R  # off texel borders
    si = mi.SurfaceInteraction3f()
    tc = mitsuba_texcoords(st)
    si.uv = mi.Point2f(tc[:, 0], tc[:, 1])
    got = np.asarray(tex.eval_1(si))
    rc = layout.texel_of_uv(st)
    np.testing.assert_array_equal(got, mask.numpy()[rc[:, 0], rc[:, 1]])


def _seam_samples(head, faces):
    """UV points (in ``faces``' charts) along the UV seams of ``faces``: edges the surface
    continues across (two faces share the two points) while the UVs do not (different st
    indices). On the ICT face these are the border with the back of the head (M_BackHead,
    tile 1); M_Face's inner split edges have coincident UVs."""
    in_set = np.zeros(head.num_faces, bool)
    in_set[faces] = True
    counts = head.face_vertex_counts
    starts = np.concatenate([[0], np.cumsum(counts)[:-1]])
    fvi, sti = head.face_vertex_indices, head.st_indices
    k = np.arange(len(fvi))
    face_of = np.repeat(np.arange(head.num_faces), counts)
    nxt = np.where(k + 1 < starts[face_of] + counts[face_of], k + 1, starts[face_of])  # next corner
    seen: dict[tuple, list] = {}
    for a, b in zip(k, nxt):
        seen.setdefault((min(fvi[a], fvi[b]), max(fvi[a], fvi[b])), []).append((a, b))
    uv = face_corner_uvs(head)
    samples = []
    for pairs in seen.values():
        if len(pairs) != 2:
            continue  # an open border (eyes, mouth, neck): nothing on the other side
        inside = [p for p in pairs if in_set[face_of[p[0]]]]
        (a0, b0), (a1, b1) = pairs
        if not inside or {int(sti[a0]), int(sti[b0])} == {int(sti[a1]), int(sti[b1])}:
            continue  # outside the set, or continuous in UV: not a seam
        for a, b in inside:
            for t in (0.25, 0.5, 0.75):
                samples.append((1 - t) * uv[a] + t * uv[b])
    return np.array(samples)


def test_no_dark_seams(head, layout):
    """Constant 1: every texel along a UV seam of the face is 1 after padding (and the test
    bites: without padding some seam texels are empty, i.e. 0)."""
    samples = _seam_samples(head, np.asarray(head.subsets["M_Face"]))
    assert len(samples) > 100
    ones = np.ones(head.num_points, np.float32)
    rc = layout.texel_of_uv(samples)
    mask = maps.bake_mask(layout, ones).numpy()
    # the texel containing a seam point and its 8 neighbours (bilinear / mip footprints)
    for dr_ in (-1, 0, 1):
        for dc in (-1, 0, 1):
            r = np.clip(rc[:, 0] + dr_, 0, R - 1)
            c = np.clip(rc[:, 1] + dc, 0, R - 1)
            assert (mask[r, c] == 1.0).all(), (dr_, dc, int((mask[r, c] != 1).sum()))
    bare = UVLayout.build(head, R, faces="M_Face", pad_texels=0)
    mask0 = maps.bake_mask(bare, ones).numpy()
    near = np.concatenate([mask0[np.clip(rc[:, 0] + d, 0, R - 1), np.clip(rc[:, 1] + e, 0, R - 1)]
                           for d in (-1, 0, 1) for e in (-1, 0, 1)])
    assert (near == 0).any()


# --------------------------------------------------------------------------
# Masks: clamping, NaN, batching, drjit vs NumPy
# --------------------------------------------------------------------------

def test_masks_are_clamped(head, layout):
    vals = _values(head.num_points, seed=1, lo=-2.0, hi=3.0)
    vals[:10] = np.inf
    vals[10:20] = -np.inf
    mask = maps.bake_mask(layout, vals).numpy()
    assert mask.min() >= 0.0 and mask.max() <= 1.0
    clipped = maps.bake_mask(layout, np.clip(vals, 0, 1)).numpy()
    np.testing.assert_array_equal(mask, clipped)  # per-vertex clamp, then interpolation
    # a texel is 1 (0) when its three corners were >= 1 (<= 0): 0.4^3 of them each
    assert 0.03 < (mask == 1.0).mean() and 0.03 < (mask[layout.filled_np] == 0.0).mean()
    np.testing.assert_allclose(maps.bake_mask_np(layout, vals), mask, atol=1e-6)


def test_nan_is_rejected(head, layout):
    vals = _values(head.num_points)
    vals[123] = np.nan
    with pytest.raises(ValueError, match="NaN"):
        maps.bake_mask(layout, vals)
    with pytest.raises(ValueError, match="NaN"):
        maps.bake_mask(layout, Float(vals))  # device input is checked too
    with pytest.raises(ValueError, match="NaN"):
        maps.bake_mask(layout, np.stack([_values(head.num_points), vals]))
    with pytest.raises(ValueError, match="NaN"):
        maps.bake_mask_np(layout, vals)
    with pytest.raises(ValueError, match=r"\(N,\) or \(A, N\)"):
        maps.bake_mask(layout, _values(head.num_points - 1))


def test_batched_equals_one_at_a_time(head, layout):
    rows = np.stack([_values(head.num_points, seed=s, lo=-0.2, hi=1.2) for s in range(3)])
    batched = maps.bake_mask(layout, rows)
    assert tuple(batched.shape) == (3, R, R)
    b = batched.numpy()
    for a in range(3):
        np.testing.assert_array_equal(b[a], maps.bake_mask(layout, rows[a]).numpy())
    np.testing.assert_array_equal(b, maps.bake_mask(layout, TensorXf(rows)).numpy())
    np.testing.assert_allclose(b, maps.bake_mask_np(layout, rows), atol=1e-6)


def test_zero_attributes_leave_the_base_maps_bit_identical(head, layout, skin):
    device = skin.to_device()
    tint = maps.blush_tint()
    for zeros in (np.zeros(head.num_points, np.float32), np.full(head.num_points, -1.0, np.float32)):
        out = maps.blend_frame(layout, device, zeros, zeros, tint)
        assert not out["blush_mask"].numpy().any() and not out["wrinkle_mask"].numpy().any()
        for name in ("albedo", "normal", "roughness"):
            np.testing.assert_array_equal(out[name].numpy(), getattr(skin, name))
        ref = maps.blend_frame_np(layout, skin.arrays(), zeros, zeros, tint)
        for name in ("albedo", "normal", "roughness"):
            np.testing.assert_array_equal(ref[name], getattr(skin, name))


def test_drjit_equals_the_numpy_reference(head, layout, skin):
    blush = _values(head.num_points, seed=5, lo=-0.3, hi=1.3)
    wrinkle = _values(head.num_points, seed=6)
    tint = maps.blush_tint(0.3)
    out = maps.blend_frame(layout, skin.to_device(), Float(blush), Float(wrinkle), tint)
    ref = maps.blend_frame_np(layout, skin.arrays(), blush, wrinkle, tint)
    for name, value in ref.items():
        assert tuple(out[name].shape) == value.shape, name
        np.testing.assert_allclose(out[name].numpy(), value, atol=1e-6, err_msg=name)  # float32 rounding
    n = out["normal"].numpy()
    np.testing.assert_allclose(np.linalg.norm(n, axis=-1), 1.0, atol=1e-5)
    # the blends do something where the masks are on
    on = out["blush_mask"].numpy() > 0.5
    assert (out["albedo"].numpy()[on][:, 1] < skin.albedo[on][:, 1]).all()
    assert (out["roughness"].numpy() >= skin.roughness - 1e-7).all()


def test_full_blush_multiplies_by_the_tint(head, layout, skin):
    ones = np.ones(head.num_points, np.float32)
    zeros = np.zeros(head.num_points, np.float32)
    tint = maps.blush_tint()
    out = maps.blend_frame(layout, skin.to_device(), ones, zeros, tint)["albedo"].numpy()
    filled = layout.filled_np
    np.testing.assert_allclose(out[filled], skin.albedo[filled] * tint.astype(np.float32), rtol=1e-6)
    np.testing.assert_array_equal(out[~filled], skin.albedo[~filled])


def test_blend_kernels_check_shapes(skin):
    dev = skin.to_device()
    with pytest.raises(ValueError, match=r"\(R, R, 3\)"):
        maps.blend_albedo(dev["roughness"], dev["roughness"], (1, 1, 1))
    with pytest.raises(ValueError, match=r"\(R, R\)"):
        maps.blend_roughness(dev["albedo"], dev["roughness"], dev["roughness"])


# --------------------------------------------------------------------------
# Colour: the blush tint and round trips
# --------------------------------------------------------------------------

def test_blush_tint_is_redder_and_darker():
    assert np.array_equal(maps.blush_tint(0.0), np.ones(3))
    prev = np.ones(3)
    for d in (0.05, 0.1, 0.3):
        t = maps.blush_tint(d)
        assert (t > 0).all() and (t < prev).all()  # darker in every channel, monotone in density
        assert t[0] > t[1] and t[0] > t[2]  # haemoglobin absorbs green and blue far more than red
        assert t[0] > 0.85  # red barely changes at these densities
        prev = t
    # the path length behind it: blue light barely reaches the dermal blood, red goes deep
    # (shallower in the haemoglobin Q-bands at 540 / 576 nm than either side of them)
    d450, d540, d560, d576, d650, d780 = maps.skin_penetration_depth_cm(np.array([450, 540, 560, 576, 650, 780]))
    assert d450 < d540 < d650 < d780 and d540 < d560 and d576 < d560
    assert 0.05 < d540 < 0.2  # cm: about a millimetre
    with pytest.raises(ValueError):
        maps.blush_tint(float("nan"))
    with pytest.raises(ValueError):
        maps.blush_tint(-0.1)


def test_colour_round_trips():
    codes = np.arange(256)
    np.testing.assert_array_equal(linear_to_display(display_to_linear(codes)), codes)
    lin = np.linspace(0.0, 1.0, 1001)
    back = display_to_linear(linear_to_display(lin))
    # the encoded value is quantised to 1/255; the linear error is at most half a code's slope
    step = display_to_linear(np.minimum(linear_to_display(lin).astype(float) + 0.5, 255.0)) - \
        display_to_linear(np.maximum(linear_to_display(lin).astype(float) - 0.5, 0.0))
    assert (np.abs(back - lin) <= step + 1e-12).all()
    tone = display_to_linear(np.asarray(SKIN_TONE_SRGB))
    np.testing.assert_array_equal(linear_to_display(tone), SKIN_TONE_SRGB)


# --------------------------------------------------------------------------
# Skin textures
# --------------------------------------------------------------------------

def test_base_maps_are_deterministic_and_in_range():
    a1, r1, n1 = base_maps(64, seed=11)
    a2, r2, n2 = base_maps(64, seed=11)
    a3, _, _ = base_maps(64, seed=12)
    np.testing.assert_array_equal(a1, a2)
    np.testing.assert_array_equal(r1, r2)
    np.testing.assert_array_equal(n1, n2)
    assert not np.array_equal(a1, a3)
    assert a1.shape == (64, 64, 3) and a1.dtype == np.float32
    assert 0.0 <= a1.min() and a1.max() <= 1.0 and 0.0 <= r1.min() and r1.max() <= 1.0
    np.testing.assert_allclose(np.linalg.norm(n1, axis=-1), 1.0, atol=1e-5)
    assert (n1[..., 2] > 0).all() and np.abs(n1[..., :2]).max() > 0.05  # pores tilt the normal


def test_wrinkle_regions_sit_where_the_anatomy_says(head, layout, skin):
    lm = Landmarks.from_mesh(head)
    assert lm.eye_left[0] > 0 > lm.eye_right[0] and lm.mouth[1] < lm.nose_tip[1] < lm.eye_left[1]
    pos = layout.interpolate_np(head.rest_points)
    eye_y = lm.eye_left[1]
    centre = {}
    for name in WRINKLE_REGIONS:
        h = skin.wrinkle_height[name]
        assert h.max() <= 0 and h.min() < -0.005, name
        w = -h
        centre[name] = (pos * w[..., None]).sum((0, 1)) / w.sum()
    assert centre["forehead"][1] > eye_y + 2.0 and centre["glabella"][1] > eye_y
    assert centre["nasolabial"][1] < lm.nose_tip[1] and centre["lip_lines"][1] < lm.nose_tip[1]
    assert eye_y - 2.5 < centre["bunny"][1] < eye_y
    for name in WRINKLE_REGIONS:  # every region is on both sides (symmetric about x = 0)
        assert abs(centre[name][0]) < 0.3, name
    crow = -skin.wrinkle_height["crows_feet"]
    assert (np.abs(pos[..., 0][crow > 0.01]) > lm.eye_left[0]).all()  # outside the eye centres
    # skin_maps evaluates grooves inside a bounding box only: nothing is lost outside it
    full = wrinkle_heights(pos, lm)
    for name in WRINKLE_REGIONS:
        np.testing.assert_allclose(skin.wrinkle_height[name], np.where(layout.filled_np, full[name], 0),
                                   atol=1e-6, err_msg=name)
    np.testing.assert_allclose(np.linalg.norm(skin.wrinkle_normal, axis=-1), 1.0, atol=1e-5)
    assert skin.wrinkle_normal[..., 2].min() < 0.95  # grooves tilt the normals
    assert 0 <= skin.wrinkle_roughness.min() and skin.wrinkle_roughness.max() <= 0.12 + 1e-6


# --------------------------------------------------------------------------
# facerender bench maps
# --------------------------------------------------------------------------

def test_bench_maps_json_and_table(ict_asset, capsys):
    from pipeline.bench import bench_maps

    result = bench_maps.run(resolutions=(64, 128), frames=2, numpy_frames=1, as_json=True, asset=ict_asset)
    printed = capsys.readouterr().out
    assert printed.count("\n") == 1 and json.loads(printed) == result
    assert set(result) == {"64", "128"}
    for r in result.values():
        assert set(r) == {"project", "project_cpu", "numpy", "numpy_cpu", "run", "kernels"} and r["run"] == 8
        assert all(isinstance(r[k], float) and r[k] > 0 for k in ("project", "project_cpu", "numpy", "numpy_cpu"))
        # the kernels' times are parts of the project's frame (each within its wall time)
        assert set(r["kernels"]) == {"combine", "coarse", "per_vertex"}
        assert all(0 < v <= r["project"] for v in r["kernels"].values()), (r["kernels"], r["project"])
    assert bench_maps.main(["--resolutions", "64", "--frames", "2", "--numpy-frames", "1", "--mitsuba-update",
                            "--asset", str(ict_asset)]) == 0
    table = capsys.readouterr().out
    assert "numpy/project" in table and "max|diff|" in table and "then into Mitsuba" in table
    with pytest.raises(SystemExit):
        bench_maps.main(["--resolutions", "0,x"])
    assert bench_maps.main(["--asset", str(ict_asset.parent / "missing.usdc")]) == 2
    dr.sync_thread()


def test_bench_maps_times_run_lengths_alternating(ict_asset):
    """``--runs``: the combine with other run lengths timed in the same frames as the project's
    (each frame both, the order turned), every frame a wall and a CPU time, nothing compiled
    after the warm-up."""
    from pipeline.bench import bench_maps
    from rig.rig import Rig
    from rig.strain import StrainLayout
    from shading.fused_maps import FusedMaps
    from shading.skin_appearance import face_maps
    from shading.uv_layout import UVLayout

    mesh = Rig.from_usd(str(ict_asset)).meshes[0]
    layout = UVLayout.build(mesh, 128, faces="M_Face")
    maps = face_maps(mesh, layout).arrays()
    variants = {"project": FusedMaps.build(mesh, layout, maps, mask_res=32),
                "run 1": FusedMaps.build(mesh, layout, maps, mask_res=32, max_run=1)}
    assert (variants["project"].run, variants["run 1"].run) == (8, 1)
    values, points = bench_maps.frame_values(mesh, 3), bench_maps.frame_points(mesh, 3)
    times, compiled, kernels = bench_maps._time_project(variants, StrainLayout.build(mesh), values, points)
    assert compiled == 0 and set(times) == set(kernels) == set(variants)
    for name, per_frame in times.items():
        assert len(per_frame) == 3 and all(wall > 0 and cpu >= 0 for wall, cpu in per_frame)
        # the frame's kernels (combine, coarse, per-vertex) ran inside its wall time
        assert all(0 < sum(k) <= wall for k, (wall, _) in zip(kernels[name], per_frame)), (kernels[name], per_frame)
    dr.sync_thread()
