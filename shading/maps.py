"""Per-frame texture kernels: per-vertex blush / wrinkle → UV masks → blended skin maps.

Order of operations per frame (one ``dr.eval`` of all outputs, :func:`blend_frame`)

1. **Masks** (:func:`bake_mask`): per-vertex values (N,) — blended by the
   morph targets like positions — are clamped to [0, 1] per vertex (DESIGN:
   "clamped to [0, 1] after blending"), gathered at each texel's triangle
   corners (:class:`shading.uv_layout.UVLayout`) and interpolated with the
   texel's barycentrics (``v0 + w1 (v1 − v0) + w2 (v2 − v0)``: constants stay
   exact); the result is clamped to [0, 1] again (float rounding). Empty
   texels are 0. NaN input is an error (a NaN would spread
   over every texel of its triangles silently).
2. **Albedo** (:func:`blend_albedo`): ``base · (1 + m · (tint − 1))`` per
   channel, i.e. a lerp between the base albedo and the base filtered by the
   blush transmittance ``tint`` (:func:`blush_tint`).
3. **Normals** (:func:`blend_normal`): the wrinkle detail normal is lerped from
   the flat normal (0, 0, 1) by the mask and combined with the base (pore)
   normal by whiteout blending — ``normalize(b.xy + d.xy, b.z · d.z)`` — then
   renormalised.
4. **Roughness** (:func:`blend_roughness`): ``clamp(base + m · delta, 0, 1)``.

Where a mask is 0 every output texel is the base texel, **bit for bit** (an
explicit select; a renormalised normal would otherwise move in the last bit).

Spaces and shapes

* masks: (R, R) float32 in [0, 1], image order (row 0 at the top; see
  :mod:`shading.uv_layout` for the UV convention).
* albedo: (R, R, 3) float32, **linear** Rec.709 / sRGB primaries, D65
  (``shading.colour.WORKING_SPACE``), reflectance in [0, 1].
* normals: (R, R, 3) float32 tangent space (x along +u, y along +v, z out of
  the surface), components in [-1, 1], unit length — not the [0, 1] encoding
  of 8-bit normal maps.
* roughness: (R, R) float32 in [0, 1] (Mitsuba ``principled`` roughness).

All drjit kernels take and return ``TensorXf``; interleaved (R, R, C) storage
as Mitsuba's bitmap textures and OpenImageIO use. The ``*_np`` functions are
the plain NumPy reference the tests and ``facerender bench maps`` compare
against (same formulas, float32).
"""

from __future__ import annotations

import numpy as np

from rig.backend import Array3f, Float, TensorXf, UInt32, dr
from shading.colour import WORKING_SPACE, colour
from shading.skin_spectral import HB_G_PER_L, HB_G_PER_MOL, HBO2_EXTINCTION  # noqa: F401  (re-exported)
from shading.uv_layout import EMPTY, UVLayout

# --------------------------------------------------------------------------
# Blush colour: haemoglobin absorption through colour-science
# --------------------------------------------------------------------------

BLUSH_REFERENCE_NM = 540  # the Q-band peak the optical density is quoted at
DEFAULT_BLUSH_DENSITY = 0.1  # added optical density at 540 nm at mask 1 (a strong flush)


SKIN_BLOOD_FRACTION = 0.002  # baseline dermal blood volume fraction (Jacques 2008)


def skin_penetration_depth_cm(wavelength_nm: np.ndarray) -> np.ndarray:
    """Diffusion-theory optical penetration depth of light in skin, cm.

    ``δ = 1 / sqrt(3 µa (µa + µs'))`` with S. Jacques' typical-skin optics
    (OMLC, "Optical penetration depth of light into skin", 2008): bloodless
    baseline ``µa = 0.244 + 85.3 exp(−(λ − 154) / 66.2)`` cm⁻¹ plus 0.2 % blood
    (taken as oxygenated, µa = ln 10 · ε · 150 / 64500 cm⁻¹), and
    ``µs' = 8.3 (λ/1000)⁻¹ + 1.7 (λ/1000)⁻⁴`` cm⁻¹."""
    wl = np.asarray(wavelength_nm, np.float64)
    eps = np.interp(wl, sorted(HBO2_EXTINCTION), [HBO2_EXTINCTION[k] for k in sorted(HBO2_EXTINCTION)])
    mua = 0.244 + 85.3 * np.exp(-(wl - 154.0) / 66.2) + \
        SKIN_BLOOD_FRACTION * np.log(10.0) * eps * HB_G_PER_L / HB_G_PER_MOL
    mus_r = 8.3 * (wl / 1000.0) ** -1 + 1.7 * (wl / 1000.0) ** -4
    return 1.0 / np.sqrt(3.0 * mua * (mua + mus_r))


