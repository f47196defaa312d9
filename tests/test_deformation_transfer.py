"""Deformation transfer (rig/scan/deformation_transfer.py) on meshes whose answer is known,
and the expression methods of rig/scan/expression_transfer.py on ICT's real shapes carried
onto the committed Lee Perry-Smith fit (skipped without ../shared/assets/ict-facekit).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from rig.scan import ict_regions as R
from rig.scan.deformation_transfer import DeformationTransfer, deformation_gradients, gradient_error
from synthetic_rigs import rotation

REPO = Path(__file__).resolve().parents[1]
FACEKIT = REPO.parent / "shared" / "assets" / "ict-facekit"
ASSET = REPO / "scenes" / "assets" / "lee_perry_smith" / "lee_perry_smith.usdc"


def grid_patch(m: int = 10) -> tuple[np.ndarray, np.ndarray]:
    """An m x m grid in z = 0 (unit spacing) and its (2 (m-1)^2, 3) triangles."""
    xs, ys = np.meshgrid(np.arange(m, dtype=float), np.arange(m, dtype=float))
    points = np.c_[xs.ravel(), ys.ravel(), np.zeros(m * m)]
    a = (np.arange(m - 1)[:, None] * m + np.arange(m - 1)[None, :]).ravel()
    tris = np.concatenate([np.c_[a, a + 1, a + m + 1], np.c_[a, a + m + 1, a + m]])
    return points, tris


@pytest.fixture(scope="module")
def patches():
    """A bumpy source patch and a differently shaped target (stretched, other bumps, noise)
    of the same topology."""
    rng = np.random.default_rng(7)
    grid, tris = grid_patch()
    source = grid.copy()
    source[:, 2] = 0.4 * np.sin(grid[:, 0])
    target = grid * [1.3, 0.8, 1.0]
    target[:, 2] = 0.6 * np.cos(0.7 * grid[:, 1]) + rng.normal(0.0, 0.05, len(grid))
    return source, target, tris


@pytest.mark.parametrize("scale, axis, degrees", [(1.0, (0.3, -0.5, 0.8), 40.0), (1.5, (0, 0, 1), 0.0),
                                                  (0.7, (1, 2, 0.5), 75.0)])
def test_a_similarity_of_the_source_transfers_exactly(patches, scale, axis, degrees):
    """A rotation and a uniform stretch of the whole source (plus a shift) gives every
    triangle the same gradient; carried onto the target, the target's deformed points are
    that map applied to the target (to the solver's precision: the regularisation's pull
    to the additive guess is 1e-9 of a triangle's weight)."""
    source, target, tris = patches
    m, shift = scale * rotation(axis, degrees), np.array([1.0, -2.0, 3.0])
    np.testing.assert_allclose(deformation_gradients(source, source @ m.T + shift, tris),
                               np.broadcast_to(m, (len(tris), 3, 3)), atol=1e-12)
    anchors = np.array([0, 55])
    solver = DeformationTransfer(target, tris)
    out = solver.transfer(source, source @ m.T + shift, anchors, target[anchors] @ m.T + shift)
    np.testing.assert_allclose(out, target @ m.T + shift, atol=1e-4)


def test_the_identity_leaves_the_target_unchanged(patches):
    source, target, tris = patches
    out = DeformationTransfer(target, tris).transfer(source, source, [3], target[[3]])
    np.testing.assert_allclose(out, target, atol=1e-9)


def test_a_local_bend_moves_the_target_where_the_source_moved(patches):
    """The gradients carry a deformation, not the source's displacements: a bulge on the
    source's centre raises the target's centre and leaves its anchored rim in place."""
    source, target, tris = patches
    bump = np.exp(-((source[:, 0] - 4.5) ** 2 + (source[:, 1] - 4.5) ** 2) / 2.0)
    deformed = source + np.c_[np.zeros((len(source), 2)), bump]
    rim = np.flatnonzero((source[:, 0] == 0) | (source[:, 0] == 9) | (source[:, 1] == 0) | (source[:, 1] == 9))
    out = DeformationTransfer(target, tris).transfer(source, deformed, rim, target[rim])
    rise = out[:, 2] - target[:, 2]
    assert rise[44] > 0.5 and np.abs(rise[rim]).max() == 0.0


def test_a_degenerate_triangle_gives_no_nan(patches):
    """A zero-area triangle in the target's rest (a vertex moved onto its neighbours' line)
    and in the source carries no gradient: finite points, the rest still solved."""
    source, target, tris = patches
    target, source = target.copy(), source.copy()
    a, b, c = tris[40]
    target[c] = (target[a] + target[b]) / 2
    source[c] = (source[a] + source[b]) / 2
    m = 1.2 * rotation((0, 1, 0), 20.0)
    solver = DeformationTransfer(target, tris)
    assert not solver.used[40] and solver.used.sum() >= len(tris) - 6
    out = solver.transfer(source, source @ m.T, [0], target[[0]] @ m.T)
    assert np.isfinite(out).all()
    far = np.linalg.norm(target - target[c], axis=1) > 3.0
    np.testing.assert_allclose(out[far], (target @ m.T)[far], atol=1e-3)


# --------------------------------------------------------------------------- ICT's shapes on the fit

needs_facekit = pytest.mark.skipif(not (FACEKIT / "eyeBlink_L.obj").is_file() or not ASSET.is_file(),
                                   reason="../shared/assets/ict-facekit not beside the repository")


@pytest.fixture(scope="module")
def lps():
    """ICT's head, the committed fit's neutral points (ICT's vertex order, cm) and the reshapes."""
    from pxr import Usd, UsdGeom

    from rig.ict.obj import read_expression_points
    from rig.scan.expression_transfer import transfer_expressions
    from rig.scan.ict_head import load_ict_head

    head, mesh = load_ict_head(FACEKIT)
    stage = Usd.Stage.Open(str(ASSET))
    fitted = np.array(UsdGeom.Mesh(stage.GetPrimAtPath("/ICTFace/Head")).GetPointsAttr().Get(), np.float64)
    shapes = {n: read_expression_points(FACEKIT / f"{n}.obj", mesh) for n in ("eyeBlink_L", "eyeBlink_R", "jawOpen")}
    from pipeline.scan_fit import DEFAULT_EXPRESSIONS

    reshapes = {m: transfer_expressions(head.neutral, fitted, m, head.triangles)
                for m in ("additive", DEFAULT_EXPRESSIONS)}
    return head, fitted, shapes, reshapes, DEFAULT_EXPRESSIONS


@needs_facekit
@pytest.mark.parametrize("side", ["L", "R"])
def test_the_chosen_method_closes_the_lids_on_the_fit(lps, side):
    """eyeBlink at 1, carried by fit-scan's default method: at most 1 % of the closing
    eyeball is seen through the lids (ICT's own blink leaves 1.7 %), the other eye stays open."""
    from rig.scan.closure import eye_visible_fraction

    head, fitted, shapes, reshapes, chosen = lps
    pts = reshapes[chosen](f"eyeBlink_{side}", shapes[f"eyeBlink_{side}"])
    closing, other = (R.EYEBALL_L, R.EYEBALL_R) if side == "L" else (R.EYEBALL_R, R.EYEBALL_L)
    assert eye_visible_fraction(pts, head.triangles, closing) <= 0.01
    assert eye_visible_fraction(pts, head.triangles, other) > 0.2


@needs_facekit
def test_the_chosen_method_carries_the_jaw_more_faithfully_than_the_deltas(lps):
    """jawOpen by the default method: the face's deformation gradients are nearer ICT's own
    than the additive deltas' (measured: 0.13 against 0.20), the points differ from the
    deltas' by millimetres, not centimetres, and the mouth still opens."""
    from rig.scan.closure import mouth_see_through_fraction
    from rig.scan.deformation_transfer import flipped_triangles

    head, fitted, shapes, reshapes, chosen = lps
    face_tris = head.triangles[(head.triangles <= R.FACE[1]).all(1)]
    ict = shapes["jawOpen"]
    add, ours = reshapes["additive"]("jawOpen", ict), reshapes[chosen]("jawOpen", ict)
    err_add = gradient_error(fitted, add, head.neutral, ict, face_tris).mean()
    err_ours = gradient_error(fitted, ours, head.neutral, ict, face_tris).mean()
    assert err_ours < 0.8 * err_add, (err_ours, err_add)
    far = np.linalg.norm(ours - add, axis=1).max() * 10
    assert 1.0 < far < 10.0, far
    assert flipped_triangles(fitted, ours, face_tris).sum() < flipped_triangles(fitted, add, face_tris).sum()
    corners = (int(head.landmarks[48]), int(head.landmarks[54]))
    assert mouth_see_through_fraction(ours, head.triangles, corners) > 0.9


def test_an_unknown_expression_method_is_refused_before_anything(tmp_path):
    """fit-scan's ``expressions`` is checked first: ScanFitError naming the scan and the
    value, and nothing written."""
    from pipeline.scan_fit import fit_scan
    from rig.scan.errors import ScanFitError

    scan, out = tmp_path / "head.obj", tmp_path / "out"
    with pytest.raises(ScanFitError, match="'warp'") as err:
        fit_scan(scan, out, expressions="warp")
    assert str(scan) in str(err.value) and not out.exists()
