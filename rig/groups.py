"""Named DOF groups: one keyed value that moves several free DOFs, each by ``gain · curve(value)``.

The lecture's "smile" moves several muscles and its "head" turns several vertebrae; a
group is that, as data. USD schema, on the Controls prim beside the DOFs
(:mod:`rig.controls`)::

    uniform token[]  facerender:groups = [...]                 group names (authored order)
    uniform token[]  facerender:group:<g>:members              free DOFs it moves
    uniform double[] facerender:group:<g>:gains                one per member (all 1 when absent)
    uniform double   facerender:group:<g>:min / :max           the group's range (0 / 1 when absent)
    uniform string   facerender:group:<g>:doc                  one line for `facerender info`
    uniform double2[] facerender:group:<g>:curve:<member>      knots (in, out): piecewise linear (float2[] too)
      or uniform token                                         an easing: linear | smoothstep | easeIn | easeOut
    float            facerender:group:<g>                      the group's animation (time samples)

Per frame, with ``v`` the group's keyed value clamped to its range, member ``m`` of the
group receives ``gain_m · curve_m(v)``; that is **added** to the member's own value (its
keys, or its default) in Φ, before the expressions, and the sum is then clamped by the
member's range like every value pushed from Φ (when the member's DOF clamps). Several
groups on one member add. A group that is not keyed adds nothing, because every curve
maps 0 to 0 (checked), so authoring a group never moves the rest pose.

Curves are data, never code: knots are interpolated linearly and held beyond the first
and last knot (``numpy.interp``); their inputs must strictly increase. A named easing
``e`` acts on the value relative to the range's end on its side of 0: ``max · e(v / max)``
for ``v ≥ 0``, ``min · e(v / min)`` below, so it maps [min, max] onto itself. Without a
curve a member gets ``gain · v``.

Rules, each a RigError naming the file, the prim, the group and the value: members must
be DOFs the character defines, each listed once; a member that is itself a group is
refused (nested groups are not supported: list the inner group's members), as is a member
no rig of the character leaves free (computed by an expression in every rig that lists it:
keying the group could never move it); gains must be finite and as many as the members;
the range finite with min ≤ 0 ≤ max and min < max; knots finite, at least two, inputs
strictly increasing, curve(0) = 0. Whether the *active* rig leaves every member of a keyed
group free is checked when the rig is built (:class:`rig.controls.ControlledRig`).

Evaluation is NumPy on (F,) arrays, once per batch of frames: a handful of multiply-adds
and ``interp`` calls per group, negligible beside the expressions (``facerender bench rig``
reports it).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .dof import _NAME, suggest
from .errors import RigError

#: Easings by name: u in [0, 1] -> [0, 1], 0 -> 0 and 1 -> 1, increasing.
EASINGS = {
    "linear": lambda u: u,
    "smoothstep": lambda u: u * u * (3.0 - 2.0 * u),
    "easeIn": lambda u: u * u,
    "easeOut": lambda u: u * (2.0 - u),
}

_GROUP_FIELDS = ("members", "gains", "min", "max", "doc")


@dataclass(frozen=True)
class Curve:
    """A member's remap of the group's value: ``easing`` (a name of :data:`EASINGS`) or
    ``knots`` ((K, 2) float64 as a tuple of (in, out) pairs; inputs strictly increasing)."""

    easing: str = "linear"
    knots: tuple = ()

    def __call__(self, value: np.ndarray, minimum: float, maximum: float) -> np.ndarray:
        """curve(value): ``value`` (F,) float64 already clamped to [minimum, maximum]."""
        if self.knots:
            k = np.asarray(self.knots, np.float64)
            return np.interp(value, k[:, 0], k[:, 1])
        ease = EASINGS[self.easing]
        pos = maximum * ease(value / maximum) if maximum > 0 else 0.0
        neg = minimum * ease(value / minimum) if minimum < 0 else 0.0
        return np.where(value >= 0.0, pos, neg)

    def describe(self) -> str:
        """"linear" / "smoothstep" / "knots (0, 0) (0.5, 0.8) (1, 1)"."""
        if self.knots:
            return "knots " + " ".join(f"({a:g}, {b:g})" for a, b in self.knots)
        return self.easing


@dataclass(frozen=True)
class DofGroup:
    """One named group: ``members`` (DOF names), ``gains`` and ``curves`` (one per member),
    the group value's range ``minimum`` ≤ 0 ≤ ``maximum`` (the value is clamped to it), doc."""

    name: str
    members: tuple
    gains: tuple
    curves: tuple
    minimum: float = 0.0
    maximum: float = 1.0
    doc: str = ""

    def contributions(self, value) -> np.ndarray:
        """(F, M) float64: what each member receives for the group's values ``value`` (F,)."""
        v = np.clip(np.asarray(value, np.float64), self.minimum, self.maximum)
        cols = [g * c(v, self.minimum, self.maximum) for g, c in zip(self.gains, self.curves)]
        return np.stack(cols, axis=1) if cols else np.zeros((v.size, 0))

    def describe_range(self) -> str:
        return f"[{self.minimum:g}, {self.maximum:g}]"


