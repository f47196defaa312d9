"""Blend shapes: sparse offsets applied in the mesh's rest space, batched over frames.

``v' = v + Σ_k w_k Δ_k`` and ``n' = n + Σ_k w_k Δn_k`` over the *sub-shapes*
k of every blend shape (the primary shape at weight 1 and its in-betweens).

Two steps:

1. :func:`sub_shape_weights` turns the blend-shape weights (F, B) into
   sub-shape weights (F, K) with ``UsdSkelBlendShapeQuery::ComputeSubShapeWeights``'s
   rule: a shape without in-betweens passes its weight through unchanged (so
   weights < 0 and > 1 extrapolate linearly); a shape with in-betweens sorts
   its knots {0 (rest), in-between weights…, 1 (primary)}, takes the bracketing
   pair (for w below the lowest knot the two lowest, above the highest the two
   highest, so it extrapolates linearly there too) and splits the weight
   ``alpha = (w − lo) / (hi − lo)`` as ``1 − alpha`` on ``lo`` and ``alpha``
   on ``hi``; the rest knot carries no offsets; a contribution whose weight is
   within 1e-6 of 0 is dropped, as USD does.
2. :func:`accumulate_blocked` runs inside the deformation kernel: each lane
   owns one point and B frames, and walks the point's row of a vertex-major
   CSR table built once by :func:`build_layout` (all sub-shapes' sparse
   offsets grouped by point), re-stored as jagged diagonals
   (:class:`JaggedLayout`, one array per field): the work is proportional to
   the stored offsets (not N × K), and each offset is loaded once for B
   frames. Lanes of the same point are adjacent, so SIMD lanes walk the same
   row; at F = 1 neighbouring lanes read neighbouring memory.

   Per call, the rig zeroes the weights UsdSkel skips (|w| < 1e-6,
   :func:`drop_inactive`) and hands the kernel the table restricted to the
   sub-shapes active in some frame of the batch (:func:`restrict_layout`: the
   same entries in the same order, minus the inactive ones, so the sums are
   bit-for-bit those of the full table). On the bench (12 of 57 ICT shapes
   driven, 22 % of the stored offsets) that took the F = 240 kernel from 81 to
   67 ms and the F = 1 kernel from 2.8 to 0.6 ms.

Measured on the ICT head (2 cores, AVX-512, kernel time): packing the entries
as 8 floats per entry was ~2.3× slower than separate arrays plus a 2-entry
unroll; B = 16 frames per lane beat B = 1/4/8 (and 32).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .backend import Float, UInt32, dr, jit

EPS = 1e-6  # UsdSkel's blendShapeQuery epsilon


@dataclass(frozen=True)
class MorphLayout:
    """Sub-shapes of one mesh in a vertex-major CSR layout (numpy, built once).

    num_points N; num_sub K (sub-shapes: primaries and in-betweens, null
    shapes excluded). sub_channel: (K,) int32 index of the blend shape (the
    mesh's ``skel:blendShapes`` order) each sub-shape belongs to.
    row_ptr: (N+1,) uint32; sub: (nnz,) uint32 sub-shape index per entry, or
    None where ``records`` hold it (:meth:`sub_index`);
    dpos: (nnz, 3) float32 point offsets; dnrm: (nnz, 3) float32 normal
    offsets or None (no shape has normalOffsets). knots: per blend shape with
    in-betweens, (channel, [(knot weight, sub index or -1 for rest)…] sorted).
    records: (nnz, 4) or, with normal offsets, (nnz, 8) float32 or None: the
    entries as :meth:`JaggedLayout.packed_entries` records of the CSR in point
    order, in whose memory ``dpos`` and ``dnrm`` are views (:func:`build_layout`
    fills them in place: the device table maps them, one copy of the offsets).
    """

    num_points: int
    num_sub: int
    sub_channel: np.ndarray
    row_ptr: np.ndarray
    sub: np.ndarray
    dpos: np.ndarray
    dnrm: np.ndarray | None
    knots: tuple
    records: np.ndarray | None = None

    @property
    def nnz(self) -> int:
        return int(self.dpos.shape[0])

    def sub_index(self) -> np.ndarray:
        """(nnz,) uint32 sub-shape index per entry: ``sub``, or read from the records
        (stored there as a float, exact below 2**24 sub-shapes)."""
        return self.sub if self.sub is not None else self.records[:, 3].astype(np.uint32)


def _stored_rows(off, noff) -> np.ndarray:
    """(M',) int32 indices of one sub-shape's non-zero offset rows (point or normal
    offsets), in stored order (int32: they are held for every sub-shape at once)."""
    # per component: numpy's any(axis=1) over rows of 3 runs an inner loop of 3 (slow)
    nz = (off[:, 0] != 0) | (off[:, 1] != 0) | (off[:, 2] != 0)
    if noff is not None:
        nz |= (noff[:, 0] != 0) | (noff[:, 1] != 0) | (noff[:, 2] != 0)
    return np.flatnonzero(nz).astype(np.int32)


def _rank_among_equal(points: np.ndarray) -> np.ndarray:
    """(M,) int64: how many earlier entries of ``points`` name the same point (0 for
    the first): the stored order of a shape's repeated pointIndices."""
    order = np.argsort(points, kind="stable")
    sorted_p = points[order]
    run_start = np.flatnonzero(np.r_[True, sorted_p[1:] != sorted_p[:-1]])
    first = np.repeat(run_start, np.diff(np.r_[run_start, points.size]))
    rank = np.empty(points.size, np.int64)
    rank[order] = np.arange(points.size) - first
    return rank


def build_layout(blend_shapes, num_points: int) -> MorphLayout:
    """CSR layout from :class:`rig.character.BlendShape` records (mesh order).

    Offsets of a dense shape (no pointIndices) are stored for every point;
    exact-zero offset rows are dropped (they contribute nothing). A point's row
    holds its entries by sub-shape, then (a point a shape lists twice) in stored
    order: a fixed summation order.

    Built in place, in two passes: the rows each sub-shape stores and their count
    per point, then every entry written straight to its slot of ``records``.
    Concatenating the shapes' pieces and sorting them took ~4 copies of every
    offset at once (the whole-process bake's high-water, 30 MB on the ICT head's
    636,521 stored offsets) and left the heap fragmented (28 MB more)."""
    N = num_points
    sub_channel, knots, subs = [], [], []  # subs: (point indices or None, offsets, normal offsets, rows)
    any_normals = any(bs.normal_offsets is not None or any(ib.normal_offsets is not None for ib in bs.inbetweens)
                      for bs in blend_shapes)

    def add(b, pidx, off, noff):
        sub_channel.append(b)
        subs.append((pidx, off, noff, _stored_rows(off, noff)))
        return len(sub_channel) - 1

    for b, bs in enumerate(blend_shapes):
        primary = add(b, bs.point_indices, bs.offsets, bs.normal_offsets)
        if bs.inbetweens:
            ks = [(0.0, -1), (1.0, primary)]
            for ib in bs.inbetweens:
                ks.append((float(ib.weight), add(b, bs.point_indices, ib.offsets, ib.normal_offsets)))
            ks.sort(key=lambda x: x[0])
            knots.append((b, tuple(ks)))

    counts = np.zeros(N, np.int64)
    repeats = []
    for pidx, _off, _noff, rows in subs:
        per_point = np.bincount(rows if pidx is None else pidx[rows], minlength=N)
        counts += per_point
        repeats.append(bool(per_point.max(initial=0) > 1))
    row_ptr = np.zeros(N + 1, np.uint32)
    np.cumsum(counts, out=row_ptr[1:])
    nnz = int(counts.sum())
    records = np.zeros((nnz, 8 if any_normals else 4), np.float32)
    sub = np.empty(nnz, np.uint32)
    cursor = row_ptr[:-1].astype(np.int64)  # the next free slot of each point's row
    # Whole records per slot: one item of 16 or 32 bytes each (a sub-shape's records
    # built contiguously, then scattered), where scattering the fields column by column
    # into the (nnz, 8) array cost 3 strided writes per entry (~45 % of build_layout).
    record = np.dtype((np.void, records.shape[1] * records.itemsize))
    slots = records.view(record).reshape(-1)
    for k, ((pidx, off, noff, rows), repeated) in enumerate(zip(subs, repeats)):
        points = rows if pidx is None else pidx[rows]
        slot = cursor[points] + (_rank_among_equal(points) if repeated else 0)
        cursor += np.bincount(points, minlength=N)
        every = rows.size == len(off)  # (every row stored: a dense shape's rows need no gather)
        block = np.zeros((rows.size, records.shape[1]), np.float32)
        block[:, 0:3] = off if every else off[rows]
        block[:, 3] = k
        if noff is not None:
            block[:, 4:7] = noff if every else noff[rows]
        slots[slot] = block.view(record).reshape(-1)
        sub[slot] = k
    return MorphLayout(num_points=N, num_sub=len(sub_channel), sub_channel=np.asarray(sub_channel, np.int32),
                       row_ptr=row_ptr, sub=sub, dpos=records[:, 0:3],
                       dnrm=records[:, 4:7] if any_normals else None, knots=tuple(knots), records=records)


def restrict_layout(layout: MorphLayout, active: np.ndarray) -> MorphLayout:
    """The CSR layout keeping only the entries of the sub-shapes where ``active``
    ((K,) bool) is set, in the same order (so sums over a point's row add the
    same terms in the same order, minus the dropped ones). Sub-shape indices
    are unchanged."""
    sub = layout.sub_index()
    keep = np.asarray(active, bool)[sub]
    point = np.repeat(np.arange(layout.num_points), np.diff(layout.row_ptr.astype(np.int64)))
    row_ptr = np.zeros(layout.num_points + 1, np.uint32)
    np.cumsum(np.bincount(point[keep], minlength=layout.num_points), out=row_ptr[1:])
    return MorphLayout(num_points=layout.num_points, num_sub=layout.num_sub, sub_channel=layout.sub_channel,
                       row_ptr=row_ptr, sub=sub[keep], dpos=np.ascontiguousarray(layout.dpos[keep]),
                       dnrm=None if layout.dnrm is None else np.ascontiguousarray(layout.dnrm[keep]),
                       knots=layout.knots)


def drop_inactive(subw: np.ndarray, num_sub: int) -> np.ndarray:
    """Zero, in place, the sub-shape weights that ``UsdSkelApplyBlendShape`` skips
    (``|w| < EPS``) in a blocked table from :func:`sub_shape_weights_blocked_np`
    (flat, K·Fb·B); returns the (K,) bool mask of sub-shapes with a non-zero
    weight in some frame of the batch."""
    w = subw.reshape(num_sub, -1)
    w[np.abs(w.astype(np.float64)) < EPS] = 0.0
    return np.any(w != 0.0, axis=1)


@dataclass(frozen=True)
class SubShapeTables:
    """Per sub-shape lookup tables for :func:`sub_shape_weights` (numpy, built once).

    channel: (K,) uint32 rig channel of each sub-shape. knot_offset / knot_count:
    (K,) uint32 — where the knots of its blend shape start in ``knots`` and how
    many there are (0: no in-betweens, the weight passes through).
    knot_pos: (K,) uint32 its own position among those knots. knots: (T,)
    float32 sorted knot weights per shape (rest 0 and primary 1 included).
    max_knots: the largest knot_count.
    """

    channel: np.ndarray
    knot_offset: np.ndarray
    knot_count: np.ndarray
    knot_pos: np.ndarray
    knots: np.ndarray
    max_knots: int

    @classmethod
    def build(cls, layout: MorphLayout, channel_of_shape) -> "SubShapeTables":
        """channel_of_shape: (B,) rig channel index of each of the mesh's blend shapes."""
        chan = np.asarray(channel_of_shape, np.int64)
        K = layout.num_sub
        ko = np.zeros(K, np.uint32)
        kc = np.zeros(K, np.uint32)
        kp = np.zeros(K, np.uint32)
        knots: list[float] = []
        for _b, ks in layout.knots:
            off = len(knots)
            knots += [x for x, _ in ks]
            for pos, (_x, sub) in enumerate(ks):
                if sub >= 0:
                    ko[sub], kc[sub], kp[sub] = off, len(ks), pos
        return cls(channel=chan[layout.sub_channel].astype(np.uint32) if K else np.zeros(0, np.uint32),
                   knot_offset=ko, knot_count=kc, knot_pos=kp,
                   knots=np.asarray(knots if knots else [0.0], np.float32),
                   max_knots=int(kc.max(initial=0)))

    def to_device(self) -> dict:
        return {"channel": UInt32(self.channel), "knot_offset": UInt32(self.knot_offset),
                "knot_count": UInt32(self.knot_count), "knot_pos": UInt32(self.knot_pos),
                "knots": Float(self.knots), "max_knots": self.max_knots}


def frame_blocking(num_frames: int) -> tuple[int, int]:
    """(B, Fb): frames per lane and lanes per point for F frames (B·Fb >= F).

    A lane carries B frames so that each stored offset is loaded once for B
    frames; frame ``f = i·Fb + fb`` for i < B. B is a power of two <= 16."""
    F = max(int(num_frames), 1)
    B = 1
    while B < 16 and 2 * B <= F:
        B *= 2
    return B, -(-F // B)


def sub_shape_weights(weights, num_frames: int, num_channels: int, tables: dict, B: int, Fb: int):
    """Sub-shape weights (UsdSkel's ComputeSubShapeWeights rule, see module doc), one kernel
    (the drjit route, for a Pose that carries derivatives).

    weights: flat Float (F·S), the Pose's blend-shape weights (``weights[f·S + c]``).
    tables: :meth:`SubShapeTables.to_device`. B, Fb: :func:`frame_blocking`.
    Returns flat Float (K·Fb·B) in the blocked layout the deformation kernel
    reads: ``out[k·(B·Fb) + f]`` is the weight of sub-shape k at frame
    ``i·Fb + fb`` (0 for padding frames >= F).
    """
    F, S = num_frames, num_channels
    K = dr.width(tables["channel"])
    lane = dr.arange(UInt32, K * Fb * B)
    k = lane // (Fb * B)
    f = lane - k * (Fb * B)
    active = f < F
    w = dr.gather(Float, weights, f * S + dr.gather(UInt32, tables["channel"], k), active)
    M = tables["max_knots"]
    if M == 0:
        return dr.select(active, w, 0.0)
    cnt = dr.gather(UInt32, tables["knot_count"], k)
    off = dr.gather(UInt32, tables["knot_offset"], k)
    pos = dr.gather(UInt32, tables["knot_pos"], k)
    has = cnt > 0
    knots = tables["knots"]
    count = dr.zeros(UInt32, K * Fb * B)  # number of knots <= w (std::upper_bound)
    for m in range(M):
        inside = has & (m < cnt)
        x = dr.gather(Float, knots, off + m, inside)
        count += dr.select(inside & (w >= x), 1, 0)
    top = dr.select(has, cnt - 2, 0)
    lower = dr.minimum(dr.select(count > 0, count - 1, 0), top)
    x_lo = dr.gather(Float, knots, off + lower, has)
    x_hi = dr.gather(Float, knots, off + lower + 1, has)
    delta = x_hi - x_lo
    alpha = (w - x_lo) / delta
    val = dr.select((pos == lower) & (dr.abs(alpha - 1.0) >= EPS), 1.0 - alpha, 0.0) + \
        dr.select((pos == lower + 1) & (dr.abs(alpha) >= EPS), alpha, 0.0)
    val = dr.select(delta > EPS, val, 0.0)
    return dr.select(active, dr.select(has, val, w), 0.0)


def sub_shape_weights_blocked_np(weights: np.ndarray, tables: SubShapeTables, B: int, Fb: int) -> np.ndarray:
    """numpy twin of :func:`sub_shape_weights` (same rule, same blocked layout),
    vectorised over (F, K); used when the Pose carries no derivatives.
    weights: (F, S) float32 rig channels. Returns flat float32 (K·Fb·B)."""
    w_all = np.asarray(weights, np.float32)
    F = w_all.shape[0]
    K = tables.channel.shape[0]
    w = w_all[:, tables.channel.astype(np.int64)]  # (F, K)
    if tables.max_knots:
        M = tables.max_knots
        cnt = tables.knot_count.astype(np.int64)
        has = cnt > 0
        m = np.arange(M)
        last = tables.knots.size - 1
        kidx = np.minimum(tables.knot_offset.astype(np.int64)[:, None] + m, last)
        knots = np.where(m < cnt[:, None], tables.knots[kidx], np.inf).astype(np.float32)  # (K, M)
        count = (w[:, :, None] >= knots[None]).sum(axis=2)
        top = np.where(has, cnt - 2, 0)
        lower = np.minimum(np.maximum(count - 1, 0), top[None])
        off = tables.knot_offset.astype(np.int64)[None]
        x_lo = tables.knots[np.minimum(off + lower, last)]
        x_hi = tables.knots[np.minimum(off + lower + 1, last)]
        delta = (x_hi - x_lo).astype(np.float32)
        with np.errstate(divide="ignore", invalid="ignore"):
            alpha = ((w - x_lo) / delta).astype(np.float32)
        pos = tables.knot_pos.astype(np.int64)[None]
        val = np.where((pos == lower) & (np.abs(alpha - 1.0) >= EPS), 1.0 - alpha, 0.0) + \
            np.where((pos == lower + 1) & (np.abs(alpha) >= EPS), alpha, 0.0)
        val = np.where(delta > EPS, val, 0.0)
        w = np.where(has[None], val, w).astype(np.float32)
    out = np.zeros((K, B * Fb), np.float32)  # [k, f], frames padded to B·Fb
    out[:, :F] = w.T
    return np.ascontiguousarray(out.reshape(-1))


@dataclass(frozen=True)
class JaggedLayout:
    """The CSR table re-stored as *jagged diagonals* (JDS), structure of arrays.

    Points are sorted by row length, longest first (``order``: sorted
    position -> point). The k-th entry of every point whose row is longer than
    k is stored at ``col_ptr[k] + position``: SIMD lanes of neighbouring
    positions read neighbouring memory at every step, and walk rows of
    (almost) equal length together. On the host each field is its own array
    (SoA); on the device (:meth:`to_device`) the entries are 4- or 8-float records
    (:meth:`packed_entries`), read with one packet gather or one gather per float.

    order: (N,) uint32; length: (N,) uint32 row length per sorted position;
    col_ptr: (L,) uint32; sub: (nnz,) uint32 sub-shape index;
    dpos: (3, nnz) float32; dnrm: (3, nnz) float32 or None.
    """

    order: np.ndarray
    length: np.ndarray
    col_ptr: np.ndarray
    sub: np.ndarray
    dpos: np.ndarray
    dnrm: np.ndarray | None

    csr: bool = False

    @classmethod
    def build(cls, layout: MorphLayout, with_normals: bool, sort: bool = True) -> "JaggedLayout":
        """sort=True: jagged diagonals (best when neighbouring lanes are different
        points, F = 1). sort=False: plain CSR in point order (``col_ptr`` is then
        ``row_ptr``), best when the lanes of one point are neighbours (F > 1):
        rows are contiguous and outputs are written in point order."""
        N = layout.num_points
        row_len = np.diff(layout.row_ptr.astype(np.int64))
        if not sort:  # (transposed views, not copies: packed_entries reads them once)
            dnrm = None
            if with_normals:
                dnrm = (layout.dnrm if layout.dnrm is not None else np.zeros_like(layout.dpos)).T
            return cls(order=np.arange(N, dtype=np.uint32), length=row_len.astype(np.uint32),
                       col_ptr=layout.row_ptr.astype(np.uint32, copy=False),
                       sub=layout.sub_index().astype(np.uint32, copy=False), dpos=layout.dpos.T, dnrm=dnrm, csr=True)
        order = np.argsort(-row_len, kind="stable")
        length = row_len[order]
        L = int(length.max(initial=0))
        counts = np.array([(length > k).sum() for k in range(L)], np.int64)
        col_ptr = np.zeros(max(L, 1), np.int64)
        col_ptr[1:L] = np.cumsum(counts)[:-1]
        # entry k of the CSR row of point order[e] goes to col_ptr[k] + e
        start = layout.row_ptr.astype(np.int64)[order]
        pos = np.repeat(np.arange(N), length)
        k = np.arange(layout.nnz) - np.repeat(np.cumsum(length) - length, length)
        src = start[pos] + k
        dst = col_ptr[k] + pos
        perm = np.empty(layout.nnz, np.int64)
        perm[dst] = src
        dnrm = None
        if with_normals:
            src_n = layout.dnrm if layout.dnrm is not None else np.zeros_like(layout.dpos)
            dnrm = np.ascontiguousarray(src_n[perm].T)
        return cls(order=order.astype(np.uint32), length=length.astype(np.uint32),
                   col_ptr=col_ptr.astype(np.uint32), sub=layout.sub_index()[perm].astype(np.uint32),
                   dpos=np.ascontiguousarray(layout.dpos[perm].T), dnrm=dnrm)

    def packed_entries(self) -> np.ndarray:
        """The entries as records for packet gathers: flat float32, per entry
        ``(dx, dy, dz, sub)`` then, with normal offsets, ``(nx, ny, nz, 0)``
        (sub stored as a float: exact below 2**24 sub-shapes)."""
        rec = np.zeros((self.sub.shape[0], 4 if self.dnrm is None else 8), np.float32)
        rec[:, 0:3] = self.dpos.T
        rec[:, 3] = self.sub
        if self.dnrm is not None:
            rec[:, 4:7] = self.dnrm.T
        return rec.reshape(-1)

    def to_device(self, records: np.ndarray | None = None) -> dict:
        """The table on the device: the entries only as :meth:`packed_entries` records
        (``records``, if the caller made them already), which both of
        :func:`accumulate_blocked`'s walks read (a second, per-field copy of them was
        10 MB more on the ICT head's 369,331 stored offsets)."""
        if records is None:
            records = self.packed_entries()
        return {"order": UInt32(self.order), "length": UInt32(self.length), "col_ptr": UInt32(self.col_ptr),
                "csr": self.csr, "entries": Float(records), "with_normals": self.dnrm is not None}


def csr_table(layout: MorphLayout, with_normals: bool) -> dict:
    """The device table of ``layout`` as a CSR in point order
    (``JaggedLayout.build(layout, with_normals, sort=False).to_device()``), mapping the
    layout's own :attr:`MorphLayout.records` where they are the records it would pack
    (then the host layout and the device read one copy of the offsets)."""
    jagged = JaggedLayout.build(layout, with_normals, sort=False)
    rec = layout.records
    if rec is None or rec.shape[1] != (8 if with_normals else 4):
        return jagged.to_device()  # (normal offsets on a mesh without normals: 4-float records)
    return jagged.to_device(rec.reshape(-1))


def interleave_frames_np(subw: np.ndarray, num_sub: int, B: int, Fb: int) -> np.ndarray:
    """The blocked weights of :func:`sub_shape_weights_blocked_np` (``[k, i·Fb + fb]``)
    re-ordered so that a lane's B frames are adjacent: ``[k, fb·B + i]`` (flat
    float32), the layout :func:`accumulate_blocked` reads with ``interleaved=True``
    in one packet gather per entry instead of B scalar gathers."""
    w = np.asarray(subw, np.float32).reshape(num_sub, B, Fb)
    return np.ascontiguousarray(w.transpose(0, 2, 1)).reshape(-1)


def _gather_frames(subw, s, fb, Fb, B: int, active):
    """The B weights of sub-shape ``s`` for lane ``fb`` from the interleaved layout
    (:func:`interleave_frames_np`), as packet gathers of 16, 4 or 2 floats."""
    at = s * Fb + fb  # the lane's record of B floats
    if B == 16:
        m = dr.gather(jit.Matrix4f, subw, at, active)
        return [m[r][c] for r in range(4) for c in range(4)]
    if B >= 4:
        out = []
        for c in range(B // 4):
            v = dr.gather(jit.Array4f, subw, at * (B // 4) + c, active)
            out += [v[0], v[1], v[2], v[3]]
        return out
    if B == 2:
        v = dr.gather(jit.Array2f, subw, at, active)
        return [v[0], v[1]]
    return [dr.gather(Float, subw, at, active)]


UNROLL = 2  # entries per morph-loop step: two independent gather chains in flight


def accumulate_blocked(position, fb, Fb, B: int, jagged: dict, subw, P, Q=None, interleaved: bool = False):
    """Inside the deformation kernel: ``P[i] += Σ w(i) Δ`` (and ``Q[i] += Σ w(i) Δn``)
    over the stored offsets of the point at sorted ``position`` for the lane's
    B frames (``f = i·Fb + fb``).

    position, fb: UInt32 lanes; Fb: int or opaque UInt32. jagged:
    :meth:`JaggedLayout.to_device`. subw: :func:`sub_shape_weights` output, or
    with ``interleaved`` its :func:`interleave_frames_np` re-ordering (then the
    entries and the weights are read with packet gathers: same terms, same sums).
    P, Q: lists of B Array3f (mesh rest space), Q may be None (no normal
    offsets). Returns (P, Q). A symbolic drjit loop taking ``UNROLL`` entries
    per step (masked), so that independent loads overlap; each offset is
    loaded once and used for B frames.
    """
    length = dr.gather(UInt32, jagged["length"], position)
    col_ptr = jagged["col_ptr"]
    row_start = dr.gather(UInt32, col_ptr, position) if jagged["csr"] else None
    want_q = Q is not None and jagged["with_normals"]
    entries = jagged["entries"]
    records = 2 if jagged["with_normals"] else 1  # Array4f records per entry

    def weights_of(s, active):
        # subw is [k, f] with f = i·Fb + fb: for each i, the lanes of one point
        # (consecutive fb) read consecutive floats.
        base = s * (Fb * B) + fb
        return [dr.gather(Float, subw, base + i * Fb, active) for i in range(B)]

    def body(k, P, Q):
        for u in range(UNROLL):
            ku = k + u
            active = ku < length
            if row_start is not None:
                idx = row_start + ku
            else:
                idx = dr.gather(UInt32, col_ptr, ku, active) + position
            if interleaved:
                e = dr.gather(jit.Array4f, entries, idx * records, active)
                s = UInt32(e[3])
                d = jit.Array3f(e[0], e[1], e[2])
                ws = _gather_frames(subw, s, fb, Fb, B, active)
            else:  # the same records, one gather per float
                base = idx * (4 * records)
                s = UInt32(dr.gather(Float, entries, base + 3, active))
                d = jit.Array3f(*[dr.gather(Float, entries, base + c, active) for c in range(3)])
                ws = weights_of(s, active)  # 0 where inactive
            P = [dr.fma(d, ws[i], P[i]) for i in range(B)]
            if want_q:
                if interleaved:
                    en = dr.gather(jit.Array4f, entries, idx * records + 1, active)
                    dn = jit.Array3f(en[0], en[1], en[2])
                else:
                    dn = jit.Array3f(*[dr.gather(Float, entries, base + 4 + c, active) for c in range(3)])
                Q = [dr.fma(dn, ws[i], Q[i]) for i in range(B)]
        return k + UNROLL, P, Q

    _k, P, Q2 = dr.while_loop((dr.zeros(UInt32, dr.width(position)), P, Q if want_q else []),
                              lambda k, P, Q: k < length, body, labels=("k", "P", "Q"), label="morph")
    return P, (Q2 if want_q else Q)


def sub_shape_weights_np(weights: np.ndarray, layout: MorphLayout) -> np.ndarray:
    """numpy reference of :func:`sub_shape_weights` (one loop per shape/knot,
    float32 like UsdSkel). weights: (F, B). Returns (F, K) float32."""
    w = np.asarray(weights, np.float32)
    out = w[:, layout.sub_channel].copy() if layout.num_sub else np.zeros((w.shape[0], 0), np.float32)
    for b, ks in layout.knots:
        xs = np.array([x for x, _ in ks], np.float32)
        for f in range(w.shape[0]):
            x = w[f, b]
            it = int(np.searchsorted(xs, x, side="right"))
            lo = min(max(it - 1, 0), len(xs) - 2)
            delta = np.float32(xs[lo + 1] - xs[lo])
            for _x, sub in ks:
                if sub >= 0:
                    out[f, sub] = 0.0
            if delta <= EPS:
                continue
            alpha = np.float32((x - xs[lo]) / delta)
            if ks[lo][1] >= 0 and abs(alpha - 1.0) >= EPS:
                out[f, ks[lo][1]] = 1.0 - alpha
            if ks[lo + 1][1] >= 0 and abs(alpha) >= EPS:
                out[f, ks[lo + 1][1]] = alpha
    return out


def apply_morph_np(rest: np.ndarray, layout: MorphLayout, subw: np.ndarray, normals: bool = False):
    """numpy reference: rest (N, 3) + Σ subw Δ -> (F, N, 3) float32 (float64 sums)."""
    F = subw.shape[0]
    point = np.repeat(np.arange(layout.num_points), np.diff(layout.row_ptr.astype(np.int64)))
    delta = layout.dnrm if normals else layout.dpos
    out = np.broadcast_to(rest.astype(np.float64), (F,) + rest.shape).copy()
    if delta is None or layout.nnz == 0:
        return out.astype(np.float32)
    contrib = subw[:, layout.sub_index().astype(np.int64)][..., None] * delta[None].astype(np.float64)
    for f in range(F):
        np.add.at(out[f], point, contrib[f])
    return out.astype(np.float32)


__all__ = ["MorphLayout", "SubShapeTables", "build_layout", "csr_table", "restrict_layout", "drop_inactive", "frame_blocking", "sub_shape_weights",
           "sub_shape_weights_np", "sub_shape_weights_blocked_np", "JaggedLayout", "accumulate_blocked", "apply_morph_np", "EPS"]
