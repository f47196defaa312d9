"""``facerender`` command line: thin subcommands over importable, tested functions.

    facerender render SHOT... [-o DIR] [--frames SPEC] [--quality preview|final] [--denoise] [--aovs LIST]
                      [--width W --height H --spp N] [--texture-resolution R] [--subdivision-level N]
                      [--motion-samples N] [--write-masks] [--force] [--view VIEW]
                      [--workers N|auto | --scheduler ADDRESS] [--threads T] [--chunk K] [--retries R]
    facerender turntable SHOT_OR_ASSET [-o DIR] [--expression NAME[=V]]... [--frames N] [--mode orbit|head]
                         [--view VIEW]
    facerender lookdev ASSET -o SHEET.png [--hdri NAME_OR_FILE]... [--expression NAME[=V]]...
                       [--width W --height H] [--spp N] [--quality preview|final] [--view VIEW]
    facerender status OUTDIR [--json]
    facerender bake IN.usd -o OUT.usd [--frames A-B]
    facerender import-ict DIR [-o OUT_DIR] [--identities N]
    facerender fit-scan SCAN.obj -o OUT_DIR [--color MAP --specular MAP --normal MAP --displacement MAP]
                        [--landmarks FILE] [--facekit DIR]
    facerender import-capture FILE.csv --character ASSET -o SHOT.usda [--fps 24] [--smooth SECONDS]
                              [--start FRAME] [--timecode-rate RATE]
    facerender info SHOT_OR_ASSET
    facerender cache [list|prune|clear] [--json]
    facerender diff REFERENCE TEST [...]      (pipeline/review/diff_cli.py)
    facerender bless RENDERS REFERENCES [...] (pipeline/review/bless.py)
    facerender bench rig [--json] [--frames 1,240]
    facerender bench bake [--json] [--frames 240] [--repeats 5]
    facerender bench farm [--json] [--frames 16 --width 256 --height 256 --spp 16]
    facerender bench maps [--json] [--resolutions 1024,2048]
    facerender bench render [--json] [--frames 2-5] [--qualities preview,final]
    facerender bench volume [--json] [--frame 16] [--width 256 --height 256 --spp 16]
    facerender bench hair [--json] [--frames 2-4] [--exclude Vellus]
    facerender bench transfer [--json]
    facerender bench convergence [--json] [--full]
    facerender bench denoise [--json] [--frames NPZ]
    facerender bench diff [--json] [--size 1920x1080]

Errors about input (a malformed USD, a bad frame range, a broken rig) print
one line naming the file, the prim and the value, and exit with status 2; an
I/O failure (a full disk) exits with status 1, keeping every finished frame,
and so does a render in which some frames failed every attempt (they are listed).
Ctrl-C exits with 130 and SIGTERM with 143, both after recording the job as
interrupted; the finished frames are kept and a rerun resumes.
"""

from __future__ import annotations

import argparse
import importlib
import signal
import sys
import threading
import warnings
from pathlib import Path

import rig.backend  # noqa: F401  (libLLVM before drjit)
from rig.subdivision import MAX_LEVEL

EXIT_BAD_INPUT = 2
EXIT_FRAMES_FAILED = 1
EXIT_INTERRUPTED = 130  # 128 + SIGINT, as a shell reports Ctrl-C
EXIT_TERMINATED = 143  # 128 + SIGTERM


class Terminated(KeyboardInterrupt):
    """SIGTERM (a farm scheduler or ``kill`` stopping the job), raised in the main thread
    so that the job ends as Ctrl-C ends it: the manifest records the interruption,
    finished frames stay, workers are shut down, and a rerun resumes."""


def _raise_terminated(signum, frame):
    raise Terminated(f"signal {signum} (SIGTERM)")
# Defaults shown in --help (kept equal to pipeline.farm.cluster / pipeline.render.frame_loop's; not imported
# here so that `facerender --help` does not load Dask or Mitsuba).
DEFAULT_CHUNK = 4
DEFAULT_RETRIES = 2


