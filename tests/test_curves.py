"""UsdGeom.BasisCurves (pipeline/shot/curves.py, pipeline/scene/curve_basis.py, pipeline/scene/hair.py):
read right (counts, widths, basis, wrap), the bases turned into the B-splines Mitsuba takes (checked
against each basis's own polynomial), rendered (pixels where the strands are, none elsewhere), and
bad curves refused with the prim named."""

from __future__ import annotations


import numpy as np
import pytest
from pxr import Gf, Sdf, Usd, UsdGeom, Vt

from pipeline.scene.curve_basis import stencil
from pipeline.shot.curves import read_curves, segment_counts
from pipeline.shot.data import ShotError
from pipeline.shot.reader import read_shot
from shot_builders import tiny_shot

RNG = np.random.default_rng(5)


def _curves(stage, path, counts, points, *, curve_type="cubic", basis="bspline", wrap="nonperiodic", widths=None,
            interpolation="vertex"):
    c = UsdGeom.BasisCurves.Define(stage, path)
    c.CreateTypeAttr(curve_type)
    c.CreateBasisAttr(basis)
    c.CreateWrapAttr(wrap)
    c.CreateCurveVertexCountsAttr(Vt.IntArray([int(n) for n in counts]))
    c.CreatePointsAttr(Vt.Vec3fArray.FromNumpy(np.asarray(points, np.float32)))
    if widths is not None:
        c.CreateWidthsAttr(Vt.FloatArray([float(w) for w in widths]))
        c.SetWidthsInterpolation(interpolation)
    return c


def _stage():
    return Usd.Stage.CreateInMemory()


def _read(stage):
    return read_curves("mem.usda", stage, np.array([1.0]))


# ------------------------------------------------------------------ reading

def test_counts_widths_basis_and_wrap_are_read_as_authored():
    stage = _stage()
    _curves(stage, "/A", [4, 6], RNG.normal(size=(10, 3)), basis="catmullRom", wrap="pinned",
            widths=[0.1, 0.3], interpolation="uniform")
    _curves(stage, "/B", [3], RNG.normal(size=(3, 3)), curve_type="linear", wrap="periodic", widths=[0.2],
            interpolation="constant")
    _curves(stage, "/C", [7], RNG.normal(size=(7, 3)), basis="bezier", widths=np.linspace(0.1, 0.7, 7))
    a, b, c = _read(stage)
    assert (a.curve_type, a.basis, a.wrap) == ("cubic", "catmullRom", "pinned")
    assert a.counts.tolist() == [4, 6] and a.points.shape == (10, 3)
    np.testing.assert_allclose(a.widths, [0.1] * 4 + [0.3] * 6, rtol=1e-6)
    assert (b.curve_type, b.wrap) == ("linear", "periodic")
    np.testing.assert_allclose(b.widths, [0.2] * 3, rtol=1e-6)
    assert c.basis == "bezier" and segment_counts(c.counts, "cubic", "bezier", "nonperiodic").tolist() == [2]
    np.testing.assert_allclose(c.widths, np.linspace(0.1, 0.7, 7), rtol=1e-6)


def test_melanin_and_colour_primvars_per_curve():
    stage = _stage()
    c = _curves(stage, "/H", [4, 4], RNG.normal(size=(8, 3)), widths=[0.1], interpolation="constant")
    api = UsdGeom.PrimvarsAPI(c)
    api.CreatePrimvar("facerender:eumelanin", Sdf.ValueTypeNames.FloatArray, "uniform").Set([0.5, 2.0])
    api.CreatePrimvar("facerender:pheomelanin", Sdf.ValueTypeNames.FloatArray, "constant").Set([0.25])
    c.CreateDisplayColorPrimvar("vertex").Set(Vt.Vec3fArray([(0.2, 0.1, 0.0)] * 4 + [(0.6, 0.5, 0.4)] * 4))
    with pytest.warns(UserWarning, match="/H: primvars:displayColor varies along the strands"):
        (h,) = _read(stage)
    np.testing.assert_allclose(h.eumelanin, [0.5, 2.0])
    np.testing.assert_allclose(h.pheomelanin, [0.25, 0.25])
    np.testing.assert_allclose(h.colour, [[0.2, 0.1, 0.0], [0.6, 0.5, 0.4]], rtol=1e-6)


# ------------------------------------------------------------------ bases

