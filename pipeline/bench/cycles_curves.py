"""The scene's curve shapes (brows, lashes, vellus) as plain arrays for Cycles' side of
``facerender bench convergence`` (:mod:`pipeline.bench.cycles_render` reads them).

Mitsuba holds each pigment group (:class:`pipeline.scene.hair.HairPart`) as a uniform
cubic B-spline (``bsplinecurve``) or a polyline (``linearcurve``) of (x, y, z, radius)
control points; Cycles' curves are Catmull-Rom splines through their points. So a
B-spline is handed over as points *on* it (each segment evaluated at
:data:`POINTS_PER_SEGMENT` parameters, plus the curve's end), with the radius evaluated
the same way; a polyline's points are its own. World space, stage units.

The fibre's BSDF goes over as Mitsuba's own parameters of the ``hair`` BSDF (Chiang et
al. 2016, as Cycles' Principled Hair BSDF ``CHIANG``): the absorption σ_a (from the
melanin concentrations with Mitsuba's pigment coefficients, so Cycles' own melanin
mapping, whose coefficients differ, is not in the way), β_m, β_n, the cuticle tilt and η.
"""

from __future__ import annotations

import numpy as np

# Mitsuba's (pbrt-v3's) absorption per unit concentration, linear Rec.709, per unit radius:
# Mitsuba's hair BSDF, is_rgb_v branch of absorption()
EUMELANIN_SIGMA_A = np.array([0.419, 0.697, 1.37])
PHEOMELANIN_SIGMA_A = np.array([0.187, 0.4, 1.05])
POINTS_PER_SEGMENT = 3  # B-spline parameters t = 0, 1/3, 2/3 per segment (+ the end)