INT32_MAX = 2**31 - 1  # Mitsuba and Dr.Jit take sizes and counts as 32-bit integers


def whole(low: int, high: int = INT32_MAX):
    """An argparse type: a whole number in low..high (argparse names the option in its error)."""
    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{text!r} is not a whole number") from None
        if not low <= value <= high:
            raise argparse.ArgumentTypeError(f"{value} must be in {low}..{high}")
        return value
    parse.__name__ = "whole number"
    return parse


def motion_samples_arg(text: str) -> int:
    """An argparse type: --motion-samples, a whole number in 1..MAX_MOTION_SAMPLES, whose
    limit is imported only when the flag is given: pipeline.shot.settings loads
    colour-science and scipy (seconds and ~120 MB that `facerender bake` does not need)."""
    from pipeline.shot.settings import MAX_MOTION_SAMPLES

    return whole(1, MAX_MOTION_SAMPLES)(text)


motion_samples_arg.__name__ = "whole number"


# --view of render and turntable (facerender diff has its own, pipeline/review/diff_cli.py).
VIEW_HELP = ("'sRGB' (clip, sRGB transfer function) or a view of OpenColorIO's built-in ACES config, "
             "e.g. 'ACES 2.0 - SDR 100 nits (Rec.709)' (a wrong name lists them)")


def view_arg(text: str) -> str:
    """An argparse type: a display view (:func:`shading.colour.check_view`), imported only
    when the flag is given (colour-science takes a second to import; --help should not)."""
    from shading.colour import check_view

    try:
        return check_view(text, "view")
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def _cmd_render(args) -> int:
    from pipeline.shot.frames import format_frames
    from pipeline.render.frame_loop import FramesFailed, RenderOptions, render_shot

    opts = RenderOptions(
        frames=args.frames, width=args.width, height=args.height, spp=args.spp,
        force=args.force, preview=not args.no_preview, progress=not args.quiet,
        retries=args.retries, threads=args.threads, quality=args.quality, denoise=args.denoise,
        texture_resolution=args.texture_resolution, write_masks=args.write_masks, aovs=args.aovs,
        view=args.view,
        subdivision_level=args.subdivision_level,
        motion_samples=args.motion_samples,
    )
    workers = _workers(args.workers)
    from pipeline.farm.cluster import FarmOptions, run_farm
    from pipeline.farm.plan import plan_jobs

    jobs = plan_jobs(args.shots, args.output, opts)
    results, failed = [], []
    try:
        if args.scheduler or workers is not None:
            farm = FarmOptions(workers=workers or None, threads=args.threads, scheduler=args.scheduler,
                               chunk=args.chunk)
            results = run_farm(jobs, farm, progress=not args.quiet)
        else:  # in-process: the default (see README: the farm path costs start-up on one machine)
            for job in jobs:
                try:
                    results += render_shot(job.shot, job.out_dir, job.options)
                except FramesFailed as exc:
                    results += exc.results
                    failed += exc.failed
    except FramesFailed as exc:
        results, failed = exc.results, exc.failed
    rendered = [r for r in results if not r.skipped and r.ok]
    skipped = sum(1 for r in results if r.skipped)
    folders = sorted({str(j.out_dir) for j in jobs})
    out = folders[0] if len(folders) == 1 else f"{len(folders)} folders"
    print(f"facerender: {len(rendered)} frame(s) rendered, {skipped} already complete, "
          f"{len(failed)} failed, in {out}")
    if failed:
        by_shot: dict[str, list] = {}
        for r in failed:
            by_shot.setdefault(r.shot, []).append(r)
        for shot, rs in by_shot.items():
            print(f"facerender render: error: {shot}: frame(s) {format_frames(r.frame for r in rs)} failed "
                  f"after {rs[0].attempt} attempt(s):", file=sys.stderr)
            for r in sorted(rs, key=lambda r: r.frame):
                print(f"  {r.frame}: {r.error}  (log: {r.path.parent / r.log if r.log else '-'})", file=sys.stderr)
        print("facerender render: rerun the same command to retry only the failed frames", file=sys.stderr)
        return EXIT_FRAMES_FAILED
    return 0