def blush_transmittance_sd(optical_density: float):
    """Spectral attenuation of the skin's reflectance by extra blood.

    Modified Beer–Lambert: more oxy-haemoglobin in the dermis multiplies the
    diffuse reflectance by ``10^(−Δc · ε(λ) · L(λ))``, with L the mean path
    length of the reflected light, which in diffusion theory scales with the
    penetration depth δ(λ) (:func:`skin_penetration_depth_cm`; blue light
    barely reaches the dermal blood, red goes deep). Normalised at the 540 nm
    Q-band: ``10^(−d · [ε(λ)/ε(540)] · [δ(λ)/δ(540)])``, ``d`` the added optical
    density at 540 nm. Returns a ``colour.SpectralDistribution``, 380–780 nm."""
    if not np.isfinite(optical_density) or optical_density < 0:
        raise ValueError(f"blush optical density must be finite and >= 0, got {optical_density}")
    wl = np.array(sorted(HBO2_EXTINCTION), dtype=np.float64)
    eps = np.array([HBO2_EXTINCTION[int(w)] for w in wl], dtype=np.float64)
    depth = skin_penetration_depth_cm(wl) / skin_penetration_depth_cm(np.array([BLUSH_REFERENCE_NM]))[0]
    t = 10.0 ** (-optical_density * eps / HBO2_EXTINCTION[BLUSH_REFERENCE_NM] * depth)
    return colour.SpectralDistribution(dict(zip(wl, t)), name=f"blush d={optical_density}")


def blush_tint(optical_density: float = DEFAULT_BLUSH_DENSITY) -> np.ndarray:
    """(3,) float64 linear working-space multiplier of the albedo at blush mask 1.

    The transmittance spectrum (:func:`blush_transmittance_sd`) as a reflectance
    under D65 → CIE 1931 2° XYZ (colour-science, plain integration on the data's 10 nm
    grid, observer and illuminant aligned to it) →
    linear Rec.709, divided by the same for a perfect white, so density 0 is
    exactly (1, 1, 1). Multiplying RGB albedo by it is the usual RGB
    approximation of a spectral product (exact for spectrally flat skin): more
    haemoglobin absorbs green and blue, so the skin turns redder and darker."""
    sd = blush_transmittance_sd(optical_density)
    shape = sd.shape  # 380-780 nm / 10 nm: align the observer and D65 to the data, not the reverse
    cmfs = colour.MSDS_CMFS["CIE 1931 2 Degree Standard Observer"].copy().align(shape)
    illuminant = colour.SDS_ILLUMINANTS["D65"].copy().align(shape)
    white = colour.SpectralDistribution(dict(zip(sd.wavelengths, np.ones_like(sd.values))))
    cs = colour.RGB_COLOURSPACES[WORKING_SPACE]

    def rgb(s):
        xyz = colour.sd_to_XYZ(s, cmfs, illuminant, method="Integration") / 100.0
        return colour.XYZ_to_RGB(xyz, cs, illuminant=cs.whitepoint)

    return np.asarray(rgb(sd) / rgb(white), dtype=np.float64)


# --------------------------------------------------------------------------
# Input checks
# --------------------------------------------------------------------------

