"""Polygon-mesh kernels on numpy arrays: fan triangulation, area-weighted vertex normals,
boundary loops, and the smoothstep ramps the weights and the eye colours use.

Normals
    Vertex normals (``vertex`` interpolation) are area weighted: each polygon adds its
    vector area (the sum of its fan triangles' cross products, Newell's normal, whose
    length is twice the polygon area) to each of its corners; the sum is normalised.
    The OBJ winding is counter-clockwise seen from outside (checked on the data: the
    sclera polygons' normals point away from the fitted eyeball centre), so
    ``orientation = rightHanded``. ``normalOffsets`` of a blend shape are the normals of
    the expression mesh (computed the same way) minus the neutral's. ICT's
    PupilDilate_L/R collapse 140 iris vertices each onto polygons of zero area; those
    vertices have no normal in the expression and keep the neutral's (normal offset 0).
"""

from __future__ import annotations

import numpy as np

#: Summed vector areas (cm^2, x2) at or below this leave a vertex without a normal.
_DEGENERATE_AREA2_CM2 = 1e-12


def fan_triangles(face_counts: np.ndarray, face_vertex_indices: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Fan-triangulate polygons.

    Returns tris: (T, 3) int vertex indices and face_of_tri: (T,) int polygon index.
    """
    counts = face_counts.astype(np.int64)
    starts = np.concatenate([[0], np.cumsum(counts)[:-1]])
    ntri = counts - 2
    face_of_tri = np.repeat(np.arange(len(counts)), ntri)
    k = np.arange(len(face_of_tri)) - np.repeat(np.cumsum(ntri) - ntri, ntri)  # 0..ntri-1
    s = starts[face_of_tri]
    fvi = face_vertex_indices.astype(np.int64)
    tris = np.stack([fvi[s], fvi[s + k + 1], fvi[s + k + 2]], axis=1)
    return tris, face_of_tri


def polygon_vertex_normals(points: np.ndarray, face_counts: np.ndarray, face_vertex_indices: np.ndarray,
                           tris: np.ndarray, face_of_tri: np.ndarray,
                           fallback: np.ndarray | None = None) -> np.ndarray:
    """Area-weighted unit vertex normals of a polygon mesh.

    points: (N, 3) float64, skin space, cm. Returns (N, 3) float64 unit normals.
    Each polygon's vector area (the sum of its fan triangles' cross products / 2, i.e.
    Newell's normal times the area) is added to each of its corners; sums are normalised.
    A vertex whose polygons all have zero area (ICT's PupilDilate shapes collapse part of
    the iris) has no normal: it gets ``fallback``'s (N, 3) normal, or zero without one.
    """
    p0, p1, p2 = points[tris[:, 0]], points[tris[:, 1]], points[tris[:, 2]]
    tri_area2 = np.cross(p1 - p0, p2 - p0)  # (T, 3), twice the triangle's vector area
    nfaces = len(face_counts)
    face_area2 = np.zeros((nfaces, 3))
    for c in range(3):
        face_area2[:, c] = np.bincount(face_of_tri, weights=tri_area2[:, c], minlength=nfaces)
    corner_face = np.repeat(np.arange(nfaces), face_counts)
    n = len(points)
    out = np.empty((n, 3))
    for c in range(3):
        out[:, c] = np.bincount(face_vertex_indices, weights=face_area2[corner_face, c], minlength=n)
    length = np.linalg.norm(out, axis=1, keepdims=True)
    degenerate = length[:, 0] <= _DEGENERATE_AREA2_CM2
    out = out / np.where(degenerate[:, None], 1.0, length)
    out[degenerate] = 0.0 if fallback is None else fallback[degenerate]
    return out


def smoothstep(x: np.ndarray) -> np.ndarray:
    x = np.clip(x, 0.0, 1.0)
    return x * x * (3.0 - 2.0 * x)


def boundary_loops(face_counts: np.ndarray, face_vertex_indices: np.ndarray, faces: np.ndarray) -> list[np.ndarray]:
    """Vertex sets of the boundary components (edges used by one face) of a face subset."""
    starts = np.concatenate([[0], np.cumsum(face_counts)[:-1]])
    a_list, b_list = [], []
    for f in faces:
        s, c = starts[f], face_counts[f]
        ring = face_vertex_indices[s:s + c]
        a_list.append(ring)
        b_list.append(np.roll(ring, -1))
    a, b = np.concatenate(a_list), np.concatenate(b_list)
    edges = np.sort(np.stack([a, b], 1), axis=1)
    uniq, cnt = np.unique(edges, axis=0, return_counts=True)
    bd = uniq[cnt == 1]
    groups = linked_groups((int(u), int(v)) for u, v in bd)
    return [np.array(sorted(c)) for c in groups.values()]


def linked_groups(links) -> dict[int, list[int]]:
    """Connected components of the integers named in ``links`` (pairs (a, b) joining a
    and b), by union-find: {representative: members in order of first appearance}."""
    parent: dict[int, int] = {}

    def find(x: int) -> int:
        while parent.setdefault(x, x) != x:
            parent[x] = parent[parent[x]]  # path halving
            x = parent[x]
        return x

    for a, b in links:
        parent[find(a)] = find(b)
    groups: dict[int, list[int]] = {}
    for x in list(parent):
        groups.setdefault(find(x), []).append(x)
    return groups


def ramp(x: np.ndarray, lo: float, hi: float) -> np.ndarray:
    """0 below lo, 1 above hi, smoothstep between."""
    return smoothstep(np.clip((x - lo) / (hi - lo), 0.0, 1.0))