def _workers(text: str | None) -> int | None:
    """--workers: None (in-process), 0 (in-process), N, or 'auto' (sized to the machine)."""
    if text is None:
        return None
    if text == "auto":
        from pipeline.farm.cluster import default_workers

        return default_workers()
    try:
        n = int(text)
    except ValueError:
        raise ValueError(f"--workers '{text}' is not a number or 'auto'") from None
    if n < 0:
        raise ValueError(f"--workers must be 0 (in-process), a positive number or 'auto', got {n}")
    return None if n == 0 else n


def _cmd_status(args) -> int:
    import json
    from dataclasses import asdict

    from pipeline.output.manifest import format_summary, summarise

    summaries = summarise(args.outdir)
    if args.json:
        print(json.dumps([asdict(s) for s in summaries], indent=1))
    else:
        print(format_summary(args.outdir, summaries))
    bad = any(s.failed or s.missing for s in summaries)
    return EXIT_FRAMES_FAILED if bad else 0


def _cmd_bake(args) -> int:
    from pipeline.shot.frames import parse_frame_range
    from rig.bake import bake_usd

    frames = parse_frame_range(args.frames) if args.frames else None
    out = bake_usd(args.input, args.output, frames, progress=not args.quiet, shot_frames=True)
    print(f"facerender: baked {args.input} -> {out}")
    return 0


def _cmd_cache(args) -> int:
    import json
    import time

    from shading import map_cache

    limit = map_cache.max_bytes()
    if args.action == "clear":
        gone = map_cache.entries()
        for e in gone:
            map_cache.remove(e.path)
        map_cache.prune(None)
    else:
        gone = map_cache.prune(limit) if args.action == "prune" else []
    left = map_cache.entries()
    if args.json:
        print(json.dumps({"dir": str(map_cache.cache_dir()), "limit_bytes": limit,
                          "removed": [{"name": e.path.name, "bytes": e.size} for e in gone],
                          "entries": [{"name": e.path.name, "bytes": e.size, "last_used": e.last_used}
                                      for e in left]}, indent=1))
        return 0
    gb = lambda n: f"{n / 1e9:.2f} GB"  # noqa: E731
    count = lambda n: f"{n} {'entry' if n == 1 else 'entries'}"  # noqa: E731
    if gone:
        print(f"removed {count(len(gone))} ({gb(sum(e.size for e in gone))})")
    print(f"{map_cache.cache_dir()}: {count(len(left))}, {gb(sum(e.size for e in left))} "
          f"(limit {'none' if limit is None else gb(limit)}; $FACERENDER_CACHE_MAX_GB)")
    for e in reversed(left):
        print(f"  {e.path.name}  {gb(e.size)}  last used {time.strftime('%Y-%m-%d %H:%M', time.localtime(e.last_used))}")
    return 0


def _cmd_import_ict(args) -> int:
    from rig.ict import import_ict

    from rig.ict.identity_shapes import IDENTITY_COUNT

    identities = IDENTITY_COUNT if args.identities is None else args.identities
    if identities < 0:
        print(f"facerender import-ict: error: --identities wants a count >= 0, got {identities}", file=sys.stderr)
        return EXIT_BAD_INPUT
    out = import_ict(args.source, args.output, progress=not args.quiet, identities=identities)
    print(f"facerender: wrote {out}")
    return 0


def _cmd_import_capture(args) -> int:
    from pipeline.capture_shot import CaptureOptions, import_capture

    opts = CaptureOptions(fps=args.fps, start=args.start, smooth=args.smooth, timecode_rate=args.timecode_rate)
    result = import_capture(args.input, args.character, args.output, opts)
    print(f"facerender: wrote {result.shot} (frames {result.first}-{result.last} at {result.fps:g} fps, "
          f"rig {result.rig!r}, {len(result.keys.keys)} DOFs keyed)")
    return 0


def _cmd_info(args) -> int:
    from rig.describe import describe

    print(describe(args.path))
    return 0