def _check_values(values, num_points: int, name: str):
    """Values (N,) or (A, N), numpy or drjit → (flat device Float of A·N values clamped to
    [0, 1], A, batched). Shape first, then NaN (drjit input: one reduction, a sync)."""
    is_dr = isinstance(values, (Float, TensorXf))
    arr = None if is_dr else np.asarray(values, dtype=np.float32)
    shape = tuple(values.shape) if is_dr else arr.shape
    if len(shape) not in (1, 2) or shape[-1] != num_points:
        raise ValueError(f"{name}: per-vertex values must be (N,) or (A, N) with N = {num_points}, got {shape}")
    if is_dr:
        flat = values.array if isinstance(values, TensorXf) else values
        if bool(dr.any(dr.isnan(flat))):
            raise ValueError(f"{name}: NaN in the per-vertex values")
    else:
        if np.isnan(arr).any():
            bad = np.argwhere(np.isnan(arr.reshape(-1, num_points)))[:3].tolist()
            raise ValueError(f"{name}: NaN in the per-vertex values (first at [attribute, vertex] {bad})")
        flat = Float(np.ascontiguousarray(arr).ravel())
    batched = len(shape) == 2
    A = shape[0] if batched else 1
    flat = dr.clip(flat, 0.0, 1.0)  # per-vertex clamp; +-inf become 1 / 0
    return flat, A, batched


# --------------------------------------------------------------------------
# drjit kernels
# --------------------------------------------------------------------------

def _interpolate(layout: UVLayout, flat: Float, offset, texel=None):
    """Mask at texels (all, or ``texel`` UInt32) from ``flat`` values starting at ``offset``."""
    if texel is None:
        i0, i1, i2, w1, w2 = layout.i0, layout.i1, layout.i2, layout.w1, layout.w2
    else:
        i0, i1, i2 = (dr.gather(UInt32, a, texel) for a in (layout.i0, layout.i1, layout.i2))
        w1, w2 = (dr.gather(Float, a, texel) for a in (layout.w1, layout.w2))
    active = i0 != int(EMPTY)
    v0 = dr.gather(Float, flat, i0 + offset, active)
    v1 = dr.gather(Float, flat, i1 + offset, active)
    v2 = dr.gather(Float, flat, i2 + offset, active)
    # v0 + w1 (v1 - v0) + w2 (v2 - v0): exact for constants and at corners
    return dr.clip(dr.fma(w1, v1 - v0, dr.fma(w2, v2 - v0, v0)), 0.0, 1.0)


def bake_mask(layout: UVLayout, values) -> TensorXf:
    """Per-vertex values → UV mask(s), clamped to [0, 1].

    values: (N,) or (A, N) — numpy or drjit ``Float`` / ``TensorXf`` — one row
    per attribute (e.g. blush, wrinkle), N = ``layout.num_points``.
    Returns TensorXf (R, R), or (A, R, R) for 2-D input (one kernel over all
    A·R² texels). Raises ValueError on NaN or a wrong shape. Lazy: the caller
    evaluates (``dr.eval``) when it needs the numbers."""
    flat, A, batched = _check_values(values, layout.num_points, "bake_mask")
    R = layout.resolution
    n = layout.num_points
    if not batched:
        return TensorXf(_interpolate(layout, flat, 0), shape=(R, R))
    lane = dr.arange(UInt32, A * R * R)
    attr = lane // (R * R)
    texel = lane - attr * (R * R)
    return TensorXf(_interpolate(layout, flat, attr * n, texel), shape=(A, R, R))


def _texels(t: TensorXf, channels: int, name: str):
    shape = tuple(t.shape)
    if channels == 1:
        if len(shape) != 2:
            raise ValueError(f"{name}: expected (R, R), got {shape}")
    elif len(shape) != 3 or shape[2] != channels:
        raise ValueError(f"{name}: expected (R, R, {channels}), got {shape}")
    return shape


def _as_rgb(t: TensorXf) -> Array3f:
    idx = dr.arange(UInt32, t.shape[0] * t.shape[1])
    return dr.gather(Array3f, t.array, idx)


def _to_tensor(v: Array3f, shape) -> TensorXf:
    return TensorXf(dr.ravel(v), shape=shape)


