"""The character's skeleton and skin weights, derived from the neutral mesh and ``jawOpen``.

Positions are cm in skin space (= skel space = the OBJ's own); the joint axes are the
stage axes.

Joint placement (all from the mesh; the skeleton's joint axes are the stage axes)
    - ``eye_L``/``eye_R``: centre of a linear least-squares sphere fit to each sclera
      group's vertices.
    - ``jaw``: the lower teeth (the ``M_Teeth`` vertices that ``jawOpen`` moves) are
      fitted with a rigid motion (Kabsch); ``jaw`` is the point on that motion's screw
      axis closest to the lower teeth's centroid (the hinge). In ICT's ``jawOpen`` the
      motion is a rotation of ~25 deg about the X axis.
    - ``root``: centroid of the open boundary loop at the bottom of the neck (the skin's
      lowest boundary).
    - ``head`` (atlas / skull base) and ``neck`` lie on the mid-plane, ``SPINE_DEPTH_FRACTION``
      (0.4) of the neck's depth in front of the nape: the depth is the median, over
      0.5 cm slices between the shoulders and the neck joint, of the midline (x = 0)
      distance from the nape to the throat; the nape is the midline back profile at the
      joint's height. ``head`` is at the height of the ear lobe (the lowest vertex of the
      most lateral skin between the jaw hinge and the eyes), so below and behind the ear
      canal; ``neck`` is halfway in height between ``root`` and ``head``.

Skin weights (``primvars:skel:jointIndices`` / ``jointWeights``, vertex, elementSize 2)
    - sclera + iris of each eye: 1 on its eye joint (rigid);
    - jaw: every ``M_Teeth`` / ``M_GumsTongue`` vertex that ``jawOpen`` moves by more than
      1 mm and that follows the fitted jaw motion to within ``JAW_RIGID_TOLERANCE_CM``
      (lower teeth, lower gums, tongue): 1 on ``jaw``. The jaw joint is at rest for all
      shapes: the ICT jaw shapes still move the teeth by morphing, and the fitted
      motion is recorded on the jaw shapes (``facerender:jawRotation`` /
      ``facerender:jawTranslationCm``, about the jaw joint) for a later jaw control that
      would replace them; do not drive both.
    - everything else: ``head``, fading into ``neck`` and ``root`` down the neck. The
      fade runs between two planes: the top one passes through the nape at the head
      joint's height, contains the left-right axis, and is tilted down to the front just
      enough that every vertex ``jawOpen`` moves by more than 2 cm lies
      ``HEAD_PLANE_MARGIN_CM`` above it (so the whole face, chin and jaw are rigid with
      the head while the nape below the skull bends); the bottom one is the least-squares
      plane of the neck's bottom boundary loop. With t in [0, 1] the relative position
      between them, t_n that of the neck joint and S the smoothstep 3x^2 - 2x^3:
      above t_n, head = S((t - t_n)/(1 - t_n)) and neck = 1 - head; below t_n,
      neck = S(t/t_n) and root = 1 - neck. Weights sum to 1; at most 2 influences.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .facekit import (EYE_GROUPS, J_EYE_L, J_EYE_R, J_HEAD, J_JAW, J_NECK, J_ROOT, JAW_CANDIDATE_GROUPS, JOINTS,
                      SCLERA, SKIN_GROUPS, IctImportError)
from .fitting import fit_sphere, kabsch, screw_axis_point
from .geometry import boundary_loops, smoothstep
from .obj import ObjMesh, group_vertices

#: Vertices that follow the fitted jaw motion to within this (cm) are jaw-rigid.
JAW_RIGID_TOLERANCE_CM = 0.05
#: jawOpen vertices moving more than this (cm) must be above the head/neck plane ...
JAW_REGION_MOTION_CM = 2.0
#: ... by at least this much (cm).
HEAD_PLANE_MARGIN_CM = 0.5
#: The cervical spine lies this fraction of the neck depth in front of the nape.
SPINE_DEPTH_FRACTION = 0.4


@dataclass(frozen=True)
class DerivedRig:
    """Everything the converter derives from the data (positions in cm, skin space)."""

    joints: np.ndarray               # (6, 3) joint positions
    eye_radius: dict[int, float]
    eye_fit_rms: dict[int, float]
    eye_vertices: dict[int, np.ndarray]
    jaw_vertices: np.ndarray
    jaw_fit: tuple[np.ndarray, np.ndarray, float]  # R, t, residual (jawOpen, lower teeth)
    head_plane: tuple[np.ndarray, np.ndarray]     # point, unit normal (up)
    root_plane: tuple[np.ndarray, np.ndarray]
    neck_t: float
    spine_depth: float               # cm in front of the nape
    head_plane_tilt_deg: float
    joint_indices: np.ndarray        # (N, 2) int32
    joint_weights: np.ndarray        # (N, 2) float32


def derive_rig(mesh: ObjMesh, jaw_open: np.ndarray, jaw_open_path: Path) -> DerivedRig:
    """The skeleton and skin weights (module docstring) from the neutral ``mesh`` and the
    ``jawOpen`` points (N, 3) float64, skin space, cm, read from ``jaw_open_path``."""
    pts = mesh.points
    joints = np.zeros((len(JOINTS), 3))
    eye_radius, eye_rms, eye_verts = _place_eyes(mesh, joints)
    motion = np.linalg.norm(jaw_open - pts, axis=1)
    jaw_fit, jaw_verts = _place_jaw(mesh, jaw_open, jaw_open_path, motion, joints)
    bottom, root_n = _place_root(mesh, joints)
    head_p, spine_depth = _place_head_and_neck(mesh, bottom, joints)
    joints[[J_ROOT, J_JAW], 0] = 0.0  # on the mid-plane (exact for a symmetric mesh)
    jaw_region = np.flatnonzero(motion > JAW_REGION_MOTION_CM)
    head_n, deg = _head_plane_normal(pts[jaw_region] - head_p, head_p, jaw_open_path)
    root_plane = (joints[J_ROOT].copy(), root_n)

    idx, wgt, neck_t = _neck_fade_weights(mesh, joints, (head_p, head_n), root_plane)
    rigid_parts = ((J_JAW, jaw_verts), (J_EYE_L, eye_verts[J_EYE_L]), (J_EYE_R, eye_verts[J_EYE_R]))
    _make_rigid(idx, wgt, rigid_parts, mesh.path)
    _order_influences(idx, wgt)
    return DerivedRig(
        joints=joints,
        eye_radius=eye_radius,
        eye_fit_rms=eye_rms,
        eye_vertices=eye_verts,
        jaw_vertices=jaw_verts,
        jaw_fit=jaw_fit,
        head_plane=(head_p, head_n),
        root_plane=root_plane,
        neck_t=neck_t,
        spine_depth=spine_depth,
        head_plane_tilt_deg=float(deg),
        joint_indices=idx,
        joint_weights=wgt.astype(np.float32),
    )


def _place_eyes(mesh: ObjMesh, joints: np.ndarray) -> tuple[dict, dict, dict]:
    """Set the eye joints to the centres of sphere fits to the sclera groups; return
    joint -> fitted radius, joint -> rms residual (cm) and joint -> eyeball vertices."""
    pts = mesh.points
    eye_radius, eye_rms, eye_verts = {}, {}, {}
    for j in (J_EYE_L, J_EYE_R):
        sclera = group_vertices(mesh, (SCLERA[j],))
        c, r, rms = fit_sphere(pts[sclera])
        joints[j], eye_radius[j], eye_rms[j] = c, r, rms
        eye_verts[j] = group_vertices(mesh, EYE_GROUPS[j])
    if not joints[J_EYE_L, 0] > 0.0 > joints[J_EYE_R, 0]:
        raise IctImportError(
            f"{mesh.path}: expected M_ScleraLeft at x > 0 (the character's left, facing +Z), "
            f"got eye centres {joints[J_EYE_L].round(3)} (left) and {joints[J_EYE_R].round(3)} (right)"
        )
    return eye_radius, eye_rms, eye_verts


def _place_jaw(mesh: ObjMesh, jaw_open: np.ndarray, jaw_open_path: Path, motion: np.ndarray,
               joints: np.ndarray) -> tuple[tuple[np.ndarray, np.ndarray, float], np.ndarray]:
    """Set the jaw joint to the hinge of the lower teeth's rigid motion in jawOpen (``motion``:
    (N,) cm each vertex moves); return that motion (R, t, residual) and the jaw-rigid vertices."""
    pts = mesh.points
    teeth = group_vertices(mesh, ("M_Teeth",))
    lower = teeth[motion[teeth] > 0.1]
    if len(lower) < 10:
        raise IctImportError(f"{jaw_open_path}: jawOpen moves only {len(lower)} teeth vertices by > 1 mm; cannot fit the jaw")
    r, t, res = kabsch(pts[lower], jaw_open[lower])
    if res > JAW_RIGID_TOLERANCE_CM:
        raise IctImportError(f"{jaw_open_path}: the lower teeth do not move rigidly in jawOpen (residual {res:.4f} cm)")
    joints[J_JAW] = screw_axis_point(r, t, pts[lower].mean(0))
    cand = group_vertices(mesh, JAW_CANDIDATE_GROUPS)
    rigid_err = np.linalg.norm(pts[cand] @ r.T + t - jaw_open[cand], axis=1)
    jaw_verts = cand[(motion[cand] > 0.1) & (rigid_err < JAW_RIGID_TOLERANCE_CM)]
    return (r, t, res), jaw_verts


def _place_root(mesh: ObjMesh, joints: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Set the root joint to the centroid of the skin's bottom boundary loop (the neck's);
    return the loop's vertices and the unit normal (up) of its least-squares plane."""
    pts = mesh.points
    skin_faces = np.concatenate([mesh.groups[g] for g in SKIN_GROUPS])
    loops = boundary_loops(mesh.face_counts, mesh.face_vertex_indices, skin_faces)
    bottom = min(loops, key=lambda lp: pts[lp, 1].mean())
    joints[J_ROOT] = pts[bottom].mean(0)
    # plane of the bottom loop
    centred = pts[bottom] - joints[J_ROOT]
    root_n = np.linalg.svd(centred)[2][2]
    if root_n[1] < 0:
        root_n = -root_n
    return bottom, root_n


