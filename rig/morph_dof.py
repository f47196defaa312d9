"""The ``characterMorph`` DOF's name and the rule on its keys (the morph itself:
:mod:`rig.character_morph`). Apart, so that :mod:`rig.controls` checks the keys without
importing the writer."""

from __future__ import annotations

import numpy as np

from .errors import RigError

#: 0 = the base character, 1 = the other (rig/character_morph.py).
MORPH_DOF = "characterMorph"


def check_morph_keys(controls) -> None:
    """A key of ``characterMorph`` outside [0, 1] is a RigError naming the DOF, the time and the
    value: beyond the two characters the morph extrapolates (a clamp would hide the typo).
    Non-finite keys are caught with every DOF's when Φ is pushed (:mod:`rig.controls`)."""
    track = controls.animation.get(MORPH_DOF)
    if track is None or MORPH_DOF not in controls.table:
        return
    dof = controls.table[MORPH_DOF]
    values = np.asarray(track.values, np.float64).reshape(-1)
    bad = np.flatnonzero(np.isfinite(values) & ((values < dof.minimum) | (values > dof.maximum)))
    if len(bad):
        k = int(bad[0])
        at = f"time {track.times[k]:g}" if len(track.times) else "its default value"
        raise RigError(f"DOF {MORPH_DOF!r} is keyed {values[k]:g} at {at}, outside [{dof.minimum:g}, "
                       f"{dof.maximum:g}] (0 = the base character, 1 = the other)",
                       file=controls.file, prim=controls.prim)
