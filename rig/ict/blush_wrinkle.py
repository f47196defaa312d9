"""Blush and wrinkle offsets for the ICT expressions, derived from the meshes at import.

Deterministic (no randomness, fixed constants below); positions in cm, the ICT
head's own space (y up, facing +z, the subject's left at +x).

**Wrinkle** — where the skin shortens, it folds. Per expression, every mesh
edge's compression ``max(0, 1 − |e'| / |e|)`` (rest length |e|, expression
length |e'|) goes to its two end points (the largest per point: a fold needs
shortening in one direction only), then :data:`WRINKLE_SMOOTHING` rounds of
neighbour averaging spread it over the fold's width, and a smoothstep maps
the smoothed compression onto [0, 1] between the two values of
:data:`WRINKLE_COMPRESSION` (6 % shortening: none yet; 35 %: a full wrinkle —
the ICT shapes shorten skin by 20–45 % in their strongest folds). Skin groups only (``M_Face``,
``M_BackHead``): eyes, teeth and lashes carry none.

**Blush** — blood flow follows regions, not strain. Each expression in
:data:`BLUSH_BY_SHAPE` flushes smooth regions (:func:`region_weights`) placed
from landmarks (eye centres, nose tip, mouth): cheeks for the smile and the
cheek raise (joy), brows and glabella for the brow lowerer (anger), around the
nose for the sneer (disgust). The whole-face flush of anger or embarrassment
is not a shape's: the ``blush`` DOF (``rig/facs.py``) adds its value times
:func:`flush_region` (stored as ``primvars:facerender:blush:region``).

**Pallor** — fear takes blood away (vasoconstriction: the face blanches, most visibly the
cheeks). No shape carries it (fear's AUs 1, 2, 4, 5, 20, 26 also make surprise and
anger, which do not pale): the ``pallor`` DOF (``rig/facs.py``: fear's share) scales
:func:`pallor_region` (``primvars:facerender:pallor:region``), and the skin lowers the dermal
blood by it (:mod:`shading.maps`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

ATTRIBUTES = ("blush", "wrinkle", "pallor")

WRINKLE_SMOOTHING = 4
#: Smoothed compression below the first value shows no wrinkle, above the second a full one.
WRINKLE_COMPRESSION = (0.06, 0.35)
#: Values below this are not stored (a sparse table).
STORE_ABOVE = 1e-3

#: Regions in units of the inter-ocular distance s (eye centre to eye centre,
#: about 6.3 cm on the ICT head), relative to the landmarks; (centre, radii):
#: an ellipsoidal Gaussian fall-off, cut at 2.5 radii.
REGIONS = {
    # below and outside the eye, on the cheekbone (the "apple" a smile raises)
    "cheek": ("eye", (0.06, -0.45, 0.0), (0.32, 0.26, 0.5)),
    "nose": ("nose", (0.0, -0.05, -0.1), (0.30, 0.34, 0.5)),
    # brow ridge and glabella, one side (the centre is at the inner brow)
    "brow": ("eye", (-0.12, 0.42, 0.0), (0.36, 0.22, 0.5)),
    "forehead": ("eye", (-0.5, 0.95, 0.0), (0.9, 0.45, 0.7)),
}

#: shape -> [(region, side, strength)]; side "same" is the shape's own side
#: (``_L`` = the subject's left, +x), "both" a centred region. Documented in
#: the asset's ATTRIBUTION.md.
BLUSH_BY_SHAPE: dict[str, list[tuple[str, str, float]]] = {
    "mouthSmile_L": [("cheek", "same", 0.45)], "mouthSmile_R": [("cheek", "same", 0.45)],
    "cheekSquint_L": [("cheek", "same", 0.3)], "cheekSquint_R": [("cheek", "same", 0.3)],
    "cheekRaiser_L": [("cheek", "same", 0.3)], "cheekRaiser_R": [("cheek", "same", 0.3)],
    "cheekPuff_L": [("cheek", "same", 0.2)], "cheekPuff_R": [("cheek", "same", 0.2)],
    "noseSneer_L": [("nose", "both", 0.2), ("cheek", "same", 0.1)],
    "noseSneer_R": [("nose", "both", 0.2), ("cheek", "same", 0.1)],
    "browDown_L": [("brow", "same", 0.3), ("forehead", "same", 0.15)],
    "browDown_R": [("brow", "same", 0.3), ("forehead", "same", 0.15)],
}


def mesh_edges(face_counts: np.ndarray, face_vertex_indices: np.ndarray) -> np.ndarray:
    """Unique undirected polygon edges, (E, 2) int64, smaller index first."""
    counts = np.asarray(face_counts, np.int64)
    idx = np.asarray(face_vertex_indices, np.int64)
    starts = np.repeat(np.cumsum(counts) - counts, counts)
    local = np.arange(idx.size) - starts
    nxt = starts + (local + 1) % np.repeat(counts, counts)
    e = np.stack([idx, idx[nxt]], axis=1)
    e.sort(axis=1)
    return np.unique(e, axis=0)


def smooth(values: np.ndarray, edges: np.ndarray, rounds: int) -> np.ndarray:
    """``rounds`` of v ← (v + mean of neighbours) / 2 over the edge graph. (N,) float64."""
    v = np.asarray(values, np.float64).copy()
    N = v.size
    deg = np.bincount(edges.ravel(), minlength=N).astype(np.float64)
    for _ in range(rounds):
        s = np.bincount(edges[:, 0], v[edges[:, 1]], N) + np.bincount(edges[:, 1], v[edges[:, 0]], N)
        v = 0.5 * v + 0.5 * np.where(deg > 0, s / np.maximum(deg, 1), v)
    return v


def wrinkle_values(rest: np.ndarray, posed: np.ndarray, edges: np.ndarray, skin: np.ndarray) -> np.ndarray:
    """Wrinkle in [0, 1] per point for one expression (module docstring). (N,) float32.

    rest, posed: (N, 3) points; skin: (N,) bool, the points that may wrinkle."""
    l0 = np.linalg.norm(rest[edges[:, 0]] - rest[edges[:, 1]], axis=1)
    l1 = np.linalg.norm(posed[edges[:, 0]] - posed[edges[:, 1]], axis=1)
    comp = np.where(l0 > 0, np.maximum(0.0, 1.0 - l1 / np.maximum(l0, 1e-12)), 0.0)
    ok = skin[edges[:, 0]] & skin[edges[:, 1]]
    per_point = np.zeros(len(rest))
    np.maximum.at(per_point, edges[ok, 0], comp[ok])
    np.maximum.at(per_point, edges[ok, 1], comp[ok])
    lo, hi = WRINKLE_COMPRESSION
    t = np.clip((smooth(per_point, edges[ok], WRINKLE_SMOOTHING) - lo) / (hi - lo), 0.0, 1.0)
    return np.where(skin, t * t * (3.0 - 2.0 * t), 0.0).astype(np.float32)


def region_weights(points: np.ndarray, landmarks: dict, region: str, side: str) -> np.ndarray:
    """One region's fall-off in [0, 1] per point. (N,) float64.

    landmarks: ``eye_left``, ``eye_right``, ``nose_tip`` (3,) each, cm.
    side: "left" / "right" (mirrored in x) or "both" (centred on the face's midline;
    for an eye-anchored region: both sides)."""
    anchor, offset, radii = REGIONS[region]
    s = float(np.linalg.norm(landmarks["eye_left"] - landmarks["eye_right"]))
    sides = ("left", "right") if side == "both" and anchor == "eye" else (side,)
    out = np.zeros(len(points))
    for sd in sides:
        sign = -1.0 if sd == "right" else 1.0
        if anchor == "eye":
            base = landmarks["eye_right" if sd == "right" else "eye_left"]
        else:
            base = landmarks["nose_tip"]
        centre = base + s * np.array([sign * offset[0], offset[1], offset[2]])
        d = (points - centre) / (s * np.asarray(radii))
        r2 = np.einsum("ij,ij->i", d, d)
        out = np.maximum(out, np.where(r2 < 2.5 ** 2, np.exp(-0.5 * r2), 0.0))
    return out


def blush_values(name: str, points: np.ndarray, landmarks: dict, skin: np.ndarray, front: np.ndarray) -> np.ndarray:
    """Blush offsets of one expression (:data:`BLUSH_BY_SHAPE`), (N,) float32; zeros for others.

    front: (N,) weight of the front of the face (:func:`front_facing`)."""
    out = np.zeros(len(points))
    own = "left" if name.endswith("_L") else "right" if name.endswith("_R") else "both"
    for region, side, strength in BLUSH_BY_SHAPE.get(name, ()):
        w = region_weights(points, landmarks, region, own if side == "same" else "both")
        out = np.maximum(out, strength * w)
    return np.where(skin, out * front, 0.0).astype(np.float32)


def flush_region(ctx: "FaceContext") -> np.ndarray:
    """Where a whole-face flush shows, (N,) float32 in [0, 1]: strongest on the
    cheeks and nose, less on the forehead, a little over the rest of the front of
    the face, none off the skin."""
    p, lm = ctx.rest, ctx.landmarks
    cheeks = region_weights(p, lm, "cheek", "both")
    nose = region_weights(p, lm, "nose", "both")
    forehead = region_weights(p, lm, "forehead", "both")
    w = np.maximum.reduce([cheeks, 0.8 * nose, 0.6 * forehead, np.full(len(p), 0.25)])
    return np.where(ctx.skin, w * ctx.front, 0.0).astype(np.float32)


@dataclass(frozen=True)
class FaceContext:
    """What every expression's derivation shares, built once from the neutral.

    rest: (N, 3) neutral points, cm. edges: (E, 2) polygon edges. skin: (N,)
    bool. front: (N,) :func:`front_facing` weights. landmarks: ``eye_left``,
    ``eye_right``, ``nose_tip``, (3,) each."""

    rest: np.ndarray
    edges: np.ndarray
    skin: np.ndarray
    front: np.ndarray
    landmarks: dict

    @classmethod
    def build(cls, rest, face_counts, face_vertex_indices, skin, landmarks) -> "FaceContext":
        rest = np.asarray(rest, np.float64)
        return cls(rest, mesh_edges(face_counts, face_vertex_indices), np.asarray(skin, bool),
                   front_facing(rest, landmarks), landmarks)


def shape_attributes(ctx: FaceContext, name: str, posed: np.ndarray) -> dict[str, np.ndarray]:
    """Dense (N,) float32 blush and wrinkle offsets of expression ``name`` posed at ``posed`` (N, 3)."""
    return {"blush": blush_values(name, ctx.rest, ctx.landmarks, ctx.skin, ctx.front),
            "wrinkle": wrinkle_values(ctx.rest, posed, ctx.edges, ctx.skin),
            "pallor": np.zeros(len(ctx.rest), np.float32)}  # no shape pales (module docstring)


def pallor_region(ctx: "FaceContext") -> np.ndarray:
    """Where fear's pallor shows, (N,) float32 in [0, 1]: the cheeks and around the nose most;
    the brows and forehead by 0.6 (fear's AU4 brings the brow lowerer's blush, rig/ict's
    ``browDown`` offsets, which in fear should not read as anger's flush); a little over the
    rest of the front of the face; none off the skin."""
    p, lm = ctx.rest, ctx.landmarks
    cheeks = region_weights(p, lm, "cheek", "both")
    nose = region_weights(p, lm, "nose", "both")
    forehead = np.maximum(region_weights(p, lm, "forehead", "both"), region_weights(p, lm, "brow", "both"))
    w = np.maximum.reduce([cheeks, nose, 0.6 * forehead, np.full(len(p), 0.35)])
    return np.where(ctx.skin, w * ctx.front, 0.0).astype(np.float32)


def front_facing(points: np.ndarray, landmarks: dict) -> np.ndarray:
    """(N,) weight in [0, 1]: 1 in front of the eye centres' depth less 1 cm, 0 behind
    it less 3 cm, smooth between (the face, not the sides of the head)."""
    z = 0.5 * (landmarks["eye_left"][2] + landmarks["eye_right"][2])
    t = np.clip((points[:, 2] - (z - 3.0)) / 2.0, 0.0, 1.0)
    return t * t * (3.0 - 2.0 * t)


__all__ = ["ATTRIBUTES", "BLUSH_BY_SHAPE", "REGIONS", "FaceContext", "shape_attributes", "wrinkle_values", "blush_values",
           "flush_region", "pallor_region", "region_weights", "mesh_edges", "smooth", "front_facing"]
