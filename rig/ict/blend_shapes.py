"""The sparse blend shapes: each expression OBJ less the neutral, the eyeballs taken out of
the gaze shapes (their rotation recorded instead), the jaw motion recorded on the jaw shapes.

Offsets and normal offsets are float32, cm, skin space.

Sparse blend shapes
    A shape stores a vertex if it moves more than ``epsilon`` (default
    ``EPSILON_CM = 1e-3`` cm = 10 um) **or** its normal turns by more than
    ``NORMAL_EPSILON`` (1e-3, length of the unit-normal difference, ~0.06 deg): a vertex
    at the edge of a shape's region can keep still while its neighbours move, and
    dropping it would put a shading seam there. Every dropped vertex moves at most
    ``epsilon`` in that shape, so one shape at weight 1 differs from its OBJ by at most
    ``epsilon``; all 57 at weight 1 together by at most the sum, which the converter
    measures and writes to ``ATTRIBUTION.md`` and the layer's customLayerData.

Gaze (eyes are not turned twice)
    The eye joints turn the eyes. For every ``eyeLook*`` shape the eyeball vertices
    (the sclera and iris groups of both eyes) are removed from the shape; its lid and
    skin part is kept. Before they are removed, the eyeball's rotation about the eye
    joint is fitted (Kabsch, no translation) and recorded on the BlendShape prim::

        customData = {"facerender:eyeJoint": "root/neck/head/eye_L",
                      "facerender:eyeRotation": Gf.Quatf (w, x, y, z), skel space,
                      "facerender:eyeRotationDegrees": float,
                      "facerender:eyeRotationResidualCm": float,
                      "facerender:eyeballVerticesMoved": int}

    so a gaze control can drive the joint by the same amount. In the ICT FaceKit data
    (commit da5f95a) the ``eyeLook*`` OBJs do **not** move the eyeballs at all (every
    sclera and iris vertex is bit-identical to the neutral), so the recorded rotations
    are the identity and nothing is removed; the code handles sources that do rotate the
    eyeballs (the test suite feeds it one). As a hint for the size of the gaze each
    shape's lids were sculpted for, the rotation about the eye centre that best fits
    the shape's lid-margin layers (lacrimal fluid and eye occlusion) is recorded too
    (``facerender:lidRotation``, ``facerender:lidRotationDegrees``,
    ``facerender:lidRotationResidualCm``); it is a fit to soft tissue, not a measured
    eye rotation. No other shape moves an eyeball except ``PupilDilate_L/R``, which
    scale the iris: a real shape, kept (morphing precedes skinning, so the dilated iris
    still turns with its eye joint).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .blush_wrinkle import STORE_ABOVE
from .facekit import J_EYE_L, J_EYE_R, J_JAW, JAW_SHAPES, JOINTS, IctImportError
from .fitting import kabsch, rotation_degrees, rotation_quat
from .rigging import DerivedRig

#: A vertex is kept in a blend shape if it moves more than this (cm): 10 um, ~1/50 of
#: the smallest ICT edge, far below a pixel at any close-up we render.
EPSILON_CM = 1e-3
#: ... or if its unit normal changes by more than this (|n_shape - n_neutral|).
NORMAL_EPSILON = 1e-3


@dataclass(frozen=True)
class SparseShape:
    """One sparse blend shape. indices: (K,) int32; offsets / normal_offsets: (K, 3) float32, skin space, cm."""

    name: str
    indices: np.ndarray
    offsets: np.ndarray
    normal_offsets: np.ndarray
    max_dropped_cm: float
    custom: dict
    attributes: dict = field(default_factory=dict)  # name -> (K,) float32 offsets, rig/ict/blush_wrinkle.py


def with_attributes(shape: SparseShape, values: dict[str, np.ndarray]) -> SparseShape:
    """The shape with its blush/wrinkle offsets; points that only change an attribute
    join pointIndices with zero position and normal offsets (exact: they add nothing)."""
    extra = np.zeros(len(next(iter(values.values()))), bool)
    for v in values.values():
        extra |= np.abs(v) > STORE_ABOVE
    idx = np.union1d(shape.indices, np.flatnonzero(extra)).astype(np.int32)
    pos = np.searchsorted(idx, shape.indices)
    offsets = np.zeros((len(idx), 3), np.float32)
    normal_offsets = np.zeros((len(idx), 3), np.float32)
    offsets[pos] = shape.offsets
    normal_offsets[pos] = shape.normal_offsets
    attrs = {n: np.where(np.abs(v[idx]) > STORE_ABOVE, v[idx], 0.0).astype(np.float32) for n, v in values.items()}
    return SparseShape(shape.name, idx, offsets, normal_offsets, shape.max_dropped_cm, shape.custom, attrs)


def make_shape(name: str, path: Path, shape_pts: np.ndarray, shape_nrm: np.ndarray, neutral_pts: np.ndarray,
               neutral_nrm: np.ndarray, rig: DerivedRig, epsilon: float, all_eyeballs: np.ndarray,
               lid_layers: dict[int, np.ndarray]) -> tuple[SparseShape, np.ndarray]:
    """Blend shape ``name`` (its OBJ at ``path``), sparse (module docstring), and the (N, 3) offsets
    it dropped (zero where kept). Points and unit normals: (N, 3) float64, skin space, cm."""
    delta = shape_pts - neutral_pts
    dn = shape_nrm - neutral_nrm
    custom: dict = {}
    keep_mask = np.ones(len(delta), dtype=bool)
    if name.startswith("eyeLook"):
        j = J_EYE_L if name.endswith("_L") else J_EYE_R
        verts = rig.eye_vertices[j]
        centre = rig.joints[j]
        r, _, res = kabsch(neutral_pts[verts], shape_pts[verts], centre)
        moved = int((np.linalg.norm(delta[verts], axis=1) > epsilon).sum())
        custom.update({
            "facerender:eyeJoint": JOINTS[j],
            "facerender:eyeRotation": rotation_quat(r),
            "facerender:eyeRotationDegrees": rotation_degrees(r),
            "facerender:eyeRotationResidualCm": res,
            "facerender:eyeballVerticesMoved": moved,
        })
        lid = lid_layers[j]
        lr, _, lres = kabsch(neutral_pts[lid], shape_pts[lid], centre)
        custom.update({
            "facerender:lidRotation": rotation_quat(lr),
            "facerender:lidRotationDegrees": rotation_degrees(lr),
            "facerender:lidRotationResidualCm": lres,
        })
        other = rig.eye_vertices[J_EYE_R if j == J_EYE_L else J_EYE_L]
        if (np.linalg.norm(delta[other], axis=1) > epsilon).any():
            raise IctImportError(f"{path}: {name} moves the other eye's eyeball ({JOINTS[J_EYE_R if j == J_EYE_L else J_EYE_L]})")
        keep_mask[all_eyeballs] = False
    elif name in JAW_SHAPES:
        jr, jt, jres = kabsch(neutral_pts[rig.jaw_vertices], shape_pts[rig.jaw_vertices])
        c = rig.joints[J_JAW]
        custom.update({
            "facerender:jawJoint": JOINTS[J_JAW],
            "facerender:jawRotation": rotation_quat(jr),
            "facerender:jawRotationDegrees": rotation_degrees(jr),
            # x -> c + R (x - c) + T  with T = R c + t - c
            "facerender:jawTranslationCm": tuple(float(v) for v in (jr @ c + jt - c)),
            "facerender:jawRigidResidualCm": jres,
        })
    dist = np.linalg.norm(delta, axis=1)
    sel = keep_mask & ((dist > epsilon) | (np.linalg.norm(dn, axis=1) > NORMAL_EPSILON))
    dropped = keep_mask & ~sel
    max_dropped = float(dist[dropped].max()) if dropped.any() else 0.0
    idx = np.flatnonzero(sel).astype(np.int32)
    shape = SparseShape(
        name=name,
        indices=idx,
        offsets=delta[idx].astype(np.float32),
        normal_offsets=dn[idx].astype(np.float32),
        max_dropped_cm=max_dropped,
        custom=custom,
    )
    dropped_delta = np.where(dropped[:, None], delta, 0.0)
    return shape, dropped_delta