def _frames_failed(command: str, exc, hint: str) -> int:
    """Print each failed frame of ``exc`` (a FramesFailed) with its shot and error, then how to retry."""
    for r in exc.failed:
        print(f"facerender {command}: error: {r.shot} frame {r.frame}: {r.error}", file=sys.stderr)
    print(f"facerender {command}: {hint}", file=sys.stderr)
    return EXIT_FRAMES_FAILED


def _cmd_turntable(args) -> int:
    from pipeline.render.frame_loop import FramesFailed
    from pipeline.turntable import TurntableOptions, parse_expression, parse_resolution, turntable

    opts = TurntableOptions(
        frames=args.frames, resolution=parse_resolution(args.resolution), spp=args.spp, mode=args.mode,
        expressions=tuple(parse_expression(e) for e in args.expression or ()), force=args.force,
        progress=not args.quiet, view=args.view)
    try:
        result = turntable(args.input, args.output, opts)
    except FramesFailed as exc:
        return _frames_failed("turntable", exc, "rerun the same command to retry only the failed frames")
    print(f"facerender: {result.rendered} frame(s) rendered, {result.skipped} already complete, "
          f"in {result.shot.parent}")
    print(f"facerender: shot {result.shot.name}, contact sheet {result.contact_sheet.name}")
    if result.movie is not None:
        print(f"facerender: movie {result.movie.name}")
    else:
        print(f"facerender turntable: MP4 skipped: {result.movie_note}")
    return 0


def _cmd_lookdev(args) -> int:
    from pipeline.lookdev import LookdevOptions, lookdev, parse_hdris
    from pipeline.render.frame_loop import FramesFailed
    from pipeline.turntable import parse_expression

    opts = LookdevOptions(
        hdris=parse_hdris(args.hdri), resolution=(args.width, args.height), spp=args.spp, quality=args.quality,
        expressions=tuple(parse_expression(e) for e in args.expression or ()), view=args.view, force=args.force,
        progress=not args.quiet)
    try:
        result = lookdev(args.input, args.output, opts)
    except FramesFailed as exc:
        return _frames_failed("lookdev", exc, "rerun the same command to retry; finished tiles are kept")
    print(f"facerender: lookdev sheet {result.sheet} ({len(result.tiles)} tiles: {', '.join(result.tiles)}; "
          f"shots and frames in {result.shots[0].parent})")
    return 0


