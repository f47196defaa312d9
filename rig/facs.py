"""FACS on the ICT character: action units, the six universal expressions, a two-axis emotion control.

Everything here becomes DOFs and expressions in the character's USD
(:func:`author_facs`; :mod:`rig.ict` calls it), so a shot keys a
handful of controls and :mod:`rig.controls` does the rest. Layers, top down
(each line is one set of DOFs; arrows are expressions):

* emotion controls ``joy sadness anger fear disgust surprise`` (0..1) and the
  axes ``valence`` (happy +1 ↔ sad −1) and ``arousal`` (excited +1 ↔ relaxed
  −1) → ``<emotion>Angle`` (signed degrees from the emotion's direction on the
  valence/arousal circle) → ``<emotion>Share`` (1 on the direction, smoothstep
  to 0 at the neighbouring anchors: the other emotions and a neutral anchor on
  the relaxed side; neighbouring shares sum to 1) → ``<emotion>Mix`` =
  clamp(key + min(radius, 1) · share, 0, 1);
* AU controls (``AU12`` both sides, ``AU12_L`` / ``AU12_R`` one side; 0..1)
  and the mixes → ``net_AU12_L`` = clamp(AU12 + AU12_L + Σ gain · mix, 0, 1);
* nets → blend-shape DOFs (named as the ICT shapes, clamped to 0..1),
  eye / head / neck joint rotations (AU51–56, AU61–64), attributes (blush,
  wrinkles);
* gaze correctives: the ``eyeLook*`` lid shapes follow the eye-joint DOFs.

Decisions (see the asset's ATTRIBUTION.md): gaze turns only the eye joints
(the ``eyeLook*`` shapes carry lids, no eyeballs) and the lid shapes are
correctives of the gaze DOFs; the jaw opens only through ICT's jaw shapes
(``jawOpen`` etc. move the teeth themselves), so no DOF turns the jaw joint
and nothing doubles up; "left" is the character's own left (+X).

The ``shapes`` rig exposes every blend shape and the joint DOFs as plain
inputs (no expressions) for animators who key shapes directly; the named
groups (:data:`FACS_GROUPS`, :mod:`rig.groups`) key several of them at once —
a smile, a blink, a head turn spread over the head and neck — so they work
with that rig (the ``facs`` rig computes those DOFs by expressions).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .controls import RigSpec, write_controls
from .dof import Dof, DofTable
from .groups import make_group

SIDES = ("_L", "_R")


@dataclass(frozen=True)
class ActionUnit:
    """One FACS action unit on the ICT face.

    number: FACS number. name: FACS name. sided: has ``_L``/``_R`` variants.
    shapes: (shape, gain) per side for sided AUs, with ``{s}`` standing for the
    side suffix (a shape without ``{s}`` is shared by both sides and gets
    half the gain from each); for bilateral AUs plain shape names.
    """

    number: int
    name: str
    sided: bool
    shapes: tuple[tuple[str, float], ...] = ()

    @property
    def control(self) -> str:
        return f"AU{self.number}"


#: AUs that move the face through ICT shapes (gains at AU = 1).
ACTION_UNITS: tuple[ActionUnit, ...] = (
    ActionUnit(1, "inner brow raiser", True, (("browInnerUp{s}", 1.0),)),
    ActionUnit(2, "outer brow raiser", True, (("browOuterUp{s}", 1.0),)),
    ActionUnit(4, "brow lowerer", True, (("browDown{s}", 1.0),)),
    ActionUnit(5, "upper lid raiser", True, (("eyeWide{s}", 1.0),)),
    ActionUnit(6, "cheek raiser", True, (("cheekRaiser{s}", 1.0), ("cheekSquint{s}", 0.5))),
    ActionUnit(7, "lid tightener", True, (("eyeSquint{s}", 1.0),)),
    ActionUnit(9, "nose wrinkler", True, (("noseSneer{s}", 1.0),)),
    ActionUnit(10, "upper lip raiser", True, (("mouthUpperUp{s}", 1.0),)),
    ActionUnit(12, "lip corner puller", True, (("mouthSmile{s}", 1.0),)),
    ActionUnit(14, "dimpler", True, (("mouthDimple{s}", 1.0),)),
    ActionUnit(15, "lip corner depressor", True, (("mouthFrown{s}", 1.0),)),
    ActionUnit(16, "lower lip depressor", True, (("mouthLowerDown{s}", 1.0),)),
    ActionUnit(17, "chin raiser", False, (("mouthShrugLower", 1.0), ("mouthShrugUpper", 0.3))),
    ActionUnit(18, "lip pucker", False, (("mouthPucker", 1.0),)),
    ActionUnit(20, "lip stretcher", True, (("mouthStretch{s}", 1.0),)),
    ActionUnit(22, "lip funneler", False, (("mouthFunnel", 1.0),)),
    ActionUnit(23, "lip tightener", True, (("mouthPress{s}", 0.6), ("mouthRollUpper", 0.3),
                                           ("mouthRollLower", 0.3))),
    ActionUnit(24, "lip pressor", True, (("mouthPress{s}", 1.0),)),
    ActionUnit(25, "lips part", False, (("mouthLowerDown_L", 0.35), ("mouthLowerDown_R", 0.35),
                                        ("mouthUpperUp_L", 0.15), ("mouthUpperUp_R", 0.15))),
    ActionUnit(26, "jaw drop", False, (("jawOpen", 0.5),)),
    ActionUnit(27, "mouth stretch", False, (("jawOpen", 1.0), ("mouthStretch_L", 0.3), ("mouthStretch_R", 0.3))),
    ActionUnit(28, "lip suck", False, (("mouthRollLower", 1.0), ("mouthRollUpper", 1.0))),
    ActionUnit(29, "jaw thrust", False, (("jawForward", 1.0),)),
    ActionUnit(34, "puff", True, (("cheekPuff{s}", 1.0),)),
    ActionUnit(43, "eyes closed", True, (("eyeBlink{s}", 1.0),)),
    ActionUnit(45, "blink", True, (("eyeBlink{s}", 1.0),)),
)

#: AUs that turn joints: number -> (name, [(joint DOF, degrees at AU = 1)]).
#: Head turns are shared 60/40 between the head and neck joints.
JOINT_UNITS: dict[int, tuple[str, tuple[tuple[str, float], ...]]] = {
    51: ("head turn left", (("headYaw", 24.0), ("neckYaw", 16.0))),
    52: ("head turn right", (("headYaw", -24.0), ("neckYaw", -16.0))),
    53: ("head up", (("headPitch", -15.0), ("neckPitch", -10.0))),
    54: ("head down", (("headPitch", 15.0), ("neckPitch", 10.0))),
    55: ("head tilt left", (("headRoll", -12.0), ("neckRoll", -8.0))),
    56: ("head tilt right", (("headRoll", 12.0), ("neckRoll", 8.0))),
    61: ("eyes turn left", (("eyeYaw_L", 30.0), ("eyeYaw_R", 30.0))),
    62: ("eyes turn right", (("eyeYaw_L", -30.0), ("eyeYaw_R", -30.0))),
    63: ("eyes up", (("eyePitch_L", -25.0), ("eyePitch_R", -25.0))),
    64: ("eyes down", (("eyePitch_L", 30.0), ("eyePitch_R", 30.0))),
}

#: Joint DOFs: name -> (joint, axis, min deg, max deg). Axes are the ICT joints' (= stage) axes:
#: +Y turns toward the character's left (+X), +X tips down, +Z rolls the top toward -X.
JOINT_DOFS: dict[str, tuple[str, tuple[float, float, float], float, float]] = {
    "neckYaw": ("root/neck", (0.0, 1.0, 0.0), -40.0, 40.0),
    "neckPitch": ("root/neck", (1.0, 0.0, 0.0), -30.0, 30.0),
    "neckRoll": ("root/neck", (0.0, 0.0, 1.0), -25.0, 25.0),
    "headYaw": ("root/neck/head", (0.0, 1.0, 0.0), -50.0, 50.0),
    "headPitch": ("root/neck/head", (1.0, 0.0, 0.0), -35.0, 35.0),
    "headRoll": ("root/neck/head", (0.0, 0.0, 1.0), -30.0, 30.0),
    "eyeYaw_L": ("root/neck/head/eye_L", (0.0, 1.0, 0.0), -35.0, 35.0),
    "eyePitch_L": ("root/neck/head/eye_L", (1.0, 0.0, 0.0), -30.0, 30.0),
    "eyeYaw_R": ("root/neck/head/eye_R", (0.0, 1.0, 0.0), -35.0, 35.0),
    "eyePitch_R": ("root/neck/head/eye_R", (1.0, 0.0, 0.0), -30.0, 30.0),
}

#: Gaze correctives: lid shape -> expression of the eye DOFs (degrees at which the lid shape is full).
GAZE_CORRECTIVES: dict[str, str] = {
    "eyeLookOut_L": "eyeYaw_L / 30", "eyeLookIn_L": "-eyeYaw_L / 30",
    "eyeLookIn_R": "eyeYaw_R / 30", "eyeLookOut_R": "-eyeYaw_R / 30",
    "eyeLookUp_L": "-eyePitch_L / 25", "eyeLookDown_L": "eyePitch_L / 30",
    "eyeLookUp_R": "-eyePitch_R / 25", "eyeLookDown_R": "eyePitch_R / 30",
}

#: Named DOF groups of the ``shapes`` rig: name -> (range, [(member, gain, curve)], doc).
#: The smile is the lecture's: the lip corners (AU12) with the cheeks (cheekSquint, at
#: AU6's half gain) joining late — a knot curve, so a faint smile leaves the cheeks still.
#: Head groups are in degrees, shared 60/40 between the head and neck joints, as AU51–56
#: and performance capture share them.
FACS_GROUPS: dict[str, tuple[tuple[float, float], tuple[tuple[str, float, object], ...], str]] = {
    "smile": ((0.0, 1.0), (("mouthSmile_L", 1.0, "linear"), ("mouthSmile_R", 1.0, "linear"),
                           ("cheekSquint_L", 0.5, ((0.0, 0.0), (0.4, 0.1), (1.0, 1.0))),
                           ("cheekSquint_R", 0.5, ((0.0, 0.0), (0.4, 0.1), (1.0, 1.0)))),
              "lip corners, then the cheeks"),
    "blink": ((0.0, 1.0), (("eyeBlink_L", 1.0, "linear"), ("eyeBlink_R", 1.0, "linear")), "both lids"),
    "headTurn": ((-60.0, 60.0), (("headYaw", 0.6, "linear"), ("neckYaw", 0.4, "linear")),
                 "degrees to the character's left, head 60 % / neck 40 %"),
    "headNod": ((-50.0, 50.0), (("headPitch", 0.6, "linear"), ("neckPitch", 0.4, "linear")),
                "degrees, chin down, head 60 % / neck 40 %"),
    "headTilt": ((-40.0, 40.0), (("headRoll", 0.6, "linear"), ("neckRoll", 0.4, "linear")),
                 "degrees, top toward -X, head 60 % / neck 40 %"),
}

EMOTIONS = ("joy", "sadness", "anger", "fear", "disgust", "surprise")

#: The six universal expressions as AU gains at intensity 1 (EMFACS prototypes; joy is the
#: lecture's AU1 + AU6 + AU12 + AU14). Sided AUs apply to both sides.
EMOTION_AUS: dict[str, dict[int, float]] = {
    "joy": {1: 0.3, 6: 0.8, 12: 1.0, 14: 0.3},
    "sadness": {1: 0.9, 4: 0.6, 15: 0.9},
    "anger": {4: 1.0, 5: 0.6, 7: 0.8, 23: 0.9},
    "fear": {1: 0.8, 2: 0.5, 4: 0.6, 5: 0.9, 7: 0.4, 20: 0.8, 26: 0.4},
    "disgust": {9: 1.0, 15: 0.6, 16: 0.5},
    "surprise": {1: 1.0, 2: 1.0, 5: 0.5, 26: 0.7},
}

#: Where each emotion sits on the (valence, arousal) plane: angle in degrees from +valence
#: (happy) toward +arousal (excited), after Russell's circumplex.
EMOTION_ANGLES: dict[str, float] = {
    "joy": 15.0, "surprise": 75.0, "fear": 115.0, "anger": 140.0, "disgust": 170.0, "sadness": 220.0,
}
#: The relaxed side of the circle is neutral: an anchor with no emotion, between sadness and joy.
#: Each emotion's share falls from 1 on its direction to 0 at the neighbouring anchors.
NEUTRAL_ANGLE = 300.0

#: Attribute DOFs for the shading stage (0..1): name -> expression. The DOF's value
#: scales the mesh's ``primvars:facerender:blush:region`` (a whole-face flush, for
#: anger and the ``flush`` control); the cheek blush of a smile and every wrinkle
#: come with the blend shapes themselves (rig/ict/blush_wrinkle.py).
ATTRIBUTES: dict[str, str] = {
    "blush": "flush + 0.6 * angerMix",
    # fear blanches (primvars:facerender:pallor:region, rig/ict/blush_wrinkle.py): its share,
    # not its AUs, which surprise and anger share; ``pale`` adds on top
    "pallor": "pale + fearMix",
}


def _g(x: float) -> str:
    return f"{x:.6g}"


def net_names(au: ActionUnit) -> tuple[str, ...]:
    """The driven DOFs holding the AU's total activation (one per side, or one)."""
    return tuple(f"net_AU{au.number}{s}" for s in SIDES) if au.sided else (f"net_AU{au.number}",)


