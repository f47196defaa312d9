"""A procedural groom for a character of ICT FaceKit topology: eyebrows, upper and lower
eyelashes and vellus hair, as BasisCurves bound to the skin, written as a USD layer.

It runs on any character of ICT topology (the ICT asset, the scanned character fitted to
it): the regions are found from that character's own geometry (its eye spheres, fitted to
``M_Sclera*``; the lid margins, where its lash cards meet the skin) and every
strand is bound by face index to its ``Head`` mesh (:mod:`pipeline.shot.curves` gives the
encoding), so the strands ride its blend shapes and joints (brow raise, frown, blink).

- **Eyebrows** (:data:`BROW`): about 1500 strands a side in a brow-shaped band above each
  eye (its centre line and height, relative to the eye, rise to an arch two thirds out and
  fall to the tail). A direction field lays them: the head's hairs grow up, the body's
  sideways, converging on the centre line from above and below, the tail's sideways and
  down; length, lift off the skin, curl, width and melanin vary from head to body to tail.
- **Eyelashes** (:data:`LASHES`): rows along the upper and lower lid margins, grown out of
  the eye and curled up (upper) or down (lower), longest at the centre, in clumps whose
  tips gather; no point of a lash is inside its eyeball sphere.
- **Vellus** (:data:`VELLUS`): short, fine, pale hairs on the forehead and cheeks, lying
  close to the skin (they show against a rim light).

Everything is seeded (:data:`SEED`): the same character gives the same groom.

Spaces and units: the Head mesh's rest space (the asset's), centimetres as ICT's. The layer
overrides the character's default prim (``over "ICTFace"``) with a ``Groom`` scope; a shot or
a wrapper asset references it beside the character (:func:`write_groom`).

    python -m rig.ict.groom scenes/assets/ict_face/ict_face.usdc -o scenes/assets/ict_face/groom.usdc
"""

from __future__ import annotations

import argparse
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np

SEED = 15
HEAD = "Head"  # the character's skin mesh, below its default prim
FACE_SUBSET = "M_Face"
LASH_CARDS = "M_EyeLashes"
EYE_SUBSETS = {"Left": "M_ScleraLeft", "Right": "M_ScleraRight"}
ICT_EYE_RADIUS = 1.55  # cm: the lengths below are for ICT's eye and scale with another character's

# Brow band, relative to the eye centre in units of ICT's eye: u = 0 head (medial) .. 1 tail.
BROW = {
    "strands": 1500,
    "u_x": (-1.95, 2.55),  # cm from the eye centre along x (medial, lateral), for u = 0 and 1
    "centre_y": ((0.0, 1.95), (0.35, 2.3), (0.65, 2.45), (1.0, 2.0)),  # (u, cm above the eye centre)
    "height": ((0.0, 1.1), (0.3, 0.95), (0.7, 0.7), (1.0, 0.3)),  # (u, cm band height)
    "length": ((0.0, 0.55), (0.35, 0.9), (0.75, 0.85), (1.0, 0.6)),  # (u, cm)
    "lift_degrees": ((0.0, 38.0), (0.3, 20.0), (1.0, 14.0)),  # out of the skin at the root
    "curl": 0.55,  # how far the strand bends back to the skin by its tip (0: straight)
    "width": 0.0075,  # cm at the root, tapering to a third at the tip
    "eumelanin": ((0.0, 1.1), (0.4, 1.7), (1.0, 1.35)),
    "pheomelanin": 0.25,
}
LASHES = {
    "upper": {"count": 120, "length": (0.45, 1.1), "curl": 0.75, "width": 0.013, "lift": 0.25},
    "lower": {"count": 60, "length": (0.22, 0.5), "curl": 0.45, "width": 0.007, "lift": 0.15},
    "clump": 4,  # lashes per clump
    "gather": 0.55,  # how far each tip moves to its clump's mean tip
    "eumelanin": 2.6,
    "pheomelanin": 0.1,
    "clearance": 0.04,  # cm outside the eyeball sphere, at least
}
VELLUS = {
    "forehead": {"strands": 1600, "y": (3.6, 8.0), "x": 4.6},  # above the brows (cm from the eye centre)
    "cheeks": {"strands": 1000, "y": (-4.4, -1.6), "x": (1.7, 6.2)},  # per side
    "length": (0.12, 0.28),
    "lift_degrees": 12.0,
    "width": 0.0022,
    "eumelanin": 0.12,
    "pheomelanin": 0.1,
}
CARD_ROOT_CM = 0.02  # a lash card's point this near the skin is on the lid margin
POINTS_PER_STRAND = 5  # cubic B-spline, pinned: it starts at the root and ends at the tip