def blend_albedo(base_albedo: TensorXf, blush_mask: TensorXf, blush_tint) -> TensorXf:
    """Blush on the albedo: ``base · (1 + m · (tint − 1))``, linear Rec.709.

    base_albedo: (R, R, 3); blush_mask: (R, R) in [0, 1]; blush_tint: (3,)
    multiplier at mask 1 (:func:`blush_tint`). Returns (R, R, 3); texels with
    mask 0 are the base bit for bit."""
    shape = _texels(base_albedo, 3, "base_albedo")
    _texels(blush_mask, 1, "blush_mask")
    b = _as_rgb(base_albedo)
    m = blush_mask.array
    k = [float(c) - 1.0 for c in np.asarray(blush_tint, np.float64)]
    out = Array3f(b.x * dr.fma(m, k[0], 1.0), b.y * dr.fma(m, k[1], 1.0), b.z * dr.fma(m, k[2], 1.0))
    return _to_tensor(dr.select(m > 0, out, b), shape)


#: Vascular expression: blush mask m multiplies the dermal blood fraction by 1 + gain · m.
#: Chosen so that joy's cheek blush (mask ≈ 0.3–0.45) moves the cheek's albedo by ΔE2000 ≈ 5–6
#: and a full flush (anger, mask ≈ 1) by ≈ 9.5 (:mod:`shading.skin_spectral`'s model); in a
#: lit render joy raises the cheek's a* by about 2 (tests/test_skin_appearance.py), what a
#: viewer notices at normal viewing distance. Jimenez et al. 2010 measure the change as more
#: haemoglobin, which is how it is applied; the gain is ours.
FLUSH_BLOOD_GAIN = 4.0


def _lut_device():
    from shading.skin_spectral import appearance_lut

    return Float(appearance_lut().ravel())


_LUT: dict = {}


def _lut_rgb(melanin: Float, blood: Float, active) -> Array3f:
    """Bilinear lookup of :func:`shading.skin_spectral.appearance_lut` (clamped to its range)."""
    from shading.skin_spectral import BLOOD_RANGE, LUT_BLOOD, LUT_MELANIN, MELANIN_RANGE

    lut = _LUT.get("lut")
    if lut is None:
        lut = _LUT["lut"] = _lut_device()
    # the table's axes are spaced by the square root of each fraction
    x = dr.sqrt(dr.clip((melanin - MELANIN_RANGE[0]) * (1.0 / (MELANIN_RANGE[1] - MELANIN_RANGE[0])), 0.0, 1.0)) \
        * (LUT_MELANIN - 1)
    y = dr.sqrt(dr.clip((blood - BLOOD_RANGE[0]) * (1.0 / (BLOOD_RANGE[1] - BLOOD_RANGE[0])), 0.0, 1.0)) \
        * (LUT_BLOOD - 1)
    i = dr.minimum(UInt32(x), LUT_MELANIN - 2)
    j = dr.minimum(UInt32(y), LUT_BLOOD - 2)
    fx, fy = x - Float(i), y - Float(j)
    k = i * LUT_BLOOD + j  # entry (i, j); Array3f gathers read 3 floats per index
    c00 = dr.gather(Array3f, lut, k, active)
    c10 = dr.gather(Array3f, lut, k + LUT_BLOOD, active)
    c01 = dr.gather(Array3f, lut, k + 1, active)
    c11 = dr.gather(Array3f, lut, k + LUT_BLOOD + 1, active)
    return dr.lerp(dr.lerp(c00, c10, fx), dr.lerp(c01, c11, fx), fy)


#: Fear's pallor: pallor mask p multiplies the dermal blood fraction by 1 − loss · p (< 1, so the
#: blood never goes below (1 − loss) of its own). Pallor is the sympathetic vasoconstriction of
#: fear (Ekman, Levenson & Friesen 1983, Science 221: finger temperature rises in anger, not in
#: fear; the face's blanching is our reading of the same response); the figure is ours, set so
#: that fear at full share (p ≈ 1 on the cheeks) lowers the cheek's a* about as much as joy raises it.
PALLOR_BLOOD_LOSS = 0.7