def _ear_lobe_height(pts: np.ndarray, skin_v: np.ndarray, joints: np.ndarray) -> float:
    """y (cm) of the ear lobe: the lowest vertex of the most lateral skin between the jaw hinge
    and above the eyes (the height of the skull base)."""
    eye_y = 0.5 * (joints[J_EYE_L, 1] + joints[J_EYE_R, 1])
    band = skin_v[(pts[skin_v, 1] > joints[J_JAW, 1] - 3.0) & (pts[skin_v, 1] < eye_y + 3.0)]
    ax = np.abs(pts[band, 0])
    ear = band[ax > 0.85 * ax.max()]
    return float(pts[ear, 1].min())


def _place_head_and_neck(mesh: ObjMesh, bottom: np.ndarray, joints: np.ndarray) -> tuple[np.ndarray, float]:
    """Set the head and neck joints on the mid-plane, SPINE_DEPTH_FRACTION of the neck's depth
    in front of the nape; return the nape point at the head's height and that distance (cm)."""
    pts = mesh.points
    skin_v = group_vertices(mesh, SKIN_GROUPS)
    y_shoulder = pts[bottom, 1].max()
    y_head = _ear_lobe_height(pts, skin_v, joints)
    y_neck = 0.5 * (joints[J_ROOT, 1] + y_head)
    # midline profiles of the nape (back) and the throat (front, below the chin)
    seam = skin_v[np.abs(pts[skin_v, 0]) < 1e-3]
    back = seam[pts[seam, 2] < joints[J_ROOT, 2]]
    front = seam[(pts[seam, 2] > joints[J_ROOT, 2]) & (pts[seam, 1] < y_neck + 1.0)]
    if len(back) < 3 or len(front) < 3:
        raise IctImportError(f"{mesh.path}: cannot find the neck's midline (x = 0) profile: {len(back)} back, {len(front)} front vertices")
    back, front = back[np.argsort(pts[back, 1])], front[np.argsort(pts[front, 1])]

    def z_back(y: float) -> float:
        return float(np.interp(y, pts[back, 1], pts[back, 2]))

    slices = np.arange(y_shoulder + 1.0, y_neck + 1e-9, 0.5)
    depth = np.interp(slices, pts[front, 1], pts[front, 2]) - np.interp(slices, pts[back, 1], pts[back, 2])
    if len(slices) < 3 or not (depth > 0).all():
        raise IctImportError(f"{mesh.path}: cannot measure the neck between y={y_shoulder:.2f} and y={y_neck:.2f} cm")
    spine_depth = SPINE_DEPTH_FRACTION * float(np.median(depth))
    joints[J_HEAD] = (0.0, y_head, z_back(y_head) + spine_depth)
    joints[J_NECK] = (0.0, y_neck, z_back(y_neck) + spine_depth)
    return np.array([0.0, y_head, z_back(y_head)]), spine_depth


