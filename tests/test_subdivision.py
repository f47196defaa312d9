"""Subdivision surfaces at render time (rig/subdivision.py): refined counts, known stencil
values, convergence towards the limit surface, boundaries (edgeAndCorner), linear UVs,
the per-frame Dr.Jit product against NumPy, and renders of a subdivided cube."""

from __future__ import annotations

import warnings

import numpy as np
import pytest
from pxr import Sdf, Usd, UsdGeom, Vt

from pipeline.render.frame_loop import RenderOptions, ShotRenderer
from pipeline.shot.data import ShotError
from pipeline.shot.reader import read_shot
from rig.character import MeshTopology
from rig.subdivision import MAX_LEVEL, Refinement, Stencil, SubdivisionError, refine
from shot_builders import tiny_shot

# a cube of side 2 around the origin, faces wound outward (counter-clockwise seen from outside)
CUBE_POINTS = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)], np.float32)
CUBE_FACES = [[0, 1, 3, 2], [4, 6, 7, 5], [0, 4, 5, 1], [2, 3, 7, 6], [0, 2, 6, 4], [1, 5, 7, 3]]
OCTAHEDRON_POINTS = np.array([[1, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, 1], [0, 0, -1]], np.float32)
OCTAHEDRON_FACES = [[0, 2, 4], [2, 1, 4], [1, 3, 4], [3, 0, 4], [2, 0, 5], [1, 2, 5], [3, 1, 5], [0, 3, 5]]


def _mesh(points, faces, scheme="catmullClark", st=None, subsets=None) -> MeshTopology:
    faces = [list(f) for f in faces]
    return MeshTopology(
        path="/M", face_vertex_counts=np.array([len(f) for f in faces], np.int32),
        face_vertex_indices=np.array(sum(faces, []), np.int32), rest_points=np.asarray(points, np.float32),
        rest_normals=None, normals_interpolation=None, st=st, st_indices=None,
        st_interpolation=None if st is None else "faceVarying", subsets=subsets or {}, subset_materials={},
        material=None, world_from_mesh=np.eye(4), subdivision_scheme=scheme)


def _counts(V, E, F, K):
    """Catmull–Clark's counts after one level: points V + E + F, faces K (one quad per corner)."""
    return V + E + F, K


@pytest.mark.parametrize("level", [1, 2, 3])
def test_catmull_clark_cube_counts(level):
    V, E, F, K = 8, 12, 6, 24  # points, edges, faces, face-vertices
    for _ in range(level):
        (V, F), E = _counts(V, E, F, K), 2 * E + K  # each edge splits in two; a new edge per corner
        K = 4 * F  # all quads now
    r = refine(_mesh(CUBE_POINTS, CUBE_FACES), level)
    assert r.topology.num_points == V and r.topology.num_faces == F
    assert (r.topology.face_vertex_counts == 4).all()
    assert r.topology.subdivision_scheme == "none"  # refined once: not again


def test_catmull_clark_cube_level_one_known_points():
    p = refine(_mesh(CUBE_POINTS, CUBE_FACES), 1).topology.rest_points
    # vertex points (Q + 2R)/3 at valence 3: 5/9 on each axis; edge points (a + b + F1 + F2)/4;
    # face points the face centres
    np.testing.assert_allclose(np.abs(p[:8]), 5 / 9, atol=1e-6)
    edge = p[8:20]
    np.testing.assert_allclose(np.sort(np.abs(edge), axis=1), [[0, 0.75, 0.75]] * 12, atol=1e-6)
    np.testing.assert_allclose(np.sort(np.abs(p[20:]), axis=1), [[0, 0, 1]] * 6, atol=1e-6)


def test_catmull_clark_cube_converges_inside_the_cage_and_stays_symmetric():
    radii = []
    for level in range(1, 5):
        p = refine(_mesh(CUBE_POINTS, CUBE_FACES), level).topology.rest_points.astype(np.float64)
        assert np.abs(p).max() <= 1.0 + 1e-6  # inside the cage's convex hull
        r = np.linalg.norm(p, axis=1)
        radii.append((r.min(), r.max()))
        for axis in range(3):  # the cube's mirror symmetries: the refined point set maps onto itself
            mirrored = p * np.where(np.arange(3) == axis, -1, 1)
            d = np.linalg.norm(mirrored[:, None] - p[None], axis=2).min(axis=1)
            assert d.max() < 1e-5
        np.testing.assert_allclose(p.mean(axis=0), 0.0, atol=1e-6)
    lo, hi = np.array(radii).T
    # the limit surface of this cube lies between radii ~0.84 and ~0.87 (a rounded cube):
    # each level moves the extremes less than the last, geometrically
    steps_lo, steps_hi = np.abs(np.diff(lo)), np.abs(np.diff(hi))
    assert (steps_lo[1:] < 0.5 * steps_lo[:-1]).all() and (steps_hi[1:] < 0.5 * steps_hi[:-1]).all()
    assert 0.82 < lo[-1] < hi[-1] < 0.88


