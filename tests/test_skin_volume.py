"""The final skin's scattering volume (shading.skin_volume): its grid against a
brute-force nearest vertex, its renders against Mitsuba's own ``homogeneous``
medium, and the maps colouring it."""

import numpy as np
import pytest

from rig.backend import Float, TensorXf, dr
from shading import skin_volume as sv
from shading.materials import FINAL_INTEGRATOR, calibrated_albedo, single_scattering_albedo, skin_medium

mi = pytest.importorskip("mitsuba")

TONE = (0.56, 0.36, 0.27)


@pytest.fixture(autouse=True)
def variant():
    from rig import backend

    mi.set_variant(backend.MITSUBA_VARIANT)
    sv.register()


def uv_sphere(radius=8.0, rings=40, segments=80):
    """(points (V, 3), triangles (T, 3), Mitsuba texcoords (V, 2)): u goes round from -z
    through -x (u < 0.5 on the left as seen from +z) to +x, v from the top down."""
    theta = np.linspace(0.0, np.pi, rings + 1)
    phi = np.linspace(0.0, 2.0 * np.pi, segments + 1)
    t, p = np.meshgrid(theta, phi, indexing="ij")
    # u = phi / 2pi; x = -sin(phi): the left (x < 0) for phi in (0, pi)
    pts = np.stack([-np.sin(t) * np.sin(p), np.cos(t), -np.sin(t) * np.cos(p)], -1).reshape(-1, 3) * radius
    uv = np.stack([p / (2 * np.pi), t / np.pi], -1).reshape(-1, 2)
    i = np.arange(rings)[:, None] * (segments + 1) + np.arange(segments)[None, :]
    tri = np.concatenate([np.stack([i, i + segments + 1, i + 1], -1).reshape(-1, 3),
                          np.stack([i + 1, i + segments + 1, i + segments + 2], -1).reshape(-1, 3)])
    return pts, tri, uv


def sphere_scene(medium, pts, tri, uv, spp=32, size=48):
    props = mi.Properties()
    props["bsdf"] = mi.load_dict({"type": "null"})  # the volume alone: no surface layer
    props["interior"] = medium
    mesh = mi.Mesh("sphere", len(pts), len(tri), props, has_vertex_texcoords=True)
    mp = mi.traverse(mesh)
    mp["vertex_positions"] = mi.Float(pts.astype(np.float32).ravel())
    mp["faces"] = mi.UInt32(tri.astype(np.uint32).ravel())
    mp["vertex_texcoords"] = mi.Float(uv.astype(np.float32).ravel())
    mp.update()
    return mi.load_dict({
        "type": "scene", "integrator": {"type": FINAL_INTEGRATOR, "max_depth": -1, "hide_emitters": True},
        "sensor": {"type": "perspective", "fov": 40,
                   "to_world": mi.ScalarTransform4f().look_at(origin=[0, 0, 32], target=[0, 0, 0], up=[0, 1, 0]),
                   "film": {"type": "hdrfilm", "width": size, "height": size, "rfilter": {"type": "box"}},
                   "sampler": {"type": "independent", "sample_count": spp}},
        "light": {"type": "constant", "radiance": {"type": "rgb", "value": 1.0}},
        "sphere": mesh})


