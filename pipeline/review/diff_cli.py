"""``facerender diff``: the command line over :func:`pipeline.review.diff.compare`
(the table, ``--json``) and :func:`pipeline.review.diff_report.write_report` (``--html``).

    facerender diff REFERENCE TEST [--fail X --failpercent P ...] [--json [FILE]] [--html DIR]
                    [--exposure STOPS] [--view VIEW]

What is compared, the thresholds and the exit codes are described in :mod:`pipeline.review.diff`;
a command that cannot run the comparison at all (an unknown flag, a bad ``thresholds.toml``, a
folder of several sequences) exits :data:`BAD_INPUT` (5), never 2, which a CI script reads as
"the images differ".
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from pipeline.output.atomic import write_text
from pipeline.review.diff import (FLIP_MODES, THRESHOLD_NAMES, UNREADABLE, compare, format_table,
                                  to_json)
from pipeline.review.diff_report import write_report
from pipeline.review.errors import DiffError, UnreadableImage
from shading.colour import DEFAULT_VIEW, check_view


#: The comparison did not run: a usage error or bad input that is not an image.
BAD_INPUT = 5


VIEW_HELP = (f"'{DEFAULT_VIEW}' (the default: clip, sRGB transfer function) or a view of OpenColorIO's "
             "built-in ACES config, e.g. 'ACES 2.0 - SDR 100 nits (Rec.709)' (a wrong name lists them)")


def view_arg(text: str) -> str:
    """An argparse type: a display view (:func:`shading.colour.check_view`)."""
    try:
        return check_view(text, "view")
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


class _Parser(argparse.ArgumentParser):
    """argparse, but a usage error exits :data:`BAD_INPUT` instead of argparse's 2."""

    def error(self, message: str):
        self.print_usage(sys.stderr)
        self.exit(BAD_INPUT, f"{self.prog}: error: {message}\n")


def build_parser(prog: str = "facerender diff") -> argparse.ArgumentParser:
    p = _Parser(
        prog=prog, description="Compare rendered images with references (A = reference, B = test).",
        epilog="exit codes: 0 pass, 1 warnings only, 2 failure or missing frame, "
               "3 size/window/channel mismatch, 4 unreadable or truncated file, "
               "5 the comparison did not run (usage error, bad thresholds.toml)")
    p.add_argument("a", metavar="REFERENCE", help="image, folder or pattern (shot.####.exr)")
    p.add_argument("b", metavar="TEST", help="image, folder or pattern")
    g = p.add_argument_group("thresholds (defaults, then REFERENCE's thresholds.toml, then these)")
    for name, kind, text in (
            ("fail", float, "a cell fails if a channel differs by more"),
            ("failrelative", float, "... and by more than this × its value"),
            ("failpercent", float, "allow this percentage of failing cells"),
            ("hardfail", float, "fail if any cell differs by more"),
            ("allowfailures", int, "OK for this many cells to fail by any amount"),
            ("warn", float, "a cell warns if a channel differs by more"),
            ("warnrelative", float, "... and by more than this × its value"),
            ("warnpercent", float, "allow this percentage of warning cells"),
            ("hardwarn", float, "warn if any cell differs by more"),
            ("pool", int, "cell size in pixels (box average before thresholds; 1 = per pixel)"),
            ("flipfail", float, "fail if the mean FLIP exceeds this"),
            ("flipwarn", float, "warn if the mean FLIP exceeds this")):
        g.add_argument(f"--{name}", type=kind, help=text)
    p.add_argument("--flip", choices=FLIP_MODES, default="auto",
                   help="FLIP for every frame, none, or (auto) for images up to 1 Mpixel and frames that "
                        "warn or fail (FLIP takes ~5-15 s per 1080p frame here)")
    p.add_argument("--no-flip", dest="flip", action="store_const", const="none", help="same as --flip none")
    p.add_argument("--json", nargs="?", const="-", metavar="FILE", help="write JSON (to stdout when no FILE)")
    p.add_argument("--html", type=Path, metavar="DIR", help="write a static HTML report into DIR")
    p.add_argument("--exposure", type=float, default=0.0, help="display exposure (stops) for the HTML images")
    p.add_argument("--view", type=view_arg, default=DEFAULT_VIEW, metavar="VIEW",
                   help=f"display view of the HTML images: {VIEW_HELP}")
    p.add_argument("--html-frames", type=int, default=100, metavar="N",
                   help="images for the worst N frames in the HTML report (default 100)")
    p.add_argument("-j", "--jobs", type=int, help="frames compared in parallel (default: CPU count)")
    p.add_argument("--limit", type=int, help="rows of the terminal table (worst first)")
    p.add_argument("-q", "--quiet", action="store_true", help="no progress bar, no table (exit code only)")
    return p


def main_diff(argv: list[str] | None = None) -> int:
    """``facerender diff``: returns the exit code (see :data:`EXIT_CODES`)."""
    args = build_parser().parse_args(argv)
    overrides = {name: getattr(args, name) for name in THRESHOLD_NAMES}
    try:
        result = compare(args.a, args.b, overrides, flip=args.flip, jobs=args.jobs,
                         progress=not args.quiet and args.json != "-")
    except UnreadableImage as exc:
        print(f"facerender diff: error: {exc}", file=sys.stderr)
        return UNREADABLE
    except DiffError as exc:
        print(f"facerender diff: error: {exc}", file=sys.stderr)
        return BAD_INPUT
    if args.json == "-":
        print(json.dumps(to_json(result), indent=2))
    else:
        if args.json:
            write_text(Path(args.json), json.dumps(to_json(result), indent=2) + "\n")
        if not args.quiet:
            print(format_table(result, args.limit))
    if args.html:
        index = write_report(result, args.html, exposure=args.exposure, image_frames=args.html_frames,
                             view=args.view)
        if not args.quiet:
            print(f"facerender diff: report {index}", file=sys.stderr)
    return result.code


__all__ = ["BAD_INPUT", "build_parser", "main_diff"]

if __name__ == "__main__":
    sys.exit(main_diff())
