"""``facerender`` command line: thin subcommands over importable, tested functions.

    facerender render SHOT [-o DIR] [--frames A-B] [--width W --height H --spp N] [--force]
    facerender bake IN.usd -o OUT.usd [--frames A-B]
    facerender import-ict DIR [-o OUT_DIR]
    facerender info SHOT_OR_ASSET
    facerender bench rig [--json] [--frames 1,240]

Errors about input (a malformed USD, a bad frame range, a broken rig) print
one line naming the file, the prim and the value, and exit with status 2; an
I/O failure (a full disk) exits with status 1, keeping every finished frame.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import rig.backend  # noqa: F401  (libLLVM before drjit)

EXIT_BAD_INPUT = 2


def _cmd_render(args) -> int:
    from pipeline.render import RenderOptions, parse_frame_range, render_shot

    opts = RenderOptions(
        frames=parse_frame_range(args.frames) if args.frames else None,
        width=args.width, height=args.height, spp=args.spp,
        force=args.force, preview=not args.no_preview, progress=not args.quiet,
    )
    results = render_shot(args.shot, args.output, opts)
    rendered = [r for r in results if not r.skipped]
    skipped = len(results) - len(rendered)
    out = results[0].path.parent if results else args.output
    print(f"facerender: {len(rendered)} frame(s) rendered, {skipped} already complete, in {out}")
    return 0


def _cmd_bake(args) -> int:
    from pipeline.render import parse_frame_range
    from rig.bake import bake_usd

    frames = parse_frame_range(args.frames) if args.frames else None
    out = bake_usd(args.input, args.output, frames, progress=not args.quiet)
    print(f"facerender: baked {args.input} -> {out}")
    return 0


def _cmd_import_ict(args) -> int:
    from rig.ict_import import import_ict

    out = import_ict(args.source, args.output, progress=not args.quiet)
    print(f"facerender: wrote {out}")
    return 0


def _cmd_info(args) -> int:
    from rig.rig import Rig

    print(repr(Rig.from_usd(args.path)))
    return 0


def _cmd_bench(args) -> int:
    if args.what == "rig":
        from pipeline.bench_rig import main as bench_rig_main

        argv = ["--frames", args.frames] if args.frames else []
        return bench_rig_main(argv + (["--json"] if args.json else []))
    raise AssertionError(args.what)


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="facerender", description=__doc__.split("\n\n")[0])
    p.add_argument("-q", "--quiet", action="store_true", help="no progress bars")
    sub = p.add_subparsers(dest="command", required=True)

    r = sub.add_parser("render", help="render a USD shot to an EXR sequence")
    r.add_argument("shot", type=Path)
    r.add_argument("-o", "--output", type=Path, help="output folder (default renders/<shot>)")
    r.add_argument("--frames", help="inclusive frame range 'A-B' or one frame 'N' (default: the shot's)")
    r.add_argument("--width", type=int)
    r.add_argument("--height", type=int)
    r.add_argument("--spp", type=int, help="samples per pixel")
    r.add_argument("--force", action="store_true", help="re-render frames that are already complete")
    r.add_argument("--no-preview", action="store_true", help="skip the PNG preview per frame")
    r.set_defaults(func=_cmd_render)

    b = sub.add_parser("bake", help="bake skinning into time-sampled points and normals")
    b.add_argument("input", type=Path)
    b.add_argument("-o", "--output", type=Path, required=True)
    b.add_argument("--frames", help="inclusive frame range 'A-B' (default: the whole animation)")
    b.set_defaults(func=_cmd_bake)

    i = sub.add_parser("import-ict", help="convert an ICT FaceKit folder into a UsdSkel character")
    i.add_argument("source", type=Path)
    i.add_argument("-o", "--output", type=Path, default=Path("scenes/assets/ict_face"))
    i.set_defaults(func=_cmd_import_ict)

    n = sub.add_parser("info", help="print a shot's or asset's rig")
    n.add_argument("path", type=Path)
    n.set_defaults(func=_cmd_info)

    be = sub.add_parser("bench", help="benchmarks that print the project's figures beside its peers'")
    be.add_argument("what", choices=["rig"])
    be.add_argument("--json", action="store_true", help="print one JSON object")
    be.add_argument("--frames", help="comma-separated frame counts, e.g. 1,240")
    be.set_defaults(func=_cmd_bench)
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    from pipeline.shot import ShotError
    from rig.errors import RigError

    try:
        return args.func(args)
    except (ShotError, RigError, ValueError, FileNotFoundError) as exc:
        print(f"facerender {args.command}: error: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except OSError as exc:  # a full disk, a read-only folder: nothing half-written stays behind
        print(f"facerender {args.command}: error: {exc}; finished frames are kept, a rerun resumes",
              file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print(f"facerender {args.command}: interrupted; finished frames are kept", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
