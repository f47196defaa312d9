"""Landmarks that start the fit: ICT's 68 Multi-PIE landmark vertices
(``vertex_indices.json``, ``idx_to_landmark_verts``) and the scan's matching vertices,
read from a small JSON file committed with the asset.

A scan's landmark file::

    {"scan": "LeePerrySmith.obj", "vertex_count": 8844,
     "how": "...", "vertices": [68 0-based scan vertex indices, Multi-PIE order]}

``vertex_count`` ties the file to one scan: a file made for another mesh is refused.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from .errors import ScanFitError

LANDMARK_COUNT = 68


def read_ict_landmarks(path: str | Path, vertex_count: int) -> np.ndarray:
    """(68,) int64 ICT vertex indices from ``vertex_indices.json``."""
    path = Path(path)
    try:
        idx = np.asarray(json.loads(path.read_text())["idx_to_landmark_verts"], dtype=np.int64)
    except FileNotFoundError:
        raise ScanFitError("ICT landmark file not found", file=path) from None
    except (KeyError, ValueError, TypeError) as err:
        raise ScanFitError(f"no 'idx_to_landmark_verts' list of vertex indices: {err}", file=path) from None
    _check(idx, vertex_count, path)
    return idx


def read_scan_landmarks(path: str | Path, vertex_count: int) -> np.ndarray:
    """(68,) int64 scan vertex indices from a scan landmark file (module docstring)."""
    path = Path(path)
    if not path.is_file():
        raise ScanFitError("scan landmark file not found", file=path)
    try:
        doc = json.loads(path.read_text())
        idx = np.asarray(doc["vertices"], dtype=np.int64)
        count = int(doc["vertex_count"])
    except (KeyError, ValueError, TypeError) as err:
        raise ScanFitError(f"not a scan landmark file (want 'vertices' and 'vertex_count'): {err}", file=path) from None
    if count != vertex_count:
        raise ScanFitError(f"made for a scan of {count} vertices, this scan has {vertex_count}", file=path)
    _check(idx, vertex_count, path)
    return idx


def write_scan_landmarks(path: str | Path, scan_name: str, vertices: np.ndarray, vertex_count: int, how: str) -> None:
    """Write a scan landmark file (module docstring)."""
    doc = {"scan": scan_name, "vertex_count": int(vertex_count), "how": how,
           "vertices": [int(v) for v in vertices]}
    Path(path).write_text(json.dumps(doc, indent=1) + "\n")


def _check(idx: np.ndarray, vertex_count: int, path: Path) -> None:
    if idx.shape != (LANDMARK_COUNT,):
        raise ScanFitError(f"{idx.size} landmarks, want {LANDMARK_COUNT} (Multi-PIE order)", file=path)
    if idx.min() < 0 or idx.max() >= vertex_count:
        bad = int(idx[(idx < 0) | (idx >= vertex_count)][0])
        raise ScanFitError(f"landmark vertex {bad} is out of range 0..{vertex_count - 1}", file=path)


def axis_guess(head_points: np.ndarray, scan_points: np.ndarray):
    """A rough scan -> ICT similarity for a scan that is, like ICT, Y up and facing +Z:
    the nose tips (the most forward points) matched, scale from the nose-to-crown height.
    Good enough to start a fit without landmarks; used once, to make a landmark file."""
    from .similarity import Similarity

    nose_h, nose_s = head_points[np.argmax(head_points[:, 2])], scan_points[np.argmax(scan_points[:, 2])]
    scale = (head_points[:, 1].max() - nose_h[1]) / (scan_points[:, 1].max() - nose_s[1])
    return Similarity(np.eye(3), float(scale), nose_h - scale * nose_s)


def landmarks_from_fit(fitted_landmarks: np.ndarray, scan_points_ict: np.ndarray) -> np.ndarray:
    """(L,) the scan vertex nearest each fitted ICT landmark (both (.., 3) in ICT space, cm)."""
    from scipy.spatial import cKDTree

    _, idx = cKDTree(scan_points_ict).query(fitted_landmarks)
    return np.asarray(idx, np.int64)