def test_stencils_are_affine_and_compose():
    m = _mesh(CUBE_POINTS, CUBE_FACES)
    r2 = refine(m, 2)
    np.testing.assert_allclose(np.bincount(r2.points.rows, r2.points.weights), 1.0, atol=1e-12)
    once = refine(m, 1)
    again = refine(once.topology, 1, "catmullClark")
    np.testing.assert_allclose(again.topology.rest_points, r2.topology.rest_points, atol=1e-6)
    # a moved cage: the refined points move by the same linear map (stencil of topology only)
    moved = CUBE_POINTS * np.float32([2, 1, 0.5]) + np.float32([1, 2, 3])
    np.testing.assert_allclose(r2.points.apply(moved), refine(_mesh(moved, CUBE_FACES), 2).topology.rest_points,
                               atol=1e-5)


def test_loop_octahedron_known_points_and_counts():
    r = refine(_mesh(OCTAHEDRON_POINTS, OCTAHEDRON_FACES, "loop"), 1)
    assert r.topology.num_points == 6 + 12 and r.topology.num_faces == 32
    assert (r.topology.face_vertex_counts == 3).all()
    p = r.topology.rest_points
    beta = (5 / 8 - (3 / 8 + 0.25 * np.cos(2 * np.pi / 4)) ** 2) / 4  # Loop's weight at valence 4
    np.testing.assert_allclose(np.abs(p[:6]).max(axis=1), 1 - 4 * beta, atol=1e-6)  # neighbours sum to 0
    np.testing.assert_allclose(np.sort(np.abs(p[6:]), axis=1), [[0, 0.375, 0.375]] * 12, atol=1e-6)
    p3 = refine(_mesh(OCTAHEDRON_POINTS, OCTAHEDRON_FACES, "loop"), 3).topology.rest_points
    assert np.linalg.norm(p3, axis=1).max() <= 1.0 + 1e-6


def test_loop_needs_triangles():
    with pytest.raises(SubdivisionError, match=r"/M: subdivisionScheme 'loop' needs a triangle mesh; 6 of its 6"):
        refine(_mesh(CUBE_POINTS, CUBE_FACES, "loop"), 1)


def test_boundaries_are_sharp_and_corners_stay():
    # one quad: its corners stay, its edges stay straight, the face point is the centre
    quad = _mesh([[0, 0, 0], [2, 0, 0], [2, 2, 0], [0, 2, 0]], [[0, 1, 2, 3]])
    p = refine(quad, 2).topology.rest_points
    np.testing.assert_allclose(p[:4], quad.rest_points)
    assert p[:, 2].max() == 0.0 and p.min() >= 0.0 and p.max() <= 2.0
    # a strip of two quads: the shared boundary vertex moves along the boundary, (a + 6P + b)/8
    strip = _mesh([[0, 0, 0], [1, 0, 0.5], [2, 0, 0], [2, 1, 0], [1, 1, 0.5], [0, 1, 0]],
                  [[0, 1, 4, 5], [1, 2, 3, 4]])
    p = refine(strip, 1).topology.rest_points
    np.testing.assert_allclose(p[1], (strip.rest_points[0] + 6 * strip.rest_points[1] + strip.rest_points[2]) / 8)


def test_bilinear_keeps_the_cage_shape():
    p = refine(_mesh(CUBE_POINTS, CUBE_FACES, "bilinear"), 2).topology.rest_points
    assert (np.abs(p).max(axis=1) == 1.0).all()  # every refined point on the cube's faces


