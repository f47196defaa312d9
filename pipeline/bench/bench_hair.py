"""``facerender bench hair``: what a shot's curves (brows, lashes, vellus) add to a frame, beside
the same shot without them, from one run.

The workload: frames of a shot (default 2-4 of ``scenes/default.usda``) at ``preview``,
measured twice by :func:`pipeline.bench.bench_render.measure` (rig, maps, update, render,
write per frame; the first frame the warm-up): as it is, and through a scratch layer over
it that deactivates every BasisCurves prim (so the lash cards the curves hide render
again: the character as it was before its groom). The two runs alternate ``--repeats``
times; printed: ms per frame of each (medians), their ratio (the goal: at most
:data:`GOAL` more), the strands and control points, and the kernels compiled after the
first frame with the curves (must be 0).

    facerender bench hair [--shot scenes/default.usda] [--frames 2-4] [--width W --height H]
                          [--spp N] [--repeats 1] [--exclude Vellus] [--json]
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import tempfile
from pathlib import Path

import rig.backend  # noqa: F401  (libLLVM before drjit)

REPO = Path(__file__).resolve().parents[2]
DEFAULT_SHOT = REPO / "scenes" / "default.usda"
DEFAULT_FRAMES = "2-4"
GOAL = 0.25  # at most 25 % more per preview frame


def without_curves(shot_path: Path, out_dir: Path, name: str, drop=lambda path: True) -> tuple[Path, int, int]:
    """(a layer ``out_dir/<name>.usda`` over ``shot_path`` in which the BasisCurves prims whose path
    ``drop`` accepts are inactive, the strands and control points of those left active)."""
    from pxr import Sdf, Usd, UsdGeom

    stage = Usd.Stage.Open(str(shot_path))
    layer = Sdf.Layer.CreateNew(str(out_dir / f"{name}.usda"))
    layer.subLayerPaths.append(str(Path(shot_path).resolve()))
    source = stage.GetRootLayer().pseudoRoot
    for key in ("startTimeCode", "endTimeCode", "framesPerSecond", "timeCodesPerSecond", "metersPerUnit",
                "upAxis", "renderSettingsPrimPath"):  # stage metadata is the root layer's: copied
        if source.HasInfo(key):
            layer.pseudoRoot.SetInfo(key, source.GetInfo(key))
    strands = points = 0
    for prim in stage.Traverse():
        if not prim.IsA(UsdGeom.BasisCurves):
            continue
        if drop(str(prim.GetPath())):
            Sdf.CreatePrimInLayer(layer, prim.GetPath()).active = False
            continue
        curves = UsdGeom.BasisCurves(prim)
        strands += len(curves.GetCurveVertexCountsAttr().Get() or ())
        points += len(curves.GetPointsAttr().Get() or ())
    layer.Save()
    return Path(layer.identifier), strands, points


def run(shot=DEFAULT_SHOT, frames: str = DEFAULT_FRAMES, *, width=None, height=None, spp=None, repeats: int = 1,
        exclude=(), as_json: bool = False, out=None) -> dict:
    """Measure the shot with and without its curves; print a table (or JSON); return the figures.
    exclude: the curves whose prim path contains one of these are left out of "with" too."""
    from pipeline.bench.bench_render import machine, measure

    shot = Path(shot)
    if not shot.is_file():
        raise FileNotFoundError(f"{shot}: no such shot")
    if repeats < 1:
        raise ValueError("--repeats must be at least 1")
    runs: dict[str, list] = {"with": [], "without": []}
    with tempfile.TemporaryDirectory(prefix="facerender-bench-hair-") as tmp:
        grown, strands, points = without_curves(shot, Path(tmp), "with", lambda p: any(e in p for e in exclude))
        bald, *_ = without_curves(shot, Path(tmp), "without")
        if not strands:
            raise ValueError(f"{shot}: the shot has no BasisCurves to measure")
        for _ in range(repeats):
            for kind, path in (("with", grown), ("without", bald)):
                runs[kind].append(measure(path, frames, "preview", width=width, height=height, spp=spp))
    ms = {kind: statistics.median(r["ms_per_frame"]["total"] for r in rs) for kind, rs in runs.items()}
    stage_ms = {kind: {k: statistics.median(r["ms_per_frame"][k] for r in rs)
                       for k in ("rig", "maps", "update", "render", "write")} for kind, rs in runs.items()}
    first = runs["with"][0]
    result = {"shot": str(shot), "frames": first["frames"], "width": first["width"], "height": first["height"],
              "spp": first["spp"], "exclude": list(exclude), "strands": strands, "points": points,
              "ms_per_frame": ms, "stages": stage_ms,
              "ratio": ms["with"] / ms["without"], "goal": GOAL, "met": ms["with"] / ms["without"] <= 1 + GOAL,
              "kernels_compiled_after_first": max(r["kernels_compiled_after_first"] for r in runs["with"]),
              "kernels_new_after_first": max(r["kernels_new_after_first"] for r in runs["with"]),
              "repeats": repeats, "machine": machine()}
    out = sys.stdout if out is None else out
    print(json.dumps(result) if as_json else format_table(result), file=out)
    return result


def format_table(r: dict) -> str:
    m = r["machine"]
    lines = [f"facerender bench hair: {r['shot']}, frames {r['frames'][0]}-{r['frames'][-1]} at {r['width']}x"
             f"{r['height']}, {r['spp']} spp, preview (frame {r['frames'][0]} the warm-up; median of the rest, "
             f"{r['repeats']} run(s) each, alternating)",
             f"machine: {m['cpu_model']}, {m['cores']} cores, load {m['load_1min']} at the end",
             f"curves: {r['strands']} strands, {r['points']} control points"
             + (f" (without those named {', '.join(r['exclude'])})" if r["exclude"] else ""), "",
             f"{'':<16}" + "".join(f"{k:>9}" for k in ("rig", "maps", "update", "render", "write", "total"))]
    for kind in ("with", "without"):
        s = r["stages"][kind]
        lines.append(f"{kind + ' curves':<16}" + "".join(f"{s[k]:>9.1f}" for k in s)
                     + f"{r['ms_per_frame'][kind]:>9.1f}")
    lines += ["", f"with / without = {r['ratio']:.3f} ({100 * (r['ratio'] - 1):+.1f} %; goal at most "
                  f"+{100 * r['goal']:.0f} %: {'goal met' if r['met'] else 'goal not met'})",
              f"kernels compiled after frame 1 with the curves: {r['kernels_compiled_after_first']} (new to the "
              f"process: {r['kernels_new_after_first']})"]
    return "\n".join(lines)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="facerender bench hair", description=__doc__.split("\n")[0])
    parser.add_argument("--shot", default=str(DEFAULT_SHOT))
    parser.add_argument("--frames", default=DEFAULT_FRAMES, help="the first is the warm-up")
    parser.add_argument("--width", type=int)
    parser.add_argument("--height", type=int)
    parser.add_argument("--spp", type=int)
    parser.add_argument("--repeats", type=int, default=1)
    parser.add_argument("--exclude", action="append", default=[], metavar="NAME",
                        help="leave out the curves whose prim path contains NAME (e.g. Vellus); repeatable")
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args(argv)
    from pipeline.shot.data import ShotError

    try:
        run(args.shot, args.frames, width=args.width, height=args.height, spp=args.spp, repeats=args.repeats,
            exclude=args.exclude, as_json=args.json)
    except (FileNotFoundError, ValueError, ShotError) as err:
        print(f"facerender bench hair: {err}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
