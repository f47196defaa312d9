"""The scan fit's three steps on arrays: similarity from landmarks, identity coefficients,
non-rigid refinement of the skin; then the rigid parts follow and the fit is checked.

Spaces: the ICT head stays where the ICT character sits (skin space, cm, Y up, facing +Z);
the scan is brought into that space by the similarity (``scan_to_ict``). Everything the
fit returns is in ICT skin space, cm.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np

from ..ict.fitting import kabsch
from . import ict_regions as R
from .closest_point import SurfaceQuery
from .errors import ScanFitError
from .identity_fit import fit_identity_and_motion
from .nonrigid import laplacian_step, uniform_laplacian
from .scan_mesh import ScanMesh
from .similarity import Similarity, umeyama


@dataclass(frozen=True)
class FitSettings:
    """The fit's knobs (cm where a length).

    reject_cm: a closest point farther than this is no correspondence; min_normal_dot: nor
    is one whose surface faces more than ~60 degrees away. identity_prior: cm^2 (see
    :mod:`.identity_fit`). landmark_weight: a landmark counts as this many closest points.
    stiffness: the non-rigid schedule, stiff to soft. max_landmark_rms_cm, max_median_mm,
    max_p95_mm, max_coefficient: beyond these the fit has diverged (nothing is written).
    """

    reject_cm: float = 1.5
    min_normal_dot: float = 0.5
    identity_rounds: int = 5
    identity_prior: float = 0.05
    landmark_weight: float = 20.0
    stiffness: tuple[float, ...] = (40.0, 15.0, 6.0, 2.5, 1.0)
    max_landmark_rms_cm: float = 2.0
    max_median_mm: float = 2.0
    max_p95_mm: float = 10.0
    max_coefficient: float = 6.0
    scan_unit_cm: float | None = None


@dataclass
class FitResult:
    """What the fit found. Points (N, 3) float64, ICT skin space, cm."""

    scan_to_ict: Similarity
    coefficients: np.ndarray          # (K,) identity coefficients
    identity_points: np.ndarray       # neutral + basis . coefficients
    fitted_points: np.ndarray         # after the refinement, rigid parts moved with it
    error_mm: dict                    # median, p95, max of scan-to-fit distance over the face
    landmark_rms_cm: float            # after the first similarity
    log: list = field(default_factory=list)


@dataclass(frozen=True)
class IctHead:
    """The ICT side: neutral (N, 3) cm, triangles (T, 3), edges (E, 2), basis (K, N, 3) cm,
    landmark vertex indices (L,)."""

    neutral: np.ndarray
    triangles: np.ndarray
    edges: np.ndarray
    basis: np.ndarray
    landmarks: np.ndarray


def vertex_normals(points: np.ndarray, triangles: np.ndarray) -> np.ndarray:
    """(N, 3) unit area-weighted vertex normals (zero where no triangle)."""
    n = np.cross(points[triangles[:, 1]] - points[triangles[:, 0]], points[triangles[:, 2]] - points[triangles[:, 0]])
    out = np.zeros_like(points)
    for c in range(3):
        np.add.at(out, triangles[:, c], n)
    length = np.linalg.norm(out, axis=1, keepdims=True)
    return np.divide(out, length, out=np.zeros_like(out), where=length > 0)


class _Scan:
    """The scan in ICT space with the queries the fit asks of it."""

    def __init__(self, scan: ScanMesh, sim: Similarity):
        self.scan, self.sim = scan, sim
        self.points = sim.apply(scan.points)
        self.query = SurfaceQuery(self.points, scan.triangles)
        edges = np.sort(np.concatenate([scan.triangles[:, [0, 1]], scan.triangles[:, [1, 2]],
                                        scan.triangles[:, [2, 0]]]), axis=1)
        uniq, counts = np.unique(edges, axis=0, return_counts=True)
        border = np.zeros(len(scan.points), bool)
        border[uniq[counts == 1].ravel()] = True
        self.border_tri = border[scan.triangles].any(1)
        self.flip = 1.0

    def correspond(self, x: np.ndarray, normals: np.ndarray, settings: FitSettings):
        """Closest scan points (M, 3) and weights (M,) in {0, 1} for points ``x`` (M, 3)."""
        y, d, tri, _ = self.query.closest(x)
        dot = self.flip * (self.query.normals[tri] * normals).sum(1)
        ok = (d < settings.reject_cm) & ~self.border_tri[tri] & (dot > settings.min_normal_dot)
        return y, ok.astype(np.float64)


def _orient(scan: _Scan, x: np.ndarray, normals: np.ndarray) -> None:
    """Flip the scan's normals if its winding faces inward relative to the head's."""
    _, d, tri, _ = scan.query.closest(x)
    near = d < np.median(d)
    if (scan.query.normals[tri[near]] * normals[near]).sum(1).mean() < 0:
        scan.flip = -1.0


def register(head: IctHead, scan: ScanMesh, scan_landmarks: np.ndarray | None,
             settings: FitSettings = FitSettings(), initial: Similarity | None = None) -> FitResult:
    """Fit ``head`` to ``scan``; ``scan_landmarks`` (L,) scan vertex indices matching
    ``head.landmarks`` start it. Without landmarks, ``initial`` (scan -> ICT) must be
    close already (:func:`.landmarks.bootstrap_landmarks` uses that, once per scan).
    Raises ScanFitError naming the scan when the fit diverges."""
    log = []
    if scan_landmarks is None:
        sim, lm_rms = initial, float("nan")
        settings = replace(settings, landmark_weight=0.0)
        scan_landmarks = np.zeros(len(head.landmarks), np.int64)
    else:
        sim = umeyama(scan.points[scan_landmarks], head.neutral[head.landmarks], scale=settings.scan_unit_cm)
        lm_rms = float(np.sqrt(((sim.apply(scan.points[scan_landmarks]) - head.neutral[head.landmarks]) ** 2)
                               .sum(1).mean()))
        log.append(f"similarity from {len(scan_landmarks)} landmarks: scale {sim.scale:.4g}, "
                   f"landmark rms {lm_rms:.3f} cm")
    if not np.isfinite(sim.scale) or lm_rms > settings.max_landmark_rms_cm:
        raise ScanFitError(f"fit diverged: after the similarity the landmarks are {lm_rms:.2f} cm rms apart "
                           f"(limit {settings.max_landmark_rms_cm} cm): the scan is not a head like ICT's, "
                           "or the landmark file does not belong to it", file=scan.path)
    coeffs, x_id, target = _fit_identity_and_pose(head, scan, scan_landmarks, sim, settings, log)
    fitted = _refine(head, target, x_id, settings, log)
    fitted = _onto_midplane(head.neutral, fitted, log)
    fitted = _follow_rigidly(x_id, fitted)
    error = fit_error_mm(target.points, scan.triangles, fitted, head.triangles)
    log.append(f"scan-to-fit distance over the face: median {error['median']:.2f} mm, p95 {error['p95']:.2f} mm")
    result = FitResult(target.sim, coeffs, x_id, fitted, error, lm_rms, log)
    check_converged(result, settings, scan.path)
    return result


#: Gauss-Newton steps on the landmarks alone before the closest-point rounds.
LANDMARK_ROUNDS = 4


def _fit_identity_and_pose(head: IctHead, scan: ScanMesh, scan_landmarks, sim, settings, log):
    """Identity coefficients and the scan's pose together, round by round with fresh
    closest points (ICP with a head model, :func:`.identity_fit.fit_identity_and_motion`)."""
    data = R.span(R.DATA)
    lm_target_scan = scan.points[scan_landmarks]
    coeffs = np.zeros(len(head.basis))
    if settings.landmark_weight > 0:
        # exact correspondences first: a few Gauss-Newton steps on the landmarks alone settle
        # the pose that closest points would only creep towards
        for _ in range(LANDMARK_ROUNDS):
            coeffs, rot_vec, dscale, shift, centre = fit_identity_and_motion(
                head.neutral, head.basis, coeffs, head.landmarks, sim.apply(lm_target_scan),
                np.ones(len(head.landmarks)), settings.identity_prior, free_scale=settings.scan_unit_cm is None)
            sim = sim.then(_small_similarity(rot_vec, dscale, shift, centre).inverse())
        log.append(f"landmark rounds: pose step {np.degrees(np.linalg.norm(rot_vec)):.4f} deg at the last")
    for rnd in range(settings.identity_rounds):
        target = _Scan(scan, sim)
        x = head.neutral + np.tensordot(coeffs, head.basis, 1)
        nrm = vertex_normals(x, head.triangles)
        if rnd == 0:
            _orient(target, x[data], nrm[data])
        y, w = target.correspond(x[data], nrm[data], settings)
        verts = np.concatenate([data, head.landmarks])
        ys = np.concatenate([y, sim.apply(lm_target_scan)])
        ws = np.concatenate([w, np.full(len(head.landmarks), settings.landmark_weight)])
        coeffs, rot_vec, dscale, shift, centre = fit_identity_and_motion(
            head.neutral, head.basis, coeffs, verts, ys, ws, settings.identity_prior,
            free_scale=settings.scan_unit_cm is None)
        # the model's small motion, undone on the scan instead: the head stays where ICT's sits
        model_motion = _small_similarity(rot_vec, dscale, shift, centre)
        sim = sim.then(model_motion.inverse())
        log.append(f"identity round {rnd + 1}: {int(w.sum())} of {len(data)} vertices matched, "
                   f"|c| max {np.abs(coeffs).max():.2f}, pose step {np.degrees(np.linalg.norm(rot_vec)):.3f} deg, "
                   f"{np.linalg.norm(shift) * 10:.2f} mm, scale {dscale:+.4f}")
    x_id = head.neutral + np.tensordot(coeffs, head.basis, 1)
    return coeffs, x_id, _Scan(scan, sim)


def _small_similarity(rot_vec: np.ndarray, dscale: float, shift: np.ndarray, centre: np.ndarray) -> Similarity:
    """x -> (1 + s) R(w) (x - centre) + centre + t, R(w) by Rodrigues' formula."""
    angle = float(np.linalg.norm(rot_vec))
    rot = np.eye(3)
    if angle > 0:
        k = rot_vec / angle
        kx = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
        rot = np.eye(3) + np.sin(angle) * kx + (1 - np.cos(angle)) * kx @ kx
    s = 1.0 + dscale
    return Similarity(rot, s, centre + shift - s * rot @ centre)