@dataclass
class StrandSet:
    """Strands of one curves prim: C strands of POINTS_PER_STRAND points.

    points: (C·K, 3) rest-space cm; widths: (C·K,) cm; eumelanin, pheomelanin: (C,);
    face, triangle: (C,) the Head face and its fan triangle the root is on;
    barycentric: (C, 2) weights of the triangle's second and third corner."""

    name: str
    points: np.ndarray
    widths: np.ndarray
    eumelanin: np.ndarray
    pheomelanin: np.ndarray
    face: np.ndarray
    triangle: np.ndarray
    barycentric: np.ndarray

    @property
    def count(self) -> int:
        return len(self.face)


@dataclass
class HeadMesh:
    """The Head mesh's rest geometry: points (N, 3), face counts (P,), indices, subsets
    (name -> face indices); ``tris``: (T, 3) corners of every fan triangle of the face
    subset, with ``tri_face`` / ``tri_index`` (T,) their face and fan index."""

    points: np.ndarray
    counts: np.ndarray
    indices: np.ndarray
    subsets: dict

    def __post_init__(self):
        self.starts = np.concatenate([[0], np.cumsum(self.counts)[:-1]])
        faces = self.subsets[FACE_SUBSET]
        tris, tri_face, tri_index = [], [], []
        for f in faces:
            s, k = self.starts[f], self.counts[f]
            for j in range(k - 2):
                tris.append((self.indices[s], self.indices[s + j + 1], self.indices[s + j + 2]))
                tri_face.append(f)
                tri_index.append(j)
        self.tris = np.array(tris, np.int64)
        self.tri_face = np.array(tri_face, np.int64)
        self.tri_index = np.array(tri_index, np.int64)
        v0, v1, v2 = (self.points[self.tris[:, i]] for i in range(3))
        cross = np.cross(v1 - v0, v2 - v0)
        self.tri_area = 0.5 * np.linalg.norm(cross, axis=1)
        self.tri_normal = cross / np.maximum(2 * self.tri_area[:, None], 1e-12)
        self.tri_centre = (v0 + v1 + v2) / 3

    def face_points(self, f: int) -> np.ndarray:
        return self.indices[self.starts[f]:self.starts[f] + self.counts[f]]


def read_head(asset: str | Path) -> tuple[HeadMesh, str]:
    """(the Head mesh of the character ``asset``, its default prim's name)."""
    from pxr import Usd, UsdGeom

    stage = Usd.Stage.Open(str(asset))
    root = stage.GetDefaultPrim()
    if not root:
        raise ValueError(f"{asset}: no default prim (the character's SkelRoot)")
    prim = stage.GetPrimAtPath(root.GetPath().AppendChild(HEAD))
    if not prim or not prim.IsA(UsdGeom.Mesh):
        raise ValueError(f"{asset}: {root.GetPath()}/{HEAD}: no Head mesh (is it a character of ICT topology?)")
    mesh = UsdGeom.Mesh(prim)
    subsets = {s.GetPrim().GetName(): np.asarray(s.GetIndicesAttr().Get(), np.int64)
               for s in UsdGeom.Subset.GetAllGeomSubsets(mesh)}
    missing = [n for n in (FACE_SUBSET, *EYE_SUBSETS.values()) if n not in subsets]
    if missing:
        raise ValueError(f"{asset}: {prim.GetPath()}: no GeomSubset {', '.join(missing)} (not ICT topology)")
    head = HeadMesh(np.asarray(mesh.GetPointsAttr().Get(), np.float64),
                    np.asarray(mesh.GetFaceVertexCountsAttr().Get(), np.int64),
                    np.asarray(mesh.GetFaceVertexIndicesAttr().Get(), np.int64), subsets)
    return head, root.GetName()