def _add_render_parser(sub) -> None:
    """`facerender render`: its options, over the shot's settings."""
    r = sub.add_parser("render", help="render USD shots to EXR sequences (in this process or on a Dask cluster)")
    r.add_argument("shots", nargs="+", type=Path, metavar="SHOT",
                   help="USD shot files and/or TOML job files (see pipeline/farm/plan.py read_job_file)")
    r.add_argument("-o", "--output", type=Path,
                   help="output folder (default renders/<shot>; with several shots, DIR/<shot>)")
    r.add_argument("--frames", help="frames to render, e.g. '1-100', '1-100x2', '1,5,10-20', '-10--5' "
                                    "(default: the shot's range)")
    r.add_argument("--width", type=whole(1))
    r.add_argument("--height", type=whole(1))
    r.add_argument("--spp", type=whole(1), help="samples per pixel")
    r.add_argument("--quality", choices=("preview", "final"),
                   help="preview: surface skin, fast; final: volumetric subsurface scattering, refractive "
                        "eyes (default: the shot's facerender:quality, else preview)")
    r.add_argument("--denoise", action=argparse.BooleanOptionalAction, default=None,
                   help="denoise the beauty with Intel OIDN (albedo and normal guides) "
                        "(default: the shot's facerender:denoise)")
    r.add_argument("--texture-resolution", type=whole(1), metavar="TEXELS",
                   help="texels per side of the skin texture maps (default: the material's, 1024 for ICT)")
    r.add_argument("--aovs", type=lambda t: tuple(a for a in t.split(",") if a), metavar="LIST",
                   help="AOV layers beside the beauty, e.g. 'albedo,N,Z' ('' for the beauty only; "
                        "default: the shot's render product, else all but 'distance' and the Cryptomatte "
                        "'CryptoObject,CryptoMaterial')")
    r.add_argument("--subdivision-level", type=whole(0, MAX_LEVEL), metavar="N",
                   help="refine each mesh N times by its subdivisionScheme (catmullClark, loop, bilinear; "
                        "none stays the cage) (default: the shot's facerender:subdivisionLevel, else 0)")
    r.add_argument("--motion-samples", type=motion_samples_arg, metavar="N",
                   help="sub-frame passes of a frame whose camera shutter is open (shutter:open < shutter:close), "
                        "the samples per pixel split across them (default: the shot's facerender:motionSamples, "
                        "else 8; a closed shutter renders one pass)")
    r.add_argument("--write-masks", action="store_true",
                   help="also write each skin group's UV-space blush/wrinkle masks to OUT/masks/")
    r.add_argument("--force", action="store_true", help="re-render frames that are already complete")
    r.add_argument("--no-preview", action="store_true", help="skip the PNG preview per frame")
    r.add_argument("--view", type=view_arg, metavar="VIEW",
                   help=f"display view of the PNG previews (default: the shot's facerender:view, else sRGB): "
                        f"{VIEW_HELP}; the EXRs stay scene-linear")
    r.add_argument("--workers", metavar="N|auto",
                   help="render on a Dask LocalCluster of N worker processes ('auto': one per 8 cores); "
                        "0 or absent: in this process")
    r.add_argument("--scheduler", metavar="ADDRESS",
                   help="submit to an existing Dask cluster, e.g. tcp://farm-head:8786")
    r.add_argument("--threads", type=whole(1),
                   help="render threads per worker (default: cores / workers on the host)")
    r.add_argument("--chunk", type=whole(1), default=DEFAULT_CHUNK, help=f"frames per task (default {DEFAULT_CHUNK})")
    r.add_argument("--retries", type=whole(0), default=DEFAULT_RETRIES,
                   help=f"retries of a frame that raises before it is marked failed (default {DEFAULT_RETRIES})")
    r.set_defaults(func=_cmd_render)