def albedo_map(R, left, right):
    m = np.empty((R, R, 3), np.float32)
    m[:, : R // 2], m[:, R // 2:] = left, right
    return TensorXf(Float(m.ravel()), (R, R, 3))


def write_frame(scene, frame_values):
    """Write a SkinVolumeGrid.frame result into the scene's medium, as set_frame does."""
    params = mi.traverse(scene)
    for key, value in zip(("albedo_grid", "bbox_min", "inv_size"), frame_values):
        params[next(k for k in params.keys() if k.endswith("interior_medium." + key))] = value
    params.update()


def test_lut_is_the_calibrated_inversion():
    lut = sv.scattering_lut()
    for c in (0.1, 0.36, 0.56, 0.9):
        i = int(round(c * (sv.LUT_SIZE - 1)))
        x = i / (sv.LUT_SIZE - 1)
        np.testing.assert_allclose(lut[i], single_scattering_albedo(calibrated_albedo([x] * 3)), rtol=1e-6)
    assert np.all(np.diff(lut, axis=0) >= 0)  # brighter colour, more scattering


def nearest_within(at, R, radius):
    """Brute force over a (R^3) grid (z, y, x order): nearest vertex of each voxel centre,
    whether it is within radius + half a voxel, and whether that nearest is clear of a
    tie closer than the keys' distance quantum."""
    z, y, x = np.meshgrid(*[np.arange(R)] * 3, indexing="ij")
    centres = np.stack([x, y, z], -1).reshape(-1, 3) + 0.5
    d = np.linalg.norm(centres[:, None, :] - at[None, :, :], axis=2)  # (voxels, V)
    nearest, best = d.argmin(1), d.min(1)
    second = np.sort(d, axis=1)[:, 1]
    return nearest, best <= radius + 0.5, second - best > 2e-3 * (radius + 0.5)


def test_grid_holds_the_nearest_vertex():
    """Against a brute-force search: a voxel within SPLAT_RADIUS (+ half a voxel) of a
    vertex holds its nearest vertex's albedo; a deeper one, the nearest vertex of its
    voxel at the next coarser level (LEVELS) that is within the radius; else the tone's."""
    rng = np.random.default_rng(3)
    V, R, res = 300, 32, 16
    pts = rng.normal(size=(V, 3)).astype(np.float32) * [3, 4, 2]
    uv = rng.random((V, 2))
    maps = rng.uniform(0.05, 0.95, (res, res, 3)).astype(np.float32)
    builder = sv.SkinVolumeGrid([(uv, res, (1.0, 1.0, 1.0))], TONE, resolution=R)
    grid, lo, inv = builder.frame([Float(pts.ravel())], [TensorXf(Float(maps.ravel()), (res, res, 3))])
    flat = grid.numpy().reshape(-1, 3)  # (z, y, x) voxels
    lo, inv = np.asarray(lo, np.float64).ravel(), float(np.asarray(inv).ravel()[0])
    at = (pts - lo) * inv * R
    assert at.min() >= 0.99 and at.max() <= R - 0.99  # the cube holds the skin, a voxel to spare
    texel = np.clip(np.floor(uv * res), 0, res - 1).astype(int)
    colour = maps[texel[:, 1], texel[:, 0]]
    lut = sv.scattering_lut()
    alpha = np.stack([np.interp(colour[:, c], np.linspace(0, 1, sv.LUT_SIZE), lut[:, c]) for c in range(3)], -1)
    fallback = single_scattering_albedo(calibrated_albedo(TONE))

    expected = np.broadcast_to(fallback, flat.shape).copy()
    clear = np.ones(len(flat), bool)
    settled = np.zeros(len(flat), bool)  # reached by a finer level
    z, y, x = np.meshgrid(*[np.arange(R)] * 3, indexing="ij")
    for level in sv.LEVELS:
        n = R // level
        near, reached, unique = nearest_within(at / level, n, builder.radius)
        of = (((z // level) * n + y // level) * n + x // level).ravel()
        now = reached[of] & ~settled
        expected[now], clear[now] = alpha[near[of][now]], unique[of][now]
        assert now.sum() > 100  # every level colours some voxels
        settled |= now
    assert clear.mean() > 0.95
    np.testing.assert_allclose(flat[clear], expected[clear], atol=2e-5)


def test_vertex_colour_is_the_texel_mitsuba_samples():
    """The grid reads each vertex's map colour where Mitsuba's bitmap does (nearest
    texel at the vertex's texcoords), so the volume and the surface agree on place."""
    rng = np.random.default_rng(7)
    res = 32
    maps = rng.uniform(0.0, 1.0, (res, res, 3)).astype(np.float32)
    uv = (np.floor(rng.random((50, 2)) * res) + rng.uniform(0.2, 0.8, (50, 2))) / res  # inside texels
    builder = sv.SkinVolumeGrid([(uv, res, (1.0, 1.0, 1.0))], TONE)
    alpha = builder.vertex_albedo(TensorXf(Float(maps.ravel()), (res, res, 3)), 0).numpy().reshape(-1, 3)
    bitmap = mi.load_dict({"type": "bitmap", "data": mi.TensorXf(maps.copy()), "raw": True, "filter_type": "nearest"})
    si = dr.zeros(mi.SurfaceInteraction3f, len(uv))
    si.uv = mi.Point2f(uv[:, 0].astype(np.float32), uv[:, 1].astype(np.float32))
    seen = np.asarray(bitmap.eval(si)).T.reshape(-1, 3)
    lut = sv.scattering_lut()
    expected = np.stack([np.interp(seen[:, c], np.linspace(0, 1, sv.LUT_SIZE), lut[:, c]) for c in range(3)], -1)
    np.testing.assert_allclose(alpha, expected, atol=2e-5)


def test_constant_maps_render_as_mitsubas_homogeneous_medium():
    """Same extinction, the tone's albedo everywhere: the same image as ``homogeneous``
    with the same seed (the calibration table holds for both)."""
    pts, tri, uv = uv_sphere()
    reference = np.asarray(mi.render(sphere_scene(mi.load_dict(skin_medium(TONE)), pts, tri, uv), seed=5))
    medium = mi.load_dict(sv.skin_volume_dict(TONE))
    scene = sphere_scene(medium, pts, tri, uv)
    builder = sv.SkinVolumeGrid([(uv, 64, (1.0, 1.0, 1.0))], TONE)
    write_frame(scene, builder.frame([Float(pts.astype(np.float32).ravel())], [albedo_map(64, TONE, TONE)]))
    ours = np.asarray(mi.render(scene, seed=5))
    np.testing.assert_allclose(ours.mean(axis=(0, 1)), reference.mean(axis=(0, 1)), rtol=2e-3)
    np.testing.assert_allclose(ours, reference, atol=0.02)


def test_map_colours_the_volume_and_frames_reuse_kernels():
    """A map red on one half and green on the other: the light that scattered in the volume
    takes each half's colour; swapping the halves swaps the colours; the second
    frame (new grid, moved box) compiles no kernel."""
    pts, tri, uv = uv_sphere()
    medium = mi.load_dict(sv.skin_volume_dict(TONE))
    scene = sphere_scene(medium, pts, tri, uv)
    builder = sv.SkinVolumeGrid([(uv, 64, (1.0, 1.0, 1.0))], TONE)
    red, green = (0.75, 0.25, 0.2), (0.3, 0.6, 0.25)

    def render(left, right, shift):
        moved = (pts + shift).astype(np.float32)
        params = mi.traverse(scene)
        params["sphere.vertex_positions"] = mi.Float(moved.ravel())
        params.update()
        write_frame(scene, builder.frame([Float(moved.ravel())], [albedo_map(64, left, right)]))
        img = np.asarray(mi.render(scene, seed=1))
        half = img.shape[1] // 2
        rg = lambda part: part[..., 0].sum() / part[..., 1].sum()  # noqa: E731
        return rg(img[:, : half - 2]), rg(img[:, half + 2:])

    left, right = render(red, green, (0.0, 0.0, 0.0))
    assert left > 1.6 * right
    dr.set_flag(dr.JitFlag.KernelHistory, True)
    try:
        dr.kernel_history()
        left2, right2 = render(green, red, (0.4, -0.3, 0.2))
        history = [k for k in dr.kernel_history() if k["type"] == dr.KernelType.JIT]
    finally:
        dr.set_flag(dr.JitFlag.KernelHistory, False)
    assert right2 > 1.6 * left2
    np.testing.assert_allclose([left2, right2], [right, left], rtol=0.1)
    assert history and all(k["cache_hit"] for k in history)


def test_too_many_vertices_is_an_error():
    uv = np.zeros((1 << 20, 2))
    with pytest.raises(ValueError, match="at most"):
        sv.SkinVolumeGrid([(uv, 4, (1, 1, 1))], TONE)