def au_shape_gains(shape_names) -> dict[str, list[tuple[str, float]]]:
    """shape -> [(net DOF, gain)] from :data:`ACTION_UNITS`, for the shapes in ``shape_names``."""
    out: dict[str, list[tuple[str, float]]] = {}
    have = set(shape_names)
    for au in ACTION_UNITS:
        for tmpl, gain in au.shapes:
            if au.sided:
                for s, net in zip(SIDES, net_names(au)):
                    shape = tmpl.format(s=s)
                    g = gain if "{s}" in tmpl else 0.5 * gain
                    if shape not in have:
                        raise ValueError(f"AU{au.number}: the character has no shape {shape!r}")
                    out.setdefault(shape, []).append((net, g))
            else:
                if tmpl not in have:
                    raise ValueError(f"AU{au.number}: the character has no shape {tmpl!r}")
                out.setdefault(tmpl, []).append((net_names(au)[0], gain))
    return out


def _emotion_gaps() -> dict[str, tuple[float, float]]:
    """emotion -> (degrees to the previous anchor, degrees to the next), around the circle
    of :data:`EMOTION_ANGLES` plus the neutral anchor."""
    anchors = sorted([(a, e) for e, a in EMOTION_ANGLES.items()] + [(NEUTRAL_ANGLE, None)])
    out = {}
    for i, (a, e) in enumerate(anchors):
        if e is None:
            continue
        prev = anchors[i - 1][0]
        nxt = anchors[(i + 1) % len(anchors)][0]
        out[e] = ((a - prev) % 360.0, (nxt - a) % 360.0)
    return out