def test_face_varying_uvs_are_linear_per_face_and_subsets_follow():
    st = np.array([[0, 0], [1, 0], [1, 1], [0, 1], [1, 0], [2, 0], [2, 1], [1, 1]], np.float32)
    strip = _mesh([[0, 0, 0], [1, 0, 0], [2, 0, 0], [2, 1, 0], [1, 1, 0], [0, 1, 0]], [[0, 1, 4, 5], [1, 2, 3, 4]],
                  st=st, subsets={"right": np.array([1], np.int32)})
    r = refine(strip, 2)
    t = r.topology
    assert t.st_interpolation == "faceVarying" and len(t.st) == len(t.face_vertex_indices)
    assert t.num_faces == 32 and list(t.subsets["right"]) == list(range(16, 32))
    # flat, unit-square faces with UVs equal to x, y: the refined UVs of the flat strip are its
    # points' x, y (linear interpolation within each face; the bilinear parametrisation)
    flat = refine(strip, 2, "bilinear").topology
    corner_points = flat.rest_points[flat.face_vertex_indices]
    np.testing.assert_allclose(flat.st, corner_points[:, :2], atol=1e-6)
    uv_right = t.st.reshape(-1, 4, 2)[16:]
    assert uv_right[..., 0].min() >= 1.0 - 1e-6  # the right face's UVs stay in its own chart


def test_drjit_product_matches_numpy():
    from rig.backend import Float, UInt32, dr

    r = refine(_mesh(CUBE_POINTS, CUBE_FACES), 2)
    rng = np.random.default_rng(3)
    frames = rng.normal(size=(3, 8, 3)).astype(np.float32)
    ref = Refinement(r)
    for f in range(3):
        out = ref.frame(Float(frames.ravel()), dr.opaque(UInt32, f * 8 * 3))
        np.testing.assert_allclose(np.array(out).reshape(-1, 3), r.points.apply(frames[f]), atol=1e-5)


def test_stencil_build_coalesces():
    s = Stencil.build([0, 0, 1], [1, 1, 0], [0.25, 0.75, 1.0], (2, 2))
    assert list(s.rows) == [0, 1] and list(s.cols) == [1, 0] and list(s.weights) == [1.0, 1.0]


# --- rendered --------------------------------------------------------------------------


def _cube_shot(tmp_path, *, scheme: str | None = "catmullClark", level: int | None = None, name="cube.usda",
               loop=False):
    """tiny_shot with its quad replaced by a cube (side 2, at the origin, turned so that its
    silhouette is a hexagon), or an octahedron with ``loop``; no normals (face normals)."""
    path = tiny_shot(tmp_path / name, quad_x=0.0, rise=0.0)
    stage = Usd.Stage.Open(str(path))
    mesh = UsdGeom.Mesh(stage.GetPrimAtPath("/Char/Quad"))
    points, faces = (OCTAHEDRON_POINTS, OCTAHEDRON_FACES) if loop else (CUBE_POINTS, CUBE_FACES)
    turn = _rotation()
    mesh.GetPointsAttr().Set(Vt.Vec3fArray([tuple(map(float, p)) for p in points @ turn.T]))
    mesh.GetFaceVertexCountsAttr().Set(Vt.IntArray([len(f) for f in faces]))
    mesh.GetFaceVertexIndicesAttr().Set(Vt.IntArray(sum(faces, [])))
    mesh.GetNormalsAttr().Block()
    if scheme is not None:
        mesh.CreateSubdivisionSchemeAttr(scheme)
    if level is not None:
        stage.GetPrimAtPath("/Render/Settings").CreateAttribute(
            "facerender:subdivisionLevel", Sdf.ValueTypeNames.Int).Set(level)
    stage.GetRootLayer().Save()
    return path


def _rotation():
    a, b = np.radians(35.26), np.radians(45)
    rx = np.array([[1, 0, 0], [0, np.cos(a), -np.sin(a)], [0, np.sin(a), np.cos(a)]])
    ry = np.array([[np.cos(b), 0, np.sin(b)], [0, 1, 0], [-np.sin(b), 0, np.cos(b)]])
    return (rx @ ry).astype(np.float32)


def _coverage(shot, **options):
    renderer = ShotRenderer(shot, RenderOptions(width=64, height=64, spp=16, **options))
    renderer._ensure_scene()
    geometry = renderer._rig.evaluate(np.array([1.0]), space="world")
    renderer._handle.set_frame(geometry, 0, 0)
    return renderer._handle.render_layers(seed=1, aovs=())[0][..., 3], renderer._handle


def test_subdivided_cube_renders_rounder_than_its_cage(tmp_path):
    cage, _ = _coverage(_cube_shot(tmp_path, name="cage.usda"))
    smooth, handle = _coverage(_cube_shot(tmp_path, level=2))
    assert len(handle.refinements) == 1 and sum(len(p.point_ids) for p in handle.parts) == 98
    # the limit surface lies inside the cage: less coverage, and never outside the cage's
    assert smooth.sum() < 0.85 * cage.sum()
    assert (smooth <= cage + 0.05).all()
    option, _ = _coverage(_cube_shot(tmp_path, name="opt.usda"), subdivision_level=2)  # --subdivision-level
    np.testing.assert_array_equal(option, smooth)


