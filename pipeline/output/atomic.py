"""Files written atomically: a temporary name in the same folder, fsync, then a
rename, so a reader never sees half a file and a crash, a full disk or a kill
leaves the previous version (or nothing) under the final name.

:func:`replacing` is the one mechanism; :func:`write_text` (manifests,
reports), :mod:`pipeline.output.image_io` (EXR/PNG), bless's copies and the
turntable's MP4 write through it.
"""

from __future__ import annotations

import os
from contextlib import contextmanager
from pathlib import Path


def temporary_name(path: Path) -> Path:
    """``.<stem>.tmp<pid><suffix>`` beside ``path``: same folder (so the rename is atomic),
    same extension (so a writer that goes by it picks the format), hidden, unique per process."""
    return path.with_name(f".{path.stem}.tmp{os.getpid()}{path.suffix}")


@contextmanager
def replacing(path: str | Path, tmp: Path | None = None):
    """``with replacing(path) as tmp:`` write the file at ``tmp`` (default
    :func:`temporary_name`); when the block ends normally the file is fsynced and
    renamed onto ``path``; if it raises, the temporary file is removed and the error goes on."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tmp) if tmp is not None else temporary_name(path)
    try:
        yield tmp
        with open(tmp, "rb+") as fh:  # data on disk before the name points at it
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


def write_text(path: str | Path, text: str) -> Path:
    """Write ``text`` (UTF-8) under ``path`` only once it is complete and on disk."""
    path = Path(path)
    with replacing(path, path.with_name(f".{path.name}.tmp{os.getpid()}")) as tmp:
        tmp.write_text(text, encoding="utf-8")
    return path