def emotion_expressions() -> dict[str, str]:
    """The two-axis blend. ``<emotion>Angle``: signed degrees from the emotion's direction to
    (valence, arousal); ``<emotion>Share``: 1 on that direction, falling by smoothstep to 0 at
    the neighbouring anchors (emotions, or neutral at :data:`NEUTRAL_ANGLE`), so neighbouring
    shares sum to 1; ``<emotion>Mix`` = key + min(radius, 1) · share. Continuous everywhere
    (the radius factor takes it to 0 at the origin; every share is 0 half a circle away)."""
    out = {"emotionRadius": "sqrt(valence^2 + arousal^2)"}
    for e, (before, after) in _emotion_gaps().items():
        a = np.radians(EMOTION_ANGLES[e])
        c, s = _g(np.cos(a)), _g(np.sin(a))
        out[f"{e}Angle"] = f"atan2(arousal * {c} - valence * {s}, valence * {c} + arousal * {s}) * 180 / pi"
        out[f"{e}Share"] = (f"{e}Angle >= 0 ? 1 - smoothstep(0, {_g(after)}, {e}Angle) "
                            f": 1 - smoothstep(0, {_g(before)}, -{e}Angle)")
        out[f"{e}Mix"] = f"{e} + min(emotionRadius, 1) * {e}Share"
    return out