def test_unauthored_scheme_is_catmull_clark_and_none_stays_the_cage(tmp_path):
    authored, _ = _coverage(_cube_shot(tmp_path, level=1))
    unauthored, _ = _coverage(_cube_shot(tmp_path, scheme=None, level=1, name="fallback.usda"))
    np.testing.assert_array_equal(unauthored, authored)  # USD's fallback scheme
    cage, _ = _coverage(_cube_shot(tmp_path, name="cage.usda"))
    none, handle = _coverage(_cube_shot(tmp_path, scheme="none", level=2, name="none.usda"))
    assert not handle.refinements
    np.testing.assert_array_equal(none, cage)


def test_loop_octahedron_renders_and_a_loop_quad_mesh_is_warned_about(tmp_path):
    cage, _ = _coverage(_cube_shot(tmp_path, loop=True, scheme="loop", name="octa.usda"))
    smooth, handle = _coverage(_cube_shot(tmp_path, loop=True, scheme="loop", level=2, name="octa2.usda"))
    assert len(handle.refinements) == 1 and smooth.sum() != cage.sum()
    with pytest.warns(UserWarning, match=r"/Char/Quad: subdivisionScheme 'loop' needs a triangle mesh.*"
                                         r"rendered as its cage"):
        _, handle = _coverage(_cube_shot(tmp_path, scheme="loop", level=1, name="loopquads.usda"))
    assert not handle.refinements


def test_subdivision_level_setting_is_checked(tmp_path):
    assert read_shot(_cube_shot(tmp_path)).subdivision_level == 0  # default: the cages, as before
    assert read_shot(_cube_shot(tmp_path, level=3, name="three.usda")).subdivision_level == 3
    with pytest.raises(ShotError, match=rf"facerender:subdivisionLevel = {MAX_LEVEL + 1} must be at most"):
        read_shot(_cube_shot(tmp_path, level=MAX_LEVEL + 1, name="big.usda"))
    with pytest.raises(ValueError, match="--subdivision-level 9"):
        ShotRenderer(_cube_shot(tmp_path, name="opt.usda"), RenderOptions(subdivision_level=9))


def test_the_tiny_quad_renders_the_same_subdivided(tmp_path):
    # one quad with a boundary: edgeAndCorner keeps its corners and straight edges
    shot = tiny_shot(tmp_path / "q.usda", quad_x=0.0, rise=0.0)
    cage, _ = _coverage(shot)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        smooth, handle = _coverage(shot, subdivision_level=2)
    assert len(handle.refinements) == 1
    assert np.abs(smooth - cage).max() < 0.3 and np.abs(smooth - cage).mean() < 0.01


def test_the_refined_cage_follows_the_rig_every_frame(tmp_path):
    shot = tiny_shot(tmp_path / "up.usda", quad_x=0.0, rise=2.0)  # the quad rises 2 per frame
    renderer = ShotRenderer(shot, RenderOptions(width=16, height=16, spp=1, subdivision_level=2))
    renderer._ensure_scene()
    handle = renderer._handle
    refined = handle.refinements[0].refined
    geometry = renderer._rig.evaluate(np.array([1.0, 2.0, 3.0]), space="world")
    for f in range(3):
        handle.set_frame(geometry, f, f)
        part = handle.parts[0]
        written = np.array(handle.params[f"{part.key}.vertex_positions"]).reshape(-1, 3)
        cage = np.array(geometry[0].points)[f]
        np.testing.assert_allclose(written, refined.apply_points(cage)[part.point_ids], atol=1e-5)
        assert written[:, 1].min() == pytest.approx(-1.0 + 2.0 * f, abs=1e-5)


def test_creases_and_unknown_schemes_are_warned_about():
    from dataclasses import replace

    from pipeline.scene.build import refine_for_render

    cube = _mesh(CUBE_POINTS, CUBE_FACES)
    with pytest.warns(UserWarning, match=r"/M: creaseIndices are not applied by the catmullClark subdivision"):
        assert refine_for_render(replace(cube, subdivision_tags=("creaseIndices",)), 1) is not None
    with pytest.warns(UserWarning, match=r"/M: subdivisionScheme 'catmark' is not one of .*rendered as its cage"):
        assert refine_for_render(replace(cube, subdivision_scheme="catmark"), 1) is None
    assert refine_for_render(cube, 0) is None
