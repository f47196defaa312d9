"""Reading a head scan's OBJ (a ZBrush or photogrammetry export): positions, one UV set,
polygons with ``v/vt`` corners.

Positions are in the scan's own units and axes (the fit's similarity transform finds
both); indices come back 0-based. A scan without texture coordinates cannot carry its
maps onto the character, so it is refused (:class:`ScanFitError` naming the file).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .errors import ScanFitError


@dataclass(frozen=True)
class ScanMesh:
    """A scan as the fit uses it.

    points: (N, 3) float64, scan space, scan units. uv: (T, 2) float64.
    triangles: (M, 3) int64 vertex indices (polygons fanned); triangle_uv: (M, 3) int64
    indices into ``uv``; triangle_face: (M,) int64, the polygon each triangle came from.
    """

    path: Path
    points: np.ndarray
    uv: np.ndarray
    triangles: np.ndarray
    triangle_uv: np.ndarray
    triangle_face: np.ndarray


def _floats(path: Path, rows: list[bytes], keyword: str, ncols: int) -> np.ndarray:
    toks = b" ".join(rows).split()
    try:
        arr = np.array(toks, dtype=np.float64).reshape(len(rows), ncols) if rows else np.zeros((0, ncols))
    except ValueError:
        raise ScanFitError(f"'{keyword}' lines are not {ncols} numbers each", file=path) from None
    if not np.isfinite(arr).all():
        raise ScanFitError(f"a '{keyword}' line holds a non-finite number", file=path)
    return arr


def read_scan_obj(path: str | Path) -> ScanMesh:
    """Parse ``path``; raises ScanFitError naming the file for a missing file, a scan with no
    UVs, a face corner without a UV, or an index out of range. Trailing NUL padding
    (some exporters leave it) is ignored."""
    path = Path(path)
    if not path.is_file():
        raise ScanFitError("scan OBJ not found", file=path)
    v, vt, faces = [], [], []
    for line in path.read_bytes().replace(b"\x00", b"").splitlines():
        key, _, rest = line.strip().partition(b" ")
        if key == b"v":
            v.append(b" ".join(rest.split()[:3]))  # ignore per-vertex colours
        elif key == b"vt":
            vt.append(b" ".join(rest.split()[:2]))
        elif key == b"f":
            faces.append(rest.split())
    points = _floats(path, v, "v", 3)
    uv = _floats(path, vt, "vt", 2)
    if not len(points) or not faces:
        raise ScanFitError("no vertices or no faces: not a mesh", file=path)
    if not len(uv):
        raise ScanFitError("the scan has no texture coordinates ('vt'): its maps cannot be transferred", file=path)
    tri, tri_uv, tri_face = [], [], []
    for fi, corners in enumerate(faces):
        parts = [c.split(b"/") for c in corners]
        if len(parts) < 3 or any(len(p) < 2 or not p[1] for p in parts):
            raise ScanFitError(f"face {fi + 1} has a corner without a texture coordinate "
                               f"({b' '.join(corners).decode(errors='replace')!r}); every corner needs 'v/vt'", file=path)
        try:
            vi = [int(p[0]) for p in parts]
            ti = [int(p[1]) for p in parts]
        except ValueError:
            raise ScanFitError(f"face {fi + 1}: corners {b' '.join(corners).decode(errors='replace')!r} "
                               "are not integer 'v/vt' indices", file=path) from None
        for k in range(1, len(vi) - 1):  # fan
            tri.append((vi[0], vi[k], vi[k + 1]))
            tri_uv.append((ti[0], ti[k], ti[k + 1]))
            tri_face.append(fi)
    triangles = np.asarray(tri, dtype=np.int64) - 1
    triangle_uv = np.asarray(tri_uv, dtype=np.int64) - 1
    for name, idx, n in (("vertex", triangles, len(points)), ("texture-coordinate", triangle_uv, len(uv))):
        if idx.min() < 0 or idx.max() >= n:
            bad = int(idx[(idx < 0) | (idx >= n)][0]) + 1
            raise ScanFitError(f"face {name} index {bad} is out of range 1..{n} (relative indices are not supported)",
                               file=path)
    return ScanMesh(path, points, uv, triangles, triangle_uv, np.asarray(tri_face, dtype=np.int64))
