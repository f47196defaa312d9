"""Strand roots on a subdivided mesh (pipeline/scene/hair.py root_offsets): a bumpy 3 × 3 quad cage (its
four inner points raised) rendered Catmull-Clark subdivided; strands bound to random points of its faces
stand on the refined surface the renderer draws (not on the cage, which lies up to ~0.2 above it)."""

from __future__ import annotations

import numpy as np
import pytest
from pxr import Sdf, Usd, UsdGeom, Vt

from pipeline.render.frame_loop import RenderOptions, ShotRenderer
from rig.strands import root_points
from shot_builders import tiny_shot

RNG = np.random.default_rng(11)
STRANDS = 16


def bumpy_shot(path, level: int):
    """tiny_shot's character with its quad replaced by a 3 × 3 grid of quads over [-1, 1]² whose inner
    points stand 0.6 out (+z), subdivisionLevel ``level``; STRANDS linear strands (3 points) rooted at
    random (face, triangle, barycentric) points of the cage, leaning out. Returns (path, cage roots)."""
    tiny_shot(path, quad_x=0.0, rise=0.0)
    stage = Usd.Stage.Open(str(path))
    xs = np.linspace(-1.0, 1.0, 4)
    points = np.array([(x, y, 0.6 if 0 < i < 3 and 0 < j < 3 else 0.0) for j, y in enumerate(xs)
                       for i, x in enumerate(xs)])
    faces = np.array([(r * 4 + c, r * 4 + c + 1, (r + 1) * 4 + c + 1, (r + 1) * 4 + c) for r in range(3)
                      for c in range(3)])
    mesh = stage.GetPrimAtPath("/Char/Quad")
    mesh.RemoveProperty("normals")
    geom = UsdGeom.Mesh(mesh)
    geom.GetPointsAttr().Set(Vt.Vec3fArray.FromNumpy(points.astype(np.float32)))
    geom.GetFaceVertexCountsAttr().Set(Vt.IntArray([4] * len(faces)))
    geom.GetFaceVertexIndicesAttr().Set(Vt.IntArray(faces.ravel().tolist()))
    geom.CreateSubdivisionSchemeAttr("catmullClark")
    face = RNG.integers(0, len(faces), STRANDS)
    tri = RNG.integers(0, 2, STRANDS)
    bary = RNG.dirichlet((2, 2, 2), STRANDS)[:, 1:]
    corners = np.stack([faces[face, 0], faces[face, tri + 1], faces[face, tri + 2]], axis=1)
    roots = root_points(points, corners, bary)
    curve = np.stack([roots + k * np.array([0.05, 0.1, 0.3]) for k in range(3)], axis=1).reshape(-1, 3)
    hair = UsdGeom.BasisCurves.Define(stage, "/Char/Hair")
    hair.CreateTypeAttr("linear")
    hair.CreateCurveVertexCountsAttr(Vt.IntArray([3] * STRANDS))
    hair.CreatePointsAttr(Vt.Vec3fArray.FromNumpy(curve.astype(np.float32)))
    hair.CreateWidthsAttr(Vt.FloatArray([0.02]))
    hair.SetWidthsInterpolation("constant")
    hair.GetPrim().CreateRelationship("facerender:bindMesh").SetTargets(["/Char/Quad"])
    api = UsdGeom.PrimvarsAPI(hair)
    api.CreatePrimvar("facerender:rootFace", Sdf.ValueTypeNames.IntArray, "uniform").Set(face.tolist())
    api.CreatePrimvar("facerender:rootTriangle", Sdf.ValueTypeNames.IntArray, "uniform").Set(tri.tolist())
    api.CreatePrimvar("facerender:rootBarycentric", Sdf.ValueTypeNames.Float2Array, "uniform").Set(
        Vt.Vec2fArray.FromNumpy(bary.astype(np.float32)))
    stage.GetPrimAtPath("/Render/Settings").CreateAttribute("facerender:subdivisionLevel",
                                                            Sdf.ValueTypeNames.Int).Set(level)
    stage.Save()
    return path, roots


def distance_to_mesh(p: np.ndarray, vertices: np.ndarray, triangles: np.ndarray) -> np.ndarray:
    """(C,) each point's distance to the triangle mesh, by orthogonal projection onto the triangles'
    planes where it falls inside, else to the nearest vertex (an upper bound, fine on a fine mesh)."""
    a, b, c = (vertices[triangles[:, i]] for i in range(3))
    n = np.cross(b - a, c - a)
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    out = np.linalg.norm(p[:, None] - vertices[None], axis=2).min(axis=1)
    for k, q in enumerate(p):
        h = np.einsum("ij,ij->i", q - a, n)
        x = q - h[:, None] * n  # projected onto each plane
        area = lambda u, v, w: np.einsum("ij,ij->i", np.cross(v - u, w - u), n)  # noqa: E731
        inside = (area(x, b, c) >= -1e-9) & (area(a, x, c) >= -1e-9) & (area(a, b, x) >= -1e-9)
        if inside.any():
            out[k] = min(out[k], np.abs(h[inside]).min())
    return out


def rendered_roots(path):
    """(root control points (C, 3), rendered mesh vertices (V, 3), triangles (T, 3)) at frame 1."""
    renderer = ShotRenderer(path, RenderOptions(width=32, height=32, spp=1, progress=False))
    renderer._ensure_scene([1])
    handle = renderer._handle
    handle.set_frame(renderer.evaluate([1]), 0, 0)
    (part,) = handle.parts
    (hair,) = handle.hair
    vertices = np.array(handle.params[f"{part.key}.vertex_positions"], np.float64).reshape(-1, 3)
    triangles = np.array(handle.params[f"{part.key}.faces"], np.int64).reshape(-1, 3)
    control = np.array(handle.params[f"{hair.key}.control_points"]).reshape(-1, 3, 4)
    return control[:, 0, :3].astype(np.float64), vertices, triangles


@pytest.mark.parametrize("level", [1, 2])
def test_roots_lie_on_the_subdivided_surface(tmp_path, level):
    path, cage_roots = bumpy_shot(tmp_path / f"bump{level}.usda", level)
    roots, vertices, triangles = rendered_roots(path)
    assert len(triangles) == 9 * 4 ** level * 2
    off_cage = distance_to_mesh(cage_roots, vertices, triangles)
    assert off_cage.max() > 0.05  # the cage stands off the surface it renders as
    np.testing.assert_array_less(distance_to_mesh(roots, vertices, triangles), 2e-4)


def test_without_subdivision_the_roots_stay_on_the_cage(tmp_path):
    path, cage_roots = bumpy_shot(tmp_path / "bump0.usda", 0)
    roots, _, _ = rendered_roots(path)
    np.testing.assert_allclose(roots, cage_roots, atol=1e-5)