def blend_albedo_blood(base_albedo: TensorXf, shade: TensorXf, melanin: TensorXf, blood: TensorXf,
                       blush_mask: TensorXf, gain: float = FLUSH_BLOOD_GAIN,
                       pallor_mask: TensorXf | None = None) -> TensorXf:
    """Blush as haemoglobin: ``shade · table(Cm, Ch · (1 + gain · m) · (1 − loss · p))``, linear Rec.709.

    base_albedo: (R, R, 3) the same at m = p = 0 (:class:`shading.skin_appearance.AppearanceMaps`
    ``albedo()``); shade: (R, R, 3) gain; melanin, blood: (R, R) volume fractions; blush_mask,
    pallor_mask: (R, R) in [0, 1] (pallor: :data:`PALLOR_BLOOD_LOSS`; None: none). Texels with
    both masks 0 are the base bit for bit (and skip the lookup)."""
    shape = _texels(base_albedo, 3, "base_albedo")
    _texels(shade, 3, "shade")
    masks = (("blush_mask", blush_mask),) + ((("pallor_mask", pallor_mask),) if pallor_mask is not None else ())
    for name, t in (("melanin", melanin), ("blood", blood)) + masks:
        if tuple(t.shape) != shape[:2]:
            raise ValueError(f"{name}: expected {shape[:2]}, got {tuple(t.shape)}")
    m = blush_mask.array
    on = m > 0
    factor = dr.fma(m, gain, 1.0)
    if pallor_mask is not None:
        pm = pallor_mask.array
        on |= pm > 0
        factor *= dr.fma(pm, -PALLOR_BLOOD_LOSS, 1.0)
    rgb = _lut_rgb(melanin.array, blood.array * factor, on)
    out = _as_rgb(shade) * rgb
    return _to_tensor(dr.select(on, out, _as_rgb(base_albedo)), shape)


# --------------------------------------------------------------------------
# Strain-driven microstructure (Nagano et al. 2015)
# --------------------------------------------------------------------------

#: The microstructure's slopes scale by U^-p, U = √C the stretch in the tangent frame
#: (rig/strain.py): p = 1 is the height field carried with the skin (stretch widens a pore,
#: compression narrows it); p > 1 also flattens stretched furrows and deepens compressed
#: ones, as Nagano et al. 2015 observe (they blur and sharpen the displacement map by
#: convolution; this scales its slopes). The value is ours.
STRAIN_DETAIL_POWER = 1.5


def bake_strain(layout: UVLayout, strain: Float):
    """Per-vertex ``(Cuu, Cuv, Cvv)`` ((3N,) Float, interleaved; :func:`rig.strain.vertex_strain`
    one frame) → the three at every texel, (R²,) Floats each, unclamped; (1, 0, 1) at empty texels."""
    i0, i1, i2, w1, w2 = layout.i0, layout.i1, layout.i2, layout.w1, layout.w2
    active = i0 != int(EMPTY)
    out = []
    for c in range(3):
        v0 = dr.gather(Float, strain, i0 * 3 + c, active)
        v1 = dr.gather(Float, strain, i1 * 3 + c, active)
        v2 = dr.gather(Float, strain, i2 * 3 + c, active)
        out.append(dr.select(active, dr.fma(w1, v1 - v0, dr.fma(w2, v2 - v0, v0)), 1.0 if c != 1 else 0.0))
    return tuple(out)


def eigen_powers(lam, power: float = STRAIN_DETAIL_POWER):
    """``λ^(−p/2)`` of a stretch tensor's eigenvalues λ (Float, > 0): for p = 1.5 as
    λ^-1/2 · λ^-1/4, two reciprocal roots, cheaper than a power."""
    if power == 1.5:
        r = dr.rsqrt(lam)
        return r * dr.sqrt(r)
    return dr.power(lam, -0.5 * power)