def _add_preview_parsers(sub) -> None:
    """`facerender turntable` and `facerender lookdev`: the character previews."""
    t = sub.add_parser("turntable", help="one turn around a shot's or asset's head: frames, contact sheet, MP4")
    t.add_argument("input", type=Path, metavar="SHOT_OR_ASSET")
    t.add_argument("-o", "--output", type=Path, help="output folder (default renders/<input>_turntable, or _headturn)")
    t.add_argument("--expression", action="append", metavar="NAME[=VALUE]",
                   help="hold a control (joy, AU12, ...) at VALUE (default 1) on every frame; repeatable")
    t.add_argument("--frames", type=whole(1), default=48, help="frames in the turn (default 48)")
    t.add_argument("--resolution", default="512", metavar="N|WxH", help="image size (default 512, square)")
    t.add_argument("--spp", type=whole(1), help="samples per pixel (default: the shot's)")
    t.add_argument("--mode", choices=("orbit", "head"), default="orbit",
                   help="orbit: the camera circles the head; head: the camera stays, the head turns (default orbit)")
    t.add_argument("--force", action="store_true", help="re-render frames that are already complete")
    t.add_argument("--view", type=view_arg, metavar="VIEW",
                   help=f"display view of the previews, contact sheet and MP4 (default: the shot's "
                        f"facerender:view, else sRGB): {VIEW_HELP}")
    t.set_defaults(func=_cmd_turntable)

    lk = sub.add_parser("lookdev", help="a contact sheet of a character under several HDRI environments, "
                                         "each tile with a grey and a chrome ball")
    lk.add_argument("input", type=Path, metavar="ASSET", help="the character asset (or a shot: its lights are off)")
    lk.add_argument("-o", "--output", type=Path, required=True, metavar="SHEET.png",
                    help="the sheet; its shots and frames go to SHEET.lookdev/ beside it")
    lk.add_argument("--hdri", action="append", metavar="NAME_OR_FILE",
                    help="an environment: a name committed in scenes/assets/hdri (courtyard, interior, studio, city, "
                         "forest, sunset) or a latlong image file; repeatable or comma-separated "
                         "(default: every committed one)")
    lk.add_argument("--expression", action="append", metavar="NAME[=VALUE]",
                    help="hold a control (joy, AU12, ...) at VALUE (default 1); repeatable")
    lk.add_argument("--width", type=whole(2), default=256, help="character render width (default 256)")
    lk.add_argument("--height", type=whole(1), default=256, help="character render height (default 256)")
    lk.add_argument("--spp", type=whole(1), default=64, help="samples per pixel (default 64)")
    lk.add_argument("--quality", choices=("preview", "final"), default="preview",
                    help="the character's skin: preview (surface) or final (subsurface) (default preview)")
    lk.add_argument("--force", action="store_true", help="re-render tiles that are already complete")
    lk.add_argument("--view", type=view_arg, metavar="VIEW", help=f"display view of the sheet (default sRGB): {VIEW_HELP}")
    lk.set_defaults(func=_cmd_lookdev)


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="facerender", description=__doc__.split("\n\n")[0])
    p.add_argument("-q", "--quiet", action="store_true", help="no progress bars")
    sub = p.add_subparsers(dest="command", required=True)

    _add_render_parser(sub)

    st = sub.add_parser("status", help="summarise an output folder's manifest")
    st.add_argument("outdir", type=Path)
    st.add_argument("--json", action="store_true", help="print the summary as JSON")
    st.set_defaults(func=_cmd_status)

    b = sub.add_parser("bake", help="bake skinning into time-sampled points and normals")
    b.add_argument("input", type=Path)
    b.add_argument("-o", "--output", type=Path, required=True)
    b.add_argument("--frames", help="inclusive frame range 'A-B' (default: the whole animation)")
    b.set_defaults(func=_cmd_bake)

    i = sub.add_parser("import-ict", help="convert an ICT FaceKit folder into a UsdSkel character")
    i.add_argument("source", type=Path)
    i.add_argument("-o", "--output", type=Path, default=Path("scenes/assets/ict_face"))
    i.add_argument("--identities", type=int, default=None, metavar="N",
                   help="how many of ICT's identity shapes (identities_000-049.npz) become blend shapes and "
                        "DOFs identity000… (default 10, rig.ict.identity_shapes.IDENTITY_COUNT; ~0.64 MB each; "
                        "at most the 50 there)")
    i.set_defaults(func=_cmd_import_ict)

    f = sub.add_parser("fit-scan", help="fit the ICT rig to a head scan (OBJ with UVs) and write the character")
    f.add_argument("scan", type=Path, metavar="SCAN.obj")
    f.add_argument("-o", "--output", type=Path, required=True, metavar="OUT_DIR")
    for name in ("color", "specular", "normal", "displacement"):
        f.add_argument(f"--{name}", type=Path, metavar="MAP", help=f"the scan's {name} map (checked to decode)")
    f.add_argument("--landmarks", type=Path, metavar="FILE",
                   help="the scan's 68 landmark vertices (default: <scan stem>.landmarks.json beside the scan "
                        "or in scenes/assets/lee_perry_smith)")
    f.add_argument("--facekit", type=Path, help="the ICT FaceKit folder (default ../shared/assets/ict-facekit)")
    f.add_argument("--expressions", choices=("additive", "transfer", "mixed"), default="mixed",
                   help="how ICT's 57 shapes reach the fitted skin: additive deltas, deformation transfer, or "
                        "mixed (deformation transfer, the lids held at the additive deltas; default)")
    f.set_defaults(func=_cmd_fit_scan)

    c = sub.add_parser("import-capture", help="a Live Link Face style CSV (ARKit coefficients, head and eye "
                                              "angles) as a shot keying a character's controls")
    c.add_argument("input", type=Path, metavar="FILE.csv")
    c.add_argument("--character", type=Path, required=True, metavar="ASSET", help="the character asset to key")
    c.add_argument("-o", "--output", type=Path, required=True, metavar="SHOT.usda")
    c.add_argument("--fps", type=float, default=24.0, help="the shot's frames per second (default 24)")
    c.add_argument("--smooth", type=float, metavar="SECONDS",
                   help="Gaussian smoothing before resampling, sigma in seconds (default none)")
    c.add_argument("--start", type=int, default=1, metavar="FRAME", help="the shot's first frame (default 1)")
    c.add_argument("--timecode-rate", type=float, metavar="RATE",
                   help="the CSV timecode's frames per second, e.g. 30, 29.97, 60 (default: read from the file)")
    c.set_defaults(func=_cmd_import_capture)

    # Listed for --help only; main() forwards them to their own parsers.
    sub.add_parser("diff", add_help=False,
                   help="compare images, folders or sequences (exit 0 pass, 1 warn, 2 fail, 3 mismatch, 4 unreadable, 5 usage)")
    sub.add_parser("bless", add_help=False, help="copy renders into a reference folder with a manifest")

    n = sub.add_parser("info", help="print a shot's or asset's rig: joints, shapes, DOFs with ranges, "
                                    "expressions in evaluation order, what each control drives")
    n.add_argument("path", type=Path)
    n.set_defaults(func=_cmd_info)

    ca = sub.add_parser("cache", help="list, prune (to $FACERENDER_CACHE_MAX_GB) or clear the film-resolution "
                                      "face maps and resampled textures cached under ~/.cache/facerender")
    ca.add_argument("action", nargs="?", choices=("list", "prune", "clear"), default="list")
    ca.add_argument("--json", action="store_true", help="print the entries as JSON")
    ca.set_defaults(func=_cmd_cache)

    _add_preview_parsers(sub)

    sub.add_parser("bench", add_help=False,
                   help="benchmarks printing the project's figures beside its peers': "
                        "'bench rig [--json] [--frames 1,240]', 'bench bake [--json]', 'bench farm [--json]', 'bench maps [--json]', "
                        "'bench render [--json]', 'bench volume [--json]', 'bench hair [--json]', "
                        "'bench transfer [--json]', 'bench expressions [--json]', 'bench convergence [--json] [--full]', "
                        "'bench denoise [--json]', 'bench diff [--json]'")
    return p