def facs_dofs(shape_names) -> DofTable:
    """Every DOF of the ICT controls: shapes, joints, attributes, AU and emotion controls, nets."""
    dofs = []
    for s in shape_names:
        dofs.append(Dof(s, "blendShape", 0.0, 0.0, 1.0, True, target=s, doc=f"ICT blend shape {s}"))
    for n, (joint, axis, lo, hi) in JOINT_DOFS.items():
        dofs.append(Dof(n, "rotate", 0.0, lo, hi, True, target=joint, axis=axis, doc=f"turns {joint}"))
    for n in ATTRIBUTES:
        dofs.append(Dof(n, "attribute", 0.0, 0.0, 1.0, True, target=n, doc=f"{n} mask intensity"))
    for e in EMOTIONS:
        dofs.append(Dof(e, doc=f"{e} intensity (EMFACS)"))
    dofs.append(Dof("valence", minimum=-1.0, maximum=1.0, doc="emotion axis: happy (+1) to sad (-1)"))
    dofs.append(Dof("arousal", minimum=-1.0, maximum=1.0, doc="emotion axis: excited (+1) to relaxed (-1)"))
    dofs.append(Dof("flush", doc="blush on top of the emotions'"))
    dofs.append(Dof("pale", doc="pallor on top of fear's"))
    for au in ACTION_UNITS:
        dofs.append(Dof(au.control, doc=f"AU{au.number} {au.name}" + (" (both sides)" if au.sided else "")))
        if au.sided:
            for s in SIDES:
                dofs.append(Dof(au.control + s, doc=f"AU{au.number} {au.name}, {'left' if s == '_L' else 'right'}"))
    for n, (name, _) in JOINT_UNITS.items():
        dofs.append(Dof(f"AU{n}", doc=f"AU{n} {name}"))
    dofs.append(Dof("emotionRadius", minimum=0.0, maximum=float(np.sqrt(2.0)), doc="|(valence, arousal)|"))
    for e in EMOTIONS:
        dofs.append(Dof(f"{e}Angle", minimum=-180.0, maximum=180.0, doc=f"degrees from {e}'s direction"))
        dofs.append(Dof(f"{e}Share", doc=f"{e}'s share of the emotion axes, by angle"))
    for e in EMOTIONS:
        dofs.append(Dof(f"{e}Mix", doc=f"{e}: key + emotion axes"))
    for au in ACTION_UNITS:
        for net in net_names(au):
            dofs.append(Dof(net, doc=f"AU{au.number} total: controls + emotions"))
    return DofTable(tuple(dofs))


