"""ICT's 57 expressions carried onto a fitted identity.

Skin: ICT's own additive deltas, ``fitted + (expression - ICT neutral)``: ICT's model
builds every identity's expressions that way, and the fit keeps lids and lips in ICT's
shape where the deltas must close them (rig/scan/register.py), so eyeBlink still shuts
the eye and mouthClose still seals the lips (measured in the asset's fit_report.json).

Rigid parts (teeth, eyeballs): a delta is a rotation's chord, right only for the part it
was made on; added to a part the fit has moved and turned, it shears it (the lower
teeth came out 0.7 mm from rigid in jawOpen, and the importer refuses that). There the
part's rigid motion in ICT's shape is carried instead, conjugated by the part's own
placement: ``A M A^-1`` with ``M`` ICT's motion of the part (Kabsch) and ``A`` the
part's placement from ICT's neutral onto the fitted one.
"""

from __future__ import annotations

import numpy as np

from ..ict.fitting import kabsch
from . import ict_regions as R

#: Parts that may move rigidly in an expression: the jaw's teeth, the upper teeth, the eyeballs.
RIGID_IN_EXPRESSIONS = ((19247, 21450), (17039, 19246), R.EYEBALL_L, R.EYEBALL_R)
#: A part counts as moving rigidly in a shape when Kabsch leaves less than this (cm;
#: ICT's own lower teeth leave 0.023 in jawOpen).
RIGID_RESIDUAL_CM = 0.03
#: ... and as moving at all when some vertex moves more than this (cm).
MOVES_CM = 1e-4


def transfer_expressions(ict_neutral: np.ndarray, fitted_neutral: np.ndarray):
    """``reshape(name, points)`` for :func:`rig.ict.importer.import_ict`: the fitted neutral
    for ``"neutral"``, each expression carried as the module docstring says. (N, 3) cm."""
    placements = {}
    for part in RIGID_IN_EXPRESSIONS:
        v = R.span(part)
        placements[part] = kabsch(ict_neutral[v], fitted_neutral[v])[:2]

    def reshape(name: str, points: np.ndarray) -> np.ndarray:
        if name == "neutral":
            return fitted_neutral
        out = fitted_neutral + (points - ict_neutral)
        for part, (a_rot, a_t) in placements.items():
            v = R.span(part)
            if np.abs(points[v] - ict_neutral[v]).max() < MOVES_CM:
                continue
            m_rot, m_t, residual = kabsch(ict_neutral[v], points[v])
            if residual > RIGID_RESIDUAL_CM:
                continue  # ICT bends it here: the delta is the right thing to carry
            # A M A^-1, applied to the fitted part
            ict_frame = (fitted_neutral[v] - a_t) @ a_rot  # A^-1 (row vectors: x R^T^-1 = x R)
            out[v] = ((ict_frame @ m_rot.T + m_t) @ a_rot.T) + a_t
        return out

    return reshape