def make_group(name: str, members, gains=None, curves=None, minimum: float = 0.0, maximum: float = 1.0,
               doc: str = "") -> DofGroup:
    """A checked :class:`DofGroup` (RigError without file or prim on bad input; readers add them).

    members: DOF names. gains: one float per member (default 1 each). curves: member ->
    an easing name or knots [(in, out), ...] (default linear)."""
    if not isinstance(name, str) or not _NAME.match(name):
        raise RigError(f"group name {name!r} is not an identifier ([A-Za-z_][A-Za-z0-9_]*)")
    members = tuple(str(m) for m in members)
    if not members:
        raise RigError(f"group {name!r} has no members")
    if len(set(members)) != len(members):
        twice = next(m for m in members if members.count(m) > 1)
        raise RigError(f"group {name!r} lists member {twice!r} twice")
    gains = (1.0,) * len(members) if gains is None else tuple(float(g) for g in gains)
    if len(gains) != len(members):
        raise RigError(f"group {name!r} has {len(gains)} gains for {len(members)} members "
                       f"({', '.join(members)}): give one gain per member")
    for m, g in zip(members, gains):
        if not math.isfinite(g):
            raise RigError(f"group {name!r}: gain of member {m!r} is {g!r} (gains must be finite)")
    lo, hi = _check_range(name, minimum, maximum)
    curves = dict(curves or {})
    for m in curves:
        if m not in members:
            raise RigError(f"group {name!r} has a curve for {m!r}, which it does not list{suggest(m, members)}")
    built = tuple(_make_curve(name, m, curves.get(m, "linear")) for m in members)
    return DofGroup(name, members, gains, built, lo, hi, str(doc or ""))


def _check_range(name: str, minimum, maximum) -> tuple[float, float]:
    try:
        lo, hi = float(minimum), float(maximum)
    except (TypeError, ValueError):
        raise RigError(f"group {name!r}: min and max must be numbers, got {minimum!r}, {maximum!r}") from None
    if not (math.isfinite(lo) and math.isfinite(hi) and lo <= 0.0 <= hi and lo < hi):
        raise RigError(f"group {name!r}: range [{lo:g}, {hi:g}] must be finite, non-empty and contain 0 "
                       "(0 is the group at rest)")
    return lo, hi


def _make_curve(group: str, member: str, spec) -> Curve:
    """An easing name or knots [(in, out), ...] -> :class:`Curve`, checked."""
    where = f"group {group!r}: curve of member {member!r}"
    if isinstance(spec, str):
        if spec not in EASINGS:
            raise RigError(f"{where}: unknown easing {spec!r}{suggest(spec, EASINGS)}; known: {', '.join(EASINGS)}")
        return Curve(easing=spec)
    try:
        k = np.asarray(spec, np.float64).reshape(-1, 2)
    except (TypeError, ValueError):
        raise RigError(f"{where}: expected an easing name or (in, out) knots, got {spec!r}") from None
    if len(k) < 2:
        raise RigError(f"{where}: {len(k)} knot(s); a curve needs at least 2 (in, out) knots")
    if not np.isfinite(k).all():
        bad = k[~np.isfinite(k).all(axis=1)][0]
        raise RigError(f"{where}: knot ({bad[0]}, {bad[1]}) is not finite")
    step = np.diff(k[:, 0])
    if not (step > 0).all():
        i = int(np.argmax(step <= 0))
        raise RigError(f"{where}: knot inputs must strictly increase, but {k[i, 0]:g} is followed by "
                       f"{k[i + 1, 0]:g}")
    at_zero = float(np.interp(0.0, k[:, 0], k[:, 1]))
    if abs(at_zero) > 1e-6 * max(1.0, float(np.abs(k[:, 1]).max())):  # float2 knots round
        raise RigError(f"{where}: the knots map 0 to {at_zero:g}; a group at rest (0) must move nothing")
    return Curve(knots=tuple((float(a), float(b)) for a, b in k))


# ----------------------------------------------------------------------------
# USD
# ----------------------------------------------------------------------------