def _head_plane_normal(rel: np.ndarray, head_p: np.ndarray, jaw_open_path: Path) -> tuple[np.ndarray, float]:
    """Unit normal (up) of the head/neck plane through the nape point ``head_p``: it contains
    the left-right axis and tilts down to the front, in 0.25 deg steps, until every point
    ``rel`` ((M, 3): the jaw region relative to ``head_p``, cm) lies HEAD_PLANE_MARGIN_CM above it.
    Returns the normal and the tilt (deg)."""
    for deg in np.arange(0.0, 80.0, 0.25):
        th = math.radians(deg)
        head_n = np.array([0.0, math.cos(th), math.sin(th)])
        if (rel @ head_n).min() >= HEAD_PLANE_MARGIN_CM:
            return head_n, deg
    raise IctImportError(f"{jaw_open_path}: no head/neck plane through the nape at {head_p.round(3)} clears the jaw")


def _neck_fade_weights(mesh: ObjMesh, joints: np.ndarray, head_plane: tuple[np.ndarray, np.ndarray],
                       root_plane: tuple[np.ndarray, np.ndarray]) -> tuple[np.ndarray, np.ndarray, float]:
    """Every vertex on head, fading by smoothstep into neck and root between the head/neck
    plane and the root plane (module docstring). Returns joint indices (N, 2) int32,
    weights (N, 2) float64 and the neck joint's relative position t_n between the planes."""
    pts = mesh.points
    head_p, head_n = head_plane
    root_p, root_n = root_plane
    n = len(pts)
    h_top = (pts - head_p) @ head_n
    h_bot = (pts - root_p) @ root_n
    with np.errstate(divide="ignore", invalid="ignore"):
        t_all = np.where(h_top >= 0.0, 1.0, np.where(h_bot <= 0.0, 0.0, h_bot / (h_bot - h_top)))
    ht, hb = (joints[J_NECK] - head_p) @ head_n, (joints[J_NECK] - root_p) @ root_n
    neck_t = float(hb / (hb - ht))
    if not 0.2 < neck_t < 0.8:
        raise IctImportError(f"{mesh.path}: neck joint {joints[J_NECK].round(3)} is not between the head and root planes (t={neck_t:.3f})")
    idx = np.zeros((n, 2), dtype=np.int32)
    wgt = np.zeros((n, 2), dtype=np.float64)
    upper = t_all >= neck_t
    w_head = smoothstep((t_all - neck_t) / (1.0 - neck_t))
    w_neck_low = smoothstep(t_all / neck_t)
    idx[upper] = (J_HEAD, J_NECK)
    wgt[upper, 0] = w_head[upper]
    wgt[upper, 1] = 1.0 - w_head[upper]
    idx[~upper] = (J_NECK, J_ROOT)
    wgt[~upper, 0] = w_neck_low[~upper]
    wgt[~upper, 1] = 1.0 - w_neck_low[~upper]
    return idx, wgt, neck_t


def _make_rigid(idx: np.ndarray, wgt: np.ndarray, parts, path: Path) -> None:
    """Bind each (joint, vertices) of ``parts`` rigidly (weight 1) to its joint, in place;
    a vertex may be rigid to one joint only."""
    rigid = np.zeros(len(idx), dtype=bool)
    for j, verts in parts:
        if rigid[verts].any():
            raise IctImportError(f"{path}: vertex {verts[rigid[verts]][0]} would be rigid to two joints")
        rigid[verts] = True
        idx[verts] = (j, J_HEAD)
        wgt[verts] = (1.0, 0.0)


def _order_influences(idx: np.ndarray, wgt: np.ndarray) -> None:
    """In place: the larger weight first; an unused slot (weight 0) points at joint 0."""
    # single-influence vertices: point the unused slot at joint 0 with weight 0
    solo = wgt[:, 1] == 0.0
    idx[solo, 1] = 0
    # a slot with weight exactly 0 and the other 1 is fine; keep the larger weight first
    swap = wgt[:, 1] > wgt[:, 0]
    idx[swap] = idx[swap][:, ::-1]
    wgt[swap] = wgt[swap][:, ::-1]
    idx[wgt[:, 1] == 0.0, 1] = 0
