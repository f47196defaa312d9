"""Do the fitted character's lids and lips still close? Measured by looking: rays cast
straight at the face (down -Z, the way it faces) over an eye or the mouth, and the share
of them that reach the eyeball or the mouth's inside before any skin.

Points (N, 3) cm, skin space (Y up, facing +Z); triangles (T, 3) vertex indices.
"""

from __future__ import annotations

import numpy as np

from . import ict_regions as R


def first_hits(origins_xy: np.ndarray, points: np.ndarray, triangles: np.ndarray) -> np.ndarray:
    """(Q,) z of the first (highest) hit of each ray x, y = origins_xy (Q, 2), going down -Z,
    on ``triangles``; -inf where it misses. 2-D edge tests then the plane's z (exact)."""
    a, b, c = (points[triangles[:, k]] for k in range(3))
    out = np.full(len(origins_xy), -np.inf)
    for start in range(0, len(origins_xy), 256):
        q = origins_xy[start:start + 256, None, :]                    # (q, 1, 2)
        def edge(p0, p1):
            return (p1[None, :, 0] - p0[None, :, 0]) * (q[..., 1] - p0[None, :, 1]) \
                - (p1[None, :, 1] - p0[None, :, 1]) * (q[..., 0] - p0[None, :, 0])
        w0, w1, w2 = edge(b, c), edge(c, a), edge(a, b)
        area = w0 + w1 + w2
        inside = ((w0 >= 0) & (w1 >= 0) & (w2 >= 0)) | ((w0 <= 0) & (w1 <= 0) & (w2 <= 0))
        inside &= area != 0
        with np.errstate(divide="ignore", invalid="ignore"):
            z = (w0 * a[None, :, 2] + w1 * b[None, :, 2] + w2 * c[None, :, 2]) / area
        out[start:start + 256] = np.where(inside, z, -np.inf).max(1, initial=-np.inf)
    return out


def _grid(centre: np.ndarray, half_w: float, half_h: float, step: float = 0.05) -> np.ndarray:
    xs = np.arange(centre[0] - half_w, centre[0] + half_w + 1e-9, step)
    ys = np.arange(centre[1] - half_h, centre[1] + half_h + 1e-9, step)
    return np.stack(np.meshgrid(xs, ys), -1).reshape(-1, 2)


def _local(triangles: np.ndarray, lo: int, hi: int, points: np.ndarray | None = None,
           rays: np.ndarray | None = None) -> np.ndarray:
    """Triangles of the vertex range lo..hi; with ``points`` and ``rays``, only those whose
    x, y bounds overlap the rays' (a cheap cull before the exact test)."""
    tris = triangles[((triangles >= lo) & (triangles <= hi)).all(1)]
    if rays is not None:
        xy = points[tris][..., :2]
        lo_xy, hi_xy = rays.min(0), rays.max(0)
        tris = tris[((xy.max(1) >= lo_xy) & (xy.min(1) <= hi_xy)).all(1)]
    return tris


def eye_visible_fraction(points: np.ndarray, triangles: np.ndarray, eyeball: tuple[int, int]) -> float:
    """Share of the rays over the eyeball's front (its iris-side disc, radius 0.8 of the
    eye's) that meet the eyeball before the face's skin: 0 is a closed eye."""
    ball = points[R.span(eyeball)]
    centre = ball.mean(0)
    radius = 0.8 * (ball[:, 0].max() - ball[:, 0].min()) / 2
    rays = _grid(centre, radius, radius)
    rays = rays[np.linalg.norm(rays - centre[:2], axis=1) < radius]
    eye_z = first_hits(rays, points, _local(triangles, *eyeball, points, rays))
    skin_z = first_hits(rays, points, _local(triangles, R.FACE[0], R.FACE[1], points, rays))
    seen = np.isfinite(eye_z) & (eye_z > skin_z)
    return float(seen.sum() / max(np.isfinite(eye_z).sum(), 1))


def mouth_see_through_fraction(points: np.ndarray, triangles: np.ndarray, corners: tuple[int, int]) -> float:
    """Share of the rays on the mouth's centre line (the middle half between the corner
    vertices ``corners``, 4 mm high) that meet the mouth's inside (socket, teeth, gums,
    tongue) before the lips: 0 is lips in contact."""
    l, r = points[corners[0]], points[corners[1]]
    centre = (l + r) / 2
    rays = _grid(centre, abs(l[0] - r[0]) / 4, 0.2)
    inside_z = first_hits(rays, points, _local(triangles, R.MOUTH_SOCKET[0], R.TEETH[1], points, rays))
    skin_z = first_hits(rays, points, _local(triangles, R.FACE[0], R.FACE[1], points, rays))
    return float((np.isfinite(inside_z) & (inside_z > skin_z)).mean())
