"""The per-frame skin maps at film resolution in one pass: static texels once, dynamic fields coarse.

:func:`shading.maps.blend_frame` (the reference) rasterises blush, wrinkle and strain at
every texel and then blends map by map, each map a gather of interleaved base maps and a
scatter of its result: some 45 gathers and scatters per texel, which on the LLVM backend
are one memory access per lane each. Here the frame is split by what changes:

* **static, built once** (:meth:`FusedMaps.build`; :func:`static_arrays`): planar
  ``Float16`` arrays, one per quantity, read with contiguous loads — the albedo's
  per-channel ``shade``, its appearance-table row (the melanin's nearest) and base blood
  column ``y0`` (:mod:`shading.skin_spectral`), the base (pore) normal's height gradient
  ``g = −n.xy / n.z``, the wrinkle normal's ``xy``, the base roughness and its wrinkle
  delta: 11 × 2 bytes a texel;
* **dynamic, per frame, coarse** (:meth:`FusedMaps.coarse_fields`): the per-vertex blush,
  wrinkle and strain are smooth over each triangle, so they are rasterised on a
  :attr:`FusedMaps.mask_layout` of ``L × L`` texels (:func:`mask_resolution`: 1024² for
  4096² maps; the same faces and tile), and the strain's slope matrix ``U^-p``
  (:func:`shading.maps.strain_normal`) is formed there; the five fields packed into one
  UInt64 per coarse texel (12 bits each);
* **one combine kernel** over runs of :func:`run_length` texels (8 at film resolution,
  :data:`MAX_RUN`): a run is part of one row, inside one coarse texel or spanning whole
  ones, so it takes its coarse words with one (packet) gather and decodes the fields and the
  blush's blood factor once per coarse texel; per texel the table row (one gather of a packed
  pair of entries), the normal strained and whiteout-blended in closed form, written in the
  layout Mitsuba's bitmaps hold (albedo times an optional gain, the normal encoded
  ``0.5 n + 0.5``, roughness (R, R, 1)). The statics stay texel-major (one array a quantity);
  a lane reads its run of each with one packet load, and writes each map's 3B (B) floats as
  3 (1) packet stores of B floats, the same bits as one lane per texel. (AVX2 has no vector
  scatter: one lane per texel wrote every float with a scalar store.)

The albedo with blush m is ``base · T(i*, y0 √(1 + gain m)) / T(i*, y0)`` with ``base`` the
texture set's own albedo and ``i*`` the melanin's nearest table row, so ``m = 0`` gives the
base and the blush's relative change is the table's at that row (the reference
interpolates the two rows: ≤ 1.5e-3 apart over the skin's range at full blush). Fear's
pallor p lowers the same blood: the packed field holds the signed blush m' with
``1 + gain · m' = (1 + gain · m)(1 − loss · p)`` (:func:`blood_blush`).

Departures from the reference, held to bounds by ``tests/test_fused_maps.py``: the fields
are the nearest coarse texel's (their change over half a coarse texel; along the charts'
borders, a coarse texel outside the chart holds its padding); the packing (12-bit fields,
11/11/10-bit table) and the float16 statics; a texel with mask 0 is the base to float16
rounding, not bit for bit. The masks handed out are the coarse ones (``L × L``; the AOVs
look them up through :attr:`FusedMaps.mask_layout`).

:func:`frame_np` is the same work in NumPy (``facerender bench maps``' peer).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from rig.backend import Array3f, Float, Int32, TensorXf, UInt32, dr
from rig.backend import jit

ArrayXf, Float16, UInt64 = jit.ArrayXf, jit.Float16, jit.UInt64
from shading.maps import FLUSH_BLOOD_GAIN, PALLOR_BLOOD_LOSS, STRAIN_DETAIL_POWER, _check_values, eigen_powers
from shading.uv_layout import EMPTY
from shading.uv_layout import UVLayout

#: fixed-point fields of the packed coarse word (a UInt64: five 12-bit fields, value =
#: lo + q / 4095 · (hi − lo)), in bit order
BLUSH_RANGE = (-1.0, 1.0)  # signed: room for a pallor (negative blush)
WRINKLE_RANGE = (0.0, 1.0)
SLOPE_SCALE_RANGE = (0.0, 8.0)  # the diagonal of U^-p (8: a compression to 1/16 of the area)
SLOPE_SHEAR_RANGE = (-4.0, 4.0)  # its off-diagonal
FIELD_BITS = 12
_Q = float((1 << FIELD_BITS) - 1)
#: the appearance table packed per entry in 32 bits (R, G: 11 bits, B: 10 bits, albedo in
#: [0, 1]); each UInt64 holds entries (i, j) and (i, j + 1), so a bilinear lookup is two gathers
TABLE_BITS = (11, 11, 10)
COARSE_FACTOR = 4  # fine texels per coarse texel and side, at film resolution
MIN_MASK_RESOLUTION = 512  # below this the fields are rasterised at the maps' own resolution
#: fine texels per combine lane at most (module docstring): a lane's packet loads and stores
#: hold up to 8 values (Dr.Jit's LLVM packet width). At 4096² on the 2-core machine, 8 a lane
#: against one: `bench maps --runs 1` (figures in the README's Benchmarks)
MAX_RUN = 8
PACKET_MAX = 8
RECORD = 8  # floats a vertex's record holds in the coarse pass: blush, wrinkle, (pallor), (C), padding
NO_CONFLICTS = dr.ReduceMode.NoConflicts  # a run's stores touch disjoint floats: one kernel for all


def mask_resolution(resolution: int) -> int:
    """Coarse side L for maps of side R: R / :data:`COARSE_FACTOR`, but not below
    :data:`MIN_MASK_RESOLUTION`; R itself where that does not divide R."""
    R = int(resolution)
    L = min(R, max(MIN_MASK_RESOLUTION, R // COARSE_FACTOR))
    return L if R % L == 0 else R


def run_length(resolution: int, mask_res: int, max_run: int = MAX_RUN) -> int:
    """Texels per combine lane B for maps of side R over coarse fields of side L (L divides R):
    the largest power of two up to ``max_run`` (and :data:`PACKET_MAX`) that divides R (a run
    stays in its row) and divides, or is a multiple of, R / L (a run stays in one coarse texel
    or covers whole ones)."""
    R, k = int(resolution), int(resolution) // int(mask_res)
    cap = min(max(int(max_run), 1), PACKET_MAX)
    return max(b for b in (1, 2, 4, 8) if b <= cap and R % b == 0 and (k % b == 0 or b % k == 0))


def _quantise(v, lo: float, hi: float):
    return UInt64(UInt32(dr.round(dr.clip((v - lo) * (_Q / (hi - lo)), 0.0, _Q))))


def _field(word, k: int, lo: float, hi: float):
    """Field k of a packed coarse word, dequantised (Float). (Through Int32: AVX2 converts
    signed integers to float in one instruction, unsigned ones in several.)"""
    return dr.fma(Float(Int32(UInt32((word >> (k * FIELD_BITS)) & int(_Q)))), (hi - lo) / _Q, lo)


_FIELDS = (BLUSH_RANGE, WRINKLE_RANGE, SLOPE_SCALE_RANGE, SLOPE_SHEAR_RANGE, SLOPE_SCALE_RANGE)


def slope_matrix(cuu, cuv, cvv, power: float = STRAIN_DETAIL_POWER):
    """``U^-p`` (m_uu, m_uv, m_vv) of the right Cauchy–Green tensor C = (Cuu, Cuv, Cvv)
    (drjit Floats), by the spectral projector of :func:`shading.maps.strain_normal`."""
    cuu, cvv = dr.maximum(cuu, 1e-4), dr.maximum(cvv, 1e-4)
    mean = 0.5 * (cuu + cvv)
    r = dr.sqrt(dr.maximum(dr.square(0.5 * (cuu - cvv)) + cuv * cuv, 0.0))
    lam1, lam2 = dr.maximum(mean + r, 1e-4), dr.maximum(mean - r, 1e-4)
    s1, s2 = eigen_powers(lam1, power), eigen_powers(lam2, power)
    k = dr.select(lam1 - lam2 > 1e-6, (s1 - s2) / (lam1 - lam2), 0.0)
    return dr.fma(k, cuu - lam2, s2), k * cuv, dr.fma(k, cvv - lam2, s2)


@dataclass(frozen=True, eq=False)
class FusedMaps:
    """One skin group's per-frame maps (module docstring); build once, call :meth:`frame`.

    layout: the maps' :class:`UVLayout` (R × R); mask_layout: the coarse one (L × L);
    static: device ``Float16`` arrays (R²,) by name (:func:`static_arrays`; :meth:`static_map`
    gives one back as an image); run: B, the texels one combine lane computes
    (:func:`run_length`); mode: ``"blood"`` (appearance model: blush raises the blood)
    or ``"tint"`` (blush multiplies the albedo by ``tint``); gain: (3,) factor on the albedo
    handed out (folded into the static ``shade``); encode_normal: hand out ``0.5 n + 0.5``
    (Mitsuba's normalmap) instead of n."""

    layout: UVLayout
    mask_layout: UVLayout
    static: dict
    mode: str
    tint: tuple
    gain: tuple
    encode_normal: bool
    run: int = 1
    flush_gain: float = FLUSH_BLOOD_GAIN

    @classmethod
    def build(cls, mesh, layout: UVLayout, maps: dict, tint=(1.0, 1.0, 1.0), gain=None,
              encode_normal: bool = True, mask_res: int | None = None, max_run: int = MAX_RUN) -> "FusedMaps":
        """From the NumPy base maps by name (:meth:`shading.skin_textures.SkinMaps.arrays`:
        ``albedo``, ``normal``, ``wrinkle_normal``, ``roughness``, ``wrinkle_roughness``, and
        ``melanin``, ``blood``, ``shade`` with the appearance model) of ``layout`` on ``mesh``;
        mask_res: the coarse side L (default :func:`mask_resolution`); max_run: the most texels
        a combine lane computes (:func:`run_length`; 1: one lane per texel, the same maps)."""
        R = layout.resolution
        L = mask_resolution(R) if mask_res is None else int(mask_res)
        if L < 1 or R % L:
            raise ValueError(f"{layout.source}: the coarse resolution {L} must divide the maps' {R}")
        # the coarse padding reaches past the fine one by a coarse texel (the bilinear footprint)
        pad = max(2, -(-layout.pad_texels * L // R) + 1)
        coarse = layout if L == R else UVLayout.build(mesh, L, faces=layout.faces, tile=layout.tile, pad_texels=pad)
        gain = np.ones(3) if gain is None else np.asarray(gain, np.float64).reshape(3)
        arrays = static_arrays(maps, gain)
        static = {k: Float16(Float(np.asarray(v, np.float32).ravel())) for k, v in arrays.items()}
        dr.eval(static)
        mode = "blood" if "lut_row" in arrays else "tint"
        return cls(layout=layout, mask_layout=coarse, static=static, mode=mode,
                   tint=tuple(float(c) for c in np.asarray(tint, np.float64).reshape(3)),
                   gain=tuple(float(c) for c in gain), encode_normal=encode_normal,
                   run=run_length(R, L, max_run))

    @property
    def resolution(self) -> int:
        return self.layout.resolution

    def static_map(self, name: str) -> np.ndarray:
        """Static input ``name`` as the combine reads it (float16 values): (R, R) float32."""
        return np.asarray(Float(self.static[name]), np.float32).reshape(self.resolution, self.resolution)

    def coarse_fields(self, blush, wrinkle, strain=None, pallor=None):
        """One frame's coarse fields: (blush_mask, wrinkle_mask, word), (L²,) each: the masks
        (Float, [0, 1]) and the packed UInt64 (blood, wrinkle, m_uu, m_uv, m_vv) per coarse
        texel (module docstring). blush, wrinkle: (N,) per-vertex values; strain: (3N,) Float
        ``(Cuu, Cuv, Cvv)`` per vertex (:func:`rig.strain.vertex_strain`) or None (at rest);
        pallor: (N,) per-vertex values or None. The first field is the blush that gives the
        blood of blush and pallor together (:func:`blood_blush`), signed."""
        lay = self.mask_layout
        n = lay.num_points
        per_vertex = [_check_values(blush, n, "blush")[0], _check_values(wrinkle, n, "wrinkle")[0]]
        with_pallor = pallor is not None and self.mode == "blood"  # a tint (no appearance model) has no pallor
        if with_pallor:
            per_vertex.append(_check_values(pallor, n, "pallor")[0])
        if strain is not None:
            per_vertex += [dr.gather(Float, strain, dr.arange(UInt32, n) * 3 + c) for c in range(3)]
        texel, active = _interpolate_records(lay, _vertex_records(per_vertex), len(per_vertex))
        mb, mw = dr.clip(texel[0], 0.0, 1.0), dr.clip(texel[1], 0.0, 1.0)
        blood = blood_blush(mb, dr.clip(texel[2], 0.0, 1.0), self.flush_gain) if with_pallor else mb
        m = (Float(1.0), Float(0.0), Float(1.0))
        if strain is not None:  # (1, 0, 1) outside the charts, as shading.maps.bake_strain
            m = slope_matrix(*(dr.select(active, c, 1.0 if i != 1 else 0.0) for i, c in enumerate(texel[-3:])))
        word = UInt64(0)
        for k, (v, rng) in enumerate(zip((blood, mw, *m), _FIELDS)):
            word |= _quantise(v, *rng) << (k * FIELD_BITS)
        return mb, mw, word + dr.zeros(UInt64, dr.width(mb))

    def frame(self, blush, wrinkle, strain=None, pallor=None) -> dict:
        """One frame's maps (module docstring), evaluated: ``albedo`` (R, R, 3), ``normal``
        (R, R, 3), ``roughness`` (R, R, 1), ``blush_mask``, ``wrinkle_mask`` (L, L)."""
        L, R, B = self.mask_layout.resolution, self.resolution, self.run
        mb, mw, word = self.coarse_fields(blush, wrinkle, strain, pallor)
        dr.eval(mb, mw, word)  # the coarse pass: L² lanes
        lane = dr.arange(UInt32, R * R // B)
        fields = _run_fields(word, lane * B, L, R, B)  # per coarse texel of the run
        factors = [self._blush_factor(f[0]) for f in fields]
        statics = _run_statics(self.static, lane, B)
        albedo, normal, rough = [], [], []
        for j in range(B):
            c = j * len(fields) // B  # the run's coarse texel holding texel j
            wrinkle_f, m = fields[c][1], fields[c][2:]
            s = {name: values[j] for name, values in statics.items()}
            n = _normal(s, wrinkle_f, *m)
            albedo += list(self._albedo(s, factors[c]))
            normal += list(dr.fma(n, 0.5, 0.5) if self.encode_normal else n)
            rough.append(dr.clip(dr.fma(wrinkle_f, s["wrinkle_roughness"], s["roughness"]), 0.0, 1.0))
        out_a, out_n, out_r = dr.empty(Float, 3 * R * R), dr.empty(Float, 3 * R * R), dr.empty(Float, R * R)
        for target, values in ((out_a, albedo), (out_n, normal), (out_r, rough)):
            _store_run(target, values, lane, B)
        out = {"albedo": TensorXf(out_a, (R, R, 3)), "normal": TensorXf(out_n, (R, R, 3)),
               "roughness": TensorXf(out_r, (R, R, 1)),
               "blush_mask": TensorXf(mb, (L, L)), "wrinkle_mask": TensorXf(mw, (L, L))}
        dr.eval(out["albedo"], out["normal"], out["roughness"])  # the combine: one kernel, R² / B lanes
        return out

    def _blush_factor(self, blush):
        """What the albedo needs of the coarse blush, once per run: the tint's per-channel
        factor, or the blood column's ``√(1 + gain m)``."""
        if self.mode == "tint":
            m = dr.clip(blush, 0.0, 1.0)
            return Array3f(*(dr.fma(m, c - 1.0, 1.0) for c in self.tint))
        return dr.sqrt(dr.maximum(dr.fma(blush, self.flush_gain, 1.0), 0.0))

    def _albedo(self, s: dict, factor) -> Array3f:
        shade = Array3f(s["shade_r"], s["shade_g"], s["shade_b"])
        if self.mode == "tint":
            return shade * factor
        return shade * _table_row(s["lut_row"], s["lut_y0"] * factor)


def _vertex_records(values: list) -> Float:
    """The per-vertex values (Floats (N,) each) side by side, :data:`RECORD` floats a vertex
    (zeros after them), so the coarse pass reads a triangle corner's with one packet load."""
    n = dr.width(values[0])
    records = dr.empty(Float, RECORD * n)
    dr.scatter(records, ArrayXf(values + [Float(0.0)] * (RECORD - len(values))), dr.arange(UInt32, n))
    return records


def _interpolate_records(layout: UVLayout, records: Float, count: int):
    """The first ``count`` values of the vertex records interpolated at every texel of
    ``layout`` (as :func:`shading.maps._interpolate`: ``v0 + w1 (v1 − v0) + w2 (v2 − v0)``,
    0 at empty texels), unclamped: (list of Floats, the texels' active mask)."""
    i0, i1, i2, w1, w2 = layout.i0, layout.i1, layout.i2, layout.w1, layout.w2
    active = i0 != int(EMPTY)
    n = dr.width(i0)
    v0, v1, v2 = (dr.gather(ArrayXf, records, i, active, shape=(RECORD, n)) for i in (i0, i1, i2))
    return [dr.fma(w1, v1[q] - v0[q], dr.fma(w2, v2[q] - v0[q], v0[q])) for q in range(count)], active


def blood_blush(blush, pallor, gain: float):
    """The signed blush m' whose blood ``1 + gain · m'`` is blush's and pallor's together,
    ``(1 + gain · m)(1 − loss · p)`` (:func:`shading.maps.blend_albedo_blood`): in
    [−loss/gain, 1] for m, p in [0, 1], inside :data:`BLUSH_RANGE`. Dr.Jit or NumPy arrays."""
    return ((1.0 + gain * blush) * (1.0 - PALLOR_BLOOD_LOSS * pallor) - 1.0) / gain


def _run_fields(word, texel, L: int, R: int, B: int) -> list:
    """The coarse words' fields for runs of B texels starting at fine texels ``texel`` (UInt32),
    from the coarse texel containing each texel's centre (R a multiple of L; a run inside one
    coarse texel or covering whole ones, :func:`run_length`): one (blush, wrinkle, m_uu, m_uv,
    m_vv) tuple of Floats per coarse texel the run covers, read with one (packet) gather."""
    row = texel // R
    col = texel - row * R
    k = R // L
    first = (row // k) * L + col // k
    count = max(B // k, 1)
    if count == 1:
        words = [dr.gather(UInt64, word, first)]
    else:  # (first is a multiple of count: the run starts a row and a whole coarse texel)
        words = list(dr.gather(jit.ArrayXu64, word, first // count, shape=(count, dr.width(texel))))
    return [tuple(_field(q, i, *rng) for i, rng in enumerate(_FIELDS)) for q in words]


def _run_statics(static: dict, lane, B: int) -> dict:
    """Each static array's values at the B texels of every lane's run (lists of B Floats by
    name): one packet load a lane (B contiguous float16s); with B = 1 the arrays themselves."""
    if B == 1:
        return {name: [Float(v)] for name, v in static.items()}
    n = dr.width(lane)
    return {name: [Float(x) for x in dr.gather(jit.ArrayXf16, v, lane, shape=(B, n))] for name, v in static.items()}


def _store_run(target, values: list, lane, B: int) -> None:
    """Write a map's values of every lane's run (channel-interleaved, texel by texel: C · B
    Floats) into ``target``: lane l's floats go to [C·B·l, C·B·(l + 1)), as C packet stores of
    B floats (one scatter of C with B = 1). Another scatter into a target with a pending one
    would end the kernel there, unless told that the writes do not overlap."""
    if B == 1:
        dr.scatter(target, ArrayXf(values), lane)
        return
    C = len(values) // B
    for p in range(C):
        dr.scatter(target, ArrayXf(values[p * B:(p + 1) * B]), lane * C + p, mode=NO_CONFLICTS)


_TABLE: dict = {}


def packed_table() -> np.ndarray:
    """(LUT_MELANIN · LUT_BLOOD,) uint64: the appearance table's entries (i, j) and (i, j + 1)
    (the last column repeated), each 32 bits of fixed-point RGB (:data:`TABLE_BITS`)."""
    from shading.skin_spectral import appearance_lut

    lut = np.clip(appearance_lut().astype(np.float64), 0.0, 1.0)
    q = [np.round(lut[..., c] * ((1 << b) - 1)).astype(np.uint64) for c, b in enumerate(TABLE_BITS)]
    entry = q[0] | (q[1] << np.uint64(TABLE_BITS[0])) | (q[2] << np.uint64(TABLE_BITS[0] + TABLE_BITS[1]))
    nxt = np.concatenate([entry[:, 1:], entry[:, -1:]], axis=1)
    return (entry | (nxt << np.uint64(32))).ravel()


def unpacked_table() -> np.ndarray:
    """(LUT_MELANIN, LUT_BLOOD, 3) float64: the table as :func:`packed_table` holds it."""
    from shading.skin_spectral import LUT_BLOOD, LUT_MELANIN

    e = packed_table() & np.uint64(0xFFFFFFFF)
    b0, b1, b2 = TABLE_BITS
    rgb = [(e & np.uint64((1 << b0) - 1)) / ((1 << b0) - 1),
           ((e >> np.uint64(b0)) & np.uint64((1 << b1) - 1)) / ((1 << b1) - 1),
           (e >> np.uint64(b0 + b1)) / ((1 << b2) - 1)]
    return np.stack(rgb, -1).astype(np.float64).reshape(LUT_MELANIN, LUT_BLOOD, 3)


def table_row_np(row: np.ndarray, y: np.ndarray) -> np.ndarray:
    """NumPy :func:`_table_row`: (...) rows and columns → (..., 3) float32."""
    from shading.skin_spectral import LUT_BLOOD

    t = unpacked_table()
    i = np.asarray(row).astype(np.int64)
    y = np.minimum(np.asarray(y, np.float32), np.float32(LUT_BLOOD - 1))
    j = np.minimum(y.astype(np.int64), LUT_BLOOD - 2)
    f = (y - j.astype(np.float32))[..., None]
    return (t[i, j] * (1 - f) + t[i, j + 1] * f).astype(np.float32)


def _unpack_entry(e) -> Array3f:
    """A packed table entry (UInt32) as RGB; through Int32, as :func:`_field`."""
    b0, b1, b2 = TABLE_BITS
    e = Int32(e)  # (32 bits of fields, the top one 10 bits wide: its sign bit masked off below)
    return Array3f(Float(e & ((1 << b0) - 1)) * (1.0 / ((1 << b0) - 1)),
                   Float((e >> b0) & ((1 << b1) - 1)) * (1.0 / ((1 << b1) - 1)),
                   Float((e >> (b0 + b1)) & ((1 << b2) - 1)) * (1.0 / ((1 << b2) - 1)))


def _table_row(row, y) -> Array3f:
    """Row ``row`` (a Float holding an integer) of the packed appearance table, linearly at
    the continuous column ``y``: one gather."""
    from shading.skin_spectral import LUT_BLOOD

    table = _TABLE.get("table")
    if table is None:
        table = _TABLE["table"] = UInt64(packed_table())
    y = dr.minimum(y, LUT_BLOOD - 1.0)
    j = dr.minimum(Int32(y), LUT_BLOOD - 2)  # (y >= 0: truncation as UInt32 would, one instruction)
    q = dr.gather(UInt64, table, UInt32(Int32(row) * LUT_BLOOD + j))
    return dr.lerp(_unpack_entry(UInt32(q & 0xFFFFFFFF)), _unpack_entry(UInt32(q >> 32)), y - Float(j))


def _normal(s: dict, wrinkle, muu, muv, mvv) -> Array3f:
    """Strained pore normal, whiteout-blended with the wrinkle normal (:func:`shading.maps.
    strain_normal` then :func:`shading.maps.blend_normal`, in closed form): the slope
    ``h = U^-p g``, the strained normal ``(−h, 1) / ℓ``, ``ℓ = √(1 + |h|²)``, and
    ``normalize(−h / ℓ + m w.xy, (1 + m (w.z − 1)) / ℓ)``, computed as the same direction
    times ℓ, ``normalize(−h + m ℓ w.xy, 1 + m (w.z − 1))`` (one division fewer)."""
    gx, gy, wx, wy = s["slope_x"], s["slope_y"], s["wrinkle_x"], s["wrinkle_y"]
    hx, hy = dr.fma(muu, gx, muv * gy), dr.fma(muv, gx, mvv * gy)
    m_l = wrinkle * dr.sqrt(dr.fma(hx, hx, dr.fma(hy, hy, 1.0)))
    wz = dr.sqrt(dr.maximum(1.0 - dr.fma(wx, wx, wy * wy), 0.0))
    return dr.normalize(Array3f(dr.fma(m_l, wx, -hx), dr.fma(m_l, wy, -hy), dr.fma(wrinkle, wz - 1.0, 1.0)))


def static_arrays(maps: dict, gain=None) -> dict:
    """The per-texel static inputs (module docstring), (R, R) float32 each, from the base maps;
    gain: (3,) factor on the albedo handed out (:class:`FusedMaps`), folded into ``shade``."""
    from shading.skin_spectral import BLOOD_RANGE, LUT_BLOOD, LUT_MELANIN, MELANIN_RANGE

    f32 = np.float32
    n = np.asarray(maps["normal"], f32)
    w = np.asarray(maps["wrinkle_normal"], f32)
    w = w / np.maximum(np.linalg.norm(w, axis=-1, keepdims=True), f32(1e-8))
    inv_z = f32(1) / np.maximum(n[..., 2], f32(1e-4))
    out = {"slope_x": -n[..., 0] * inv_z, "slope_y": -n[..., 1] * inv_z, "wrinkle_x": w[..., 0], "wrinkle_y": w[..., 1],
           "roughness": np.asarray(maps["roughness"], f32).reshape(n.shape[:2]),
           "wrinkle_roughness": np.asarray(maps["wrinkle_roughness"], f32).reshape(n.shape[:2])}
    albedo = np.asarray(maps["albedo"], f32)
    if "melanin" in maps:  # albedo(m) = base · T(i*, y0 √(1 + gain m)) / T(i*, y0), i* the nearest row
        x = np.sqrt(np.clip((maps["melanin"] - f32(MELANIN_RANGE[0])) * f32(1 / (MELANIN_RANGE[1] - MELANIN_RANGE[0])),
                            0, 1)) * f32(LUT_MELANIN - 1)
        y0 = np.sqrt(np.clip((maps["blood"] - f32(BLOOD_RANGE[0])) * f32(1 / (BLOOD_RANGE[1] - BLOOD_RANGE[0])),
                             0, 1)) * f32(LUT_BLOOD - 1)
        assert BLOOD_RANGE[0] == 0.0  # y = y0 · √(1 + gain · m) relies on it
        out["lut_row"] = np.clip(np.round(x), 0, LUT_MELANIN - 1).astype(f32)
        out["lut_y0"] = np.float16(y0).astype(f32)  # as the kernel will read it
        shade = albedo / np.maximum(table_row_np(out["lut_row"], out["lut_y0"]), 1e-4).astype(f32)
    else:
        shade = albedo
    if gain is not None:
        shade = shade * np.asarray(gain, np.float32).reshape(3)
    out["shade_r"], out["shade_g"], out["shade_b"] = shade[..., 0], shade[..., 1], shade[..., 2]
    return out


# --------------------------------------------------------------------------
# NumPy: the same work (``facerender bench maps``' peer), float32, no packing
# --------------------------------------------------------------------------

def slope_matrix_np(c: np.ndarray, power: float = STRAIN_DETAIL_POWER) -> np.ndarray:
    """NumPy :func:`slope_matrix`: (..., 3) C → (..., 3) (m_uu, m_uv, m_vv) float32."""
    cuu, cuv, cvv = np.maximum(c[..., 0], 1e-4), c[..., 1], np.maximum(c[..., 2], 1e-4)
    mean = 0.5 * (cuu + cvv)
    r = np.sqrt(np.maximum((0.5 * (cuu - cvv)) ** 2 + cuv * cuv, 0.0))
    lam1, lam2 = np.maximum(mean + r, 1e-4), np.maximum(mean - r, 1e-4)
    s1, s2 = lam1 ** (-0.5 * power), lam2 ** (-0.5 * power)
    gap = lam1 - lam2
    k = np.where(gap > 1e-6, (s1 - s2) / np.where(gap > 1e-6, gap, 1.0), 0.0)
    return np.stack([k * (cuu - lam2) + s2, k * cuv, k * (cvv - lam2) + s2], -1).astype(np.float32)


def frame_np(fused: FusedMaps, static: dict, blush, wrinkle, strain=None, pallor=None) -> dict:
    """NumPy :meth:`FusedMaps.frame`: static: :func:`static_arrays` of the same maps and gain;
    strain: (N, 3) per-vertex C or None; pallor: (N,) or None. Returns the same names as NumPy arrays."""
    from shading.maps import _bake_strain_np, bake_mask_np

    lay, R = fused.mask_layout, fused.resolution
    L = lay.resolution
    k = R // L
    mb, mw = bake_mask_np(lay, blush), bake_mask_np(lay, wrinkle)
    m = np.broadcast_to(np.float32([1, 0, 1]), (L, L, 3)) if strain is None else slope_matrix_np(
        _bake_strain_np(lay, strain))
    blood = mb if pallor is None or fused.mode != "blood" else \
        blood_blush(mb, bake_mask_np(lay, pallor), np.float32(fused.flush_gain)).astype(np.float32)
    coarse = np.concatenate([blood[..., None], mw[..., None], m], -1)
    f = np.repeat(np.repeat(coarse, k, axis=0), k, axis=1)  # the nearest coarse texel
    b, w, muu, muv, mvv = (f[..., i] for i in range(5))
    s = static
    shade = np.stack([s["shade_r"], s["shade_g"], s["shade_b"]], -1)  # the gain folded in (static_arrays)
    if fused.mode == "tint":
        albedo = shade * (1 + np.clip(b, 0, 1)[..., None] * (np.float32(fused.tint) - 1))
    else:
        y = s["lut_y0"] * np.sqrt(np.maximum(1 + np.float32(fused.flush_gain) * b, 0))
        albedo = shade * table_row_np(s["lut_row"], y)
    hx = muu * s["slope_x"] + muv * s["slope_y"]
    hy = muv * s["slope_x"] + mvv * s["slope_y"]
    inv_l = 1 / np.sqrt(1 + hx * hx + hy * hy)
    wz = np.sqrt(np.maximum(1 - s["wrinkle_x"] ** 2 - s["wrinkle_y"] ** 2, 0))
    n = np.stack([w * s["wrinkle_x"] - hx * inv_l, w * s["wrinkle_y"] - hy * inv_l, (1 + w * (wz - 1)) * inv_l], -1)
    n /= np.linalg.norm(n, axis=-1, keepdims=True)
    rough = np.clip(s["roughness"] + w * s["wrinkle_roughness"], 0, 1)
    normal = 0.5 * n + 0.5 if fused.encode_normal else n
    return {"albedo": albedo.astype(np.float32), "normal": normal.astype(np.float32),
            "roughness": rough[..., None].astype(np.float32), "blush_mask": mb, "wrinkle_mask": mw}


__all__ = ["FusedMaps", "blood_blush", "mask_resolution", "run_length", "static_arrays", "frame_np", "slope_matrix",
           "slope_matrix_np",
           "packed_table", "unpacked_table", "table_row_np", "COARSE_FACTOR", "MIN_MASK_RESOLUTION", "MAX_RUN"]