# Subcommands with their own argument parsers and exit codes (diff: 0 pass,
# 1 warn, 2 fail, 3 mismatch, 4 unreadable, 5 usage): forwarded before argparse, never
# wrapped by the exit-2 error handler below.
FORWARDED = {"diff": ("pipeline.review.diff_cli", "main_diff"), "bless": ("pipeline.review.bless", "main_bless")}
BENCHES = {"rig": ("pipeline.bench.bench_rig", "main"), "bake": ("pipeline.bench.bench_bake", "main"),
           "farm": ("pipeline.bench.bench_farm", "main"),
           "maps": ("pipeline.bench.bench_maps", "main"), "render": ("pipeline.bench.bench_render", "main"),
           "volume": ("pipeline.bench.bench_volume", "main"), "hair": ("pipeline.bench.bench_hair", "main"),
           "transfer": ("pipeline.bench.bench_transfer", "main"),
           "expressions": ("pipeline.bench.bench_expressions", "main"),
           "convergence": ("pipeline.bench.bench_convergence", "main"),
           "denoise": ("pipeline.bench.bench_denoise", "main"), "textures": ("pipeline.bench.bench_textures", "main"),
           "diff": ("pipeline.bench.bench_diff", "main")}


def _cmd_fit_scan(args) -> int:
    from pipeline.scan_fit import DEFAULT_FACEKIT, fit_scan

    maps = {n: getattr(args, n) for n in ("color", "specular", "normal", "displacement") if getattr(args, n)}
    report = fit_scan(args.scan, args.output, maps=maps, landmarks=args.landmarks,
                      facekit=args.facekit or DEFAULT_FACEKIT, progress=True, expressions=args.expressions)
    e = report.fit.error_mm
    print(f"{report.asset}: scan-to-fit distance over the face median {e['median']:.2f} mm, p95 {e['p95']:.2f} mm "
          f"({e['count']} scan vertices); fit {report.seconds['fit']:.1f} s, total {report.seconds['total']:.1f} s")
    return 0


