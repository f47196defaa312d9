"""Microstructure (shading.skin_microstructure) and its strain-driven deformation (rig.strain,
shading.maps.strain_normal): pore statistics on a flat patch against the cited ranges, the
strain of a synthetic patch against its known deformation, and the detail's slopes under
stretch and compression."""

from __future__ import annotations

import numpy as np
import pytest

from rig.backend import Array3f, Float, TensorXf, UInt32, dr
from rig.character import MeshTopology
from rig.strain import StrainLayout, principal_stretches, strain_np, vertex_strain
from shading.maps import strain_normal, strain_normal_np
from shading.skin_microstructure import (COARSE_PORES, FINE_PORES, PORE_DENSITY_PER_CM2, PORE_DIAMETER_MM,
                                         microstructure_height)

STEP_CM = 0.002  # 20 µm samples: 6–10 per pore radius


def _flat_pores(region: str, side_cm: float = 1.0):
    """Pore heights (n, n) on a flat 1 cm² patch in the plane z = 10 cm, one region at weight 1."""
    n = int(side_cm / STEP_CM)
    x, y = np.meshgrid(np.arange(n) * STEP_CM, np.arange(n) * STEP_CM)
    p = Array3f(Float(x.ravel().astype(np.float32) + 0.31), Float(y.ravel().astype(np.float32) - 0.77),
                Float(np.full(n * n, 10.0, np.float32)))
    w = {k: Float(np.full(n * n, 1.0 if k == region else 0.0, np.float32)) for k in ("lips", "cheeks", "nose_tip")}
    pores, lines = microstructure_height(p, w, STEP_CM, seed=5)
    return pores.numpy().reshape(n, n), lines.numpy().reshape(n, n)


def _pits(h, floor_cm):
    """Connected pits deeper than ``floor_cm``: (count, equivalent diameters mm, depths mm)."""
    from collections import deque

    mask = h < -floor_cm
    seen = np.zeros_like(mask)
    diam, depth = [], []
    n = h.shape[0]
    for i, j in zip(*np.nonzero(mask)):
        if seen[i, j]:
            continue
        q, cells = deque([(i, j)]), []
        seen[i, j] = True
        while q:
            a, b = q.popleft()
            cells.append((a, b))
            for da, db in ((1, 0), (-1, 0), (0, 1), (0, -1)):
                u, v = a + da, b + db
                if 0 <= u < n and 0 <= v < n and mask[u, v] and not seen[u, v]:
                    seen[u, v] = True
                    q.append((u, v))
        area = len(cells) * STEP_CM ** 2
        diam.append(2 * np.sqrt(area / np.pi) * 10.0)
        depth.append(-min(h[a, b] for a, b in cells) * 10.0)
    return len(diam), np.asarray(diam), np.asarray(depth)


@pytest.mark.parametrize("region, lattice", [("cheeks", COARSE_PORES), ("forehead", FINE_PORES)])
def test_pore_density_size_and_depth_are_in_the_cited_ranges(region, lattice):
    pores, lines = _flat_pores(region)
    # pits deeper than a fifth of the lattice's depth: what a normal map shows as a pore
    count, diam, depth = _pits(pores, 0.2 * lattice[2])
    print(f"{region}: {count} pores per cm², diameter {np.median(diam):.3f} mm (median), "
          f"depth {np.median(depth) * 1000:.0f} µm")
    lo, hi = PORE_DENSITY_PER_CM2
    assert lo <= count <= hi
    assert PORE_DIAMETER_MM[0] <= np.median(diam) <= PORE_DIAMETER_MM[1]
    assert 0.01 <= np.median(depth) <= 0.1  # 10–100 µm deep
    assert lines.min() < 0 and lines.min() > -0.002  # fine lines: shallower than pores


def test_no_pores_on_the_lips_and_coarser_on_the_cheeks():
    lips, _ = _flat_pores("lips", 0.4)
    assert lips.min() == 0.0
    cheek, _ = _flat_pores("cheeks", 0.6)
    forehead, _ = _flat_pores("forehead", 0.6)
    _, d_cheek, _ = _pits(cheek, 0.2 * COARSE_PORES[2])
    _, d_forehead, _ = _pits(forehead, 0.2 * FINE_PORES[2])
    assert np.median(d_cheek) > 1.2 * np.median(d_forehead)


def _patch(n=6, size=1.0):
    """A flat n×n-vertex quad patch in z = 0, UV = xy / size (faceVarying-free, per point)."""
    x, y = np.meshgrid(np.linspace(0, size, n), np.linspace(0, size, n))
    pts = np.stack([x.ravel(), y.ravel(), np.zeros(n * n)], 1).astype(np.float32)
    quads = [(r * n + c, r * n + c + 1, (r + 1) * n + c + 1, (r + 1) * n + c) for r in range(n - 1) for c in range(n - 1)]
    return MeshTopology(path="/patch", face_vertex_counts=np.full(len(quads), 4, np.int32),
                        face_vertex_indices=np.asarray(quads, np.int32).ravel(), rest_points=pts, rest_normals=None,
                        st=(pts[:, :2] / size).astype(np.float32), st_indices=None, st_interpolation="vertex",
                        normals_interpolation=None, subsets={}, subset_materials={}, material=None,
                        world_from_mesh=np.eye(4))


@pytest.mark.parametrize("deform", [np.diag([1.3, 1.0, 1.0]), np.diag([0.7, 1.0, 1.0]),
                                    np.array([[1.0, 0.2, 0.0], [0.0, 0.9, 0.0], [0.0, 0.0, 1.0]])])