def _data_mask(x_id: np.ndarray) -> np.ndarray:
    """(DATA,) bool: which data vertices may take scan data. Not the lids nor the lips'
    inner margins: the scan's closed eye openings and mouth line would pull them onto the
    eyeballs or into the mouth; the Laplacian carries them instead."""
    data = R.span(R.DATA)
    keep = np.ones(len(data), bool)
    for eye in (R.EYEBALL_L, R.EYEBALL_R):
        centre, radius = R.eyeball_sphere(x_id, eye)
        keep &= np.linalg.norm(x_id[data] - centre, axis=1) > radius + 0.25
    from scipy.spatial import cKDTree

    socket = cKDTree(x_id[R.span(R.MOUTH_SOCKET)])
    d, _ = socket.query(x_id[data])
    keep &= d > 0.35
    return keep


def _refine(head: IctHead, target: _Scan, x_id: np.ndarray, settings: FitSettings, log) -> np.ndarray:
    """The Laplacian-regularised closest-point refinement of the skin (:mod:`.nonrigid`)."""
    skin = R.span(R.SKIN)
    in_skin = (head.edges < len(skin)).all(1)
    lap = uniform_laplacian(len(skin), head.edges[in_skin])
    data = R.span(R.DATA)
    allowed = _data_mask(x_id)
    x = x_id.copy()
    for stiffness in settings.stiffness:
        nrm = vertex_normals(x, head.triangles)
        y, w = target.correspond(x[data], nrm[data], settings)
        w *= allowed
        targets = np.zeros((len(skin), 3))
        weights = np.zeros(len(skin))
        targets[data], weights[data] = y, w
        x[skin] = laplacian_step(x_id[skin], lap, targets, weights, stiffness)
        log.append(f"refine stiffness {stiffness:g}: {int(w.sum())} vertices pulled, "
                   f"mean distance {np.linalg.norm(x[data] - y, axis=1)[w > 0].mean() * 10:.2f} mm")
    return x


