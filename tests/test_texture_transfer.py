"""shading/texture_transfer.py: maps carried between two known meshes land where geometry says.

Every expectation is computed from the meshes' analytic parametrisations (a target texel's
point on the surface → the source surface point along its normal → the source's UV), never
from the module under test.
"""

import numpy as np
import pytest

import rig.backend  # noqa: F401  (libLLVM before drjit)
from shading.texture_transfer import TransferError, feather, read_map, transfer_maps

CHECKS = 8  # checker squares per side of the source texture


def grid(nu, nv):
    """(nu+1)(nv+1) lattice parameters (s, t) in [0, 1]² and its quads (F, 4), counter-clockwise."""
    s, t = np.meshgrid(np.linspace(0, 1, nu + 1), np.linspace(0, 1, nv + 1))
    i = np.arange(nu)[None, :] + np.arange(nv)[:, None] * (nu + 1)
    quads = np.stack([i, i + 1, i + nu + 2, i + nu + 1], axis=-1).reshape(-1, 4)
    return s.ravel(), t.ravel(), quads


def cylinder(radius, nu, nv, arc=np.pi / 2, height=6.0):
    """A quarter cylinder about +y (cm), outward normals; points at angle s·arc, height t·height."""
    s, t, quads = grid(nu, nv)
    a = (s - 0.5) * arc
    pts = np.stack([radius * np.sin(a), t * height, radius * np.cos(a)], axis=1)
    return pts, quads, s, t


def checker(res, squares=CHECKS):
    """(res, res) float32 checker in image order (row 0 at v = 1) and its value at USD st."""
    r, c = np.indices((res, res))
    u, v = (c + 0.5) / res, 1 - (r + 0.5) / res
    img = ((np.floor(u * squares) + np.floor(v * squares)) % 2).astype(np.float32)
    return img, lambda uu, vv: (np.floor(uu * squares) + np.floor(vv * squares)) % 2


def texel_st(R):
    """USD st of the texel centres of an R × R map, (R, R) each."""
    r, c = np.indices((R, R))
    return (c + 0.5) / R, 1 - (r + 0.5) / R


def edge_distance(uu, vv, squares=CHECKS):
    """Distance in UV from (uu, vv) to the nearest checker edge."""
    fu, fv = (uu * squares) % 1, (vv * squares) % 1
    return np.minimum.reduce([fu, 1 - fu, fv, 1 - fv]) / squares


@pytest.mark.parametrize("source_radius", [5.2, 4.8])  # source outside (+n ray) and inside (−n ray)
def test_checker_lands_on_the_expected_texels(source_radius):
    # target: a quarter cylinder of radius 5 whose UVs are its (s, t), split into two charts
    # (s < ½ → left half of the tile, s ≥ ½ → mirrored into the right half): a UV seam
    R, S = 96, 256
    tp, tq, ts, tt = cylinder(5.0, 16, 12)
    tuv_pts = np.stack([ts, tt], axis=1)
    right = ts[tq].mean(axis=1) >= 0.5
    # face-varying UVs: the right chart's corners get their own entries, u mirrored to 1.5 − s
    uv = np.concatenate([tuv_pts * [0.98, 1] + [0.01, 0], np.stack([1.5 - ts, tt], 1) * [0.98, 1] + [0.01, 0]])
    tuvf = np.where(right[:, None], tq + len(ts), tq)
    # source: another tessellation, UVs a rotated, shrunk copy of (s, t): st = (0.1 + 0.8 t, 0.9 − 0.8 s)
    sp, sq, ss, st_ = cylinder(source_radius, 23, 17)
    suv = np.stack([0.1 + 0.8 * st_, 0.9 - 0.8 * ss], axis=1)
    img, value_at = checker(S)
    maps, cov = transfer_maps(tp, tq, uv, tuvf, sp, sq, suv, sq, {"height": img[..., None]}, R,
                              max_distance=0.5, pad_texels=2)
    u, v = texel_st(R)
    inside = (u > 0.01) & (u < 0.99)
    s_of = np.where(u < 0.5, (u - 0.01) / 0.98, 1.5 - (u - 0.01) / 0.98)  # target texel → its s
    t_of = v
    # both cylinders share the axis: the point along the normal has the same (s, t)
    eu, ev = 0.1 + 0.8 * t_of, 0.9 - 0.8 * s_of
    # texels whose centre lies exactly in a triangle (not the chart's outer half-texel ring)
    core = inside & (s_of > 1.0 / R) & (s_of < 1 - 1.0 / R) & (t_of > 1.0 / R) & (t_of < 1 - 1.0 / R)
    assert cov[core].min() == 1.0
    # away from checker edges (1.5 source texels for bilinear + the polygonal surfaces' chord error)
    safe = core & (edge_distance(eu, ev) > 2.5 / S)
    got = maps["height"][..., 0]
    assert safe.sum() > 0.5 * core.sum()
    np.testing.assert_allclose(got[safe], value_at(eu, ev)[safe], atol=1e-4)


