"""The Cycles export of ``facerender bench convergence`` (pipeline/bench/cycles_curves.py,
bench_convergence.export_scene): the curves go over as points on the strands Mitsuba renders,
with their radii and fibre, read from the built scene (no Blender needed); with bpy, Cycles
renders the exported strands where ours are."""

from __future__ import annotations

import numpy as np
import pytest
from pxr import Sdf, Usd, UsdGeom, Vt

from pipeline.bench import bench_convergence as bc
from pipeline.bench.cycles_curves import bspline_points, curve_degree, export_curves
from shading.hair import sigma_a_from_colour
from shot_builders import tiny_shot

# A Catmull-Rom strand passes through its authored points, so the B-spline Mitsuba renders
# must too: the export's points at each segment's start are the authored ones.
CURL = [(1.5, -2.0, 0.0), (1.7, -1.0, 0.2), (1.4, 0.0, 0.0), (1.6, 1.0, -0.2), (1.5, 2.0, 0.0)]
LINE = [(-1.5, -1.5, 0.0), (-1.2, 0.0, 0.0), (-1.5, 1.5, 0.0)]


def _curves(stage, path, points, curve_type, basis, width, colour=None):
    c = UsdGeom.BasisCurves.Define(stage, path)
    c.CreateTypeAttr(curve_type)
    c.CreateBasisAttr(basis)
    c.CreateWrapAttr("pinned" if curve_type == "cubic" else "nonperiodic")
    c.CreateCurveVertexCountsAttr(Vt.IntArray([len(points)]))
    c.CreatePointsAttr(Vt.Vec3fArray.FromNumpy(np.asarray(points, np.float32)))
    c.CreateWidthsAttr(Vt.FloatArray([width]))
    c.SetWidthsInterpolation("constant")
    if colour is not None:
        c.CreateDisplayColorPrimvar("constant").Set(Vt.Vec3fArray([colour]))
    else:
        UsdGeom.PrimvarsAPI(c).CreatePrimvar("facerender:eumelanin", Sdf.ValueTypeNames.FloatArray,
                                             "constant").Set([0.7])


@pytest.fixture(scope="module")
def exported(tmp_path_factory):
    """(the export's arrays, the scene handle, the beauty) of tiny_shot with a Catmull-Rom
    strand (melanin) and a linear one (a colour) in front of the camera."""
    from pipeline.render.frame_loop import RenderOptions, ShotRenderer

    path = tiny_shot(tmp_path_factory.mktemp("cycles_export") / "shot.usda", quad_x=20.0)
    stage = Usd.Stage.Open(str(path))
    _curves(stage, "/Hair/Curl", CURL, "cubic", "catmullRom", 0.4)
    _curves(stage, "/Hair/Line", LINE, "linear", "bspline", 0.3, colour=(0.5, 0.3, 0.2))
    stage.Save()
    renderer = ShotRenderer(path, RenderOptions(width=32, height=24, spp=2, progress=False))
    renderer._ensure_scene()
    renderer._handle.set_frame(renderer.evaluate([1]), 0, 0)
    out: dict = {}
    export_curves(renderer._handle, out)
    return out, renderer._handle


def _by_path(out, handle, path):
    (j,) = [j for j, part in enumerate(handle.hair) if part.curves_path == path]
    return {k[len(f"c{j}_"):]: v for k, v in out.items() if k.startswith(f"c{j}_")}


def test_a_catmull_rom_strand_goes_over_through_its_authored_points(exported):
    out, handle = exported
    assert int(out["curve_count"]) == len(handle.hair) == 2
    curl = _by_path(out, handle, "/Hair/Curl")
    # 5 pinned Catmull-Rom points: 4 segments, each its own B-spline piece in Mitsuba (3 points
    # and its end in the export); the pieces start at the authored points and join up
    assert curl["counts"].tolist() == [4] * 4
    pieces = curl["points"].reshape(4, 4, 3)
    np.testing.assert_allclose(pieces[:, 0], CURL[:4], atol=1e-5)
    np.testing.assert_allclose(pieces[:, -1], CURL[1:], atol=1e-5)
    np.testing.assert_allclose(curl["radius"], 0.2, rtol=1e-5)  # widths are diameters
    # the melanin-pigmented fibre: Mitsuba's absorption of 0.7 eumelanin (pheomelanin's default 0.2)
    np.testing.assert_allclose(curl["sigma_a"], 0.7 * np.array([0.419, 0.697, 1.37])
                               + 0.2 * np.array([0.187, 0.4, 1.05]), rtol=1e-5)
    assert curl["beta_m"] == pytest.approx(0.3) and curl["eta"] == pytest.approx(1.55, abs=1e-3)


def test_a_linear_strand_goes_over_as_its_points_with_its_colour_s_absorption(exported):
    out, handle = exported
    line = _by_path(out, handle, "/Hair/Line")
    assert line["counts"].tolist() == [3]
    np.testing.assert_allclose(line["points"], LINE, atol=1e-5)
    np.testing.assert_allclose(line["radius"], 0.15, rtol=1e-5)
    np.testing.assert_allclose(line["sigma_a"], sigma_a_from_colour((0.5, 0.3, 0.2)), rtol=1e-4)


def test_segments_split_into_curves_and_the_degree_is_found():
    """Two B-spline curves of 5 and 4 control points (segments 0, 1 | 5): the second's first
    point is its own control points' (P0 + 4 P1 + P2) / 6."""
    control = np.arange(27, dtype=np.float64).reshape(9, 3) ** 1.5
    segments = np.array([0, 1, 5])
    assert curve_degree(9, segments) == 3 and curve_degree(5, np.array([0, 1, 3])) == 1
    points, counts = bspline_points(control, segments)
    assert counts.tolist() == [2 * 3 + 1, 3 + 1]
    np.testing.assert_allclose(points[7], (control[5] + 4 * control[6] + control[7]) / 6)
    np.testing.assert_allclose(points[-1], (control[6] + 4 * control[7] + control[8]) / 6)
    with pytest.raises(ValueError, match="not a linear or cubic"):
        curve_degree(8, segments)


@pytest.mark.skipif(bc.bpy_python() is None, reason="no Python with bpy at /tmp/bpy-venv (see facerender bench "
                                                    "convergence): Cycles cannot render the export")
def test_cycles_renders_the_strands_where_ours_are(exported, tmp_path):
    """The export in Cycles: its alpha (coverage) is ours, pixel by pixel, within the
    difference of the two renderers' strand ends and 16 spp of noise."""
    import subprocess

    from pipeline.output.image_io import read_image

    _, handle = exported
    scene = bc.export_scene(handle, tmp_path / "scene.npz")
    done = subprocess.run([str(bc.bpy_python()), str(bc.CYCLES_SCRIPT), str(scene), str(tmp_path), "--threads", "2",
                           "16:1"], capture_output=True, text=True, check=False)
    assert done.returncode == 0, done.stderr[-2000:]
    theirs = read_image(tmp_path / "cycles_16_1.exr")[0][..., 3]
    ours = handle.render_beauty(1, 16)[..., 3]
    covered = (ours > 0.5) | (theirs > 0.5)
    assert covered.sum() > 20  # the strands are in view
    assert np.abs(ours - theirs)[covered].mean() < 0.15