def strain_normal(n: Array3f, c, power: float = STRAIN_DETAIL_POWER) -> Array3f:
    """Tangent-space normals ``n`` of a height map, the skin stretched by ``c`` = (Cuu, Cuv, Cvv)
    per texel: the height's gradient ``g = −(nx, ny) / nz`` becomes ``U^-p g`` (U = √C, p =
    :data:`STRAIN_DETAIL_POWER`), renormalised. C = 1 leaves n as it is.

    No trigonometry: with C's eigenvalues λ₁ ≥ λ₂, ``U^-p = s₂ I + (s₁ − s₂) (C − λ₂ I) / (λ₁ − λ₂)``,
    ``sᵢ = λᵢ^(−p/2)`` (the spectral projector; s₂ I where the two are equal)."""
    cuu, cuv, cvv = (dr.maximum(c[0], 1e-4), c[1], dr.maximum(c[2], 1e-4))
    mean = 0.5 * (cuu + cvv)
    r = dr.sqrt(dr.maximum(dr.square(0.5 * (cuu - cvv)) + cuv * cuv, 0.0))
    lam1, lam2 = dr.maximum(mean + r, 1e-4), dr.maximum(mean - r, 1e-4)
    s1, s2 = eigen_powers(lam1, power), eigen_powers(lam2, power)
    k = dr.select(lam1 - lam2 > 1e-6, (s1 - s2) / (lam1 - lam2), 0.0)
    m_uu, m_uv, m_vv = dr.fma(k, cuu - lam2, s2), k * cuv, dr.fma(k, cvv - lam2, s2)
    inv_z = dr.rcp(dr.maximum(n.z, 1e-4))
    gx, gy = -n.x * inv_z, -n.y * inv_z
    hx, hy = dr.fma(m_uu, gx, m_uv * gy), dr.fma(m_uv, gx, m_vv * gy)
    return dr.normalize(Array3f(-hx, -hy, 1.0))


def strain_normal_np(n: np.ndarray, c: np.ndarray, power: float = STRAIN_DETAIL_POWER) -> np.ndarray:
    """NumPy :func:`strain_normal`: n (..., 3), c (..., 3) → (..., 3) float32 (an eigen-solve, not
    the closed form: an independent reference)."""
    C = np.stack([np.stack([c[..., 0], c[..., 1]], -1), np.stack([c[..., 1], c[..., 2]], -1)], -2).astype(np.float64)
    lam, vec = np.linalg.eigh(C)
    U = vec @ (np.maximum(lam, 1e-4)[..., None] ** (-0.5 * power) * np.swapaxes(vec, -1, -2))
    g = -n[..., :2] / np.maximum(n[..., 2:], 1e-4)
    h = (U @ g[..., None])[..., 0]
    out = np.concatenate([-h, np.ones(h.shape[:-1] + (1,))], axis=-1)
    return (out / np.linalg.norm(out, axis=-1, keepdims=True)).astype(np.float32)


def _blend_normal_rgb(b: Array3f, w: Array3f, m: Float) -> Array3f:
    dz = dr.fma(m, w.z - 1.0, 1.0)  # lerp((0, 0, 1), w, m)
    n = Array3f(dr.fma(m, w.x, b.x), dr.fma(m, w.y, b.y), b.z * dz)  # whiteout
    return dr.select(m > 0, dr.normalize(n), b)


def blend_normal(base_normal: TensorXf, wrinkle_normal: TensorXf, wrinkle_mask: TensorXf) -> TensorXf:
    """Wrinkle detail on the pore normals, tangent space, renormalised.

    base_normal, wrinkle_normal: (R, R, 3) unit tangent-space normals in
    [-1, 1]; wrinkle_mask: (R, R) in [0, 1]. ``d = lerp((0,0,1), w, m)``,
    ``n = normalize(b.x + d.x, b.y + d.y, b.z · d.z)`` (whiteout blending).
    Texels with mask 0 are the base bit for bit."""
    shape = _texels(base_normal, 3, "base_normal")
    _texels(wrinkle_normal, 3, "wrinkle_normal")
    _texels(wrinkle_mask, 1, "wrinkle_mask")
    out = _blend_normal_rgb(_as_rgb(base_normal), _as_rgb(wrinkle_normal), wrinkle_mask.array)
    return _to_tensor(out, shape)