def _usd_segment(basis, g, t):
    """Point at t of one cubic segment with control points g (4, 3), by the basis's own formula."""
    if basis == "bezier":
        b = np.array([(1 - t) ** 3, 3 * t * (1 - t) ** 2, 3 * t ** 2 * (1 - t), t ** 3])
    elif basis == "catmullRom":
        b = 0.5 * np.array([-t ** 3 + 2 * t ** 2 - t, 3 * t ** 3 - 5 * t ** 2 + 2, -3 * t ** 3 + 4 * t ** 2 + t,
                            t ** 3 - t ** 2])
    else:
        b = np.array([(1 - t) ** 3, 3 * t ** 3 - 6 * t ** 2 + 4, -3 * t ** 3 + 3 * t ** 2 + 3 * t + 1, t ** 3]) / 6
    return b @ g


@pytest.mark.parametrize("basis,wrap,n", [("catmullRom", "nonperiodic", 6), ("catmullRom", "pinned", 5),
                                          ("catmullRom", "periodic", 5), ("bezier", "nonperiodic", 7),
                                          ("bezier", "periodic", 6), ("bspline", "pinned", 5),
                                          ("bspline", "periodic", 5)])
def test_every_basis_becomes_the_same_curve_as_a_bspline(basis, wrap, n):
    """The converted B-spline segments trace the authored curve: each USD segment (its 4 points,
    phantom points for pinned, wrapped indices for periodic) against Mitsuba's B-spline of
    the stencil's points, at 9 parameters per segment."""
    p = RNG.normal(size=(n, 3))
    st = stencil(np.array([n]), "cubic", basis, wrap)
    ctrl = st.apply(p)
    ext = p
    if wrap == "pinned":
        ext = np.vstack([2 * p[0] - p[1], p, 2 * p[-1] - p[-2]])
    if basis == "bezier":
        windows = [[(3 * s + j) % n for j in range(4)] for s in range(segment_counts([n], "cubic", basis, wrap)[0])]
    elif wrap == "periodic":
        windows = [[(s + j - 1 + (basis == "bspline")) % n for j in range(4)] for s in range(n)]
    else:
        windows = [[s + j for j in range(4)] for s in range(len(ext) - 3)]
    usd = [_usd_segment(basis, ext[w], t) for w in windows for t in np.linspace(0, 1, 9)]
    # Mitsuba's side: consecutive 4-point windows of each B-spline curve of the stencil.
    ours, at = [], 0
    for length in st.lengths:
        cp = ctrl[at:at + length]
        at += length
        ours += [_usd_segment("bspline", cp[s:s + 4], t) for s in range(length - 3) for t in np.linspace(0, 1, 9)]
    assert len(ours) == len(usd)
    np.testing.assert_allclose(np.array(ours), np.array(usd), atol=1e-9)


# ------------------------------------------------------------------ errors and warnings

@pytest.mark.parametrize("case,match", [
    ("sum", r"/Bad: curveVertexCounts sum to 9 but points has 8"),
    ("few", r"/Bad: curve 1 has 3 control points; a nonperiodic cubic bspline curve needs at least 4"),
    ("bezier", r"/Bad: curve 0 has 5 control points; a nonperiodic bezier curve needs 4 \+ 3k"),
    ("nan", r"/Bad: widths\[2\] = nan"),
    ("negative", r"/Bad: widths\[0\] = -0.1"),
    ("count", r"/Bad: widths has 3 entries for interpolation 'vertex' \(expected 8\)"),
])
def test_bad_curves_are_shot_errors_naming_the_prim(case, match):
    stage = _stage()
    counts = {"sum": [4, 5], "few": [5, 3], "bezier": [5, 4]}.get(case, [4, 4])
    basis = "bezier" if case == "bezier" else "bspline"
    widths = {"nan": [0.1, 0.1, float("nan")] + [0.1] * 5, "negative": [-0.1] * 8, "count": [0.1] * 3}
    _curves(stage, "/Bad", counts, RNG.normal(size=(8 + (case == "bezier"), 3)), basis=basis,
            widths=widths.get(case, [0.1] * (8 + (case == "bezier"))))
    with pytest.raises(ShotError, match=match):
        _read(stage)


