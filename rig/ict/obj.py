"""Reading the ICT FaceKit's OBJ and MTL files (numpy only, vectorised where the files are large).

Positions are cm in the OBJ's own space; indices come back 0-based. Every parse error is an
:class:`IctImportError` naming the file, the line and the value.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .facekit import IctImportError


@dataclass(frozen=True)
class ObjMesh:
    """The neutral OBJ's data.

    points: (N, 3) float64, OBJ space, cm. uv: (T, 2) float64.
    face_counts: (F,) int32. face_vertex_indices / face_uv_indices: (sum counts,) int32, 0-based.
    groups: material name -> (faces,) int32 face indices, in file order of first use.
    """

    path: Path
    points: np.ndarray
    uv: np.ndarray
    face_counts: np.ndarray
    face_vertex_indices: np.ndarray
    face_uv_indices: np.ndarray
    groups: dict[str, np.ndarray]
    mtllib: str | None


def _find_bad_line(path: Path, lines: list[bytes], keyword: bytes, ncols: int) -> str:
    """Slow path: describe the first line starting with ``keyword`` that does not parse."""
    for lineno, line in enumerate(lines, 1):
        if not line.startswith(keyword + b" "):
            continue
        toks = line.split()[1:]
        try:
            vals = [float(t) for t in toks]
        except ValueError:
            vals = None
        if vals is None or len(vals) != ncols or not all(math.isfinite(v) for v in vals):
            text = line.decode("utf-8", "replace").strip()
            return f"{path}:{lineno}: cannot parse {keyword.decode()!r} line (want {ncols} finite numbers): {text!r}"
    return f"{path}: cannot parse the {keyword.decode()!r} lines"


def _parse_floats(path: Path, lines: list[bytes], keyword: bytes, ncols: int) -> np.ndarray:
    """All ``keyword`` lines as an (M, ncols) float64 array, vectorised (one numpy call)."""
    prefix = keyword + b" "
    rows = [ln for ln in lines if ln.startswith(prefix)]
    if not rows:
        return np.zeros((0, ncols))
    toks = b" ".join(r[len(prefix):] for r in rows).split()
    if len(toks) != ncols * len(rows):
        raise IctImportError(_find_bad_line(path, lines, keyword, ncols))
    try:
        arr = np.array(toks, dtype=np.float64).reshape(len(rows), ncols)
    except ValueError:
        raise IctImportError(_find_bad_line(path, lines, keyword, ncols)) from None
    if not np.isfinite(arr).all():
        raise IctImportError(_find_bad_line(path, lines, keyword, ncols))
    return arr


def _read_lines(path: Path) -> list[bytes]:
    if not path.is_file():
        raise IctImportError(f"{path}: file not found (ICT FaceKit OBJ/MTL expected here)")
    return path.read_bytes().splitlines()


_OBJ_IGNORED = {b"#", b"o", b"g", b"s", b"vn", b"mtllib", b"usemtl", b"v", b"vt", b"f"}


def read_neutral_obj(path: Path) -> ObjMesh:
    """Parse the neutral OBJ: positions, UVs, polygons with v/vt indices, usemtl groups."""
    lines = _read_lines(path)
    points = _parse_floats(path, lines, b"v", 3)
    uv = _parse_floats(path, lines, b"vt", 2)
    counts: list[int] = []
    corners: list[bytes] = []
    groups: dict[str, list[int]] = {}
    current: str | None = None
    mtllib: str | None = None
    nface = 0
    for lineno, line in enumerate(lines, 1):
        if not line or line[:1] == b"#":
            continue
        key, _, rest = line.partition(b" ")
        if key == b"f":
            toks = rest.split()
            if len(toks) < 3:
                raise IctImportError(f"{path}:{lineno}: a face needs at least 3 corners: {line.decode(errors='replace')!r}")
            if current is None:
                raise IctImportError(f"{path}:{lineno}: face before any 'usemtl' (every face needs a material group)")
            counts.append(len(toks))
            corners.extend(toks)
            groups[current].append(nface)
            nface += 1
        elif key == b"usemtl":
            current = rest.strip().decode("utf-8", "replace")
            if not re.fullmatch(r"[A-Za-z_][A-Za-z0-9_]*", current):
                raise IctImportError(f"{path}:{lineno}: material name {current!r} is not a valid USD prim name")
            groups.setdefault(current, [])
        elif key == b"mtllib":
            mtllib = rest.strip().decode("utf-8", "replace")
        elif key not in _OBJ_IGNORED and key.strip():
            raise IctImportError(f"{path}:{lineno}: unsupported OBJ statement {key.decode(errors='replace')!r}")
    if not counts:
        raise IctImportError(f"{path}: no faces")
    # corners are 'v/vt' (or 'v/vt/vn'); split them with one bytes join + numpy
    parts = [c.split(b"/") for c in corners]
    try:
        vi = np.array([p[0] for p in parts], dtype=np.int64)
        ti = np.array([p[1] if len(p) > 1 else b"x" for p in parts], dtype=np.int64)
    except ValueError:
        bad = next(c for c, p in zip(corners, parts) if len(p) < 2 or not p[0].isdigit() or not p[1].isdigit())
        raise IctImportError(
            f"{path}: face corner {bad.decode(errors='replace')!r} is not 'v/vt' with positive indices "
            "(every corner needs a texture coordinate; relative indices are not supported)"
        ) from None
    for name, idx, n in (("vertex", vi, len(points)), ("texture-coordinate", ti, len(uv))):
        if idx.min() < 1 or idx.max() > n:
            bad = idx[(idx < 1) | (idx > n)][0]
            raise IctImportError(f"{path}: face {name} index {bad} is out of range 1..{n}")
    return ObjMesh(
        path=path,
        points=points,
        uv=uv,
        face_counts=np.asarray(counts, dtype=np.int32),
        face_vertex_indices=(vi - 1).astype(np.int32),
        face_uv_indices=(ti - 1).astype(np.int32),
        groups={k: np.asarray(v, dtype=np.int32) for k, v in groups.items() if v},
        mtllib=mtllib,
    )


def read_expression_points(path: Path, neutral: ObjMesh) -> np.ndarray:
    """(N, 3) float64 positions of an expression OBJ, checked against the neutral's topology."""
    lines = _read_lines(path)
    pts = _parse_floats(path, lines, b"v", 3)
    if len(pts) != len(neutral.points):
        raise IctImportError(
            f"{path}: has {len(pts)} vertices, the neutral {neutral.path.name} has {len(neutral.points)} "
            "(expression meshes must share the neutral's topology)"
        )
    nf = sum(1 for ln in lines if ln.startswith(b"f "))
    if nf != len(neutral.face_counts):
        raise IctImportError(
            f"{path}: has {nf} faces, the neutral {neutral.path.name} has {len(neutral.face_counts)}"
        )
    return pts


