"""The errors of review: bad input to a comparison or a bless, and an image that does not decode.
Imports nothing, so that diff, bless and the reference manifests share them without importing each other."""

from __future__ import annotations


class DiffError(ValueError):
    """Bad input to a comparison (no images, ambiguous folder, bad config); names the path and value."""


class UnreadableImage(OSError):
    """An image that is missing, unreadable or truncated; the message names the file."""


__all__ = ["DiffError", "UnreadableImage"]