def blend_roughness(base_roughness: TensorXf, mask: TensorXf, delta: TensorXf) -> TensorXf:
    """``clamp(base + m · delta, 0, 1)``: all (R, R). Mask 0 leaves the base bit for bit."""
    shape = _texels(base_roughness, 1, "base_roughness")
    _texels(mask, 1, "mask")
    _texels(delta, 1, "delta")
    b, m = base_roughness.array, mask.array
    out = dr.select(m > 0, dr.clip(dr.fma(m, delta.array, b), 0.0, 1.0), b)
    return TensorXf(out, shape=shape)


def _strained(layout: UVLayout, normal: TensorXf, strain) -> TensorXf:
    shape = _texels(normal, 3, "base_normal")
    return _to_tensor(strain_normal(_as_rgb(normal), bake_strain(layout, strain)), shape)


def blend_frame(layout: UVLayout, maps: dict, blush, wrinkle, tint, strain=None, pallor=None) -> dict:
    """One frame: both masks and the three blended maps, evaluated together.

    layout: the face's :class:`UVLayout`; maps: device maps
    (:meth:`shading.skin_textures.SkinMaps.to_device`: ``albedo``,
    ``roughness``, ``normal``, ``wrinkle_normal``, ``wrinkle_roughness``);
    blush, wrinkle: (N,) per-vertex values; tint: (3,) :func:`blush_tint`; strain: (3N,)
    Float per-vertex ``(Cuu, Cuv, Cvv)`` (:func:`rig.strain.vertex_strain`) deforming the pore
    normals (:func:`strain_normal`), or None; pallor: (N,) per-vertex pallor (fear), or None.
    Returns dict of TensorXf: ``blush_mask``, ``wrinkle_mask`` (R, R),
    ``albedo`` (R, R, 3), ``normal`` (R, R, 3), ``roughness`` (R, R) — evaluated."""
    blush_mask = bake_mask(layout, blush)
    wrinkle_mask = bake_mask(layout, wrinkle)
    if "melanin" in maps:  # an appearance model (shading.skin_appearance): blush is more blood
        albedo = blend_albedo_blood(maps["albedo"], maps["shade"], maps["melanin"], maps["blood"], blush_mask,
                                    pallor_mask=None if pallor is None else bake_mask(layout, pallor))
    else:
        albedo = blend_albedo(maps["albedo"], blush_mask, tint)
    out = {
        "blush_mask": blush_mask,
        "wrinkle_mask": wrinkle_mask,
        "albedo": albedo,
        "normal": blend_normal(maps["normal"] if strain is None else _strained(layout, maps["normal"], strain),
                               maps["wrinkle_normal"], wrinkle_mask),
        "roughness": blend_roughness(maps["roughness"], wrinkle_mask, maps["wrinkle_roughness"]),
    }
    dr.eval(*out.values())
    return out


# --------------------------------------------------------------------------
# NumPy reference (same formulas; the tests' oracle and the bench's peer)
# --------------------------------------------------------------------------

def bake_mask_np(layout: UVLayout, values: np.ndarray) -> np.ndarray:
    """NumPy :func:`bake_mask`: (N,) → (R, R), (A, N) → (A, R, R) float32."""
    v = np.asarray(values, np.float32)
    if np.isnan(v).any():
        raise ValueError("bake_mask_np: NaN in the per-vertex values")
    v = np.clip(v, np.float32(0), np.float32(1))
    rows = v[None] if v.ndim == 1 else v
    p = layout.points_np
    ok = p[:, 0] != EMPTY
    idx = np.where(ok[:, None], p, 0).astype(np.intp)
    w1, w2 = layout.weights_np[:, 0], layout.weights_np[:, 1]
    R = layout.resolution
    out = np.empty((len(rows), R, R), np.float32)
    for a, row in enumerate(rows):
        v0 = row[idx[:, 0]]
        m = v0 + w1 * (row[idx[:, 1]] - v0) + w2 * (row[idx[:, 2]] - v0)
        out[a] = np.where(ok, np.clip(m, np.float32(0), np.float32(1)), np.float32(0)).reshape(R, R)
    return out[0] if v.ndim == 1 else out


def blend_albedo_np(base: np.ndarray, mask: np.ndarray, tint) -> np.ndarray:
    m = mask[..., None]
    k = np.asarray(tint, np.float32) - np.float32(1)
    return np.where(m > 0, base * (np.float32(1) + m * k), base).astype(np.float32)


