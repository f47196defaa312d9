"""The scan fit's one exception: bad scan input or a fit that did not converge."""

from __future__ import annotations

from ..errors import RigError


class ScanFitError(RigError):
    """A scan, landmark file or texture facerender cannot fit, or a fit that diverged.

    An input error (checked before anything is written, never retried); ``str(err)``
    names the file and the value, as :class:`rig.errors.RigError` does.
    """
