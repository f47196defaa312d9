"""``facerender fit-scan`` (rig/scan, pipeline/scan_fit.py): a known identity recovered through
a similarity, bad input refused with the file named and nothing written, and the committed
scanned character (scenes/assets/lee_perry_smith) closing its eyes and lips.

The ICT data come from ../shared/assets/ict-facekit; tests that need them skip without it.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from rig.scan import ict_regions as R
from rig.scan.errors import ScanFitError
from rig.scan.register import FitSettings, register
from rig.scan.scan_mesh import read_scan_obj

REPO = Path(__file__).resolve().parents[1]
FACEKIT = REPO.parent / "shared" / "assets" / "ict-facekit"
LPS = REPO.parent / "shared" / "assets" / "lee-perry-smith"
ASSET_DIR = REPO / "scenes" / "assets" / "lee_perry_smith"
ASSET = ASSET_DIR / "lee_perry_smith.usdc"

needs_facekit = pytest.mark.skipif(not (FACEKIT / "identities_000-049.npz").is_file(),
                                   reason="../shared/assets/ict-facekit not beside the repository")


@pytest.fixture(scope="module")
def ict_head():
    from rig.scan.ict_head import load_ict_head

    return load_ict_head(FACEKIT)[0]


def write_obj(path: Path, points: np.ndarray, triangles: np.ndarray, uv: bool = True) -> Path:
    """A triangle OBJ, one UV per vertex (its x, y) unless ``uv`` is False."""
    lines = [f"v {p[0]:.7g} {p[1]:.7g} {p[2]:.7g}" for p in points]
    if uv:
        lines += [f"vt {p[0]:.5g} {p[1]:.5g}" for p in points]
        lines += [f"f {a}/{a} {b}/{b} {c}/{c}" for a, b, c in triangles + 1]
    else:
        lines += [f"f {a} {b} {c}" for a, b, c in triangles + 1]
    path.write_text("\n".join(lines) + "\n")
    return path


def rotation(axis, degrees: float) -> np.ndarray:
    a = np.asarray(axis, float) / np.linalg.norm(axis)
    k = np.array([[0, -a[2], a[1]], [a[2], 0, -a[0]], [-a[1], a[0], 0]])
    t = math.radians(degrees)
    return np.eye(3) + math.sin(t) * k + (1 - math.cos(t)) * k @ k


@pytest.fixture(scope="module")
def known_head(ict_head, tmp_path_factory):
    """neutral + 8 known coefficients, rotated 25 degrees, in metres (0.01 m per cm) and
    moved, as a 'scan' of the face and the back of the head; its landmarks are ICT's own
    vertex numbers (the scan is ICT's topology cut to the data region)."""
    rng = np.random.default_rng(13)
    coeffs = np.zeros(len(ict_head.basis))
    coeffs[:8] = rng.normal(0.0, 1.0, 8)
    truth = ict_head.neutral + np.tensordot(coeffs, ict_head.basis, 1)
    tris = ict_head.triangles[(ict_head.triangles <= R.DATA[1]).all(1)]
    rot, scale, shift = rotation((0.3, 1.0, 0.2), 25.0), 0.01, np.array([0.4, -1.1, 2.5])
    scan_pts = scale * truth[: R.DATA[1] + 1] @ rot.T + shift
    scan = read_scan_obj(write_obj(tmp_path_factory.mktemp("known") / "known.obj", scan_pts, tris))
    return coeffs, truth, rot, scan


@needs_facekit
def test_known_identity_is_recovered_through_a_rigid_motion(ict_head, known_head):
    """A scan in known units (metres: scan_unit_cm = 100) is fitted by a rigid motion at
    that scale and the identity coefficients.

    Tolerances: the data are exact, so the surfaces must meet: scan-to-fit distance
    under 0.05 mm median and 0.3 mm p95. What stays off is along the surface: the prior's
    pull towards 0 (0.05 cm^2, felt most in the 4 landmark-only rounds), and five
    closest-point rounds that slide tangentially only slowly (measured: 0.25 degrees,
    coefficients within 0.13, vertices 0.22 mm median, 0.51 mm p95). Allowed: rotation
    0.5 degrees, leading four coefficients 0.25 (one standard deviation is 1), the face's
    vertices 0.5 mm median and 1 mm p95 (ICT's vertex spacing there is ~2 mm).
    """
    coeffs, truth, rot, scan = known_head
    fit = register(ict_head, scan, ict_head.landmarks, FitSettings(scan_unit_cm=100.0))

    assert fit.scan_to_ict.scale == 100.0
    angle = np.degrees(np.arccos(np.clip((np.trace(fit.scan_to_ict.rotation @ rot) - 1) / 2, -1, 1)))
    assert angle < 0.5
    np.testing.assert_allclose(fit.coefficients[:4], coeffs[:4], atol=0.25)
    face = R.span((0, 6705))
    err_mm = np.linalg.norm(fit.fitted_points[face] - truth[face], axis=1) * 10
    assert np.median(err_mm) < 0.5 and np.percentile(err_mm, 95) < 1.0, (np.median(err_mm), np.percentile(err_mm, 95))
    assert fit.error_mm["median"] < 0.05 and fit.error_mm["p95"] < 0.3, fit.error_mm
