"""Files written atomically: a temporary name in the same folder, fsync, then a
rename, so a reader never sees half a file and a crash, a full disk or a kill
leaves the previous version (or nothing) under the final name.

:func:`replacing` is the one mechanism; :func:`write_text` (manifests,
reports), :func:`append_text` (frame logs), :mod:`pipeline.output.image_io`
(EXR/PNG), bless's copies and the turntable's MP4 write through it.

Nothing here writes through a symlink: whatever stands at the temporary name
is removed first, and the rename replaces a link at the final name with the
file instead of writing into the file it points at (a link planted in an
output folder must not let a render overwrite a file elsewhere).
"""

from __future__ import annotations

import errno
import os
import stat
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
        # The name is predictable: a link (or a dead process's file) there would be written through.
        os.unlink(tmp)
    except FileNotFoundError:
        pass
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
        # O_EXCL: a link that appeared at the temporary name since replacing() removed it is not followed.
        fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL | os.O_NOFOLLOW, 0o666)
        with os.fdopen(fd, "w", encoding="utf-8") as fh:
            fh.write(text)
    return path


def read_own_text(path: str | Path) -> str:
    """The text of the plain file at ``path``; "" when there is none, or when what is
    there is a symlink, a FIFO or a device (never read through: it is not ours)."""
    try:
        # O_NONBLOCK: opening a planted FIFO must not hang the render.
        fd = os.open(path, os.O_RDONLY | os.O_NOFOLLOW | os.O_NONBLOCK)
    except FileNotFoundError:
        return ""
    except OSError as exc:
        if exc.errno == errno.ELOOP:  # a symlink
            return ""
        raise
    with os.fdopen(fd, "rb") as fh:
        if not stat.S_ISREG(os.fstat(fh.fileno()).st_mode):
            return ""
        return fh.read().decode("utf-8", errors="replace")


def append_text(path: str | Path, text: str) -> Path:
    """``path``'s text with ``text`` added at the end, written as :func:`write_text`
    writes (a reader sees the old or the new file, never half an entry). A symlink at
    ``path`` is replaced by the file, not followed. One writer per file at a time:
    two processes appending at once may lose one entry (a frame log has one)."""
    path = Path(path)
    return write_text(path, read_own_text(path) + text)
