"""Frame specs as render farms write them, and how a frame list is cut into tasks.

A spec is a comma-separated list of items; an item is one frame ``N``, an
inclusive range ``A-B``, or a stepped range ``A-BxS`` (every S-th frame from A,
stopping at or before B). Frames may be negative (``-10--5`` is -10 … -5).
A range that runs backwards needs a negative step (``10-1x-1``); ``10-1`` on
its own is an error rather than a silent empty list. Whitespace around items
is ignored. The result keeps the spec's order with repeats removed, so
``1-10,5`` is 1 … 10 once.

    >>> parse_frames("1,5,10-20x5")
    (1, 5, 10, 15, 20)
    >>> parse_frames("-3--1")
    (-3, -2, -1)
"""

from __future__ import annotations

import re
from collections.abc import Iterable, Sequence

# One item: N, A-B or A-BxS, each number optionally negative.
_ITEM = re.compile(r"^(-?\d+)(?:-(-?\d+)(?:x(-?\d+))?)?$")

# More frames than this in one spec is almost certainly a typo (1-1000000).
MAX_FRAMES = 1_000_000


def parse_frames(spec: str) -> tuple[int, ...]:
    """Frames named by a farm-style spec, in spec order, repeats removed.

    Raises ValueError naming the spec and the offending item."""
    if not isinstance(spec, str):
        raise TypeError(f"frame spec must be a string, got {type(spec).__name__} {spec!r}")
    items = [item.strip() for item in spec.split(",")]
    if not spec.strip() or not all(items):
        raise ValueError(f"frame spec '{spec}' has an empty item (write e.g. '1-100', '1-100x2', '1,5,10-20')")
    frames: dict[int, None] = {}
    for item in items:
        m = _ITEM.match(item.replace(" ", ""))
        if not m:
            raise ValueError(f"frame spec '{spec}': '{item}' is not N, A-B or A-BxSTEP")
        first = int(m.group(1))
        last = int(m.group(2)) if m.group(2) is not None else first
        step = int(m.group(3)) if m.group(3) is not None else 1
        if step == 0:
            raise ValueError(f"frame spec '{spec}': '{item}' has a step of 0")
        if m.group(3) is None and last < first:
            raise ValueError(f"frame spec '{spec}': '{item}' ends before it starts "
                             f"(for a backwards range write '{first}-{last}x-1')")
        if (last - first) * step < 0:
            raise ValueError(f"frame spec '{spec}': '{item}' steps by {step} away from its end")
        count = abs(last - first) // abs(step) + 1
        if len(frames) + count > MAX_FRAMES:
            raise ValueError(f"frame spec '{spec}' names more than {MAX_FRAMES} frames")
        for f in range(first, last + (1 if step > 0 else -1), step):
            frames[f] = None
    return tuple(frames)


def parse_frame_range(text: str) -> tuple[int, int]:
    """'12' or '1-48' → (first, last) inclusive, for tools that need one
    contiguous range (``facerender bake``); nonsense is a ValueError."""
    m = _ITEM.match(text.strip())
    if not m or m.group(3) is not None:
        raise ValueError(f"frame range '{text}' is not 'N' or 'FIRST-LAST'")
    first = int(m.group(1))
    last = int(m.group(2)) if m.group(2) is not None else first
    if last < first:
        raise ValueError(f"frame range '{text}' ends before it starts")
    return first, last


def normalise_frames(frames: str | Iterable[int] | None) -> tuple[int, ...] | None:
    """A spec string or an explicit iterable of frames → a tuple of frames
    (repeats removed, order kept); None stays None (the shot's own range)."""
    if frames is None:
        return None
    if isinstance(frames, str):
        return parse_frames(frames)
    out: dict[int, None] = {}
    for f in frames:
        if isinstance(f, bool) or int(f) != f:
            raise ValueError(f"frame {f!r} is not a whole number")
        out[int(f)] = None
    if not out:
        raise ValueError("the frame list is empty")
    return tuple(out)


def format_frames(frames: Iterable[int]) -> str:
    """The shortest spec of plain ranges for a set of frames: (1, 2, 3, 7) → '1-3,7'.
    Used to list failed or missing frames so that they can be pasted into --frames."""
    ordered = sorted(set(int(f) for f in frames))
    parts: list[str] = []
    i = 0
    while i < len(ordered):
        j = i
        while j + 1 < len(ordered) and ordered[j + 1] == ordered[j] + 1:
            j += 1
        parts.append(str(ordered[i]) if i == j else f"{ordered[i]}-{ordered[j]}")
        i = j + 1
    return ",".join(parts)


def chunk(frames: Sequence[int], size: int) -> list[tuple[int, ...]]:
    """Cut a frame list into tasks of at most ``size`` consecutive entries (order kept)."""
    if size < 1:
        raise ValueError(f"frames per task must be at least 1, got {size}")
    return [tuple(frames[i:i + size]) for i in range(0, len(frames), size)]


__all__ = ["parse_frames", "parse_frame_range", "normalise_frames", "format_frames", "chunk", "MAX_FRAMES"]
