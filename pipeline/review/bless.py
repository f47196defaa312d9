"""Bless renders as references: copy frames into a reference folder with a manifest.

    facerender bless RENDERS REFERENCES [--note TEXT] [--replace] [--force]

RENDERS is an image, a folder holding one sequence, or a pattern
(``renders/shot/shot.####.exr``), as for ``facerender diff``. Every frame must
decode completely (a truncated EXR is refused, exit 4). Frames are copied
atomically (temporary name, fsync, rename) under their own file names, and
``manifest.json`` (written the same way) records per frame its SHA-256, size,
resolution, channels and render settings from the EXR header
(``facerender:spp``, ``facerender:seed``, ``facerender:shot``, ``Software``, …),
plus the versions of the packages that made it. A later ``facerender diff
REFERENCES TEST`` checks the checksums (a reference changed since it was
blessed is an error, exit 4) and says which settings or versions differ
instead of blaming the pixels. ``thresholds.toml`` in the folder is left as it is.

Blessing merges into an existing manifest; ``--replace`` removes reference
frames that are not in this bless. A frame whose pixels equal its blessed
file's keeps that file (headers carry dates and render times, so copying it
would only churn the repository); ``--force`` copies it anyway.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import sys
import time
from pathlib import Path

import OpenImageIO as oiio

from pipeline.output.atomic import replacing, write_text
from pipeline.review.diff import SETTING_KEYS, UNREADABLE, find_frames, read_image
from pipeline.review.errors import DiffError, UnreadableImage
from pipeline.review.references import (MANIFEST_FORMAT, MANIFEST_NAME, package_versions, read_manifest, sha256,
                                        verify_reference)

EXIT_BAD_INPUT = 2

# Header attributes kept in the manifest (the volatile ones — capDate,
# renderSeconds, HostComputer — are left out: they differ on every render).
HEADER_KEYS = SETTING_KEYS + ("facerender:frame", "framesPerSecond", "compression")


def _header(spec: oiio.ImageSpec) -> dict:
    out = {}
    for key in HEADER_KEYS:
        v = spec.getattribute(key)
        if v is not None:
            out[key] = list(v) if isinstance(v, tuple) else v
    return out


def _copy_atomic(src: Path, dst: Path) -> None:
    with replacing(dst, dst.with_name(f".{dst.name}.tmp{os.getpid()}")) as tmp:
        shutil.copyfile(src, tmp)


def _same_pixels(new: Path, old: Path) -> bool:
    if not old.is_file():
        return False
    try:
        a, b = read_image(new), read_image(old)
    except UnreadableImage:
        return False
    sa, sb = a.nativespec(), b.nativespec()
    if (sa.width, sa.height, sa.x, sa.y, tuple(sa.channelnames), str(sa.format)) != \
            (sb.width, sb.height, sb.x, sb.y, tuple(sb.channelnames), str(sb.format)):
        return False
    return oiio.ImageBufAlgo.compare(a, b, 0.0, 0.0).maxerror == 0.0


def bless(renders: str | Path, references: str | Path, *, note: str | None = None,
          replace: bool = False, progress: bool = False, source_label: str | None = None,
          replace_identical: bool = False) -> dict:
    """Copy every frame of ``renders`` into ``references`` and write its manifest.
    Returns the manifest. Raises UnreadableImage if a frame does not decode.
    ``source_label`` is recorded as the source instead of ``renders`` (e.g.
    the command that made a temporary folder). A frame whose pixels, channels
    and pixel format equal the blessed file's keeps the old file unless
    ``replace_identical`` (headers hold render times and dates)."""
    source = find_frames(renders)
    if not source.frames:
        raise UnreadableImage(f"{renders}: no images found")
    references = Path(references)
    references.mkdir(parents=True, exist_ok=True)
    manifest_path = references / MANIFEST_NAME
    old = read_manifest(manifest_path) if manifest_path.is_file() else None
    entries = dict(old["frames"]) if old and not replace else {}

    # Decode everything first: nothing is copied if one frame is truncated.
    checked = []
    for frame, path in sorted(source.frames.items(), key=lambda kv: (kv[0] is None, kv[0] or 0)):
        spec = read_image(path).nativespec()  # the file's own pixel format, not the float it was read as
        checked.append((frame, path, spec))

    iterator = checked
    if progress and len(checked) > 1:
        from tqdm import tqdm

        iterator = tqdm(checked, desc="bless", unit="frame", file=sys.stderr)
    blessed = {}
    for frame, path, spec in iterator:
        dst = references / path.name
        key = path.name
        if (old and key in old["frames"] and not replace_identical and _same_pixels(path, dst)
                and not verify_reference(old, dst)):
            # Same pixels as the blessed file: keep it (and its checksum), so a
            # re-bless after an unrelated change does not churn the repository.
            blessed[key] = old["frames"][key]
            continue
        if path.resolve() != dst.resolve():
            _copy_atomic(path, dst)
        blessed[key] = {
            "frame": frame, "sha256": sha256(dst), "bytes": dst.stat().st_size,
            "width": spec.width, "height": spec.height, "channels": list(spec.channelnames),
            "format": str(spec.format), "settings": _header(spec),
        }
    if replace:
        for stale in (old or {}).get("frames", {}):
            if stale not in blessed:
                (references / stale).unlink(missing_ok=True)
    entries.update(blessed)
    manifest = {
        "format": MANIFEST_FORMAT,
        "blessed": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
        "source": source_label or str(renders),
        "note": note or "",
        "versions": package_versions(),
        "frames": dict(sorted(entries.items())),
    }
    write_text(manifest_path, json.dumps(manifest, indent=2) + "\n")
    return manifest


def build_parser(prog: str = "facerender bless") -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog=prog, description="Copy renders into a reference folder with a manifest.")
    p.add_argument("renders", metavar="RENDERS", help="image, folder or pattern (shot.####.exr)")
    p.add_argument("references", metavar="REFERENCES", type=Path, help="reference folder (created if missing)")
    p.add_argument("--note", help="why these references were blessed (kept in the manifest)")
    p.add_argument("--replace", action="store_true", help="remove reference frames not in this bless")
    p.add_argument("--force", action="store_true",
                   help="copy frames even when their pixels equal the blessed ones (new headers, checksums)")
    p.add_argument("-q", "--quiet", action="store_true", help="no progress bar, no summary")
    return p


def main_bless(argv: list[str] | None = None) -> int:
    """``facerender bless``: 0 on success, 4 if a frame is unreadable, 2 on bad input."""
    args = build_parser().parse_args(argv)
    try:
        manifest = bless(args.renders, args.references, note=args.note, replace=args.replace,
                         progress=not args.quiet, replace_identical=args.force)
    except UnreadableImage as exc:
        print(f"facerender bless: error: {exc}", file=sys.stderr)
        return UNREADABLE
    except (DiffError, OSError) as exc:
        print(f"facerender bless: error: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    if not args.quiet:
        print(f"facerender bless: {len(manifest['frames'])} frame(s) in {args.references / MANIFEST_NAME}")
    return 0


__all__ = ["bless", "main_bless"]

if __name__ == "__main__":
    sys.exit(main_bless())
