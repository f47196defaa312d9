"""ICT's 57 expressions carried onto a fitted identity, by one of :data:`EXPRESSION_METHODS`.

``additive`` (skin): ICT's own additive deltas, ``fitted + (expression - ICT neutral)``: ICT's model
builds every identity's expressions that way, and the fit keeps lids and lips in ICT's
shape where the deltas must close them (rig/scan/register.py), so eyeBlink still shuts
the eye and mouthClose still seals the lips (measured in the asset's fit_report.json).

Rigid parts (teeth, eyeballs): a delta is a rotation's chord, right only for the part it
was made on; added to a part the fit has moved and turned, it shears it (the lower
teeth came out 0.7 mm from rigid in jawOpen, and the importer refuses that). There the
part's rigid motion in ICT's shape is carried instead, conjugated by the part's own
placement: ``A M A^-1`` with ``M`` ICT's motion of the part (Kabsch) and ``A`` the
part's placement from ICT's neutral onto the fitted one.

``transfer`` (skin): deformation transfer (:mod:`.deformation_transfer`, Sumner & Popovic
2004) from ICT's neutral and expression onto the fitted neutral, the skin that the ICT
shape leaves still (STILL_CM) held in place: anchored only at the back of the head, the
gradient fit let mouthSmile_L move skin ICT leaves untouched by up to 0.7 mm, jawOpen by
1.7 mm. ``mixed``: the same, with the lids (the skin within the
eyeball's radius plus ``LID_RIGID_CM`` of its centre, where the fit kept ICT's identity
lids rigid with the eye) also anchored, at their additive places: deformation transfer
alone leaves 6-7 % of the eyeball seen through a blink, additive 0-0.2 % (measured on the
Lee Perry-Smith fit, README). The rigid parts are carried as above in every method.
"""

from __future__ import annotations

import numpy as np

from ..ict.fitting import kabsch
from . import ict_regions as R
from .deformation_transfer import DeformationTransfer
from .register import LID_RIGID_CM

#: How the skin's expressions are carried (module docstring).
EXPRESSION_METHODS = ("additive", "transfer", "mixed")
#: Each method in words (the asset's attribution and the CLI's help).
METHOD_TEXT = {"additive": "ICT's additive deltas",
               "transfer": "deformation transfer (Sumner & Popovic 2004)",
               "mixed": "deformation transfer (Sumner & Popovic 2004), the lids held at ICT's additive deltas"}
#: A skin vertex the ICT shape moves by no more than this (cm) is held where it is.
STILL_CM = 1e-4

#: Parts that may move rigidly in an expression: the jaw's teeth, the upper teeth, the eyeballs.
RIGID_IN_EXPRESSIONS = ((19247, 21450), (17039, 19246), R.EYEBALL_L, R.EYEBALL_R)
#: A part counts as moving rigidly in a shape when Kabsch leaves less than this (cm;
#: ICT's own lower teeth leave 0.023 in jawOpen).
RIGID_RESIDUAL_CM = 0.03
#: ... and as moving at all when some vertex moves more than this (cm).
MOVES_CM = 1e-4


def lid_vertices(fitted_neutral: np.ndarray) -> np.ndarray:
    """(K,) the skin vertices within each eyeball's radius plus LID_RIGID_CM of its centre
    (on ``fitted_neutral``, cm): the lids the fit keeps rigid with the eye."""
    skin = R.span(R.SKIN)
    near = np.zeros(len(skin), bool)
    for eye in (R.EYEBALL_L, R.EYEBALL_R):
        centre, radius = R.eyeball_sphere(fitted_neutral, eye)
        near |= np.linalg.norm(fitted_neutral[skin] - centre, axis=1) < radius + LID_RIGID_CM
    return skin[near]


def transfer_expressions(ict_neutral: np.ndarray, fitted_neutral: np.ndarray, method: str = "additive",
                         triangles: np.ndarray | None = None):
    """``reshape(name, points)`` for :func:`rig.ict.importer.import_ict`: the fitted neutral
    for ``"neutral"``, each expression carried as the module docstring says. (N, 3) cm.

    ``transfer`` and ``mixed`` need the head's ``triangles`` (T, 3); each shape solves the
    region it moves (~0.1-1 s), and a shape asked for again is not solved again.
    """
    if method not in EXPRESSION_METHODS:
        raise ValueError(f"expression method {method!r}: expected one of {', '.join(EXPRESSION_METHODS)}")
    additive = _additive(ict_neutral, fitted_neutral)
    if method == "additive":
        return additive
    if triangles is None:
        raise ValueError(f"expression method {method!r} needs the head's triangles")
    skin = R.span(R.SKIN)
    solver = DeformationTransfer(fitted_neutral[skin], triangles[(triangles <= skin[-1]).all(1)])
    held = lid_vertices(fitted_neutral) if method == "mixed" else np.zeros(0, np.int64)
    solved: dict[str, tuple[np.ndarray, np.ndarray]] = {}  # name -> (ICT points, result): fit-scan asks twice

    def reshape(name: str, points: np.ndarray) -> np.ndarray:
        if name in solved and np.array_equal(solved[name][0], points):
            return solved[name][1]
        out = additive(name, points)
        if name != "neutral":
            still = skin[np.abs(points[skin] - ict_neutral[skin]).max(1) <= STILL_CM]
            anchors = np.union1d(still, held)
            if not len(anchors):  # a shape moving all the skin: hold its least-moved vertex
                anchors = skin[[np.argmin(np.abs(points[skin] - ict_neutral[skin]).max(1))]]
            if len(anchors) < len(skin):
                out = out.copy()
                out[skin] = solver.transfer(ict_neutral[skin], points[skin], anchors, out[anchors], guess=out[skin])
        solved[name] = (points, out)
        return out

    return reshape


def _additive(ict_neutral: np.ndarray, fitted_neutral: np.ndarray):
    """The ``additive`` method's reshape (skin deltas added, rigid parts conjugated)."""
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
