"""Per-vertex surface strain against the rest shape, in the UV tangent frame, batched over frames.

For Nagano et al. 2015 ("Skin microstructure deformation with displacement map
convolution"): skin detail blurs along stretch and sharpens along compression, so the
shading stage needs, per vertex and frame, how the surface around it is stretched and in
which direction — in the frame its normal maps use (x along +u, y along +v).

Per triangle t (fan triangles of the faces with UVs; rest positions P, deformed Q, UVs):
the rest Jacobian ``J0 = ∂P/∂(u, v)`` (3×2), an orthonormal rest tangent frame
``T = [t b]`` (t along ∂P/∂u, b the part of ∂P/∂v orthogonal to it) and
``A0 = Tᵀ J0`` (2×2). The deformation gradient on the frame is ``G = ∂Q/∂(u, v) · A0⁻¹``
(3×2: where the rest frame's unit vectors go) and the right Cauchy–Green tensor
``C = GᵀG`` (2×2, symmetric; 1 at rest). Per vertex: the rest-area-weighted mean of its
triangles' C (their frames all follow +u, so they agree up to the UV map's own shear).
Output ``(Cuu, Cuv, Cvv)``; the principal stretches are the square roots of C's
eigenvalues, the area ratio ``√det C``.

Positions are taken in whatever space the rig evaluates; a world transform's scale shows as
stretch (the ICT character's is the identity).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .backend import Bool, Float, TensorXf, UInt32, dr
from .character import MeshTopology


def _corner_uvs(mesh: MeshTopology) -> np.ndarray | None:
    """(sum(counts), 2) float64 UV per face-vertex, or None without UVs (faceVarying or per point)."""
    if mesh.st is None:
        return None
    st = np.asarray(mesh.st, np.float64)
    fvi = np.asarray(mesh.face_vertex_indices, np.int64)
    if mesh.st_interpolation == "faceVarying":
        k = np.arange(len(fvi)) if mesh.st_indices is None else np.asarray(mesh.st_indices, np.int64)
        return st[k] if len(k) == len(fvi) else None
    if mesh.st_interpolation in ("vertex", "varying", None):
        per_point = st if mesh.st_indices is None else st[np.asarray(mesh.st_indices, np.int64)]
        return per_point[fvi] if len(per_point) == mesh.num_points else None
    return None


@dataclass(frozen=True, eq=False)
class StrainLayout:
    """What the per-frame strain kernel needs of one mesh, built once (:meth:`build`).

    num_points: N. tri: (3, T) UInt32 corner points. k: (4, T) Float, the 2×2 matrix
    ``M⁻¹ A0⁻¹`` per triangle (row-major; M the UV edge matrix), so that
    ``G = [Q1 − Q0, Q2 − Q0] · k``. weight: (T,) Float rest area / the vertex's total,
    scattered to each corner; lonely: (N,) bool, points no triangle reaches (C = 1), and
    lonely_mask the same on the device (Bool).
    incident, incident_weight: the same weights seen from the vertices — slot s of each is an
    (N,) array: the s-th (triangle, weight) touching the vertex, in a fixed order (weight 0
    pads the vertices with fewer), so the per-vertex sum is a gather in that order and comes
    out bit-identical whatever the thread count (an atomic scatter-add's order is not). Only
    the first S slots span all vertices (:func:`_common_slots`: most have 6 triangles or
    fewer, a few poles 32); heavy: (H,) UInt32, the vertices with more, and heavy_incident,
    heavy_incident_weight their slots S and on, (H,) arrays, summed on in the same order."""

    num_points: int
    tri: list
    k: list
    weight: list
    lonely: np.ndarray
    incident: list
    incident_weight: list
    lonely_mask: object = None
    heavy: object = None
    heavy_incident: list = ()
    heavy_incident_weight: list = ()

    @classmethod
    def build(cls, mesh: MeshTopology, faces=None) -> "StrainLayout | None":
        """The layout of ``faces`` (None: all) of ``mesh``; None when it has no UVs."""
        uv_corner = _corner_uvs(mesh)
        if uv_corner is None:
            return None
        counts = np.asarray(mesh.face_vertex_counts, np.int64)
        starts = np.concatenate([[0], np.cumsum(counts)[:-1]])
        faces = np.arange(len(counts)) if faces is None else np.asarray(faces, np.int64)
        n = counts[faces]
        ntri = np.maximum(n - 2, 0)
        s = np.repeat(starts[faces], ntri)
        j = np.arange(int(ntri.sum())) - np.repeat(np.cumsum(ntri) - ntri, ntri) + 1
        corners = np.stack([s, s + j, s + j + 1], axis=1)  # face-vertex indices, fans (0, j, j+1)
        pts = np.asarray(mesh.face_vertex_indices, np.int64)[corners]
        P = np.asarray(mesh.rest_points, np.float64)[pts]  # (T, 3, 3)
        UV = uv_corner[corners]  # (T, 3, 2)
        dP = np.stack([P[:, 1] - P[:, 0], P[:, 2] - P[:, 0]], axis=2)  # (T, 3, 2)
        M = np.stack([UV[:, 1] - UV[:, 0], UV[:, 2] - UV[:, 0]], axis=2)  # (T, 2, 2) columns: edges in UV
        det_m = M[:, 0, 0] * M[:, 1, 1] - M[:, 0, 1] * M[:, 1, 0]
        area = 0.5 * np.linalg.norm(np.cross(dP[:, :, 0], dP[:, :, 1]), axis=1)
        ok = (np.abs(det_m) > 1e-14) & (area > 1e-12)
        M_inv = np.zeros_like(M)
        M_inv[ok] = np.linalg.inv(M[ok])
        J0 = dP @ M_inv  # (T, 3, 2) ∂P/∂(u, v)
        t = J0[:, :, 0] / np.maximum(np.linalg.norm(J0[:, :, 0], axis=1, keepdims=True), 1e-30)
        b = J0[:, :, 1] - (J0[:, :, 1] * t).sum(1, keepdims=True) * t
        b /= np.maximum(np.linalg.norm(b, axis=1, keepdims=True), 1e-30)
        A0 = np.stack([np.einsum("ti,tij->tj", t, J0), np.einsum("ti,tij->tj", b, J0)], axis=1)  # (T, 2, 2)
        ok &= np.abs(np.linalg.det(A0)) > 1e-20
        K = np.zeros_like(A0)
        K[ok] = M_inv[ok] @ np.linalg.inv(A0[ok])
        pts, K, area = pts[ok], K[ok], area[ok]
        total = np.zeros(mesh.num_points)
        for c in range(3):
            np.add.at(total, pts[:, c], area)
        w = [(area / np.maximum(total[pts[:, c]], 1e-30)).astype(np.float32) for c in range(3)]
        incident, incident_weight = _incidence(mesh.num_points, pts, w)
        S = _common_slots([np.count_nonzero(wk) for wk in incident_weight], mesh.num_points)
        heavy = np.flatnonzero(incident_weight[S]) if S < len(incident) else np.zeros(0, np.int64)
        return cls(num_points=mesh.num_points,
                   tri=[UInt32(pts[:, c].astype(np.uint32)) for c in range(3)],
                   k=[Float(K[:, r, c].astype(np.float32)) for r in range(2) for c in range(2)],
                   weight=[Float(x) for x in w], lonely=total <= 0,
                   incident=[UInt32(a) for a in incident[:S]], incident_weight=[Float(a) for a in incident_weight[:S]],
                   lonely_mask=Bool(total <= 0), heavy=UInt32(heavy.astype(np.uint32)) if len(heavy) else None,
                   heavy_incident=[UInt32(a[heavy]) for a in incident[S:]] if len(heavy) else (),
                   heavy_incident_weight=[Float(a[heavy]) for a in incident_weight[S:]] if len(heavy) else ())

    @property
    def num_triangles(self) -> int:
        return dr.width(self.tri[0])


def _common_slots(filled: list, num_points: int) -> int:
    """How many slots to sum over every vertex, S, the rest only over the vertices that fill
    slot S: the S with the fewest slot reads, ``N · S + H(S) · (slots − S)`` (filled: the
    vertices each slot holds a triangle for, non-increasing; H(S) = filled[S])."""
    slots = len(filled)
    return min(range(slots + 1), key=lambda S: num_points * S + (filled[S] * (slots - S) if S < slots else 0))


def _incidence(num_points: int, pts: np.ndarray, weight: list) -> tuple[list, list]:
    """Slots of (triangle, weight) per vertex (see :class:`StrainLayout`), sorted by triangle:
    (N,) uint32 and float32 NumPy arrays."""
    T = len(pts)
    vert = pts.T.reshape(-1)  # corner-major: (3 T,)
    tri = np.tile(np.arange(T), 3)
    w = np.concatenate(weight)
    order = np.lexsort((tri, vert))
    vert, tri, w = vert[order], tri[order], w[order]
    first = np.searchsorted(vert, np.arange(num_points))
    slot = np.arange(len(vert)) - first[vert]
    slots = int(slot.max()) + 1 if len(vert) else 0
    incident, incident_weight = [], []
    for k in range(slots):
        idx, wk = np.zeros(num_points, np.uint32), np.zeros(num_points, np.float32)
        sel = slot == k
        idx[vert[sel]], wk[vert[sel]] = tri[sel], w[sel]
        incident.append(idx)
        incident_weight.append(wk)
    return incident, incident_weight


def vertex_strain(layout: StrainLayout, points: TensorXf) -> TensorXf:
    """(F, N, 3) TensorXf ``(Cuu, Cuv, Cvv)`` per frame and vertex (module docstring) from
    deformed ``points`` (F, N, 3) TensorXf, the rest shape's space and units. One kernel
    over F·T lanes for the triangles' tensors, then one over F·N lanes gathering each
    vertex's triangles in a fixed order (deterministic; the common slots), and one over F·H
    lanes for the heavy vertices' other slots; evaluated."""
    from .backend import Array3f

    F, N = int(points.shape[0]), int(points.shape[1])
    if N != layout.num_points:
        raise ValueError(f"vertex_strain: points for {N} vertices, the layout has {layout.num_points}")
    T = layout.num_triangles
    lane = dr.arange(UInt32, F * T)
    f = lane // T
    t = lane - f * T
    base = f * N
    q = [dr.gather(Array3f, points.array, dr.gather(UInt32, layout.tri[c], t) + base) for c in range(3)]
    e1, e2 = q[1] - q[0], q[2] - q[0]
    k00, k01, k10, k11 = (dr.gather(Float, a, t) for a in layout.k)
    g0 = e1 * k00 + e2 * k10  # where the rest frame's t goes
    g1 = e1 * k01 + e2 * k11  # and b
    c = Array3f(dr.dot(g0, g0), dr.dot(g0, g1), dr.dot(g1, g1))
    dr.eval(c)
    vlane = dr.arange(UInt32, F * N)
    vf = vlane // N
    vp = vlane - vf * N
    acc = Array3f(0.0)
    for idx, weight in zip(layout.incident, layout.incident_weight):
        w = dr.gather(Float, weight, vp)
        acc += w * dr.gather(Array3f, c, dr.gather(UInt32, idx, vp) + vf * T, w > 0)
    if layout.lonely.any():  # points without triangles: no strain (C = 1)
        acc = dr.select(dr.gather(Bool, layout.lonely_mask, vp), Array3f(1.0, 0.0, 1.0), acc)
    # one scatter of all three (a second scatter into the same array would end the kernel,
    # and each kernel would redo the sums)
    out = dr.empty(Float, F * N * 3)
    dr.scatter(out, acc, vlane)
    if layout.heavy is not None:  # the few vertices with more triangles sum on, in the same order
        H = dr.width(layout.heavy)
        hlane = dr.arange(UInt32, F * H)
        hf = hlane // H
        hv = hlane - hf * H
        vertex = dr.gather(UInt32, layout.heavy, hv) + hf * N
        acc = dr.gather(Array3f, out, vertex)
        for idx, weight in zip(layout.heavy_incident, layout.heavy_incident_weight):
            w = dr.gather(Float, weight, hv)
            acc += w * dr.gather(Array3f, c, dr.gather(UInt32, idx, hv) + hf * T, w > 0)
        dr.scatter(out, acc, vertex)
    dr.eval(out)
    return TensorXf(out, (F, N, 3))


def strain_np(layout: StrainLayout, points: np.ndarray) -> np.ndarray:
    """NumPy :func:`vertex_strain` for one frame: points (N, 3) → (N, 3) float64."""
    tri = [np.asarray(a.numpy(), np.int64) for a in layout.tri]
    k = [np.asarray(a.numpy(), np.float64) for a in layout.k]
    w = [np.asarray(a.numpy(), np.float64) for a in layout.weight]
    q = np.asarray(points, np.float64)
    e1, e2 = q[tri[1]] - q[tri[0]], q[tri[2]] - q[tri[0]]
    g0 = e1 * k[0][:, None] + e2 * k[2][:, None]
    g1 = e1 * k[1][:, None] + e2 * k[3][:, None]
    c = np.stack([(g0 * g0).sum(1), (g0 * g1).sum(1), (g1 * g1).sum(1)], axis=1)
    out = np.zeros((layout.num_points, 3))
    for corner in range(3):
        np.add.at(out, tri[corner], w[corner][:, None] * c)
    out[layout.lonely] = (1.0, 0.0, 1.0)
    return out


def principal_stretches(c: np.ndarray) -> np.ndarray:
    """(..., 2) principal stretches (largest first) of (..., 3) ``(Cuu, Cuv, Cvv)``."""
    c = np.asarray(c, np.float64)
    mean = 0.5 * (c[..., 0] + c[..., 2])
    r = np.sqrt(np.maximum(0.25 * (c[..., 0] - c[..., 2]) ** 2 + c[..., 1] ** 2, 0.0))
    return np.sqrt(np.maximum(np.stack([mean + r, mean - r], axis=-1), 0.0))


__all__ = ["StrainLayout", "vertex_strain", "strain_np", "principal_stretches"]