def eye_sphere(head: HeadMesh, subset: str) -> tuple[np.ndarray, float]:
    """(centre (3,), radius) of the sphere fitted (least squares) to a sclera subset's points."""
    ids = np.unique(np.concatenate([head.face_points(f) for f in head.subsets[subset]]))
    p = head.points[ids]
    a = np.column_stack([2 * p, np.ones(len(p))])
    sol, *_ = np.linalg.lstsq(a, (p ** 2).sum(axis=1), rcond=None)
    centre = sol[:3]
    return centre, float(np.sqrt(sol[3] + centre @ centre))


def _ramp(knots, u) -> np.ndarray:
    k = np.asarray(knots, np.float64)
    return np.interp(u, k[:, 0], k[:, 1])


def _sample_triangles(head: HeadMesh, candidates: np.ndarray, n: int, rng) -> tuple[np.ndarray, np.ndarray]:
    """(triangle rows into head.tris (n,), barycentric (n, 2)), area-weighted over ``candidates``."""
    w = head.tri_area[candidates]
    pick = candidates[rng.choice(len(candidates), n, p=w / w.sum())]
    r1, r2 = rng.random(n), rng.random(n)
    s = np.sqrt(r1)
    return pick, np.column_stack([s * (1 - r2), s * r2])


def _surface(head: HeadMesh, tri: np.ndarray, bary: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(roots (n, 3), unit normals (n, 3)) at ``bary`` of fan triangles ``tri``."""
    v0, v1, v2 = (head.points[head.tris[tri, i]] for i in range(3))
    return v0 + bary[:, :1] * (v1 - v0) + bary[:, 1:] * (v2 - v0), head.tri_normal[tri]


def _grow(roots, normals, direction, length, lift, curl) -> np.ndarray:
    """(n, K, 3) strands: from each root along ``direction`` (n, 3), laid into the tangent plane
    and lifted ``lift`` radians out of it; the direction turns back towards the skin by
    ``curl`` (0..1) of the lift over the length."""
    tangent = direction - np.sum(direction * normals, axis=1, keepdims=True) * normals
    tangent /= np.maximum(np.linalg.norm(tangent, axis=1, keepdims=True), 1e-12)
    k = POINTS_PER_STRAND
    out = np.empty((len(roots), k, 3))
    out[:, 0] = roots
    for i in range(1, k):
        angle = (lift * (1 - curl * (i - 1) / (k - 2)))[:, None]
        step = np.cos(angle) * tangent + np.sin(angle) * normals
        out[:, i] = out[:, i - 1] + step * (length / (k - 1))[:, None]
    return out


def _strand_set(name, head, strands, tri, bary, width, eu, pheo) -> StrandSet:
    n, k = strands.shape[:2]
    taper = np.linspace(1.0, 0.35, k)
    widths = (np.broadcast_to(np.asarray(width, np.float64).reshape(-1, 1), (n, 1)) * taper).ravel()
    return StrandSet(name, strands.reshape(-1, 3), widths, np.broadcast_to(eu, (n,)).astype(np.float64),
                     np.broadcast_to(pheo, (n,)).astype(np.float64), head.tri_face[tri], head.tri_index[tri],
                     bary)


def brows(head: HeadMesh, side: str, rng) -> StrandSet:
    """The eyebrow above the ``side`` ("Left" = +x) eye (see :data:`BROW`)."""
    centre, radius = eye_sphere(head, EYE_SUBSETS[side])
    scale = radius / ICT_EYE_RADIUS
    sign = 1.0 if centre[0] > 0 else -1.0  # lateral is away from the midline
    x0, x1 = (centre[0] + sign * scale * d for d in BROW["u_x"])

    def band(points):
        u = (points[:, 0] - x0) / (x1 - x0)
        v = (points[:, 1] - centre[1] - scale * _ramp(BROW["centre_y"], u)) / (0.5 * scale * _ramp(BROW["height"], u))
        return u, v

    u, v = band(head.tri_centre)
    near = np.flatnonzero((u > -0.05) & (u < 1.05) & (np.abs(v) < 1.3) & (head.tri_normal[:, 2] > 0.2))
    tri, bary = _sample_triangles(head, near, 4 * BROW["strands"], rng)
    roots, normals = _surface(head, tri, bary)
    u, v = band(roots)
    # a soft edge: fewer hairs towards the band's rim and the tail's tip
    keep = (u >= 0) & (u <= 1) & (rng.random(len(u)) < np.clip(1.6 * (1 - np.abs(v)), 0, 1) * (1 - 0.5 * u ** 3))
    idx = np.flatnonzero(keep)[:BROW["strands"]]
    tri, bary, roots, normals, u, v = tri[idx], bary[idx], roots[idx], normals[idx], u[idx], v[idx]
    n = len(idx)
    lateral, up = np.array([sign, 0.0, 0.0]), np.array([0.0, 1.0, 0.0])
    head_w = np.clip(1 - u / 0.25, 0, 1)[:, None]  # 1 at the head, 0 from a quarter out
    body = lateral + up * (0.15 - 0.45 * v - 0.4 * np.clip((u - 0.7) / 0.3, 0, 1))[:, None]
    grow_up = up + 0.35 * lateral
    direction = head_w * grow_up + (1 - head_w) * body
    direction += rng.normal(scale=0.12, size=(n, 3))
    length = scale * _ramp(BROW["length"], u) * rng.uniform(0.8, 1.15, n)
    lift = np.radians(_ramp(BROW["lift_degrees"], u)) * rng.uniform(0.8, 1.2, n)
    curl = BROW["curl"] * rng.uniform(0.7, 1.3, n)
    strands = _grow(roots, normals, direction, length, lift, curl)
    eu = _ramp(BROW["eumelanin"], u) * rng.uniform(0.85, 1.15, n)
    width = BROW["width"] * scale * rng.uniform(0.8, 1.2, n)
    return _strand_set(f"Brow{side}", head, strands, tri, bary, width, eu, BROW["pheomelanin"])


def lid_margins(head: HeadMesh, side: str) -> dict[str, np.ndarray]:
    """{"upper", "lower": (M, 3) the lid margin, medial to lateral}: where the character's lash
    cards (``M_EyeLashes``) meet its skin (card points within :data:`CARD_ROOT_CM` of a face
    subset point), split by the line between the eye's corners."""
    centre, radius = eye_sphere(head, EYE_SUBSETS[side])
    ids = np.unique(np.concatenate([head.face_points(f) for f in head.subsets[LASH_CARDS]]))
    cards = head.points[ids]
    cards = cards[(np.sign(cards[:, 0]) == np.sign(centre[0])) & (np.abs(cards[:, 1] - centre[1]) < 2 * radius)]
    skin = head.points[np.unique(head.tris.ravel())]
    skin = skin[np.linalg.norm(skin - centre, axis=1) < 3 * radius]
    gap = np.array([np.linalg.norm(skin - p, axis=1).min() for p in cards])
    roots = cards[gap < CARD_ROOT_CM]
    lateral = np.abs(roots[:, 0] - 0.0)
    a, b = roots[np.argmin(lateral)], roots[np.argmax(lateral)]
    line = a[1] + (roots[:, 0] - a[0]) / (b[0] - a[0]) * (b[1] - a[1])
    out = {}
    for name, rows in (("upper", roots[:, 1] >= line), ("lower", roots[:, 1] < line)):
        chosen = roots[rows]
        chosen = chosen[np.argsort(np.abs(chosen[:, 0]))]
        # one point per distinct place (the cards' root rows repeat points)
        keep = np.concatenate([[True], np.linalg.norm(np.diff(chosen, axis=0), axis=1) > 1e-3])
        out[name] = chosen[keep]
    return out


def _nearest_on_skin(head: HeadMesh, point: np.ndarray) -> tuple[int, np.ndarray, np.ndarray]:
    """(fan triangle row into head.tris, barycentric (2,), the point) of the face subset nearest ``point``."""
    near = np.flatnonzero(np.linalg.norm(head.tri_centre - point, axis=1) < 0.6)
    best = None
    for t in near:
        v0, v1, v2 = (head.points[head.tris[t, i]] for i in range(3))
        m = np.column_stack([v1 - v0, v2 - v0])
        b, *_ = np.linalg.lstsq(m, point - v0, rcond=None)
        b = np.clip(b, 0, 1)
        if b.sum() > 1:
            b = b / b.sum()
        q = v0 + m @ b
        err = np.linalg.norm(q - point)
        if best is None or err < best[0]:
            best = (err, t, b, q)
    return best[1], best[2], best[3]


def lashes(head: HeadMesh, side: str, lid: str, rng) -> StrandSet:
    """The ``lid`` ("upper" | "lower") lashes of the ``side`` eye (see :data:`LASHES`)."""
    spec = LASHES[lid]
    centre, radius = eye_sphere(head, EYE_SUBSETS[side])
    scale = radius / ICT_EYE_RADIUS
    margin = lid_margins(head, side)[lid]
    lens = np.linalg.norm(np.diff(margin, axis=0), axis=1)
    cum = np.concatenate([[0], np.cumsum(lens)])
    s = (np.arange(spec["count"]) + 0.5 + rng.uniform(-0.3, 0.3, spec["count"])) / spec["count"]
    s = np.clip(0.03 + 0.94 * s, 0, 1)  # not in the very corners
    found = [_nearest_on_skin(head, np.array([np.interp(si * cum[-1], cum, margin[:, i]) for i in range(3)]))
             for si in s]
    tri = np.array([f[0] for f in found], np.int64)
    barys = [f[1] for f in found]
    roots = [f[2] for f in found]
    roots = np.array(roots)
    n = len(roots)
    up = np.array([0.0, 1.0 if lid == "upper" else -1.0, 0.0])
    out = roots - centre
    out /= np.linalg.norm(out, axis=1, keepdims=True)
    d0 = out + spec["lift"] * up
    d0 /= np.linalg.norm(d0, axis=1, keepdims=True)
    lo, hi = spec["length"]
    length = scale * (lo + (hi - lo) * np.sin(np.pi * s) ** 1.4 * (0.95 + 0.1 * s)) * rng.uniform(0.9, 1.1, n)
    k = POINTS_PER_STRAND
    strands = np.empty((n, k, 3))
    strands[:, 0] = roots
    for i in range(1, k):
        a = spec["curl"] * (i / (k - 1)) ** 1.5
        step = (1 - a) * d0 + a * up
        step /= np.linalg.norm(step, axis=1, keepdims=True)
        strands[:, i] = strands[:, i - 1] + step * (length / (k - 1))[:, None]
    strands = _clump(strands, LASHES["clump"], LASHES["gather"])
    strands = _outside_eye(strands, centre, radius + LASHES["clearance"] * scale)
    width = spec["width"] * scale * rng.uniform(0.85, 1.15, n)
    taper = np.linspace(1.0, 0.3, k)
    return StrandSet(f"Lashes{lid.capitalize()}{side}", strands.reshape(-1, 3), (width[:, None] * taper).ravel(),
                     np.full(n, LASHES["eumelanin"]), np.full(n, LASHES["pheomelanin"]), head.tri_face[tri],
                     head.tri_index[tri], np.array(barys))


def _clump(strands: np.ndarray, size: int, gather: float) -> np.ndarray:
    """Consecutive lashes in clumps of ``size``: each point pulled towards its clump's mean point
    by ``gather`` · (its place along the strand)², so roots stay and tips meet."""
    out = strands.copy()
    k = strands.shape[1]
    weight = gather * (np.arange(k) / (k - 1)) ** 2
    for start in range(0, len(strands), size):
        group = strands[start:start + size]
        out[start:start + size] = group + weight[None, :, None] * (group.mean(axis=0)[None] - group)
    return out


def _outside_eye(strands: np.ndarray, centre: np.ndarray, radius: float) -> np.ndarray:
    """Points inside the eyeball sphere moved out to its surface along the ray from the centre."""
    d = strands - centre
    r = np.linalg.norm(d, axis=-1, keepdims=True)
    return np.where(r < radius, centre + d / np.maximum(r, 1e-12) * radius, strands)


def vellus(head: HeadMesh, region: str, rng) -> StrandSet:
    """Vellus hair on the ``region`` ("forehead" | "cheeks", both sides) (see :data:`VELLUS`)."""
    left, r_left = eye_sphere(head, EYE_SUBSETS["Left"])
    right, _ = eye_sphere(head, EYE_SUBSETS["Right"])
    scale = r_left / ICT_EYE_RADIUS
    mid = 0.5 * (left + right)
    spec = VELLUS[region]
    c = head.tri_centre - mid
    if region == "forehead":
        y0, y1 = (mid[1] + scale * v for v in spec["y"])
        inside = (head.tri_centre[:, 1] > y0) & (head.tri_centre[:, 1] < y1) & (np.abs(c[:, 0]) < scale * spec["x"])
        count = spec["strands"]
    else:
        y0, y1 = (mid[1] + scale * v for v in spec["y"])
        ax = np.abs(c[:, 0])
        inside = (head.tri_centre[:, 1] > y0) & (head.tri_centre[:, 1] < y1) & (ax > scale * spec["x"][0]) & \
            (ax < scale * spec["x"][1])
        count = 2 * spec["strands"]
    candidates = np.flatnonzero(inside & (head.tri_normal[:, 2] > -0.2))
    tri, bary = _sample_triangles(head, candidates, count, rng)
    roots, normals = _surface(head, tri, bary)
    side = np.sign(roots[:, 0] - mid[0])[:, None]
    if region == "forehead":
        direction = np.array([0.0, 1.0, 0.0]) + 0.4 * side * np.array([1.0, 0.0, 0.0])
    else:
        direction = np.array([0.0, -1.0, 0.0]) + 0.5 * side * np.array([1.0, 0.0, 0.0])
    direction = direction + rng.normal(scale=0.25, size=(count, 3))
    lo, hi = VELLUS["length"]
    length = scale * rng.uniform(lo, hi, count)
    lift = np.full(count, np.radians(VELLUS["lift_degrees"]))
    strands = _grow(roots, normals, direction, length, lift, np.full(count, 0.3))
    width = VELLUS["width"] * scale * rng.uniform(0.8, 1.2, count)
    return _strand_set(f"Vellus{region.capitalize()}", head, strands, tri, bary, width, VELLUS["eumelanin"],
                       VELLUS["pheomelanin"])


def groom(head: HeadMesh, seed: int = SEED) -> list[StrandSet]:
    """Every strand set of the groom of ``head``: brows, lashes (they hide the lash cards), vellus."""
    rng = np.random.default_rng(seed)
    sets = [brows(head, side, rng) for side in ("Left", "Right")]
    for side in ("Left", "Right"):
        for lid in ("upper", "lower"):
            sets.append(lashes(head, side, lid, rng))
    sets += [vellus(head, region, rng) for region in ("forehead", "cheeks")]
    return sets


def write_groom(sets: list[StrandSet], out: str | Path, root: str = "ICTFace") -> Path:
    """The groom layer: ``over "<root>"`` holding ``Groom``, one BasisCurves (cubic B-spline,
    pinned) per strand set, bound to ``<root>/Head``; the lash sets hide ``M_EyeLashes``."""
    from pxr import Sdf, Usd, UsdGeom, Vt

    out = Path(out)
    layer = Sdf.Layer.CreateNew(str(out)) if not out.exists() else Sdf.Layer.FindOrOpen(str(out))
    layer.Clear()
    stage = Usd.Stage.Open(layer)
    UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.y)
    UsdGeom.SetStageMetersPerUnit(stage, 0.01)
    top = stage.OverridePrim(f"/{root}")
    stage.SetDefaultPrim(top)
    layer.documentation = ("facerender procedural groom (rig/ict/groom.py): brows, lashes and vellus as "
                           "BasisCurves bound to the Head mesh by face index")
    UsdGeom.Scope.Define(stage, f"/{root}/Groom")
    for s in sets:
        curves = UsdGeom.BasisCurves.Define(stage, f"/{root}/Groom/{s.name}")
        curves.CreateTypeAttr(UsdGeom.Tokens.cubic)
        curves.CreateBasisAttr(UsdGeom.Tokens.bspline)
        curves.CreateWrapAttr(UsdGeom.Tokens.pinned)
        curves.CreateCurveVertexCountsAttr(Vt.IntArray([POINTS_PER_STRAND] * s.count))
        curves.CreatePointsAttr(Vt.Vec3fArray.FromNumpy(s.points.astype(np.float32)))
        curves.CreateWidthsAttr(Vt.FloatArray.FromNumpy(s.widths.astype(np.float32)))
        curves.SetWidthsInterpolation(UsdGeom.Tokens.vertex)
        prim = curves.GetPrim()
        prim.CreateRelationship("facerender:bindMesh").SetTargets([f"/{root}/{HEAD}"])
        api = UsdGeom.PrimvarsAPI(curves)
        uniform = UsdGeom.Tokens.uniform
        api.CreatePrimvar("facerender:rootFace", Sdf.ValueTypeNames.IntArray, uniform).Set(
            Vt.IntArray.FromNumpy(s.face.astype(np.int32)))
        api.CreatePrimvar("facerender:rootTriangle", Sdf.ValueTypeNames.IntArray, uniform).Set(
            Vt.IntArray.FromNumpy(s.triangle.astype(np.int32)))
        api.CreatePrimvar("facerender:rootBarycentric", Sdf.ValueTypeNames.Float2Array, uniform).Set(
            Vt.Vec2fArray.FromNumpy(s.barycentric.astype(np.float32)))
        api.CreatePrimvar("facerender:eumelanin", Sdf.ValueTypeNames.FloatArray, uniform).Set(
            Vt.FloatArray.FromNumpy(s.eumelanin.astype(np.float32)))
        api.CreatePrimvar("facerender:pheomelanin", Sdf.ValueTypeNames.FloatArray, uniform).Set(
            Vt.FloatArray.FromNumpy(s.pheomelanin.astype(np.float32)))
        if s.name.startswith("Lashes"):
            prim.CreateRelationship("facerender:hides").SetTargets([f"/{root}/{HEAD}/{LASH_CARDS}"])
    layer.Save()
    return out


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="python -m rig.ict.groom", description=__doc__.split("\n")[0])
    parser.add_argument("asset", help="a character of ICT topology (its default prim holds the Head mesh)")
    parser.add_argument("-o", "--output", required=True, help="the groom layer to write (.usda or .usdc)")
    parser.add_argument("--seed", type=int, default=SEED)
    args = parser.parse_args(argv)
    try:
        head, root = read_head(args.asset)
    except ValueError as err:
        print(f"groom: {err}", file=sys.stderr)
        return 2
    sets = groom(head, args.seed)
    write_groom(sets, args.output, root)
    print(f"{args.output}: " + ", ".join(f"{s.name} {s.count}" for s in sets))
    return 0


if __name__ == "__main__":
    sys.exit(main())
