"""Resampled texture files (:func:`shading.texture_files.decode` with a resolution), cached on
disk between processes.

Resampling a 2048² scan to a skin set's resolution takes seconds per file (OpenImageIO's
filtered resize; about as long for 64² as for 1024²), and every process that builds the scene
pays it again: each farm worker, each job, the renders of the tests. An entry is one ``.npy``
file, ``(R, R, 4)`` float32, the pixels exactly as decoded; its name carries a SHA-256 of
what they depend on: the file's path, size and modification time, the texture's colour space,
scale and bias, the resolution, and the source text of the modules that decode
(:data:`SOURCES`) and the OpenImageIO version (their filter), so a changed file or code misses.
Entries live beside the face maps' (:func:`shading.map_cache.cache_dir`), named
``texture-<R>-<key>.npy``.

Written atomically (a temporary file beside it, renamed into place: a reader never sees half
an entry; two writers race harmlessly). An entry that cannot be read or has the wrong shape
is decoded again and replaced; a cache that cannot be written is skipped. Entries count
against the folder's size limit (:func:`shading.map_cache.prune`, after each write); a read
marks an entry used.
"""

from __future__ import annotations

import hashlib
import json
import os
import tempfile
from functools import lru_cache
from pathlib import Path

import numpy as np

from shading.map_cache import cache_dir, mark_used, max_bytes, prune

#: the modules whose code turns a file into the cached pixels (their text is part of the key)
SOURCES = ("texture_files.py", "colour.py", "texture_cache.py")


@lru_cache(maxsize=1)
def _code_digest() -> str:
    import OpenImageIO as oiio

    here = Path(__file__).resolve().parent
    h = hashlib.sha256(oiio.__version__.encode())
    for name in SOURCES:
        h.update(name.encode())
        h.update((here / name).read_bytes())
    return h.hexdigest()


def entry_path(path: str, colour_space: str, scale, bias, colour: bool, resolution: int) -> Path | None:
    """Where the entry of these inputs lives; None when the file cannot be stat'ed."""
    try:
        st = Path(path).stat()
    except OSError:
        return None
    meta = {"path": str(Path(path).resolve()), "size": st.st_size, "mtime_ns": st.st_mtime_ns,
            "space": colour_space, "scale": [float(v) for v in scale], "bias": [float(v) for v in bias],
            "colour": bool(colour), "R": int(resolution), "code": _code_digest()}
    key = hashlib.sha256(json.dumps(meta, sort_keys=True).encode()).hexdigest()
    return cache_dir() / f"texture-{int(resolution)}-{key[:32]}.npy"


def load(entry: Path | None, resolution: int) -> np.ndarray | None:
    """The cached (R, R, 4) float32 pixels, or None (no entry, or one that cannot be read)."""
    if entry is None or not entry.is_file():
        return None
    try:
        img = np.load(entry)
    except (OSError, ValueError, EOFError):
        return None
    if img.shape != (resolution, resolution, 4) or img.dtype != np.float32:
        return None
    mark_used(entry)
    return img


def store(entry: Path | None, img: np.ndarray) -> None:
    """Write ``img`` as the entry (atomically); a full or read-only cache is skipped."""
    if entry is None:
        return
    limit = max_bytes()
    tmp = None
    try:
        entry.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=entry.stem + ".", suffix=".tmp", dir=entry.parent)
        with os.fdopen(fd, "wb") as fh:
            np.save(fh, np.ascontiguousarray(img, np.float32))
        os.replace(tmp, entry)
        tmp = None
        prune(limit, keep=(entry,))
    except OSError:
        pass
    finally:
        if tmp is not None:
            Path(tmp).unlink(missing_ok=True)


__all__ = ["entry_path", "load", "store", "SOURCES"]
