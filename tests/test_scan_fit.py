"""``facerender fit-scan`` (rig/scan, pipeline/scan_fit.py): a known identity recovered through
a similarity, bad input refused with the file named and nothing written, and the committed
scanned character (scenes/assets/lee_perry_smith) closing its eyes and lips.

The ICT data come from ../shared/assets/ict-facekit; tests that need them skip without it.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from rig.scan import ict_regions as R
from rig.scan.errors import ScanFitError
from rig.scan.register import FitSettings, register
from rig.scan.scan_mesh import read_scan_obj
from synthetic_rigs import rotation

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


@pytest.mark.slow  # one full registration on ICT's 26,719 vertices: ~40-60 s on 2 shared cores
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


def test_closest_points_match_a_dense_sampling_of_each_triangle():
    """The exact point-triangle projection (rig/scan/closest_point.py) against 20,000
    samples of each triangle: never farther than the best sample, and within the samples'
    own spacing of it (a triangle of edge ~1 sampled at ~0.01)."""
    from rig.scan.closest_point import SurfaceQuery, closest_on_triangles

    rng = np.random.default_rng(5)
    a, b, c = rng.normal(size=(3, 60, 3))
    p = 2.0 * rng.normal(size=(60, 3))
    pts, bary = closest_on_triangles(p, a, b, c)
    np.testing.assert_allclose(bary.sum(1), 1.0)
    assert (bary >= -1e-12).all()
    uv = rng.random((20000, 2))
    flip = uv.sum(1) > 1
    uv[flip] = 1 - uv[flip]
    for i in range(60):
        samples = a[i] + uv[:, :1] * (b[i] - a[i]) + uv[:, 1:] * (c[i] - a[i])
        best = np.linalg.norm(samples - p[i], axis=1).min()
        exact = np.linalg.norm(pts[i] - p[i])
        assert exact <= best + 1e-9 and best - exact < 0.05
    # the mesh query finds the same nearest point as a brute force over every triangle
    tris = np.arange(180).reshape(60, 3)
    verts = np.concatenate([a, b, c], 1).reshape(180, 3)
    got, dist, _, _ = SurfaceQuery(verts, tris, k=180).closest(p)
    brute = np.stack([closest_on_triangles(np.repeat(q[None], 60, 0), a, b, c)[0] for q in p])
    brute_d = np.linalg.norm(brute - p[:, None], axis=2).min(1)
    np.testing.assert_allclose(dist, brute_d, atol=1e-12)


# --------------------------------------------------------------------------- bad input


def _tetra_scan(tmp_path: Path, uv: bool = True) -> Path:
    pts = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]], float)
    return write_obj(tmp_path / "tetra.obj", pts, np.array([[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]]), uv=uv)


def _fit_cli(args: list[str], capsys) -> tuple[int, str]:
    from pipeline.cli import main

    rc = main(["fit-scan", *map(str, args)])
    return rc, capsys.readouterr().err


def test_scan_without_uvs_is_refused_naming_the_file(tmp_path, capsys):
    scan = _tetra_scan(tmp_path, uv=False)
    out = tmp_path / "out"
    rc, err = _fit_cli([scan, "-o", out], capsys)
    assert rc == 2 and str(scan) in err and "no texture coordinates" in err
    assert not out.exists()


def test_missing_and_undecodable_textures_are_refused_naming_the_file(tmp_path, capsys):
    scan = _tetra_scan(tmp_path)
    out = tmp_path / "out"
    missing = tmp_path / "nowhere.jpg"
    rc, err = _fit_cli([scan, "-o", out, "--color", missing], capsys)
    assert rc == 2 and str(missing) in err and "not found" in err
    broken = tmp_path / "broken.jpg"
    broken.write_bytes(b"\xff\xd8\xff\xe0 this is not a JPEG after all" * 4)
    rc, err = _fit_cli([scan, "-o", out, "--specular", broken], capsys)
    assert rc == 2 and str(broken) in err and "does not decode" in err
    assert not out.exists()


@needs_facekit
def test_a_scan_far_from_a_head_diverges_and_writes_nothing(ict_head, tmp_path, capsys):
    """A sphere is no head: its 'landmarks' cannot all sit where a face's do, and the fit
    says so (naming the scan) before anything is written."""
    rng = np.random.default_rng(1)
    u, v = np.meshgrid(np.linspace(0.05, np.pi - 0.05, 40), np.linspace(0, 2 * np.pi, 60, endpoint=False))
    pts = 0.1 * np.stack([np.sin(u) * np.cos(v), np.cos(u), np.sin(u) * np.sin(v)], -1).reshape(-1, 3)
    grid = np.arange(len(pts)).reshape(60, 40)
    a, b, c, d = grid[:, :-1], np.roll(grid, -1, 0)[:, :-1], np.roll(grid, -1, 0)[:, 1:], grid[:, 1:]
    tris = np.concatenate([np.stack([a, b, c], -1).reshape(-1, 3), np.stack([a, c, d], -1).reshape(-1, 3)])
    scan = write_obj(tmp_path / "sphere.obj", pts, tris)
    lm = tmp_path / "sphere.landmarks.json"
    lm.write_text(json.dumps({"scan": "sphere.obj", "vertex_count": len(pts), "how": "random",
                              "vertices": rng.choice(len(pts), 68, replace=False).tolist()}))
    out = tmp_path / "out"
    rc, err = _fit_cli([scan, "-o", out, "--facekit", FACEKIT], capsys)
    assert rc == 2 and str(scan) in err and "fit diverged" in err, err
    assert not out.exists()


def test_a_landmark_file_for_another_scan_is_refused(tmp_path):
    from rig.scan.landmarks import read_scan_landmarks

    lm = tmp_path / "other.landmarks.json"
    lm.write_text(json.dumps({"scan": "other.obj", "vertex_count": 100, "vertices": list(range(68))}))
    with pytest.raises(ScanFitError, match=r"other\.landmarks\.json.*made for a scan of 100 vertices"):
        read_scan_landmarks(lm, 8844)


# --------------------------------------------------------------------------- the committed character


@pytest.fixture(scope="module")
def lps_stage():
    from pxr import Usd

    if not ASSET.is_file():
        pytest.skip("scenes/assets/lee_perry_smith not committed")
    return Usd.Stage.Open(str(ASSET))


def _posed(stage, weights: dict[str, float]) -> np.ndarray:
    """The head's rest points plus its blend shapes' offsets at ``weights``, read through
    UsdSkel (the shapes as the character carries them, before skinning). (N, 3) cm."""
    from pxr import UsdGeom, UsdSkel

    head = stage.GetPrimAtPath("/ICTFace/Head")
    pts = np.array(UsdGeom.Mesh(head).GetPointsAttr().Get(), np.float64)
    binding = UsdSkel.BindingAPI(head)
    names = list(binding.GetBlendShapesAttr().Get())
    targets = binding.GetBlendShapeTargetsRel().GetTargets()
    for name, w in weights.items():
        shape = UsdSkel.BlendShape(stage.GetPrimAtPath(targets[names.index(name)]))
        idx = np.array(shape.GetPointIndicesAttr().Get(), np.int64)
        pts[idx] += w * np.array(shape.GetOffsetsAttr().Get(), np.float64)
    return pts


def _triangles(stage) -> np.ndarray:
    from pxr import UsdGeom

    from rig.ict.geometry import fan_triangles

    mesh = UsdGeom.Mesh(stage.GetPrimAtPath("/ICTFace/Head"))
    tris, _ = fan_triangles(np.array(mesh.GetFaceVertexCountsAttr().Get()),
                            np.array(mesh.GetFaceVertexIndicesAttr().Get()))
    return np.asarray(tris, np.int64)


def test_the_scanned_character_still_closes_its_eyes_and_lips(lps_stage):
    """eyeBlink_L = 1 hides the left eyeball behind the lids (rays cast at the face meet
    skin first: at most 1% reach the eyeball, ICT's own blink leaves 1.7%) while the right
    stays open; jawOpen + mouthClose at 1 seal the lips (no ray on the mouth's centre line
    reaches the mouth's inside), and jawOpen alone does open the mouth."""
    from rig.scan.closure import eye_visible_fraction, mouth_see_through_fraction

    tris = _triangles(lps_stage)
    lm = json.loads((FACEKIT / "vertex_indices.json").read_text())["idx_to_landmark_verts"] \
        if (FACEKIT / "vertex_indices.json").is_file() else None
    blink = _posed(lps_stage, {"eyeBlink_L": 1.0})
    assert eye_visible_fraction(blink, tris, R.EYEBALL_L) <= 0.01
    assert eye_visible_fraction(blink, tris, R.EYEBALL_R) > 0.2
    if lm is None:
        pytest.skip("the mouth corners come from ../shared/assets/ict-facekit/vertex_indices.json")
    corners = (lm[48], lm[54])
    assert mouth_see_through_fraction(_posed(lps_stage, {"jawOpen": 1.0, "mouthClose": 1.0}), tris, corners) == 0.0
    assert mouth_see_through_fraction(_posed(lps_stage, {"jawOpen": 1.0}), tris, corners) > 0.9


def test_the_scanned_character_carries_its_licences(lps_stage):
    """The same contract as ict_face (UsdSkel root /ICTFace, its skeleton) plus the scan's
    CC BY 3.0 licence verbatim and its credit in ATTRIBUTION.md."""
    from pxr import UsdSkel

    assert lps_stage.GetDefaultPrim().GetPath() == "/ICTFace"
    assert lps_stage.GetDefaultPrim().IsA(UsdSkel.Root)
    assert UsdSkel.Skeleton(lps_stage.GetPrimAtPath("/ICTFace/Skeleton"))
    licence = (ASSET_DIR / "LICENSE-scan.txt").read_text()
    assert "Creative Commons Attribution 3.0" in licence and "Lee Perry-Smith" in licence
    attribution = (ASSET_DIR / "ATTRIBUTION.md").read_text()
    assert "Lee Perry-Smith" in attribution and "triplegangers" in attribution.lower()
    assert "MIT" in (ASSET_DIR / "LICENSE").read_text()


def test_the_scanned_skin_reads_its_maps_through_usduvtexture(lps_stage):
    """M_Face's diffuseColor and normal come from image files beside the asset (relative
    paths: a fresh clone renders it without ../shared), and the albedo is at 2048² and
    not one flat colour."""
    import OpenImageIO as oiio
    from pxr import UsdShade

    surface = UsdShade.Shader(lps_stage.GetPrimAtPath("/ICTFace/Looks/M_Face/PreviewSurface"))
    files = {}
    for name in ("diffuseColor", "normal"):
        source = surface.GetInput(name).GetConnectedSources()[0][0].source
        tex = UsdShade.Shader(source.GetPrim())
        assert tex.GetIdAttr().Get() == "UsdUVTexture"
        asset = tex.GetInput("file").Get()
        assert asset.path.startswith("./")
        files[name] = Path(asset.resolvedPath)
        assert files[name].parent == ASSET_DIR
    albedo = oiio.ImageBuf(str(files["diffuseColor"])).get_pixels(oiio.FLOAT)[..., :3]
    assert albedo.shape[:2] == (2048, 2048)
    assert albedo.std(axis=(0, 1)).min() > 0.02  # not one uniform colour
