"""The expression methods of :mod:`.expression_transfer` measured side by side on one fit.

Per shape and method: lid and lip closure (:mod:`.closure`: eyeball seen through the lids,
mouth's centre line seen into), inverted face triangles (normal against the fitted
neutral's), the per-triangle deformation-gradient error against ICT's own shape (how
faithfully the method reproduces ICT's local deformation on the new face; Frobenius norm,
unitless, face triangles), and how far the method's face points lie from the additive
method's (mm). ICT's own shape gets the closure and inversion figures as the reference.

Points (N, 3) cm, ICT skin space; ``shapes`` name -> ICT expression points.
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from . import ict_regions as R
from .closure import eye_visible_fraction, mouth_see_through_fraction
from .deformation_transfer import flipped_triangles, gradient_error
from .errors import ScanFitError
from .expression_transfer import EXPRESSION_METHODS, transfer_expressions

#: The extreme shapes the methods are judged on (ICT's names; left side where paired).
EXTREME_SHAPES = ("jawOpen", "mouthFunnel", "mouthPucker", "eyeBlink_L", "eyeBlink_R", "eyeSquint_L",
                  "browInnerUp_L", "cheekPuff_L", "mouthSmile_L")


def closure(points: np.ndarray, triangles: np.ndarray, mouth_corners: tuple[int, int]) -> dict:
    """Eyeball seen through each eye's lids and the mouth's line seen into (fractions, 0 = closed)."""
    return {"eye_L_visible": eye_visible_fraction(points, triangles, R.EYEBALL_L),
            "eye_R_visible": eye_visible_fraction(points, triangles, R.EYEBALL_R),
            "mouth_see_through": mouth_see_through_fraction(points, triangles, mouth_corners)}


def compare_shape(name: str, ict_neutral: np.ndarray, ict_points: np.ndarray, fitted: np.ndarray,
                  triangles: np.ndarray, reshapes: dict, mouth_corners: tuple[int, int],
                  with_closure: bool = True) -> dict:
    """One shape's row: ``{"ict": {...}, method: {...}, ...}`` for each ``reshapes`` method
    (name -> the reshape of :func:`.expression_transfer.transfer_expressions`)."""
    face_tris = triangles[(triangles <= R.FACE[1]).all(1)]
    face = R.span(R.FACE)
    row = {"ict": {"flipped": int(flipped_triangles(ict_neutral, ict_points, face_tris).sum())}}
    if with_closure:
        row["ict"].update(closure(ict_points, triangles, mouth_corners))
    additive = None
    for method, reshape in reshapes.items():
        pts = reshape(name, ict_points)
        additive = pts if method == "additive" else additive
        err = gradient_error(fitted, pts, ict_neutral, ict_points, face_tris)
        m = {"flipped": int(flipped_triangles(fitted, pts, face_tris).sum()),
             "gradient_error_mean": float(err.mean()), "gradient_error_p95": float(np.percentile(err, 95))}
        if additive is not None and method != "additive":
            d = np.linalg.norm(pts[face] - additive[face], axis=1) * 10.0
            m["from_additive_mm_max"], m["from_additive_mm_p95"] = float(d.max()), float(np.percentile(d, 95))
        if with_closure:
            m.update(closure(pts, triangles, mouth_corners))
        row[method] = m
    return row


def summarise(rows: dict, methods) -> dict:
    """Per method, over all ``rows``: mean gradient error, inverted triangles in all, the
    largest distance from the additive points (mm)."""
    out = {}
    for method in methods:
        ms = [r[method] for r in rows.values()]
        out[method] = {"gradient_error_mean": float(np.mean([m["gradient_error_mean"] for m in ms])),
                       "flipped_total": int(sum(m["flipped"] for m in ms))}
        if method != "additive":
            out[method]["from_additive_mm_max"] = float(max(m["from_additive_mm_max"] for m in ms))
    out["ict"] = {"flipped_total": int(sum(r["ict"]["flipped"] for r in rows.values()))}
    return out


def expression_reshape(facekit: Path, head, mesh, fitted: np.ndarray, method: str):
    """The importer's ``reshape`` for ``method`` and its report: the method, seconds, and
    the extreme shapes (:data:`EXTREME_SHAPES`) measured beside
    the additive deltas, with a summary over all 57 (:func:`compare_shape`, :func:`summarise`)."""
    from ..ict.facekit import EXPRESSIONS
    from ..ict.obj import read_expression_points

    if method not in EXPRESSION_METHODS:
        raise ScanFitError(f"expression method {method!r}: expected one of {', '.join(EXPRESSION_METHODS)}")
    shapes = {n: read_expression_points(facekit / f"{n}.obj", mesh) for n in EXPRESSIONS}
    t0 = time.perf_counter()
    reshape = transfer_expressions(head.neutral, fitted, method, head.triangles)
    reshapes = {"additive": transfer_expressions(head.neutral, fitted), **({method: reshape} if method != "additive" else {})}
    corners = (int(head.landmarks[48]), int(head.landmarks[54]))
    rows = {n: compare_shape(n, head.neutral, p, fitted, head.triangles, reshapes, corners, n in EXTREME_SHAPES)
            for n, p in shapes.items()}
    report = {"method": method, "seconds": time.perf_counter() - t0,
              "extreme_shapes": {n: rows[n] for n in EXTREME_SHAPES}, "all_57": summarise(rows, reshapes)}
    return reshape, report