def read_mtl(path: Path) -> dict[str, dict[str, list[float]]]:
    """MTL materials: name -> {statement: [numbers]} (Kd, Ks, Ns, Tf, d, ...)."""
    out: dict[str, dict[str, list[float]]] = {}
    current = None
    for lineno, raw in enumerate(_read_lines(path), 1):
        line = raw.decode("utf-8", "replace").strip()
        if not line or line.startswith("#"):
            continue
        key, *vals = line.split()
        if key == "newmtl":
            current = out.setdefault(" ".join(vals), {})
            continue
        if current is None:
            raise IctImportError(f"{path}:{lineno}: statement before 'newmtl': {line!r}")
        if key.startswith("map_") or key in ("bump", "disp", "refl"):
            continue  # ICT ships no texture maps
        try:
            current[key] = [float(v) for v in vals]
        except ValueError:
            raise IctImportError(f"{path}:{lineno}: cannot parse {key!r} values: {line!r}") from None
    return out


def group_vertices(mesh: ObjMesh, names: tuple[str, ...]) -> np.ndarray:
    """(K,) sorted unique vertex indices of the faces in the material groups ``names``."""
    starts = np.concatenate([[0], np.cumsum(mesh.face_counts)[:-1]])
    out = []
    for name in names:
        if name not in mesh.groups:
            raise IctImportError(f"{mesh.path}: material group {name!r} not found (groups: {', '.join(mesh.groups)})")
        for f in mesh.groups[name]:
            out.append(mesh.face_vertex_indices[starts[f]:starts[f] + mesh.face_counts[f]])
    return np.unique(np.concatenate(out))