def bspline_points(control: np.ndarray, first_segments: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(points (P, C), counts per curve) on the uniform cubic B-spline of ``control`` (N, C):
    ``first_segments`` are Mitsuba's ``segment_indices`` (the first control point of each
    segment; a curve's segments are consecutive, the next curve starts 4 further on)."""
    seg = np.asarray(first_segments, np.int64)
    t = np.arange(POINTS_PER_SEGMENT) / POINTS_PER_SEGMENT
    basis = _cubic_bspline_basis(t)  # (T, 4)
    starts = np.flatnonzero(np.r_[True, np.diff(seg) != 1])
    ends = np.r_[starts[1:], len(seg)]
    points, counts = [], []
    for a, b in zip(starts, ends):
        segs = seg[a:b]
        taps = segs[:, None] + np.arange(4)[None, :]  # (S, 4)
        inner = np.einsum("tk,skc->stc", basis, control[taps]).reshape(-1, control.shape[1])
        last = _cubic_bspline_basis(np.array([1.0]))[0] @ control[taps[-1]]
        points.append(np.vstack([inner, last]))
        counts.append(len(inner) + 1)
    return np.vstack(points), np.asarray(counts, np.int64)


def _cubic_bspline_basis(t: np.ndarray) -> np.ndarray:
    """(T, 4) uniform cubic B-spline weights at parameters ``t`` in [0, 1]."""
    t = np.asarray(t, np.float64)[:, None]
    return np.hstack([(1 - t) ** 3, 3 * t ** 3 - 6 * t ** 2 + 4, -3 * t ** 3 + 3 * t ** 2 + 3 * t + 1, t ** 3]) / 6


def polyline_points(control: np.ndarray, first_segments: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(points, counts per curve) of a ``linearcurve``: its own control points."""
    seg = np.asarray(first_segments, np.int64)
    starts = np.flatnonzero(np.r_[True, np.diff(seg) != 1])
    ends = np.r_[starts[1:], len(seg)]
    ids = [np.arange(seg[a], seg[b - 1] + 2) for a, b in zip(starts, ends)]
    return control[np.concatenate(ids)], np.array([len(i) for i in ids], np.int64)


def curve_degree(points: int, segments: np.ndarray) -> int:
    """The spline degree of a Mitsuba curve shape from its point count and ``segment_indices``:
    each curve has (its points − degree) segments."""
    seg = np.asarray(segments, np.int64)
    curves = 1 + int(np.count_nonzero(np.diff(seg) != 1))
    degree, rest = divmod(points - len(seg), curves)
    if rest or degree not in (1, 3):
        raise ValueError(f"{points} control points in {len(seg)} segments of {curves} curves: not a linear or "
                         "cubic curve shape")
    return degree


def fibre_parameters(params, prefix: str, fallback_colour) -> dict:
    """The ``hair`` BSDF's parameters of the shape whose parameters are ``prefix``… in ``params``
    ({sigma_a (3,), beta_m, beta_n, tilt_degrees, eta}), or {colour} when the shape has another
    BSDF (a bound material)."""
    bsdf = f"{prefix}bsdf."
    if bsdf + "longitudinal_roughness" not in params.keys():
        return {"colour": np.asarray(fallback_colour, np.float64)}
    if _scalar(params[bsdf + "use_pigmentation"]) > 0.5:
        sigma_a = (_scalar(params[bsdf + "eumelanin"]) * EUMELANIN_SIGMA_A
                   + _scalar(params[bsdf + "pheomelanin"]) * PHEOMELANIN_SIGMA_A)
    else:
        sigma_a = _scalar(params[bsdf + "scale"]) * np.asarray(params[bsdf + "sigma_a.value"], np.float64).reshape(-1)[:3]
    return {"sigma_a": sigma_a, "beta_m": _scalar(params[bsdf + "longitudinal_roughness"]),
            "beta_n": _scalar(params[bsdf + "azimuthal_roughness"]),
            "tilt_degrees": _scalar(params[bsdf + "scale_tilt"]), "eta": _scalar(params[bsdf + "eta"])}


def _scalar(value) -> float:
    return float(np.asarray(value, np.float64).reshape(-1)[0])


def _shape_parameters(handle, key: str):
    """(parameters, prefix) of curve shape ``key``: the handle's (per frame) or, for static curves,
    whose parameters the handle leaves out, the shape's own."""
    if f"{key}.control_points" in handle.params.keys():
        return handle.params, f"{key}."
    import mitsuba as mi

    shape = next(s for s in handle.scene.shapes() if s.id() == key)
    return mi.traverse(shape), ""


def export_curves(handle, out: dict) -> None:
    """Every curve shape of ``handle`` (its current frame) into ``out``: ``curve_count``, and
    per shape j ``c{j}_points`` (P, 3), ``c{j}_radius`` (P,), ``c{j}_counts`` (curves,) and
    its fibre (``c{j}_sigma_a``, ``_beta_m``, ``_beta_n``, ``_tilt_degrees``, ``_eta``, or
    ``c{j}_colour`` for a bound material)."""
    shot = handle.shot
    hair = list(getattr(handle, "hair", ()))
    out["curve_count"] = np.int64(len(hair))
    for j, part in enumerate(hair):
        shape_params, prefix = _shape_parameters(handle, part.key)
        control = np.array(shape_params[prefix + "control_points"], np.float64).reshape(-1, 4)
        segments = np.array(shape_params[prefix + "segment_indices"], np.int64).reshape(-1)
        degree = curve_degree(len(control), segments)
        points, counts = (bspline_points if degree == 3 else polyline_points)(control, segments)
        key = f"c{j}_"
        out[key + "points"] = points[:, :3].astype(np.float32)
        out[key + "radius"] = np.maximum(points[:, 3], 0.0).astype(np.float32)
        out[key + "counts"] = counts
        curves = next((c for c in shot.curves if c.path == part.curves_path), None)
        material = shot.materials.get(curves.material) if curves is not None and curves.material else None
        fibre = fibre_parameters(shape_params, prefix, material.diffuse_color if material else (0.18, 0.18, 0.18))
        for name, value in fibre.items():
            out[key + name] = np.asarray(value, np.float64)


__all__ = ["export_curves", "bspline_points", "polyline_points", "curve_degree", "fibre_parameters",
           "EUMELANIN_SIGMA_A", "PHEOMELANIN_SIGMA_A", "POINTS_PER_SEGMENT"]