def test_unsupported_basis_and_normals_are_warnings_naming_the_prim():
    stage = _stage()
    _curves(stage, "/Hermite", [4], RNG.normal(size=(4, 3)), basis="hermite", widths=[0.1], interpolation="constant")
    ribbon = _curves(stage, "/Ribbon", [4], RNG.normal(size=(4, 3)), widths=[0.1], interpolation="constant")
    ribbon.CreateNormalsAttr(Vt.Vec3fArray([(0, 0, 1)] * 4))
    with pytest.warns(UserWarning) as caught:
        found = _read(stage)
    text = " | ".join(str(w.message) for w in caught)
    assert "/Hermite: BasisCurves basis 'hermite' is not supported" in text
    assert "/Ribbon: curve normals (oriented ribbons) are not supported" in text
    assert [c.path for c in found] == ["/Ribbon"]


def _bound(stage, faces, bary, mesh="/Char/Quad"):
    c = _curves(stage, "/Char/Hair", [2] * len(faces), RNG.normal(size=(2 * len(faces), 3)), curve_type="linear",
                widths=[0.05], interpolation="constant")
    c.GetPrim().CreateRelationship("facerender:bindMesh").SetTargets([mesh])
    api = UsdGeom.PrimvarsAPI(c)
    api.CreatePrimvar("facerender:rootFace", Sdf.ValueTypeNames.IntArray, "uniform").Set(faces)
    api.CreatePrimvar("facerender:rootBarycentric", Sdf.ValueTypeNames.Float2Array, "uniform").Set(
        [Gf.Vec2f(*b) for b in bary])
    return c


@pytest.mark.parametrize("faces,bary,mesh,match", [
    ([0, 3], [(0.2, 0.2)] * 2, "/Char/Quad", r"/Char/Hair: primvars:facerender:rootFace\[1\] = 3 is not a face "
                                             r"of /Char/Quad \(it has 1 faces\)"),
    ([0], [(0.8, 0.5)], "/Char/Quad", r"/Char/Hair: primvars:facerender:rootBarycentric\[0\] = \[0.8, 0.5\] is "
                                      r"not inside"),
    ([0], [(0.2, 0.2)], "/Cam", r"/Char/Hair: facerender:bindMesh targets /Cam, which is not a Mesh"),
])
def test_bad_bindings_are_shot_errors_naming_the_prim(tmp_path, faces, bary, mesh, match):
    path = tiny_shot(tmp_path / "shot.usda")
    stage = Usd.Stage.Open(str(path))
    _bound(stage, faces, bary, mesh)
    stage.Save()
    with pytest.raises(ShotError, match=match):
        read_shot(path)


# ------------------------------------------------------------------ rendering

def test_free_curves_render_where_they_are(tmp_path):
    """A thick linear and a bspline curve in front of tiny_shot's camera, no character geometry in
    their columns: alpha where the strands are, none between them."""
    from pipeline.render.frame_loop import RenderOptions, ShotRenderer

    path = tiny_shot(tmp_path / "shot.usda", quad_x=20.0)  # the character's quad out of view
    stage = Usd.Stage.Open(str(path))
    _curves(stage, "/Hair/Line", [2], [(-1.5, -1.5, 0), (-1.5, 1.5, 0)], curve_type="linear", widths=[0.4],
            interpolation="constant")
    _curves(stage, "/Hair/Curl", [5], [(1.5, -2.0, 0), (1.5, -1, 0), (1.5, 0, 0), (1.5, 1, 0), (1.5, 2.0, 0)],
            basis="catmullRom", wrap="pinned", widths=[0.4], interpolation="constant")
    stage.Save()
    renderer = ShotRenderer(path, RenderOptions(width=64, height=48, spp=4, progress=False))
    renderer._ensure_scene()
    geometry = renderer.evaluate([1])
    renderer._handle.set_frame(geometry, 0, 0)
    rgba = renderer._handle.render_beauty(1, 4)
    alpha = rgba[..., 3]
    cols = alpha[18:30].mean(axis=0)  # the rows around the middle
    half = 12 * 18 / 50  # the half-width the camera sees at the curves' depth (12 away, 36 mm back, 50 mm lens)

    def px(x):
        return int(round((x / half + 1) * 32))

    assert cols[px(-1.5)] > 0.9 and cols[px(1.5)] > 0.9
    assert cols[px(0.0)] == 0 and cols[px(-2.4)] == 0 and cols[px(2.4)] == 0
    assert np.isfinite(rgba).all() and rgba[..., :3][alpha > 0.9].mean() > 0  # lit, not black holes
