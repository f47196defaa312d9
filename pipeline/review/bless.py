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
import hashlib
import json
import os
import platform
import shutil
import sys
import time
from importlib import metadata
from pathlib import Path

import OpenImageIO as oiio

from pipeline.output.atomic import replacing, write_text
from pipeline.review.diff import (SETTING_KEYS, UNREADABLE, DiffError, UnreadableImage,
                           find_frames, read_image)

MANIFEST_NAME = "manifest.json"
MANIFEST_FORMAT = "facerender-bless/1"
EXIT_BAD_INPUT = 2

# Packages whose version can change pixels; recorded at bless time.
VERSION_PACKAGES = ("facerender", "mitsuba", "drjit", "usd-core", "OpenImageIO", "colour-science", "numpy")
# Header attributes kept in the manifest (the volatile ones — capDate,
# renderSeconds, HostComputer — are left out: they differ on every render).
HEADER_KEYS = SETTING_KEYS + ("facerender:frame", "framesPerSecond", "compression")


def package_versions() -> dict:
    """{distribution name: version} of the packages that can change pixels, plus Python."""
    out = {}
    for name in VERSION_PACKAGES:
        try:
            out[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            out[name] = None
    out["python"] = platform.python_version()
    return out


def sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for chunk in iter(lambda: fh.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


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


def read_manifest(path: str | Path) -> dict:
    """Load a manifest.json; a malformed one is a DiffError naming the file."""
    path = Path(path)
    try:
        data = json.loads(path.read_text())
    except (OSError, ValueError) as exc:
        raise DiffError(f"{path}: cannot read bless manifest: {exc}") from None
    if not isinstance(data, dict) or data.get("format") != MANIFEST_FORMAT or not isinstance(data.get("frames"), dict):
        raise DiffError(f"{path}: not a {MANIFEST_FORMAT} manifest (format = {data.get('format') if isinstance(data, dict) else data!r})")
    return data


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


def verify_reference(manifest: dict, path: Path) -> str:
    """'' when ``path`` still has the checksum it was blessed with (or is not in
    the manifest), else why not."""
    entry = manifest["frames"].get(path.name)
    if entry is None:
        return ""
    actual = sha256(path)
    if actual != entry.get("sha256"):
        return f"{path}: reference changed since it was blessed (sha256 {actual[:12]}…, manifest {str(entry.get('sha256'))[:12]}…)"
    return ""


def manifest_notes(manifest: dict, a_path: Path, test_spec: oiio.ImageSpec) -> list:
    """Sentences on what the manifest knows and the headers do not: the frame is
    not in the manifest, or a package version at bless time differs from the one
    running now. (Render settings are compared header to header by the diff.)"""
    notes = []
    entry = manifest["frames"].get(Path(a_path).name)
    if entry is None:
        notes.append(f"{Path(a_path).name} is not in the reference manifest")
        return notes
    blessed_versions = manifest.get("versions", {})
    now = package_versions()
    for name, v in blessed_versions.items():
        if name in now and now[name] != v:
            notes.append(f"{name}: blessed with {v}, now {now[name]}")
    return notes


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


__all__ = ["bless", "read_manifest", "verify_reference", "manifest_notes", "package_versions",
           "main_bless", "MANIFEST_NAME"]

if __name__ == "__main__":
    sys.exit(main_bless())