# Commands whose successful run, when main() owns the process (the console script), ends with
# os._exit: everything they write is closed (``rig.bake`` saves and renames its output)
# and what is left is the interpreter tearing down drjit, libLLVM, pxr and the freed
# rig: ~0.2 s of a ~2.5 s whole-process bake (issue 19; bench bake).
QUICK_EXIT = ("bake",)


def _input_errors() -> tuple:
    """The exception types that mean bad input (exit status 2): RigError, ShotError,
    ManifestError, ValueError, FileNotFoundError. A ShotError or ManifestError can only
    have been raised once its module was imported, so the command's modules are not
    imported here for them (pipeline.shot.data and pipeline.output.manifest are ~30 ms of
    a bake's start-up that does not use them)."""
    from rig.errors import RigError

    kinds = [RigError, ValueError, FileNotFoundError]
    for module, name in (("pipeline.shot.data", "ShotError"), ("pipeline.output.manifest", "ManifestError")):
        if module in sys.modules:
            kinds.append(getattr(sys.modules[module], name))
    return tuple(kinds)


def _quick_exit() -> None:
    """Flush stdout and stderr and end the process with status 0, skipping interpreter
    teardown (atexit handlers, module and object finalisers)."""
    import os

    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(0)


def main(argv: list[str] | None = None) -> int:
    """Run one command; returns its exit status. ``argv`` None: the process's own command
    line (the console script), where a successful :data:`QUICK_EXIT` command ends the
    process itself (:func:`_quick_exit`); a list: called in-process, always returns."""
    argv_given = argv
    argv = list(sys.argv[1:] if argv is None else argv)
    quiet = argv[:1] in (["-q"], ["--quiet"])
    rest = argv[1:] if quiet else argv
    if rest and rest[0] in FORWARDED:
        module, func = FORWARDED[rest[0]]
        return getattr(importlib.import_module(module), func)(rest[1:] + (["-q"] if quiet else []))
    if rest[:1] == ["bench"]:
        if len(rest) < 2 or rest[1] not in BENCHES:
            print(f"facerender bench: choose one of {', '.join(BENCHES)}", file=sys.stderr)
            return EXIT_BAD_INPUT
        module, func = BENCHES[rest[1]]
        return getattr(importlib.import_module(module), func)(rest[2:])
    args = build_parser().parse_args(argv)

    # (only the main thread may set a handler; the previous one is back afterwards, for callers
    # that run main() in their own process, such as the tests)
    in_main_thread = threading.current_thread() is threading.main_thread()
    previous = signal.signal(signal.SIGTERM, _raise_terminated) if in_main_thread else None
    # a warning is one line that names the command, like an error (not Python's file:line and source)
    previous_format = warnings.formatwarning
    warnings.formatwarning = lambda message, *_, **__: f"facerender {args.command}: warning: {message}\n"
    try:
        code = args.func(args)
        if argv_given is None and args.command in QUICK_EXIT and code == 0:
            _quick_exit()
        return code
    except _input_errors() as exc:  # (evaluated only once something is raised)
        print(f"facerender {args.command}: error: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except OSError as exc:  # a full disk, a read-only folder: nothing half-written stays behind
        print(f"facerender {args.command}: error: {exc}; finished frames are kept, a rerun resumes",
              file=sys.stderr)
        return 1
    except Terminated:
        print(f"facerender {args.command}: terminated (SIGTERM); finished frames are kept", file=sys.stderr)
        return EXIT_TERMINATED
    except KeyboardInterrupt:
        print(f"facerender {args.command}: interrupted; finished frames are kept", file=sys.stderr)
        return EXIT_INTERRUPTED
    finally:
        warnings.formatwarning = previous_format
        if in_main_thread:
            signal.signal(signal.SIGTERM, signal.SIG_DFL if previous is None else previous)


if __name__ == "__main__":
    sys.exit(main())