def test_strain_of_an_affine_patch_is_its_cauchy_green_tensor(deform):
    mesh = _patch()
    layout = StrainLayout.build(mesh)
    rot = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])  # a rigid turn changes nothing
    q = mesh.rest_points @ (rot @ deform).T + np.float32([3, -2, 1])
    points = TensorXf(np.stack([mesh.rest_points, q]).astype(np.float32))
    c = vertex_strain(layout, points).numpy()
    F2 = deform[:2, :2]
    want = F2.T @ F2
    np.testing.assert_allclose(c[0], np.tile([1.0, 0.0, 1.0], (mesh.num_points, 1)), atol=1e-5)
    np.testing.assert_allclose(c[1], np.tile([want[0, 0], want[0, 1], want[1, 1]], (mesh.num_points, 1)), atol=1e-4)
    np.testing.assert_allclose(strain_np(layout, q), c[1], atol=1e-4)
    if np.allclose(deform, np.diag(np.diag(deform))):
        np.testing.assert_allclose(sorted(principal_stretches(c[1][0]), reverse=True),
                                   sorted([deform[0, 0], 1.0], reverse=True), atol=1e-4)


def test_a_point_no_triangle_reaches_keeps_the_rest_tensor():
    """A point outside every face reads C = 1 in every frame of a batch while the others take
    the deformation's tensor (as the NumPy reference says)."""
    import dataclasses

    patch = _patch()
    mesh = dataclasses.replace(patch, rest_points=np.vstack([patch.rest_points, [[5.0, 5.0, 0.0]]]).astype(np.float32),
                               st=np.vstack([patch.st, [[0.5, 0.5]]]).astype(np.float32))
    layout = StrainLayout.build(mesh)
    assert layout.lonely.sum() == 1 and layout.lonely[-1]
    deform = np.diag([1.3, 1.0, 1.0])
    frames = np.stack([mesh.rest_points @ deform.T, mesh.rest_points @ (0.8 * deform).T + 2.0]).astype(np.float32)
    c = vertex_strain(layout, TensorXf(frames)).numpy()
    for f in range(2):
        np.testing.assert_array_equal(c[f, -1], [1.0, 0.0, 1.0])
        np.testing.assert_allclose(c[f], strain_np(layout, frames[f]), atol=1e-4)
    assert np.abs(c[:, :-1] - np.float32([1, 0, 1])).max() > 0.3  # the others moved


def test_heavy_vertices_sum_their_other_triangles_to_the_same_bits(ict_asset):
    """On the ICT head most vertices have 6 triangles or fewer and a few poles up to 32: the
    common slots go over every vertex, the rest over those few only, and the sums come out
    bit for bit as summing every slot over every vertex, in a batch of two frames, within
    1e-4 of the NumPy reference."""
    import dataclasses

    from pipeline.bench.bench_maps import frame_points
    from rig.rig import Rig
    from rig.strain import _incidence

    mesh = Rig.from_usd(str(ict_asset)).meshes[0]
    layout = StrainLayout.build(mesh)
    pts = np.stack([a.numpy() for a in layout.tri], 1).astype(np.int64)
    incident, weight = _incidence(layout.num_points, pts, [w.numpy() for w in layout.weight])
    assert layout.heavy is not None and len(layout.incident) < len(incident)
    assert 0 < dr.width(layout.heavy) < 0.05 * layout.num_points
    every = dataclasses.replace(layout, incident=[UInt32(a) for a in incident], incident_weight=[Float(w) for w in weight],
                                heavy=None, heavy_incident=(), heavy_incident_weight=())
    frames = frame_points(mesh, 2)
    got = vertex_strain(layout, TensorXf(frames)).numpy()
    np.testing.assert_array_equal(got, vertex_strain(every, TensorXf(frames)).numpy())
    heavy = layout.heavy.numpy()
    for f in range(2):
        ref = strain_np(layout, frames[f])
        np.testing.assert_allclose(got[f], ref, atol=1e-4)
        assert np.abs(got[f, heavy] - np.float32([1, 0, 1])).max() > 0.01  # the poles are strained too


def test_stretch_flattens_the_detail_and_compression_sharpens_it():
    """A pore normal tilted along u and v: stretching along u lowers its slope along u and
    leaves v's; compressing along u raises it (Nagano et al. 2015's direction)."""
    n = np.float32([[0.3, 0.2, 1.0]])
    n /= np.linalg.norm(n)
    slope = lambda v: np.abs(v[..., :2] / v[..., 2:])  # noqa: E731
    for cuu, sign in ((1.3 ** 2, -1), (0.7 ** 2, 1)):
        c = np.float32([[cuu, 0.0, 1.0]])
        out = strain_normal(Array3f(*[Float(n[:, k]) for k in range(3)]),
                            tuple(Float(c[:, k]) for k in range(3)))
        out = np.stack([out.x.numpy(), out.y.numpy(), out.z.numpy()], -1)
        np.testing.assert_allclose(out, strain_normal_np(n, c), atol=1e-5)
        su, sv = slope(out)[0], slope(n)[0]
        assert np.sign(su[0] - sv[0]) == sign and abs(su[1] - sv[1]) < 1e-5
    # a stretch along the diagonal flattens the diagonal slope, not the other
    c = np.float32([[1.5, 0.5, 1.5]])  # C = I + (s² − 1) d dᵀ of a √2 stretch along d = (1, 1)/√2
    d = np.float32([[0.3, 0.3, 1.0]]) / np.linalg.norm([0.3, 0.3, 1.0])
    e = np.float32([[0.3, -0.3, 1.0]]) / np.linalg.norm([0.3, -0.3, 1.0])
    assert slope(strain_normal_np(d, c))[0].sum() < 0.8 * slope(d)[0].sum()
    np.testing.assert_allclose(slope(strain_normal_np(e, c))[0], slope(e)[0], rtol=1e-4)