def facs_expressions(shape_names) -> dict[str, str]:
    """target -> expression for the ``facs`` rig."""
    exprs = dict(emotion_expressions())
    for au in ACTION_UNITS:
        for side, net in zip(SIDES if au.sided else ("",), net_names(au)):
            terms = [au.control] + ([au.control + side] if au.sided else [])
            for e in EMOTIONS:
                g = EMOTION_AUS[e].get(au.number)
                if g:
                    terms.append(f"{_g(g)} * {e}Mix")
            exprs[net] = " + ".join(terms)
    for shape, contributions in au_shape_gains(shape_names).items():
        exprs[shape] = " + ".join(net if g == 1.0 else f"{_g(g)} * {net}" for net, g in contributions)
    joint_terms: dict[str, list[str]] = {}
    for n, (_, targets) in JOINT_UNITS.items():
        for dof, deg in targets:
            joint_terms.setdefault(dof, []).append(f"{_g(deg)} * AU{n}")
    for dof in JOINT_DOFS:
        exprs[dof] = " + ".join(joint_terms[dof])
    exprs.update(GAZE_CORRECTIVES)
    exprs.update(ATTRIBUTES)
    return exprs


def facs_rigs(shape_names) -> tuple[RigSpec, RigSpec]:
    """(``facs``, ``shapes``): the FACS rig (default) and a raw one (shapes + joints as inputs)."""
    table = facs_dofs(shape_names)
    facs = RigSpec("facs", table.names, _ordered(facs_expressions(shape_names), table),
                   "FACS action units, six emotions and the valence/arousal axes drive the ICT shapes, "
                   "eye/head/neck joints and the blush attribute (wrinkles come with the shapes)")
    raw = RigSpec("shapes", tuple(shape_names) + tuple(JOINT_DOFS), {},
                  "every ICT blend shape and the eye/head/neck rotations keyed directly")
    return facs, raw


