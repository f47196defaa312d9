"""Reference manifests: ``manifest.json`` in a reference folder, as :mod:`pipeline.review.bless`
writes it and :mod:`pipeline.review.diff` checks it.

Per frame it records the file's SHA-256, size, resolution, channels and the
render settings from its header, plus the versions of the packages that made
it (:func:`package_versions`). A diff against the folder checks each
reference's checksum (:func:`verify_reference`: a reference changed since it
was blessed is an unreadable frame, exit 4) and says which package versions
differ from those at bless time (:func:`manifest_notes`).
"""

from __future__ import annotations

import hashlib
import json
import platform
from importlib import metadata
from pathlib import Path

import OpenImageIO as oiio

from pipeline.review.errors import DiffError

MANIFEST_NAME = "manifest.json"
MANIFEST_FORMAT = "facerender-bless/1"

# Packages whose version can change pixels; recorded at bless time.
VERSION_PACKAGES = ("facerender", "mitsuba", "drjit", "usd-core", "OpenImageIO", "colour-science", "numpy")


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


def read_manifest(path: str | Path) -> dict:
    """Load a manifest.json; a malformed one is a DiffError naming the file."""
    path = Path(path)
    try:
        data = json.loads(path.read_text())
    except (OSError, ValueError) as exc:
        raise DiffError(f"{path}: cannot read bless manifest: {exc}") from None
    # each failure says what it found: a right format with a wrong 'frames' is not "format = X, expected X"
    if not isinstance(data, dict):
        raise DiffError(f"{path}: not a {MANIFEST_FORMAT} manifest: the file holds {type(data).__name__} "
                        f"{json.dumps(data)[:80]}, not an object")
    if data.get("format") != MANIFEST_FORMAT:
        raise DiffError(f"{path}: not a {MANIFEST_FORMAT} manifest: format is {json.dumps(data.get('format'))[:80]}")
    if not isinstance(data.get("frames"), dict):
        raise DiffError(f"{path}: frames is {json.dumps(data.get('frames'))[:80]}, expected an object "
                        "{file name: frame record}")
    return data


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


__all__ = ["read_manifest", "verify_reference", "manifest_notes", "package_versions", "sha256", "MANIFEST_NAME",
           "MANIFEST_FORMAT", "VERSION_PACKAGES"]
