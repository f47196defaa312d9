"""Argument types shared by the ``facerender bench`` commands."""

from __future__ import annotations

import argparse


def positive_int_list(option: str):
    """An argparse ``type`` for ``option``: "1,240" → (1, 240); every value an integer >= 1."""

    def parse(text: str) -> tuple[int, ...]:
        try:
            values = tuple(int(v) for v in text.split(",") if v.strip())
        except ValueError:
            raise argparse.ArgumentTypeError(f"{option} wants comma-separated integers, got {text!r}") from None
        if not values or min(values) < 1:
            raise argparse.ArgumentTypeError(f"{option} wants integers >= 1, got {text!r}")
        return values

    return parse