def read_groups(attrs, table, rigs) -> dict:
    """group name -> :class:`DofGroup` from the Controls prim's ``facerender:group:*``.

    attrs: the prim's attributes being read (``rig.controls._ControlsAttributes``: ``value``,
    ``by_name``, ``used``, ``where``). table: the character's DofTable. rigs: name -> RigSpec,
    to refuse members no rig leaves free."""
    ns = "facerender"
    attrs.used.add(f"{ns}:groups")
    names = [str(g) for g in attrs.value(f"{ns}:groups", [])]
    groups = {}
    for g in names:
        if g in groups:
            raise RigError(f"{ns}:groups lists group {g!r} twice", **attrs.where)
        if not _NAME.match(g):
            raise RigError(f"{ns}:groups: group name {g!r} is not an identifier ([A-Za-z_][A-Za-z0-9_]*)",
                           **attrs.where)
        base = f"{ns}:group:{g}"
        attrs.used.update(f"{base}:{f}" for f in _GROUP_FIELDS)
        members = attrs.value(f"{base}:members")
        if members is None:
            raise RigError(f"group {g!r} has no {base}:members", **attrs.where)
        try:
            if g in table:
                raise RigError(f"group {g!r} has the name of a DOF; give the group its own name")
            members = [str(m) for m in members]
            check_members(g, members, table, rigs, names)
            group = make_group(g, members, _gains(attrs.value(f"{base}:gains")), _read_curves(attrs, base),
                               attrs.value(f"{base}:min", 0.0), attrs.value(f"{base}:max", 1.0),
                               attrs.value(f"{base}:doc", ""))
        except RigError as err:
            raise RigError(err.problem, **attrs.where) from None
        groups[g] = group
    return groups


def _gains(value):
    return None if value is None else [float(x) for x in value]


def _read_curves(attrs, base: str) -> dict:
    """member -> easing name (str) or knots ((K, 2) array) of ``<base>:curve:<member>``."""
    curves = {}
    prefix = f"{base}:curve:"
    for name in attrs.by_name:
        if name.startswith(prefix):
            attrs.used.add(name)
            v = attrs.value(name)
            curves[name[len(prefix):]] = str(v) if isinstance(v, str) else np.asarray(v, np.float64)
    return curves


def check_members(name: str, members, table, rigs, group_names=()) -> None:
    """Every member of group ``name`` is a DOF of ``table`` (not a group of ``group_names``)
    that at least one rig of ``rigs`` (name -> RigSpec) leaves free."""
    for m in members:
        if m in group_names:
            raise RigError(f"group {name!r} lists group {m!r} as a member: nested groups are not "
                           f"supported (list {m!r}'s members instead)")
        if m not in table:
            raise RigError(f"group {name!r} lists {m!r}, which facerender:dofs does not define"
                           f"{suggest(m, table.names)}")
        free = [r for r, spec in rigs.items() if m in spec.dofs and m not in spec.expressions]
        if not free:
            raise RigError(f"group {name!r} lists {m!r}, which every rig that lists it computes by an "
                           "expression: a group moves free DOFs only (add it to a rig as an input)")


def check_on_rig(group: DofGroup, spec, where: dict) -> None:
    """Refuse keying ``group`` with the rig ``spec`` (a RigSpec) unless the rig lists every
    member and computes none of them (the group's value would be ignored)."""
    for m in group.members:
        if m not in spec.dofs:
            raise RigError(f"facerender:group:{group.name} is keyed, but rig {spec.name!r} does not drive its "
                           f"member {m!r}", **where)
        if m in spec.expressions:
            raise RigError(f"facerender:group:{group.name} is keyed, but rig {spec.name!r} computes its member "
                           f"{m!r} by the expression {spec.expressions[m]!r}; a group moves free DOFs only "
                           "(use a rig that leaves it free)", **where)


def write_groups(put, groups, type_names) -> None:
    """Author ``groups`` (DofGroups, in order) with ``put(name, type_name, value)`` (uniform
    attributes on the Controls prim); ``type_names``: ``Sdf.ValueTypeNames``."""
    from pxr import Gf, Vt

    T = type_names
    groups = list(groups)
    put("facerender:groups", T.TokenArray, Vt.TokenArray([g.name for g in groups]))
    for g in groups:
        base = f"facerender:group:{g.name}"
        put(f"{base}:members", T.TokenArray, Vt.TokenArray(list(g.members)))
        put(f"{base}:gains", T.DoubleArray, Vt.DoubleArray(list(g.gains)))
        put(f"{base}:min", T.Double, g.minimum)
        put(f"{base}:max", T.Double, g.maximum)
        if g.doc:
            put(f"{base}:doc", T.String, g.doc)
        for m, c in zip(g.members, g.curves):
            if c.knots:
                put(f"{base}:curve:{m}", T.Double2Array, Vt.Vec2dArray([Gf.Vec2d(a, b) for a, b in c.knots]))
            elif c.easing != "linear":
                put(f"{base}:curve:{m}", T.Token, c.easing)


__all__ = ["Curve", "DofGroup", "EASINGS", "make_group", "read_groups", "check_members", "check_on_rig",
           "write_groups"]