def facs_groups() -> list:
    """:data:`FACS_GROUPS` as :class:`rig.groups.DofGroup` list, in that order."""
    return [make_group(name, [m for m, _, _ in members], [g for _, g, _ in members],
                       {m: c for m, _, c in members}, lo, hi, doc)
            for name, ((lo, hi), members, doc) in FACS_GROUPS.items()]


def _ordered(exprs: dict, table: DofTable) -> dict:
    return dict(sorted(exprs.items(), key=lambda kv: table.index(kv[0])))


def author_facs(stage, skel_root: str = "/ICTFace", shape_names=None):
    """Write the FACS DOFs, the ``facs`` and ``shapes`` rigs, their expressions and the groups onto
    ``<skel_root>/Controls`` of ``stage``. ``shape_names``: the character's blend-shape
    channels (default: read from the meshes under ``skel_root``). Returns the prim."""
    if shape_names is None:
        from pxr import Usd, UsdSkel

        shape_names = []
        for p in Usd.PrimRange(stage.GetPrimAtPath(skel_root)):
            for c in (UsdSkel.BindingAPI(p).GetBlendShapesAttr().Get() or []) if p.HasAPI(UsdSkel.BindingAPI) else []:
                if c not in shape_names:
                    shape_names.append(str(c))
    shape_names = tuple(shape_names)
    return write_controls(stage, skel_root, facs_dofs(shape_names), facs_rigs(shape_names), groups=facs_groups())


def emotion_au_values(emotion: str, intensity: float = 1.0) -> dict[str, float]:
    """The AU controls (sided AUs on both sides via the bilateral control) equal to ``emotion``."""
    return {f"AU{n}": g * intensity for n, g in EMOTION_AUS[emotion].items()}


__all__ = ["ActionUnit", "ACTION_UNITS", "JOINT_UNITS", "JOINT_DOFS", "GAZE_CORRECTIVES", "EMOTIONS",
           "EMOTION_AUS", "EMOTION_ANGLES", "NEUTRAL_ANGLE", "ATTRIBUTES", "facs_dofs", "facs_expressions",
           "facs_rigs", "author_facs", "emotion_au_values", "emotion_expressions", "net_names",
           "au_shape_gains", "FACS_GROUPS", "facs_groups"]