#: The midline snap fades out over this distance from the mid-plane (cm).
MIDLINE_FADE_CM = 2.0


def _onto_midplane(neutral: np.ndarray, fitted: np.ndarray, log) -> np.ndarray:
    """Put ICT's midline vertices (x = 0 in the neutral) back on x = 0, fading the shift
    out over MIDLINE_FADE_CM: the importer finds the neck's profile and places the root and
    jaw joints on that plane. The scan's own asymmetry elsewhere is kept."""
    from scipy.spatial import cKDTree

    skin = R.span(R.SKIN)
    mid = skin[np.abs(neutral[skin, 0]) < 1e-3]
    _, near = cKDTree(neutral[mid, 1:]).query(neutral[skin, 1:])
    fade = np.clip(1.0 - np.abs(neutral[skin, 0]) / MIDLINE_FADE_CM, 0.0, 1.0)
    out = fitted.copy()
    out[skin, 0] -= fade * fitted[mid[near], 0]
    log.append(f"midline snapped onto x = 0: largest shift {np.abs(fitted[mid, 0]).max() * 10:.2f} mm")
    return out


#: Around each eye the lids follow the eye rigidly out to this far beyond the eyeball's
#: radius, then blend into the refined skin over the next LID_BLEND_CM (cm).
LID_RIGID_CM, LID_BLEND_CM = 0.6, 0.9


