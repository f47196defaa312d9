"""``facerender bench expressions``: ICT's 57 shapes carried onto the Lee Perry-Smith fit by
each expression method, measured (:mod:`rig.scan.expression_compare`) and timed.

The workload: ``fit-scan``'s own fit of ``../shared/assets/lee-perry-smith/LeePerrySmith.obj``
(its committed landmark file; the maps are not transferred), then every method of
:data:`rig.scan.expression_transfer.EXPRESSION_METHODS` on all 57 shapes. Printed: a table
per shape (eyeball seen through the lids L/R, mouth line seen into, inverted face triangles,
mean deformation-gradient error, largest distance from the additive points), the summary,
and the seconds: the transfer's factorisation and its 57 back-solves beside the peer, the
additive deltas on the same shapes, as a ratio. ``--json`` prints the rows and timings.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]
SHARED = REPO.parent / "shared" / "assets"
SCAN = SHARED / "lee-perry-smith" / "LeePerrySmith.obj"
FACEKIT = SHARED / "ict-facekit"
LANDMARKS = REPO / "scenes" / "assets" / "lee_perry_smith" / "LeePerrySmith.landmarks.json"


def run() -> dict:
    """Fit, then each method on the 57 shapes: ``{"rows": …, "summary": …, "seconds": …}``."""
    from rig.ict.facekit import EXPRESSIONS
    from rig.ict.obj import read_expression_points
    from rig.scan.expression_compare import EXTREME_SHAPES, compare_shape, summarise
    from rig.scan.expression_transfer import EXPRESSION_METHODS, transfer_expressions
    from rig.scan.ict_head import load_ict_head
    from rig.scan.landmarks import read_scan_landmarks
    from rig.scan.register import register
    from rig.scan.scan_mesh import read_scan_obj

    head, mesh = load_ict_head(FACEKIT)
    scan = read_scan_obj(SCAN)
    fitted = register(head, scan, read_scan_landmarks(LANDMARKS, len(scan.points))).fitted_points
    shapes = {n: read_expression_points(FACEKIT / f"{n}.obj", mesh) for n in EXPRESSIONS}
    seconds, reshapes = {}, {}
    for method in EXPRESSION_METHODS:
        t0 = time.perf_counter()
        reshapes[method] = transfer_expressions(head.neutral, fitted, method, head.triangles)
        t1 = time.perf_counter()
        for name, points in shapes.items():
            reshapes[method](name, points)  # cached inside the reshape for the measures below
        seconds[method] = {"factorise": t1 - t0, "57 shapes": time.perf_counter() - t1}
    corners = (int(head.landmarks[48]), int(head.landmarks[54]))
    rows = {n: compare_shape(n, head.neutral, p, fitted, head.triangles, reshapes, corners) for n, p in shapes.items()}
    return {"rows": rows, "summary": summarise(rows, reshapes), "seconds": seconds,
            "extreme_shapes": list(EXTREME_SHAPES)}


def print_table(result: dict) -> None:
    methods = [m for m in result["summary"] if m != "ict"]
    print("| shape | eye seen L / R, mouth seen into (ICT; " + "; ".join(methods)
          + ") | inverted face triangles (ICT; " + "; ".join(methods) + ") | gradient error mean ("
          + "; ".join(methods) + ") | from additive, max / p95 mm (" + "; ".join(methods[1:]) + ") |")
    print("|---|---|---|---|---|")
    extreme = result["extreme_shapes"]
    for name in extreme + [n for n in result["rows"] if n not in extreme]:
        r = result["rows"][name]
        who = ["ict"] + methods
        closure = "; ".join(f"{r[w]['eye_L_visible'] * 100:.1f} / {r[w]['eye_R_visible'] * 100:.1f}, "
                            f"{r[w]['mouth_see_through'] * 100:.0f} %" for w in who)
        flips = "; ".join(str(r[w]["flipped"]) for w in who)
        err = "; ".join(f"{r[m]['gradient_error_mean']:.4f}" for m in methods)
        far = "; ".join(f"{r[m]['from_additive_mm_max']:.2f} / {r[m]['from_additive_mm_p95']:.2f}" for m in methods[1:])
        print(f"| {'**' + name + '**' if name in extreme else name} | {closure} | {flips} | {err} | {far} |")
    print()
    for m, s in result["summary"].items():
        print(f"all 57, {m}: " + ", ".join(f"{k} {v:.4g}" for k, v in s.items()))
    add = result["seconds"]["additive"]["57 shapes"]
    for m, s in result["seconds"].items():
        total = s["factorise"] + s["57 shapes"]
        print(f"{m:9s}: factorise {s['factorise']:.2f} s, 57 shapes {s['57 shapes']:.2f} s, "
              f"total {total:.2f} s = {total / max(add, 1e-9):.1f}x the additive deltas' {add:.2f} s (peer)")


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="facerender bench expressions", description=__doc__.split("\n\n")[0])
    p.add_argument("--json", action="store_true", help="print one JSON object")
    args = p.parse_args(argv)
    if not SCAN.is_file():
        print(f"bench expressions: needs the scan {SCAN} (../shared)", file=sys.stderr)
        return 2
    result = run()
    if args.json:
        print(json.dumps(result, indent=1))
    else:
        print_table(result)
    return 0


if __name__ == "__main__":
    sys.exit(main())
