"""Subdivision surfaces at render time: a mesh's ``subdivisionScheme`` refined to a level.

A subdivision step is a fixed linear map from the cage's points to the refined points
(its *stencil*): the weights depend on the topology only. So the refined mesh is
resolved once (:func:`refine`), and per frame the rig's deformed cage points go through
one sparse matrix product per level (:class:`Refinement`, in Dr.Jit: a gather and a
scatter-add; the levels' product would have longer rows, and so more work).

Schemes (USD's ``subdivisionScheme`` tokens; ``none`` renders the cage):

* ``catmullClark`` (USD's fallback when unauthored): every n-gon becomes n quads around
  its face point. Face point: the face's centroid. Edge point: ``(a + b + F₁ + F₂) / 4``
  inside, the midpoint on a boundary. Vertex point inside, valence n:
  ``(Q + 2R + (n − 3) P) / n`` (Q the mean of the adjacent face points, R of the incident
  edges' midpoints).
* ``loop`` (triangle meshes only): every triangle becomes four. Edge point:
  ``3/8 (a + b) + 1/8 (c + d)`` inside, the midpoint on a boundary. Vertex point inside:
  ``(1 − nβ) P + β Σ neighbours``, Loop's β = (5/8 − (3/8 + cos(2π/n)/4)²) / n.
* ``bilinear``: Catmull–Clark's topology with centroids and midpoints; vertices stay.

Boundaries follow USD's fallback ``interpolateBoundary = edgeAndCorner``: boundary edges
are sharp creases (their points follow the boundary curve: a boundary vertex with two
boundary edges goes to ``(a + 6P + b) / 8``, the cubic B-spline rule), and a corner (a
boundary vertex of a single face) stays where it is. A non-manifold edge (more than two
faces) is treated as a boundary, a vertex with more than two boundary edges as a corner.
Authored creases and corners (``creaseIndices``, ``cornerIndices``) are not applied.

Face-varying data (UVs, faceVarying normals) are refined linearly within each face
(a new corner's value is the mean of its parent face's corners that it lies between),
not with the scheme's smooth face-varying rules: on the refined mesh the UV layout is
the cage's, face by face. Vertex data (points, normals, vertex primvars) take the
scheme's stencil.

Spaces: the stencil mixes points of one mesh in whatever space they are in (it is
affine: its weights sum to 1 per refined point), so it applies to rest points and to
deformed world-space points alike.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from .character import MeshTopology

SCHEMES = ("none", "catmullClark", "loop", "bilinear")
#: The refinement level a shot may ask for: each level multiplies the faces by about 4.
MAX_LEVEL = 5


@dataclass(frozen=True)
class Stencil:
    """A sparse (M, N) matrix in coordinate form: refined = Σ weights · cage[cols] per row.

    rows, cols: (nnz,) int64; weights: (nnz,) float64; shape: (M, N). Entries are
    coalesced (one per (row, col))."""

    rows: np.ndarray
    cols: np.ndarray
    weights: np.ndarray
    shape: tuple[int, int]

    @staticmethod
    def build(rows, cols, weights, shape) -> "Stencil":
        """Entries summed per (row, col) (half as many entries per frame as the terms of
        the rules give); zero weights dropped."""
        rows, cols = np.asarray(rows, np.int64).ravel(), np.asarray(cols, np.int64).ravel()
        weights = np.broadcast_to(np.asarray(weights, np.float64), rows.shape).ravel()
        key, inverse = np.unique(rows * shape[1] + cols, return_inverse=True)
        w = np.bincount(inverse, weights=weights, minlength=len(key))
        keep = w != 0.0
        return Stencil(key[keep] // shape[1], key[keep] % shape[1], w[keep], (int(shape[0]), int(shape[1])))

    @staticmethod
    def identity(n: int) -> "Stencil":
        i = np.arange(n, dtype=np.int64)
        return Stencil(i, i.copy(), np.ones(n), (n, n))

    def apply(self, values: np.ndarray) -> np.ndarray:
        """(M, ...) float64 refined values of (N, ...) cage values."""
        values = np.asarray(values, np.float64)
        flat = values.reshape(values.shape[0], -1)
        out = np.zeros((self.shape[0], flat.shape[1]))
        for c in range(flat.shape[1]):
            out[:, c] = np.bincount(self.rows, weights=self.weights * flat[self.cols, c], minlength=self.shape[0])
        return out.reshape((self.shape[0],) + values.shape[1:])

    def after(self, first: "Stencil") -> "Stencil":
        """The product ``self · first``: ``first`` applied, then ``self``."""
        order = np.argsort(first.rows, kind="stable")
        f_rows, f_cols, f_w = first.rows[order], first.cols[order], first.weights[order]
        start = np.searchsorted(f_rows, np.arange(first.shape[0] + 1))
        length = np.diff(start)[self.cols]  # entries of first's row for each of self's entries
        rep = np.repeat(np.arange(len(self.cols)), length)
        local = np.arange(len(rep)) - np.repeat(np.cumsum(length) - length, length)
        j = start[self.cols[rep]] + local
        return Stencil.build(self.rows[rep], f_cols[j], self.weights[rep] * f_w[j], (self.shape[0], first.shape[1]))


def _chain(steps, values) -> np.ndarray:
    for step in steps:
        values = step.apply(values)
    return values


@dataclass(frozen=True)
class Refined:
    """A mesh refined to a level: its topology (as the renderer reads a cage's), the
    stencils of each level, and where each refined face came from.

    topology: the refined :class:`MeshTopology` (rest points, vertex normals and vertex
    primvars through ``point_steps``; st and faceVarying normals as faceVarying through
    ``corner_steps``). point_steps: one stencil per level, the first over the cage's
    points (applied in turn: cheaper than their product, whose rows are longer).
    corner_steps: the same over face-vertices (linear within each face). face_parent:
    (P',) int64 cage face of each refined face."""

    topology: MeshTopology
    point_steps: tuple[Stencil, ...]
    corner_steps: tuple[Stencil, ...]
    face_parent: np.ndarray
    level: int
    scheme: str

    @property
    def points(self) -> Stencil:
        """The (M, N) stencil from the cage's points to the refined ones (the product of the steps)."""
        out = self.point_steps[0]
        for step in self.point_steps[1:]:
            out = step.after(out)
        return Stencil.build(out.rows, out.cols, out.weights, out.shape) if len(self.point_steps) == 1 else out

    def apply_points(self, values) -> np.ndarray:
        """(M, ...) float64 refined values of (N, ...) per-point cage values."""
        return _chain(self.point_steps, values)

    def apply_corners(self, values) -> np.ndarray:
        """(K', ...) float64 refined values of (K, ...) per-face-vertex cage values."""
        return _chain(self.corner_steps, values)


class SubdivisionError(ValueError):
    """A mesh that its scheme cannot refine (a ``loop`` mesh with faces other than triangles)."""


def _edges(counts: np.ndarray, indices: np.ndarray):
    """Face-vertex bookkeeping: (starts (P,), corner_face (K,), next corner (K,), prev corner (K,),
    edge of the edge from each corner to the next (K,), edge ends (E, 2), faces per edge (E,))."""
    P, K = len(counts), len(indices)
    starts = np.concatenate([[0], np.cumsum(counts)[:-1]]).astype(np.int64)
    corner_face = np.repeat(np.arange(P), counts)
    local = np.arange(K) - starts[corner_face]
    nxt = starts[corner_face] + (local + 1) % counts[corner_face]
    prv = starts[corner_face] + (local - 1) % counts[corner_face]
    a, b = indices[np.arange(K)], indices[nxt]
    key = np.minimum(a, b) * (int(indices.max(initial=0)) + 1) + np.maximum(a, b)
    uniq, edge_of = np.unique(key, return_inverse=True)
    ends = np.empty((len(uniq), 2), np.int64)
    ends[edge_of, 0], ends[edge_of, 1] = np.minimum(a, b), np.maximum(a, b)
    faces_per_edge = np.bincount(edge_of, minlength=len(uniq))
    return starts, corner_face, nxt, prv, edge_of, ends, faces_per_edge


def _boundary_vertex_rule(n_points: int, ends: np.ndarray, boundary: np.ndarray, faces_per_point: np.ndarray,
                          smooth_weight: float):
    """Rows of the vertex points of boundary vertices (edgeAndCorner): (a + 6P + b)/8 with two
    boundary edges, P itself at a corner or with more than two. Returns (on_boundary (N,) bool,
    rows, cols, weights) for those vertices; smooth_weight is P's own weight (6/8)."""
    b_ends = ends[boundary]
    count = np.bincount(b_ends.ravel(), minlength=n_points)
    on_boundary = count > 0
    smooth = (count == 2) & (faces_per_point > 1)
    sharp = on_boundary & ~smooth
    rows, cols, w = [np.flatnonzero(sharp)], [np.flatnonzero(sharp)], [np.ones(int(sharp.sum()))]
    for end, other in ((0, 1), (1, 0)):
        pick = smooth[b_ends[:, end]]
        rows.append(b_ends[pick, end])
        cols.append(b_ends[pick, other])
        w.append(np.full(int(pick.sum()), (1.0 - smooth_weight) / 2))
    s = np.flatnonzero(smooth)
    rows.append(s), cols.append(s), w.append(np.full(len(s), smooth_weight))
    return on_boundary, np.concatenate(rows), np.concatenate(cols), np.concatenate(w)


def _catmull_clark_step(counts, indices, n_points, bilinear=False):
    """One Catmull–Clark (or bilinear) step. New points: N vertex points, E edge points,
    P face points. Returns (new counts, new indices, point stencil, corner stencil, face parent)."""
    P, K = len(counts), len(indices)
    starts, corner_face, nxt, prv, edge_of, ends, fpe = _edges(counts, indices)
    E = len(ends)
    N, M = n_points, n_points + len(ends) + P
    inv = 1.0 / counts[corner_face]
    # face points: centroids
    rows, cols, w = [N + E + corner_face], [indices], [inv]
    boundary = fpe != 2
    # edge points: midpoints, plus the two face points inside
    e = np.arange(E)
    mid = np.where(boundary | bilinear, 0.5, 0.25)
    rows += [N + e, N + e]
    cols += [ends[:, 0], ends[:, 1]]
    w += [mid, mid]
    if not bilinear:
        inner = ~boundary[edge_of]  # each corner's next edge, from inside its face
        rows.append(np.repeat(N + edge_of[inner], counts[corner_face[inner]]))
        face = corner_face[inner]
        cols.append(indices[_members(face, starts, counts)])
        w.append(np.repeat(0.25 / counts[face], counts[face]))
    # vertex points
    faces_per_point = np.bincount(indices, minlength=N)
    if bilinear:
        v = np.arange(N)
        rows.append(v), cols.append(v), w.append(np.ones(N))
    else:
        on_boundary, br, bc, bw = _boundary_vertex_rule(N, ends, boundary, faces_per_point, 0.75)
        rows.append(br), cols.append(bc), w.append(bw)
        n = np.bincount(ends.ravel(), minlength=N).astype(np.float64)  # valence (= faces inside)
        interior = ~on_boundary & (n > 0)
        # (n − 3)/n P
        v = np.flatnonzero(interior)
        rows.append(v), cols.append(v), w.append((n[v] - 3.0) / n[v])
        # 2R/n = (1/n²) Σ_edges (P + other)
        for end, other in ((0, 1), (1, 0)):
            pick = interior[ends[:, end]]
            rows += [ends[pick, end], ends[pick, end]]
            cols += [ends[pick, end], ends[pick, other]]
            ww = 1.0 / n[ends[pick, end]] ** 2
            w += [ww, ww]
        # Q/n = (1/n²) Σ_faces centroid
        pick = interior[indices]
        c = np.flatnonzero(pick)
        f = corner_face[c]
        size = counts[f]
        rows.append(np.repeat(indices[c], size))
        cols.append(indices[_members(f, starts, counts)])
        w.append(np.repeat(1.0 / (n[indices[c]] ** 2 * size), size))
    points = Stencil.build(np.concatenate(rows), np.concatenate(cols), np.concatenate(w), (M, N))
    # new faces: one quad per corner k: (vertex k, edge k→k+1, face point, edge k−1→k), as wound
    k = np.arange(K)
    new_indices = np.stack([indices, N + edge_of, N + E + corner_face, N + edge_of[prv]], axis=1).ravel()
    new_counts = np.full(K, 4, np.int32)
    corners = _corner_stencil_quads(k, nxt, prv, corner_face, starts, counts)
    return new_counts, new_indices, points, corners, corner_face


def _corner_stencil_quads(k, nxt, prv, corner_face, starts, counts) -> Stencil:
    """Face-vertex values of the quads of :func:`_catmull_clark_step`, linear within each face:
    its four corners are the cage corner, the next edge's midpoint, the centroid and the
    previous edge's midpoint."""
    K = len(k)
    size = counts[corner_face]
    rows = [4 * k, 4 * k + 1, 4 * k + 1, 4 * k + 3, 4 * k + 3, np.repeat(4 * k + 2, size)]
    cols = [k, k, nxt, prv, k, _members(corner_face, starts, counts)]
    w = [np.ones(K), np.full(K, 0.5), np.full(K, 0.5), np.full(K, 0.5), np.full(K, 0.5), np.repeat(1.0 / size, size)]
    return Stencil.build(np.concatenate(rows), np.concatenate(cols), np.concatenate(w), (4 * K, K))


def _loop_step(counts, indices, n_points):
    """One Loop step on a triangle mesh. New points: N vertex points, then E edge points."""
    P = len(counts)
    starts, corner_face, nxt, prv, edge_of, ends, fpe = _edges(counts, indices)
    E = len(ends)
    N, M = n_points, n_points + E
    boundary = fpe != 2
    e = np.arange(E)
    mid = np.where(boundary, 0.5, 0.375)
    rows, cols, w = [N + e, N + e], [ends[:, 0], ends[:, 1]], [mid, mid]
    # inside: 1/8 of the vertex opposite the edge in each of its two triangles
    inner = ~boundary[edge_of]
    rows.append(N + edge_of[inner]), cols.append(indices[prv[inner]]), w.append(np.full(int(inner.sum()), 0.125))
    faces_per_point = np.bincount(indices, minlength=N)
    on_boundary, br, bc, bw = _boundary_vertex_rule(N, ends, boundary, faces_per_point, 0.75)
    rows.append(br), cols.append(bc), w.append(bw)
    n = np.bincount(ends.ravel(), minlength=N).astype(np.float64)
    interior = ~on_boundary & (n > 0)
    beta = np.zeros(N)
    nv = n[interior]
    beta[interior] = (0.625 - (0.375 + 0.25 * np.cos(2 * np.pi / nv)) ** 2) / nv
    v = np.flatnonzero(interior)
    rows.append(v), cols.append(v), w.append(1.0 - n[v] * beta[v])
    for end, other in ((0, 1), (1, 0)):
        pick = interior[ends[:, end]]
        rows.append(ends[pick, end]), cols.append(ends[pick, other]), w.append(beta[ends[pick, end]])
    points = Stencil.build(np.concatenate(rows), np.concatenate(cols), np.concatenate(w), (M, N))
    # four triangles per triangle (a, b, c) with edge points ab, bc, ca: corners, then the middle one
    c0 = starts
    c1, c2 = nxt[c0], nxt[nxt[c0]]
    a, b, c = indices[c0], indices[c1], indices[c2]
    ab, bc, ca = N + edge_of[c0], N + edge_of[c1], N + edge_of[c2]
    new_indices = np.stack([a, ab, ca, ab, b, bc, ca, bc, c, ab, bc, ca], axis=1).ravel()
    new_counts = np.full(4 * P, 3, np.int32)
    # face-vertex values, linear: each new corner is a cage corner or the mean of two
    half = {"a": [(c0, 1.0)], "b": [(c1, 1.0)], "c": [(c2, 1.0)], "ab": [(c0, 0.5), (c1, 0.5)],
            "bc": [(c1, 0.5), (c2, 0.5)], "ca": [(c2, 0.5), (c0, 0.5)]}
    layout = ["a", "ab", "ca", "ab", "b", "bc", "ca", "bc", "c", "ab", "bc", "ca"]
    f = np.arange(P)
    r, cc, ww = [], [], []
    for slot, name in enumerate(layout):
        for parent, weight in half[name]:
            r.append(12 * f + slot), cc.append(parent), ww.append(np.full(P, weight))
    corners = Stencil.build(np.concatenate(r), np.concatenate(cc), np.concatenate(ww), (12 * P, len(indices)))
    return new_counts, new_indices, points, corners, np.repeat(f, 4)


def refine(mesh: MeshTopology, level: int, scheme: str | None = None) -> Refined | None:
    """``mesh`` refined ``level`` times by ``scheme`` (default: the mesh's own), or None when
    nothing changes (level 0 or scheme ``none``). Raises :class:`SubdivisionError` for a
    ``loop`` mesh with faces other than triangles, ValueError for an unknown scheme."""
    scheme = mesh.subdivision_scheme if scheme is None else scheme
    if scheme not in SCHEMES:
        raise ValueError(f"{mesh.path}: subdivisionScheme {scheme!r} is not one of {', '.join(SCHEMES)}")
    if not 0 <= level <= MAX_LEVEL:
        raise ValueError(f"subdivision level {level} is not in 0..{MAX_LEVEL}")
    if level == 0 or scheme == "none" or mesh.num_faces == 0:
        return None
    counts = np.asarray(mesh.face_vertex_counts, np.int64)
    indices = np.asarray(mesh.face_vertex_indices, np.int64)
    if scheme == "loop" and np.any(counts != 3):
        raise SubdivisionError(f"{mesh.path}: subdivisionScheme 'loop' needs a triangle mesh; "
                               f"{int(np.sum(counts != 3))} of its {len(counts)} faces are not triangles")
    point_steps, corner_steps, parent, n = [], [], np.arange(len(counts)), mesh.num_points
    for _ in range(level):
        if scheme == "loop":
            counts, indices, p, c, fp = _loop_step(counts, indices, n)
        else:
            counts, indices, p, c, fp = _catmull_clark_step(counts, indices, n, scheme == "bilinear")
        counts, n, parent = counts.astype(np.int64), p.shape[0], parent[fp]
        point_steps.append(p), corner_steps.append(c)
    refined = Refined(mesh, tuple(point_steps), tuple(corner_steps), parent, level, scheme)
    return replace(refined, topology=_refined_topology(mesh, counts, indices, refined))


class Refinement:
    """The per-frame side of a :class:`Refined` mesh: its point stencil on the device,
    applied to one frame of the rig's output (points, and vertex normals when the mesh has
    them: the same stencil, not renormalised: Mitsuba normalises interpolated normals).

    ``frame(array, offset)``: array is a flat Float of the rig's (F, N, 3) output,
    offset (an opaque UInt32) the first element of the frame wanted; returns the flat
    (M × 3) Float of the refined values, same space. One gather and one scatter-add over
    each level's stencil entries (the kernels are compiled once)."""

    def __init__(self, refined: Refined):
        from .backend import Float, UInt32

        xyz = np.arange(3)
        self.refined = refined
        self._steps = [(st.shape[0], UInt32((3 * st.rows[:, None] + xyz).ravel().astype(np.uint32)),
                        UInt32((3 * st.cols[:, None] + xyz).ravel().astype(np.uint32)),
                        Float(np.repeat(st.weights, 3).astype(np.float32))) for st in refined.point_steps]
        self.num_points = refined.point_steps[-1].shape[0]
        self.entries = sum(len(st.weights) for st in refined.point_steps)

    def __repr__(self) -> str:
        r = self.refined
        return (f"Refinement({r.topology.path}: {r.scheme} level {r.level}, {r.point_steps[0].shape[1]} -> "
                f"{self.num_points} points, {self.entries} stencil entries)")

    def frame(self, array, offset):
        from .backend import Float, UInt32, dr

        for num_points, rows3, cols3, weights3 in self._steps:
            values = dr.gather(Float, array, cols3 + offset) * weights3
            array = dr.zeros(Float, 3 * num_points)
            dr.scatter_reduce(dr.ReduceOp.Add, array, values, rows3)
            offset = dr.opaque(UInt32, 0)
        return array


def _face_corners(mesh: MeshTopology, values, interpolation: str | None, indices=None):
    """(K, C) float64 per face-vertex values of a primvar of ``interpolation`` (None when
    neither faceVarying nor per point)."""
    values = np.asarray(values, np.float64).reshape(len(values), -1)
    if indices is not None:
        values = values[np.asarray(indices, np.int64)]
    if interpolation == "faceVarying":
        return values if len(values) == len(mesh.face_vertex_indices) else None
    if interpolation in ("vertex", "varying", None):
        return values[np.asarray(mesh.face_vertex_indices, np.int64)]
    return None


def _refined_topology(mesh, counts, indices, refined: Refined) -> MeshTopology:
    """The cage's MeshTopology with the refined faces, points and primvars (see :class:`Refined`)."""
    st = st_interp = None
    if mesh.st is not None:
        uv = _face_corners(mesh, mesh.st, mesh.st_interpolation or "vertex", mesh.st_indices)
        if uv is not None:
            st, st_interp = refined.apply_corners(uv).astype(np.float32), "faceVarying"
    normals, n_interp = None, mesh.normals_interpolation
    if mesh.rest_normals is not None:
        apply = refined.apply_points if n_interp in ("vertex", "varying") else refined.apply_corners
        normals = apply(mesh.rest_normals).astype(np.float32)
    keep = {name: np.isin(refined.face_parent, faces) for name, faces in mesh.subsets.items()}
    subsets = {name: np.flatnonzero(mask).astype(np.int32) for name, mask in keep.items()}
    primvars = {name: refined.apply_points(v).astype(np.float32) for name, v in mesh.vertex_primvars.items()}
    return replace(mesh, face_vertex_counts=np.asarray(counts, np.int32),
                   face_vertex_indices=np.asarray(indices, np.int32),
                   rest_points=refined.apply_points(mesh.rest_points).astype(np.float32), rest_normals=normals,
                   st=st, st_indices=None, st_interpolation=st_interp, subsets=subsets, vertex_primvars=primvars,
                   subdivision_scheme="none")


def _members(faces: np.ndarray, starts: np.ndarray, counts: np.ndarray) -> np.ndarray:
    """Face-vertex positions (into face_vertex_indices) of each of ``faces`` in turn, concatenated."""
    size = counts[faces]
    first = np.repeat(starts[faces], size)
    return first + np.arange(int(size.sum())) - np.repeat(np.cumsum(size) - size, size)


__all__ = ["SCHEMES", "MAX_LEVEL", "Stencil", "Refined", "Refinement", "SubdivisionError", "refine"]
