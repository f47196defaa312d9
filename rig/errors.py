"""The one exception type of the rig: bad input, said precisely.

Every message names the file, the prim path and the offending value, e.g.::

    RigError: shot.usda: </Char/Body/Smile>: offsets has 12 entries but
    pointIndices has 10 (they must match)
"""

from __future__ import annotations

from pathlib import Path


class RigError(ValueError):
    """Invalid rig input (USD character, pose or request).

    Attributes: ``file`` (str or None), ``prim`` (prim path str or None),
    ``problem`` (the bare reason). ``str(err)`` is ``"<file>: <prim>: <problem>"``.
    """

    def __init__(self, problem: str, *, file: str | Path | None = None, prim: str | None = None):
        self.file = None if file is None else str(file)
        self.prim = None if prim is None else str(prim)
        self.problem = problem
        parts = []
        if self.file:
            parts.append(self.file)
        if self.prim:
            parts.append(f"<{self.prim}>")
        parts.append(problem)
        super().__init__(": ".join(parts))

    def __reduce__(self):
        # A farm worker's error crosses to the driver by pickle; keep file, prim and
        # problem (and a subclass's own fields) rather than re-running __init__ on the text.
        return _rebuild, (type(self), self.args, dict(self.__dict__))


def _rebuild(cls, args, state):
    err = cls.__new__(cls)
    Exception.__init__(err, *args)
    err.__dict__.update(state)
    return err


__all__ = ["RigError"]
