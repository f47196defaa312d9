"""Sampling SkelAnimation tracks at arbitrary times, as ``UsdAttribute::Get`` does.

Time samples are read once (:mod:`rig.usd_import`); here they are evaluated
at any (F,) array of stage time codes without pxr, matching USD's rules:

* before the first / after the last sample: clamped to that sample;
* between samples: linear (``(1 - a)·lo + a·hi``) for float, float3 and half3
  values (half3: each product and the sum rounded to half, as ``GfLerp`` on
  ``GfVec3h`` computes) and
  ``GfSlerp`` for quaternions; or the lower sample when the stage's
  interpolation type is *held*;
* an attribute with only a default value is constant.
"""

from __future__ import annotations

import numpy as np

from .character import Track


def _bracket(times: np.ndarray, t: np.ndarray, held: bool):
    """Lower index (F,), upper index (F,), alpha (F,) float64 in [0, 1]."""
    T = times.shape[0]
    if T == 1:
        z = np.zeros(t.shape, np.int64)
        return z, z, np.zeros(t.shape)
    # (np.minimum/np.maximum rather than np.clip: the same values, a fraction of
    # np.clip's per-call cost, which is all of it for the one time of a frame)
    hi = np.searchsorted(times, t, side="right")  # first sample > t
    hi = np.minimum(np.maximum(hi, 1), T - 1)
    lo = hi - 1
    t_lo = times[lo]
    alpha = np.minimum(np.maximum((t - t_lo) / (times[hi] - t_lo), 0.0), 1.0)
    # Exactly on / past the last sample: take the upper one whole.
    if held:
        at_or_past_hi = t >= times[hi]
        lo = np.where(at_or_past_hi, hi, lo)
        alpha = np.zeros_like(alpha)
    return lo, hi, alpha


def slerp(alpha: np.ndarray, q0: np.ndarray, q1: np.ndarray) -> np.ndarray:
    """``GfSlerp`` for quaternions (real, i, j, k), float64.

    alpha: (F, 1...) broadcastable; q0, q1: (..., 4). Takes the short way
    (flips q1 when the dot product is negative); falls back to linear
    blending when the quaternions are within 1e-5 of each other. The result is
    not renormalised (GfSlerp does not)."""
    q0 = np.asarray(q0, np.float64)
    q1 = np.asarray(q1, np.float64)
    alpha = np.asarray(alpha, np.float64)
    cos = np.sum(q0 * q1, axis=-1)
    flip = cos < 0.0
    cos = np.abs(cos)
    near = (1.0 - cos) <= 1e-5
    theta = np.arccos(np.clip(cos, -1.0, 1.0))
    sin = np.sin(theta)
    safe = np.where(near, 1.0, sin)
    s0 = np.where(near, 1.0 - alpha, np.sin((1.0 - alpha) * theta) / safe)
    s1 = np.where(near, alpha, np.sin(alpha * theta) / safe)
    s1 = np.where(flip, -s1, s1)
    return s0[..., None] * q0 + s1[..., None] * q1


def sample_track(track: Track, times, kind: str = "linear", held: bool = False) -> np.ndarray:
    """Values of ``track`` at ``times``.

    track: see :class:`rig.character.Track`, values (T, K, ...) or (T, K).
    times: (F,) stage time codes (float). kind: "linear" (float/float3),
    "half" (half3: linear with each
    product and the sum rounded to float16, as GfLerp on GfVec3h does) or "quat" (GfSlerp).
    held: the stage's interpolation type is held.
    Returns (F, K, ...) float32.
    """
    t = np.atleast_1d(np.asarray(times, dtype=np.float64))
    vals = track.values
    if track.times.size == 0:
        return np.broadcast_to(vals[0], (t.size,) + vals.shape[1:]).astype(np.float32)
    lo, hi, alpha = _bracket(track.times, t, held)
    if not alpha.any():
        # Every time on a sample (whole frames of a keyed animation) or held: the samples
        # themselves, as the blend below would give them; skips its float64 slerp/lerp
        # (at F = 1 most of a call's pose sampling). A time on the last sample brackets the last
        # span at alpha 1 and still blends.
        return vals[lo].astype(np.float32)
    a = vals[lo].astype(np.float64)
    b = vals[hi].astype(np.float64)
    al = alpha.reshape((-1,) + (1,) * (vals.ndim - 1))
    if kind == "quat":
        out = slerp(alpha.reshape((-1,) + (1,) * (vals.ndim - 2)), a, b)
    elif kind == "half":
        # GfLerp on GfVec3h: each product is stored as half, then their sum.
        lo_part = ((1.0 - al) * a).astype(np.float16).astype(np.float64)
        hi_part = (al * b).astype(np.float16).astype(np.float64)
        out = (lo_part + hi_part).astype(np.float16)
    else:
        out = (1.0 - al) * a + al * b
    out = np.where((alpha == 0.0).reshape(al.shape), a, out)  # exact samples pass through
    return out.astype(np.float32)


def time_range(tracks) -> tuple[float, float] | None:
    """(first, last) time code over the tracks' samples, or None if none is sampled."""
    ts = [tr.times for tr in tracks if tr is not None and tr.times.size]
    if not ts:
        return None
    allt = np.concatenate(ts)
    return float(allt.min()), float(allt.max())


__all__ = ["sample_track", "slerp", "time_range"]