def blend_albedo_blood_np(base: np.ndarray, shade: np.ndarray, melanin: np.ndarray, blood: np.ndarray,
                          mask: np.ndarray, gain: float = FLUSH_BLOOD_GAIN, pallor: np.ndarray | None = None
                          ) -> np.ndarray:
    """NumPy :func:`blend_albedo_blood`."""
    from shading.skin_spectral import lut_lookup_np

    p = np.zeros_like(mask) if pallor is None else pallor
    on = (mask > 0) | (p > 0)
    out = base.copy()
    factor = (np.float32(1) + np.float32(gain) * mask[on]) * (np.float32(1) - np.float32(PALLOR_BLOOD_LOSS) * p[on])
    out[on] = shade[on] * lut_lookup_np(melanin[on], blood[on] * factor)
    return out.astype(np.float32)


def blend_normal_np(base: np.ndarray, wrinkle: np.ndarray, mask: np.ndarray) -> np.ndarray:
    m = mask[..., None]
    d = np.concatenate([m * wrinkle[..., :2], np.float32(1) + m * (wrinkle[..., 2:] - np.float32(1))], axis=-1)
    n = np.concatenate([base[..., :2] + d[..., :2], base[..., 2:] * d[..., 2:]], axis=-1)
    n = n / np.sqrt((n * n).sum(axis=-1, keepdims=True))
    return np.where(m > 0, n, base).astype(np.float32)


def blend_roughness_np(base: np.ndarray, mask: np.ndarray, delta: np.ndarray) -> np.ndarray:
    return np.where(mask > 0, np.clip(base + mask * delta, 0, 1), base).astype(np.float32)


def _bake_strain_np(layout: UVLayout, strain: np.ndarray) -> np.ndarray:
    v = np.asarray(strain, np.float32).reshape(-1, 3)
    p = layout.points_np
    ok = p[:, 0] != EMPTY
    idx = np.where(ok[:, None], p, 0).astype(np.intp)
    w1, w2 = layout.weights_np[:, :1], layout.weights_np[:, 1:]
    v0 = v[idx[:, 0]]
    out = v0 + w1 * (v[idx[:, 1]] - v0) + w2 * (v[idx[:, 2]] - v0)
    out[~ok] = (1.0, 0.0, 1.0)
    R = layout.resolution
    return out.reshape(R, R, 3)


def blend_frame_np(layout: UVLayout, maps: dict, blush, wrinkle, tint, strain=None) -> dict:
    """NumPy :func:`blend_frame`; maps: :class:`~shading.skin_textures.SkinMaps` arrays by name;
    strain: (N, 3) per-vertex ``(Cuu, Cuv, Cvv)`` or None."""
    bm = bake_mask_np(layout, blush)
    wm = bake_mask_np(layout, wrinkle)
    if "melanin" in maps:
        albedo = blend_albedo_blood_np(maps["albedo"], maps["shade"], maps["melanin"], maps["blood"], bm)
    else:
        albedo = blend_albedo_np(maps["albedo"], bm, tint)
    return {
        "blush_mask": bm,
        "wrinkle_mask": wm,
        "albedo": albedo,
        "normal": blend_normal_np(maps["normal"] if strain is None else strain_normal_np(
            maps["normal"], _bake_strain_np(layout, strain)), maps["wrinkle_normal"], wm),
        "roughness": blend_roughness_np(maps["roughness"], wm, maps["wrinkle_roughness"]),
    }


__all__ = [
    "HBO2_EXTINCTION", "DEFAULT_BLUSH_DENSITY", "skin_penetration_depth_cm", "blush_transmittance_sd",
    "blush_tint",
    "STRAIN_DETAIL_POWER", "bake_strain", "strain_normal", "strain_normal_np",
    "FLUSH_BLOOD_GAIN", "blend_albedo_blood", "blend_albedo_blood_np",
    "bake_mask", "blend_albedo", "blend_normal", "blend_roughness", "blend_frame",
    "bake_mask_np", "blend_albedo_np", "blend_normal_np", "blend_roughness_np", "blend_frame_np",
]
