"""``facerender bench diff``: comparing one pair of EXR frames, against OpenImageIO's ``idiff`` work.

The workload: a W×H RGBA half-float pair written as ZIP EXRs (uniform random pixels, the
worst case for ZIP, and B = A + N(0, 0.01)), compared the way ``facerender diff`` compares a
frame (:func:`pipeline.review.diff.compare_frame`: both files read, every metric but FLIP —
per-cell means and maxima, RMSE, PSNR, the hot-pixel count). The peer, in the same run, is
what OpenImageIO's ``idiff`` does for a pair: both files read into ``ImageBuf`` and
``ImageBufAlgo.compare`` (mean, RMS, PSNR and maximum error, the count of pixels over the
fail and warn thresholds). The peer computes fewer statistics (no per-cell table), so the
ratio is a floor for ours. Each side is timed ``--repeats`` times alternating; medians.

``--json`` prints ``{"size": [W, H], "project_s": …, "oiio_s": …, "ratio": project ÷ oiio}``.
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np


def _size(text: str) -> tuple[int, int]:
    try:
        w, h = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"--size wants WxH, e.g. 1920x1080, got {text!r}") from None
    if w < 16 or h < 16 or w > 16384 or h > 16384:  # two float32 RGBA frames of 16k² are 8 GB
        raise argparse.ArgumentTypeError(f"--size wants 16x16 to 16384x16384, got {text!r}")
    return w, h


def write_pair(folder: Path, width: int, height: int) -> tuple[Path, Path]:
    """The bench's two RGBA half ZIP EXRs in ``folder``: A uniform random, B = A + N(0, 0.01)."""
    import OpenImageIO as oiio

    rng = np.random.default_rng(5)
    a = rng.uniform(0, 1, (height, width, 4)).astype(np.float32)
    b = a + rng.normal(0, 0.01, a.shape).astype(np.float32)
    paths = folder / "a.exr", folder / "b.exr"
    for path, pixels in zip(paths, (a, b)):
        spec = oiio.ImageSpec(width, height, 4, "half")
        spec.channelnames = ("R", "G", "B", "A")
        spec.attribute("compression", "zip")
        out = oiio.ImageOutput.create(str(path))
        if out is None or not out.open(str(path), spec):
            raise OSError(f"{path}: cannot write the bench image: {oiio.geterror()}")
        out.write_image(pixels)
        out.close()
    return paths


def time_project(a: Path, b: Path):
    """Seconds of one ``facerender diff`` frame comparison (reads included), and its result."""
    from pipeline.review import diff

    t0 = time.perf_counter()
    result = diff.compare_frame(1, a, b, diff.ThresholdConfig(), flip=False)
    return time.perf_counter() - t0, result


def time_oiio(a: Path, b: Path):
    """Seconds of what ``idiff`` does for the pair (reads included), and OIIO's CompareResults."""
    import OpenImageIO as oiio

    t0 = time.perf_counter()
    ba, bb = oiio.ImageBuf(str(a)), oiio.ImageBuf(str(b))
    ba.read(force=True)
    bb.read(force=True)
    result = oiio.ImageBufAlgo.compare(ba, bb, 1e-6, 1e-6)
    return time.perf_counter() - t0, result


def run(width: int, height: int, repeats: int) -> dict:
    with tempfile.TemporaryDirectory(prefix="facerender-bench-diff-") as tmp:
        a, b = write_pair(Path(tmp), width, height)
        ours, peer = [], []
        for _ in range(repeats):  # alternating, so load weighs on both
            ours.append(time_project(a, b)[0])
            peer.append(time_oiio(a, b)[0])
    project_s, oiio_s = statistics.median(ours), statistics.median(peer)
    return {"size": [width, height], "repeats": repeats, "project_s": project_s, "oiio_s": oiio_s,
            "ratio": project_s / oiio_s}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="facerender bench diff", description=__doc__.splitlines()[0])
    parser.add_argument("--size", type=_size, default=(1920, 1080), help="WxH of the pair (default 1920x1080)")
    parser.add_argument("--repeats", type=int, default=5, help="timed runs of each side, alternating (default 5)")
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    args = parser.parse_args(argv)
    if args.repeats < 1:
        parser.error(f"--repeats wants an integer >= 1, got {args.repeats}")
    out = run(*args.size, args.repeats)
    if args.json:
        print(json.dumps(out))
    else:
        w, h = out["size"]
        print(f"bench diff: {w}x{h} RGBA half pair, reads included, median of {out['repeats']}")
        print(f"  facerender diff (every metric but FLIP): {out['project_s'] * 1e3:8.1f} ms")
        print(f"  OpenImageIO ImageBufAlgo.compare (idiff): {out['oiio_s'] * 1e3:8.1f} ms")
        print(f"  facerender ÷ OIIO: {out['ratio']:.2f}×")
    sys.stdout.flush()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