def _follow_rigidly(x_id: np.ndarray, fitted: np.ndarray) -> np.ndarray:
    """Eyes (with lids' layers and lashes) and teeth, gums and tongue move by the rigid
    motion (Kabsch) of the skin that holds them, from the identity fit to the refined skin.

    The lids go with their eye: ICT's blink deltas close the identity fit's lids onto its
    eyeball, and keep doing so only while lids and eyeball keep that shape and place (a
    refined lid that opened by a millimetre would no longer meet the other at eyeBlink = 1).
    """
    out = fitted.copy()
    face = R.span(R.FACE)
    for name, (parts, anchors) in R.RIGID_PARTS.items():
        a = np.concatenate([R.span(r) for r in anchors])
        rot, t, _ = kabsch(x_id[a], fitted[a])
        v = np.concatenate([R.span(r) for r in parts])
        out[v] = x_id[v] @ rot.T + t
        if name.startswith("eye"):
            centre, radius = R.eyeball_sphere(x_id, parts[0])
            d = np.linalg.norm(x_id[face] - centre, axis=1) - radius - LID_RIGID_CM
            w = np.clip(1.0 - d / LID_BLEND_CM, 0.0, 1.0)[:, None]
            w = w * w * (3 - 2 * w)  # smoothstep: no crease where the blend ends
            out[face] = w * (x_id[face] @ rot.T + t) + (1 - w) * out[face]
    return out


def fit_error_mm(scan_points: np.ndarray, scan_triangles: np.ndarray, fitted: np.ndarray,
                 head_triangles: np.ndarray) -> dict:
    """Scan-to-fitted-surface distance over the face region, mm.

    The fitted surface is the skin and the eyeballs (what the camera sees). A scan vertex
    counts when its nearest fitted point is nearest to a vertex of ICT's narrow face area
    (0-6705) and the two surfaces face the same way there (normals within 60 degrees): the
    scan's mouth bag and other inner surfaces, which the skin has no counterpart of, are
    left out. scan_points (S, 3) and fitted (N, 3) in cm, one space.
    """
    t = head_triangles
    eyes = ((t >= R.EYEBALL_L[0]) & (t <= R.EYEBALL_R[1])).all(1)
    tris = t[(t <= R.DATA[1]).all(1) | eyes]
    _, d, tri, bary = SurfaceQuery(fitted, tris).closest(scan_points)
    nearest_vertex = tris[tri, np.argmax(bary, axis=1)]
    scan_n = vertex_normals(scan_points, scan_triangles)
    fit_n = vertex_normals(fitted, t)[nearest_vertex]
    dot = (scan_n * fit_n).sum(1)
    if np.median(dot[nearest_vertex <= 6705]) < 0:  # the scan is wound the other way
        dot = -dot
    face = (nearest_vertex <= 6705) & (dot > 0.5)
    d_mm = d[face] * 10.0
    if not len(d_mm):
        return {"median": float("inf"), "p95": float("inf"), "max": float("inf"), "count": 0}
    return {"median": float(np.median(d_mm)), "p95": float(np.percentile(d_mm, 95)),
            "max": float(d_mm.max()), "count": int(len(d_mm))}


def check_converged(result: FitResult, settings: FitSettings, path) -> None:
    """ScanFitError naming ``path`` where the fit's error or coefficients say it diverged."""
    e = result.error_mm
    c = np.abs(result.coefficients).max()
    if not (np.isfinite(result.fitted_points).all() and e["count"] > 0):
        raise ScanFitError("fit diverged: no part of the scan lies over ICT's face", file=path)
    if e["median"] > settings.max_median_mm or e["p95"] > settings.max_p95_mm or c > settings.max_coefficient:
        raise ScanFitError(f"fit diverged: scan-to-fit distance median {e['median']:.2f} mm, p95 {e['p95']:.2f} mm, "
                           f"largest identity coefficient {c:.2f} (limits {settings.max_median_mm} mm, "
                           f"{settings.max_p95_mm} mm, {settings.max_coefficient}): nothing written", file=path)