def test_tangent_normals_are_re_expressed_in_the_target_frame():
    # the source's u runs along the target's v (and its v against the target's u): a detail
    # normal tilted towards the source's +u must come out tilted towards the target's +v
    R = 48
    tp, tq, ts, tt = cylinder(5.0, 12, 12)
    sp, sq, ss, st_ = cylinder(5.1, 15, 11)
    tilt = np.array([0.4, 0.0, 1.0]) / np.linalg.norm([0.4, 0.0, 1.0])
    src_map = np.tile(tilt.astype(np.float32), (32, 32, 1))
    maps, cov = transfer_maps(tp, tq, np.stack([ts, tt], 1), tq, sp, sq, np.stack([st_, 1 - ss], 1), sq,
                              {"normal": src_map}, R, max_distance=0.5)
    n = maps["normal"][cov > 0]
    expected = np.array([0.0, tilt[0], tilt[2]])  # source +u = target +v
    assert np.abs(n - expected).max() < 0.02
    np.testing.assert_allclose(np.linalg.norm(maps["normal"], axis=2), 1.0, atol=1e-5)


def test_fallback_blends_in_without_an_edge():
    # the source covers the target's left 45 %; a constant 0.8 over a constant 0.2 fallback
    R, F = 128, 8
    tp, tq, ts, tt = cylinder(5.0, 20, 10)
    keep = ts[tq].max(axis=1) <= 0.45 + 1e-9
    sp, sq, ss, st_ = cylinder(5.05, 20, 10)
    sq = sq[keep]
    maps, cov = transfer_maps(tp, tq, np.stack([ts, tt], 1), tq, sp, sq, np.stack([ss, st_], 1), sq,
                              {"height": np.full((16, 16, 1), 0.8, np.float32)}, R,
                              {"height": np.full((R, R, 1), 0.2, np.float32)}, max_distance=0.5,
                              feather_texels=F)
    h = maps["height"][..., 0]
    u, _ = texel_st(R)
    mid = slice(R // 4, 3 * R // 4)  # rows away from the top and bottom borders
    assert np.abs(h[mid][u[mid] < 0.45 - 3 * F / R] - 0.8).max() < 1e-6  # deep inside: the scan
    assert np.abs(h[mid][u[mid] > 0.45 + 1.0 / R] - 0.2).max() < 1e-6  # beyond it: the fallback
    assert cov[mid][u[mid] > 0.45 + 1.0 / R].max() == 0.0
    # a hard edge would step by 0.6 between two texels; the ramp spreads it over ~F texels
    step = np.abs(np.diff(h[mid], axis=1)).max()
    assert step < 0.6 * 2.5 / F, step
    # the weight itself: in [0, 1], 0 wherever the scan has no data
    valid = cov > 0
    w = feather(valid, np.ones_like(valid), F)
    assert w.min() >= 0 and w.max() <= 1 and w[~valid].max() == 0


def test_baked_directional_light_is_measured_and_removed():
    # a cylinder's albedo 0.5 lit by a key from +x: the colour map stores 0.5 · (0.75 + 0.25 n·L)
    R, S = 96, 128
    tp, tq, ts, tt = cylinder(5.0, 24, 12, arc=np.pi)
    sp, sq, ss, st_ = cylinder(5.1, 30, 12, arc=np.pi)
    u, v = texel_st(S)
    normal_x = np.sin((u - 0.5) * np.pi)  # the source's (s, t) are its UVs: n·L = sin(angle) for L = +x
    baked = (0.5 * (0.75 + 0.25 * normal_x)).astype(np.float32)
    albedo = np.repeat(baked[..., None], 3, axis=2)
    report = {}
    maps, cov = transfer_maps(tp, tq, np.stack([ts, tt], 1), tq, sp, sq, np.stack([ss, st_], 1), sq,
                              {"albedo": albedo}, R, max_distance=0.5, report=report)
    before, after = report["delight_albedo"]["before"], report["delight_albedo"]["after"]
    # luminance = 0.375 + 0.125 n_x: |b| / mean = 0.125 / 0.375 (n_x averages 0 over the half turn)
    assert before["directional"] == pytest.approx(1 / 3, rel=0.05)
    assert before["light_direction"][0] > 0.99
    assert after["directional"] < 0.01
    y = maps["albedo"][..., 1][cov > 0]
    assert y.std() / y.mean() < 0.01  # the albedo is flat again
    raw_y = baked.ravel()
    assert raw_y.std() / raw_y.mean() > 0.15  # … and it was not before


# --------------------------------------------------------------------------
# Bad input: clear errors naming the array, the map or the file
# --------------------------------------------------------------------------

def _meshes():
    tp, tq, ts, tt = cylinder(5.0, 4, 4)
    return tp, tq, np.stack([ts, tt], 1), tq


def test_bad_maps_are_named():
    tp, tq, tuv, tuvf = _meshes()
    args = (tp, tq, tuv, tuvf, tp, tq, tuv, tuvf)
    with pytest.raises(TransferError, match=r"map 'albedo'.*shape \(8, 8, 5\)"):
        transfer_maps(*args, {"albedo": np.zeros((8, 8, 5), np.float32)}, 16)
    with pytest.raises(TransferError, match=r"map 'albedo'.*shape \(64,\)"):
        transfer_maps(*args, {"albedo": np.zeros(64, np.float32)}, 16)
    nan = np.zeros((8, 8, 3), np.float32)
    nan[2, 5, 1] = np.nan
    with pytest.raises(TransferError, match=r"map 'albedo'.*non-finite pixel at \[row, col, channel\] \[2, 5, 1\]"):
        transfer_maps(*args, {"albedo": nan}, 16)
    with pytest.raises(TransferError, match=r"fallback albedo.*\(16, 16, C\)"):
        transfer_maps(*args, {"albedo": np.zeros((8, 8, 3), np.float32)}, 16,
                      {"albedo": np.zeros((8, 8, 3), np.float32)})
    with pytest.raises(TransferError, match="a normal map needs 3 channels"):
        transfer_maps(*args, {"normal": np.zeros((8, 8, 1), np.float32)}, 16)


def test_bad_meshes_are_named():
    tp, tq, tuv, tuvf = _meshes()
    img = {"height": np.zeros((8, 8, 1), np.float32)}
    bad = tp.copy()
    bad[3, 1] = np.nan
    with pytest.raises(TransferError, match=r"source points: non-finite value at \[3, 1\]"):
        transfer_maps(tp, tq, tuv, tuvf, bad, tq, tuv, tuvf, img, 16)
    out = tq.copy()
    out[0, 0] = len(tp) + 7
    with pytest.raises(TransferError, match=f"target faces: index {len(tp) + 7} outside"):
        transfer_maps(tp, out, tuv, tuvf, tp, tq, tuv, tuvf, img, 16)
    with pytest.raises(TransferError, match=r"source uvs: expected shape \(M, 2\)"):
        transfer_maps(tp, tq, tuv, tuvf, tp, tq, tp, tuvf, img, 16)
    with pytest.raises(TransferError, match="target uv faces: their polygons do not match"):
        transfer_maps(tp, tq, tuv, tuvf[:-1], tp, tq, tuv, tuvf, img, 16)


def test_map_files_that_are_missing_or_do_not_decode(tmp_path):
    missing = tmp_path / "Map-COL.jpg"
    with pytest.raises(TransferError, match=f"{missing}: the texture does not exist"):
        read_map(missing)
    broken = tmp_path / "broken.jpg"
    broken.write_bytes(b"\xff\xd8\xff\xe0 this is not a JPEG")
    with pytest.raises(TransferError, match=f"{broken}: the texture does not decode"):
        read_map(broken)


def test_only_the_detail_travels_not_the_tilt_between_the_surfaces():
    # the source plane is turned 10° against the target plane: a flat source normal map
    # (0, 0, 1) must stay flat on the target (the surfaces' difference is not detail)
    s, t, quads = grid(10, 10)
    tp = np.stack([10 * s, 10 * t, np.zeros_like(s)], axis=1)
    a = np.radians(10.0)
    sp = np.stack([5 + (10 * s - 5) * np.cos(a), 10 * t, (10 * s - 5) * np.sin(a)], axis=1)
    uv = np.stack([s, t], axis=1)
    maps, cov = transfer_maps(tp, quads, uv, quads, sp, quads, uv, quads,
                              {"normal": np.tile(np.float32([0, 0, 1]), (16, 16, 1))}, 32, max_distance=1.0)
    assert cov.mean() > 0.8
    assert np.abs(maps["normal"][cov > 0] - [0, 0, 1]).max() < 1e-3
