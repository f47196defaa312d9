"""Rig controls in USD, and the push model: Φ (F, D) → DOFs → expressions → Pose → skinning.

USD schema (all on one prim, a child of the SkelRoot, by convention a Scope
called ``Controls``; it is the child that has ``facerender:dofs``)::

    uniform token[] facerender:dofs = [...]          the character's DOFs (definition order)
    uniform token   facerender:dof:<n>:kind          rotate | translate | blendShape | attribute | control
                                                     | light | material | skinLayer | hair (rig/dof.py)
    uniform double  facerender:dof:<n>:default       (0 when absent; a render DOF's neutral value)
    uniform double  facerender:dof:<n>:min / :max    (0 / 1 when absent)
    uniform bool    facerender:dof:<n>:clamp         (true when absent)
    uniform string  facerender:dof:<n>:target        joint path, blend-shape channel or attribute name;
                                                     light / material / curves prim path (relative: under
                                                     the character's SkelRoot); skin layer (blush, wrinkle)
    uniform double3 facerender:dof:<n>:axis          rotate / translate
    uniform token   facerender:dof:<n>:parameter     light: intensity | exposure | color;
                                                     material: tint | roughness | blend; hair: melanin |
                                                     eumelanin | pheomelanin | tint | longitudinalRoughness |
                                                     azimuthalRoughness | lift
    uniform color3f facerender:dof:<n>:colorAt0 / :colorAt1   color / tint at value 0 and 1 (white)
    uniform string  facerender:dof:<n>:blendWith     blend: the second material's path
    uniform string  facerender:dof:<n>:doc           one line for `facerender info`
    float           facerender:dof:<n>               the DOF's animation: time samples (or one value)

    uniform token[] facerender:rigs = [...]          rig names; the first is the default
    uniform token   facerender:activeRig             optional: which rig a shot uses
    uniform token[] facerender:rig:<r>:dofs          the rig's DOFs: Φ's columns, DOF[i] = entry i
    uniform string  facerender:rig:<r>:expr:<n>      "<expression>" computing DOF <n> (a rig DOF)
    uniform string  facerender:rig:<r>:doc           optional

    uniform token[] facerender:groups = [...]        named DOF groups (rig/groups.py has their schema)
    float           facerender:group:<g>             a group's animation: time samples (or one value)

A shot keys a character by overriding ``facerender:dof:<n>`` (and
``facerender:group:<g>``) on the Controls prim of the referenced character
(``over "Controls"``). Any other ``facerender:*`` attribute there is an error
naming it — a key on a DOF or group the character does not define too (say a
performance shared by two characters keys a control one of them lacks: declare
it there as a ``control`` DOF, which moves nothing, to let it pass) — and so are
keys on a DOF the active rig computes by an expression (the keys would be
ignored) or does not list, and keys on a group with a member the active rig
computes or does not list.

A rig may list a subset of the character's DOFs. The DOFs it does not list are
not in Φ: they hold their defaults (a pose-acting one with a non-zero default is
applied at it on every frame, so a character looks the same whichever rig
drives it), and keying one is an error naming the rigs that do drive it. The
joints and channels no DOF of the rig moves keep the SkelAnimation's values.

Push model, per batch of F frames (:meth:`ControlledRig.pose_from_dofs`):

1. Φ (F, D): column i is the rig's DOF i (:meth:`ControlledRig.sample_dofs`
   samples the keys as ``attr.Get(t)`` does — linear, or held — and fills
   un-keyed DOFs with their defaults), plus each keyed group's
   ``gain · curve(value)`` added to its members' columns (:mod:`rig.groups`).
   Columns of expression-driven DOFs are ignored.
2. Each free DOF gets its column (clamped when its DOF clamps).
3. The expressions run in dependency order, vectorised over the F frames in
   drjit; each result is clamped when its DOF clamps. A DOF that is NaN or
   ±inf at any frame (``0/0``, ``sqrt(x - 2)`` where x < 2, ``log(0)``), in Φ
   or computed, is a RigError naming the DOF, the frame and the expression:
   it would make broken geometry.
4. The DOFs that act on the pose are applied on top of a base pose (the
   SkelAnimation's, or the rest pose): blend-shape DOFs **add** to the
   animation's channel weight; ``rotate`` DOFs compose after the animation's
   joint-local rotation (``q = q_anim ⊗ q_dof1 ⊗ q_dof2 …``, DOF order);
   ``translate`` DOFs add ``value · axis`` to its joint-local translation.
   ``attribute`` DOFs are returned by :meth:`ControlledRig.attributes_from_dofs`;
   the render DOFs (``light``, ``material``, ``skinLayer``) by
   :meth:`ControlledRig.render_values`, and :meth:`ControlledRig.evaluate` hands
   them over with the meshes (:class:`RigFrames`) for the renderer to write.
5. :meth:`rig.rig.Rig.evaluate_pose` does skeleton, blend shapes and skinning.

This module touches pxr only when reading or writing controls (once), never
in the frame loop.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .animation import sample_track, time_range as tracks_time_range
from .character import Track
from .dof import AXIS_KINDS, RENDER_KINDS, Dof, DofTable, neutral_value, suggest
from .errors import RigError
from .expressions import ExpressionGraph
from .groups import check_on_rig, read_groups, write_groups
from .transforms import quat_multiply

NS = "facerender"
CONTROLS_PRIM = "Controls"
_DOF_FIELDS = ("kind", "default", "min", "max", "clamp", "target", "axis", "doc", "parameter", "colorAt0",
               "colorAt1", "blendWith")
# Dof's field of each USD name that differs from it.
_FIELD_NAMES = {"min": "minimum", "max": "maximum", "blendWith": "blend_with"}


class RigFrames(list):
    """A batch's per-mesh :class:`rig.rig.MeshFrames` (the list :meth:`ControlledRig.evaluate`
    returns), carrying ``render_values``: render DOF name -> (F,) float32 values of that batch
    (``light``, ``material`` and ``skinLayer`` DOFs; empty when the rig has none), for
    :meth:`pipeline.scene.handle.SceneHandle.set_frame` to write. A list, so that every caller
    of ``evaluate`` that wants the meshes alone keeps working."""

    def __init__(self, meshes=(), render_values: dict | None = None):
        super().__init__(meshes)
        self.render_values = dict(render_values or {})


@dataclass(frozen=True)
class RigSpec:
    """A named rig: which DOFs it drives (Φ's columns, in order) and its expressions.

    name: identifier. dofs: DOF names, the explicit, stable order. expressions:
    target DOF name -> right-hand-side text (targets must be in ``dofs``).
    doc: free text. The same spec binds to any character whose DOF table has
    these names (:func:`load_rig` ``rig=spec``).
    """

    name: str
    dofs: tuple[str, ...]
    expressions: dict = field(default_factory=dict)
    doc: str = ""

    def __post_init__(self):
        object.__setattr__(self, "dofs", tuple(self.dofs))
        object.__setattr__(self, "expressions", dict(self.expressions))
        from .dof import _NAME

        if not _NAME.match(self.name or ""):
            raise RigError(f"rig name {self.name!r} is not an identifier")
        seen = set()
        for n in self.dofs:
            if n in seen:
                raise RigError(f"rig {self.name!r} lists DOF {n!r} twice")
            seen.add(n)
        for t in self.expressions:
            if t not in seen:
                raise RigError(f"rig {self.name!r}: expression sets {t!r}, which the rig does not list"
                               f"{suggest(t, self.dofs)}")


@dataclass(frozen=True)
class Controls:
    """What a character's Controls prim says, read once (no pxr objects).

    file, prim: where it came from. table: every DOF the character defines.
    rigs: rig name -> :class:`RigSpec`, authored order. active: the rig to use.
    animation: DOF name -> :class:`rig.character.Track` (values (T,) float32)
    for keyed DOFs. held: the stage's interpolation is held. groups: group name ->
    :class:`rig.groups.DofGroup`, authored order. group_animation: group name -> Track
    for keyed groups.
    """

    file: str
    prim: str
    table: DofTable
    rigs: dict
    active: str
    animation: dict
    held: bool = False
    groups: dict = field(default_factory=dict)
    group_animation: dict = field(default_factory=dict)


# ----------------------------------------------------------------------------
# reading and writing USD
# ----------------------------------------------------------------------------

def find_controls_prim(stage, skel_root: str):
    """The Controls prim of ``skel_root`` (the child with ``facerender:dofs``), or None."""
    root = stage.GetPrimAtPath(skel_root)
    found = [c for c in root.GetChildren() if c.HasAttribute(f"{NS}:dofs")]
    if len(found) > 1:
        raise RigError(f"{len(found)} control prims ({', '.join(str(c.GetPath()) for c in found)}); "
                       "one per character", prim=skel_root)
    return found[0] if found else None


def read_controls(stage, skel_root: str, file: str | None = None) -> Controls | None:
    """Read the Controls prim under ``skel_root`` (None when the character has none)."""
    from pxr import Usd

    prim = find_controls_prim(stage, skel_root)
    if prim is None:
        return None
    attrs = _ControlsAttributes(prim, file)
    attrs.used.update({f"{NS}:dofs", f"{NS}:rigs", f"{NS}:activeRig"})
    names = [str(n) for n in attrs.value(f"{NS}:dofs", [])]
    table = _read_dof_table(attrs, names)
    rigs, rig_names = _read_rigs(attrs, table)
    active = str(attrs.value(f"{NS}:activeRig", rig_names[0]))
    if active not in rigs:
        raise RigError(f"{NS}:activeRig = {active!r} is not one of {NS}:rigs{suggest(active, rigs)} "
                       f"({', '.join(rigs)})", **attrs.where)
    animation = _read_dof_animation(attrs, names)
    groups = read_groups(attrs, table, rigs)
    group_animation = _read_animation(attrs, [f"{NS}:group:{g}" for g in groups], list(groups))
    _refuse_keys_on_undefined(attrs, table, groups)
    attrs.refuse_unknown()
    held = stage.GetInterpolationType() == Usd.InterpolationTypeHeld
    return Controls(file=file or "", prim=attrs.prim_path, table=table, rigs=rigs, active=active,
                    animation=animation, held=held, groups=groups, group_animation=group_animation)


def _refuse_keys_on_undefined(attrs: "_ControlsAttributes", table: DofTable, groups: dict) -> None:
    """A key on ``facerender:dof:<n>`` / ``facerender:group:<g>`` that the character does not
    define is an error saying so (rather than "unknown attribute"): typically a shot, or a
    performance shared by several characters, keys a control this character lacks."""
    for name in sorted(set(attrs.by_name) - attrs.used):
        parts = name.split(":")
        if len(parts) != 3 or parts[1] not in ("dof", "group"):
            continue
        what, known, listing = (("DOF", table.names, "dofs") if parts[1] == "dof"
                                else ("group", list(groups), "groups"))
        raise RigError(f"{name} keys {what} {parts[2]!r}, which this character does not define "
                       f"({NS}:{listing}){suggest(parts[2], known)}; to share keys between characters, "
                       f"each must define it (a 'control' DOF moves nothing)", **attrs.where)


class _ControlsAttributes:
    """The ``facerender:*`` attributes of one controls prim while it is read: their authored
    values, and the names the schema accounts for (``used``); any other is an error."""

    def __init__(self, prim, file: str | None):
        self.prim_path = str(prim.GetPath())
        self.where = dict(file=file, prim=self.prim_path)
        self.by_name = {a.GetName(): a for a in prim.GetAttributes() if a.GetName().startswith(NS + ":")}
        self.used: set[str] = set()

    def value(self, name, default=None):
        a = self.by_name.get(name)
        if a is None or not a.HasAuthoredValue():
            return default
        return a.Get()

    def refuse_unknown(self) -> None:
        unknown = sorted(set(self.by_name) - self.used)
        if unknown:
            raise RigError(f"unknown attribute {unknown[0]!r}{suggest(unknown[0], sorted(self.used))} "
                           f"({len(unknown)} unknown facerender:* attribute(s) on the controls prim)", **self.where)


def _read_dof_table(attrs: _ControlsAttributes, names: list[str]) -> DofTable:
    """The DOFs ``names`` from their ``facerender:dof:<n>:<field>`` attributes."""
    dofs = []
    for n in names:
        base = f"{NS}:dof:{n}"
        kw = {}
        for key in _DOF_FIELDS:
            attrs.used.add(f"{base}:{key}")
            v = attrs.value(f"{base}:{key}")
            if v is None:
                continue
            if key in ("axis", "colorAt0", "colorAt1"):
                v = tuple(float(x) for x in v)
            if key in ("parameter", "kind"):
                v = str(v)
            kw[_FIELD_NAMES.get(key, key)] = v
        kw["kind"] = str(kw.get("kind", "control"))
        if "colorAt0" in kw or "colorAt1" in kw:
            kw["colors"] = (kw.pop("colorAt0", (1.0, 1.0, 1.0)), kw.pop("colorAt1", (1.0, 1.0, 1.0)))
        kw.setdefault("default", neutral_value(kw["kind"], kw.get("parameter")))
        try:
            dofs.append(Dof(n, **kw))
        except RigError as err:
            raise RigError(err.problem, **attrs.where) from None
    try:
        return DofTable(tuple(dofs))
    except RigError as err:
        raise RigError(err.problem, **attrs.where) from None


def _read_rigs(attrs: _ControlsAttributes, table: DofTable) -> tuple[dict, list[str]]:
    """rig name -> :class:`RigSpec` for every rig ``facerender:rigs`` lists, and that list."""
    rig_names = [str(r) for r in attrs.value(f"{NS}:rigs", [])]
    if not rig_names:
        raise RigError(f"{NS}:rigs is empty or missing: list at least one rig", **attrs.where)
    rigs = {}
    for r in rig_names:
        base = f"{NS}:rig:{r}"
        attrs.used.update({f"{base}:dofs", f"{base}:doc"})
        listed = attrs.value(f"{base}:dofs")
        if listed is None:
            raise RigError(f"rig {r!r} has no {base}:dofs", **attrs.where)
        listed = [str(n) for n in listed]
        for n in listed:
            if n not in table:
                raise RigError(f"{base}:dofs lists {n!r}, which {NS}:dofs does not define"
                               f"{suggest(n, table.names)}", **attrs.where)
        exprs = _read_rig_expressions(attrs, r, listed)
        rigs[r] = RigSpec(r, tuple(listed), exprs, str(attrs.value(f"{base}:doc", "")))
    return rigs, rig_names


def _read_rig_expressions(attrs: _ControlsAttributes, rig: str, listed: list[str]) -> dict:
    """target DOF -> expression text of rig ``rig`` (``facerender:rig:<r>:expr:<n>``), in the
    order of the rig's DOFs ``listed``."""
    exprs = {}
    prefix = f"{NS}:rig:{rig}:expr:"
    for name in attrs.by_name:
        if name.startswith(prefix):
            target = name[len(prefix):]
            text = attrs.value(name)
            if not isinstance(text, str):
                raise RigError(f"{name} must be a string holding an expression, got {text!r}", **attrs.where)
            if target not in listed:
                raise RigError(f"{name}: rig {rig!r} does not list DOF {target!r}{suggest(target, listed)}",
                               **attrs.where)
            exprs[target] = text
            attrs.used.add(name)
    order = {n: i for i, n in enumerate(listed)}
    return dict(sorted(exprs.items(), key=lambda kv: order[kv[0]]))


def _read_dof_animation(attrs: _ControlsAttributes, names: list[str]) -> dict:
    """DOF name -> :class:`rig.character.Track` for the DOFs ``names`` that are keyed (time
    samples) or hold one authored value."""
    return _read_animation(attrs, [f"{NS}:dof:{n}" for n in names], names)


def _first_non_finite(track: Track, stage) -> str:
    """The first NaN/inf of a DOF's keys and where: "nan at frame 2 (time code 4)"."""
    i = int(np.flatnonzero(~np.isfinite(track.values))[0])
    if not len(track.times):
        return f"its default value is {track.values[i]}"
    t = float(track.times[i])
    frame = t * stage.GetFramesPerSecond() / stage.GetTimeCodesPerSecond()
    return f"{track.values[i]} at frame {frame:g}" + ("" if frame == t else f" (time code {t:g})")


def _read_animation(attrs: _ControlsAttributes, attr_names: list[str], keys: list[str]) -> dict:
    """key -> Track of the float attributes ``attr_names`` (one per entry of ``keys``) that
    are keyed or hold one authored value; a non-finite or non-number key is an error."""
    animation = {}
    for n, attr_name in zip(keys, attr_names):
        a = attrs.by_name.get(attr_name)
        attrs.used.add(attr_name)
        if a is None:
            continue
        times = a.GetTimeSamples()
        try:
            if times:
                vals = np.array([a.Get(t) for t in times], np.float64)
                tr = Track(np.asarray(times, np.float64), vals.astype(np.float32))
            elif a.HasAuthoredValue():
                tr = Track(np.zeros(0), np.array([a.Get()], np.float32))
            else:
                continue
        except (TypeError, ValueError):
            raise RigError(f"{attr_name} must hold float keys, got a {a.GetTypeName()}", **attrs.where) from None
        if tr.values.ndim != 1:
            raise RigError(f"{attr_name} must hold float keys, got a {a.GetTypeName()}", **attrs.where)
        if not np.all(np.isfinite(tr.values)):
            raise RigError(f"{attr_name} has a non-finite key: {_first_non_finite(tr, a.GetPrim().GetStage())}",
                           **attrs.where)
        animation[n] = tr
    return animation


def write_controls(stage, skel_root: str, table: DofTable, rigs, *, active: str | None = None,
                   prim_name: str = CONTROLS_PRIM, groups=()):
    """Author ``table``, ``rigs`` (RigSpecs, first = default) and ``groups``
    (:class:`rig.groups.DofGroup`, optional) on ``<skel_root>/<prim_name>`` (a Scope) in the
    stage's edit target. Returns the prim. Deterministic."""
    from pxr import Gf, Sdf, UsdGeom, Vt

    from .groups import check_members

    rigs = list(rigs)
    for spec in rigs:
        for n in spec.dofs:
            table.index(n)
        ExpressionGraph(table.subset(spec.dofs), spec.expressions)  # refuse bad rigs before writing
    groups = list(groups)
    for g in groups:
        check_members(g.name, g.members, table, {r.name: r for r in rigs}, [h.name for h in groups])
    prim = UsdGeom.Scope.Define(stage, f"{skel_root}/{prim_name}").GetPrim()
    T = Sdf.ValueTypeNames

    def put(name, type_name, v):
        prim.CreateAttribute(name, type_name, custom=True, variability=Sdf.VariabilityUniform).Set(v)

    put(f"{NS}:dofs", T.TokenArray, Vt.TokenArray(list(table.names)))
    for d in table:
        base = f"{NS}:dof:{d.name}"
        put(f"{base}:kind", T.Token, d.kind)
        put(f"{base}:default", T.Double, float(d.default))
        put(f"{base}:min", T.Double, float(d.minimum))
        put(f"{base}:max", T.Double, float(d.maximum))
        put(f"{base}:clamp", T.Bool, bool(d.clamp))
        if d.target is not None:
            put(f"{base}:target", T.String, d.target)
        if d.axis is not None:
            put(f"{base}:axis", T.Double3, Gf.Vec3d(*d.axis))
        if d.doc:
            put(f"{base}:doc", T.String, d.doc)
        if d.parameter is not None:
            put(f"{base}:parameter", T.Token, d.parameter)
        if d.colors is not None:
            put(f"{base}:colorAt0", T.Color3f, Gf.Vec3f(*d.colors[0]))
            put(f"{base}:colorAt1", T.Color3f, Gf.Vec3f(*d.colors[1]))
        if d.blend_with is not None:
            put(f"{base}:blendWith", T.String, d.blend_with)
    put(f"{NS}:rigs", T.TokenArray, Vt.TokenArray([r.name for r in rigs]))
    if active is not None:
        put(f"{NS}:activeRig", T.Token, active)
    for spec in rigs:
        base = f"{NS}:rig:{spec.name}"
        put(f"{base}:dofs", T.TokenArray, Vt.TokenArray(list(spec.dofs)))
        if spec.doc:
            put(f"{base}:doc", T.String, spec.doc)
        for target, text in spec.expressions.items():
            put(f"{base}:expr:{target}", T.String, text)
    if groups:
        write_groups(put, groups, T)
    return prim


def key_dofs(stage, controls_prim: str, keys: dict) -> None:
    """Author animation: ``keys`` maps DOF name -> [(time code, value), ...] as time samples on
    ``facerender:dof:<name>`` (a float attribute) of ``controls_prim`` (an ``over`` is fine)."""
    _key(stage, controls_prim, keys, "dof", "DOF")


def key_groups(stage, controls_prim: str, keys: dict) -> None:
    """Author group animation: ``keys`` maps group name -> [(time code, value), ...] as time
    samples on ``facerender:group:<name>`` (a float attribute) of ``controls_prim``."""
    _key(stage, controls_prim, keys, "group", "group")


def _key(stage, controls_prim: str, keys: dict, kind: str, what: str) -> None:
    """Time samples on ``facerender:<kind>:<name>``; a name the prim's ``facerender:<kind>s``
    list does not hold (when it has the list) is a RigError naming ``what`` it is."""
    from pxr import Sdf

    prim = stage.OverridePrim(controls_prim)
    listed = f"{NS}:{kind}s"
    defined = prim.GetAttribute(listed).Get() if prim.HasAttribute(listed) else None
    for name, samples in keys.items():
        if defined is not None and name not in defined:
            raise RigError(f"cannot key unknown {what} {name!r}{suggest(name, [str(d) for d in defined])}",
                           prim=controls_prim)
        attr = prim.CreateAttribute(f"{NS}:{kind}:{name}", Sdf.ValueTypeNames.Float, custom=True)
        for t, v in samples:
            attr.Set(float(v), float(t))


# ----------------------------------------------------------------------------
# numpy helpers (pose composition, (F, ...) arrays)
# ----------------------------------------------------------------------------

def axis_angle_quat(axis, degrees: np.ndarray) -> np.ndarray:
    """(F, 4) quaternions turning by ``degrees`` (F,) about the unit ``axis`` (3,)."""
    half = np.radians(np.asarray(degrees, np.float64)) * 0.5
    s = np.sin(half)
    a = np.asarray(axis, np.float64)
    return np.stack([np.cos(half), a[0] * s, a[1] * s, a[2] * s], axis=-1)


# ----------------------------------------------------------------------------
# the controlled rig
# ----------------------------------------------------------------------------

class ControlledRig:
    """A :class:`rig.rig.Rig` driven through DOFs and expressions (the push model above).

    Same interface the renderer and bake use on ``Rig``: ``meshes``,
    ``joint_names``, ``blend_shape_names``, ``time_range``,
    ``sample_pose(times) -> Pose``, ``evaluate(times, space)``,
    ``evaluate_pose(pose, space)``; plus ``dofs`` (the rig's
    :class:`DofTable`, Φ's column order), ``expressions`` (an
    :class:`ExpressionGraph`, ``.order`` is evaluation order),
    ``sample_dofs(times) -> Φ``, ``pose_from_dofs(Φ, base)``,
    ``attributes_from_dofs(Φ)``.
    """

    def __init__(self, rig, controls: Controls, spec: RigSpec | str | None = None):
        self.rig = rig
        self.controls = controls
        where = dict(file=controls.file, prim=controls.prim)
        if spec is None:
            spec = controls.active
        if isinstance(spec, str):
            if spec not in controls.rigs:
                raise RigError(f"no rig {spec!r}{suggest(spec, controls.rigs)}; the character has "
                               f"{', '.join(controls.rigs)}", **where)
            spec = controls.rigs[spec]
        self.spec = spec
        from .morph_dof import check_morph_keys  # a morph key beyond its two characters

        check_morph_keys(controls)
        missing = [n for n in spec.dofs if n not in controls.table]
        if missing:
            raise RigError(f"rig {spec.name!r} needs DOF {missing[0]!r}, which this character does not define"
                           f"{suggest(missing[0], controls.table.names)}", **where)
        self.dofs: DofTable = controls.table.subset(spec.dofs)
        self.expressions = ExpressionGraph(self.dofs, spec.expressions, **where)
        self._check_targets(self.dofs, where)

        driven = set(self.expressions.targets)
        for n in controls.animation:
            if n in driven:
                raise RigError(f"{NS}:dof:{n} is keyed, but rig {spec.name!r} computes {n!r} by the expression "
                               f"{self.expressions.by_target[n].text!r}; the keys would be ignored "
                               f"(key its inputs instead)", **where)
            if n not in self.dofs:
                users = [r for r, s in controls.rigs.items() if n in s.dofs]
                raise RigError(f"{NS}:dof:{n} is keyed, but rig {spec.name!r} does not drive {n!r}"
                               + (f" (rigs that do: {', '.join(users)})" if users else ""), **where)
        self._keyed = {n: controls.animation[n] for n in self.dofs.names if n in controls.animation}
        for g in controls.group_animation:
            check_on_rig(controls.groups[g], spec, where)
        self._keyed_groups = [(controls.groups[g], tr, [self.dofs.index(m) for m in controls.groups[g].members])
                              for g, tr in controls.group_animation.items()]

        names = self.dofs.names
        col = {n: i for i, n in enumerate(names)}
        needed = set()
        for e in self.expressions.order:
            needed.update(e.inputs)
        self._outputs = [d for d in self.dofs if d.kind != "control"]
        needed.update(d.name for d in self._outputs)
        # DOFs the rig does not list hold their defaults; only a non-zero one changes the pose
        self._held_defaults = [d for d in controls.table if d.name not in col and d.kind != "control"
                               and d.default != 0.0]
        self._check_targets(self._held_defaults, where)
        self._free = [(n, col[n]) for n in names if n in needed and n not in driven]
        self._clamp = {d.name: (d.minimum, d.maximum) for d in self.dofs if d.clamp}
        chan = {c: i for i, c in enumerate(rig.blend_shape_names)}
        joint = {j: i for i, j in enumerate(rig.joint_names)}
        acting = self._outputs + self._held_defaults  # the columns of _output_values
        self._shape_out = [(k, chan[d.target]) for k, d in enumerate(acting) if d.kind == "blendShape"]
        self._rot_out = [(k, joint[d.target], d.axis) for k, d in enumerate(acting) if d.kind == "rotate"]
        self._tr_out = [(k, joint[d.target], d.axis) for k, d in enumerate(acting) if d.kind == "translate"]
        self._attr_out = [(k, d.target) for k, d in enumerate(acting) if d.kind == "attribute"]
        self._render_out = [(k, d.name) for k, d in enumerate(acting) if d.kind in RENDER_KINDS]

    def _check_targets(self, dofs, where):
        rig = self.rig
        for d in dofs:
            if d.kind in AXIS_KINDS and d.target not in rig.joint_names:
                raise RigError(f"DOF {d.name!r} targets joint {d.target!r}, which the skeleton lacks"
                               f"{suggest(d.target, rig.joint_names)}", **where)
            if d.kind in ("attribute", "skinLayer") and d.target not in rig.attribute_names:
                raise RigError(f"DOF {d.name!r} targets shading attribute {d.target!r}, which no mesh declares "
                               f"(facerender:attributes){suggest(d.target, rig.attribute_names)}", **where)
            if d.kind == "blendShape" and d.target not in rig.blend_shape_names:
                raise RigError(f"DOF {d.name!r} targets blend shape {d.target!r}, which no mesh has"
                               f"{suggest(d.target, rig.blend_shape_names)}", **where)

    # ------------------------------------------------------------ Rig interface
    @property
    def character(self):
        return self.rig.character

    @property
    def skeleton(self):
        return self.rig.skeleton

    @property
    def meshes(self):
        return self.rig.meshes

    @property
    def joint_names(self):
        return self.rig.joint_names

    @property
    def blend_shape_names(self):
        return self.rig.blend_shape_names

    @property
    def num_joints(self) -> int:
        return self.rig.num_joints

    @property
    def time_range(self):
        """(first, last) time code over the SkelAnimation and the DOF keys, or None."""
        keys = list(self._keyed.values()) + [tr for _, tr, _ in self._keyed_groups]
        spans = [s for s in (self.rig.time_range, tracks_time_range(keys)) if s is not None]
        if not spans:
            return None
        return min(a for a, _ in spans), max(b for _, b in spans)

    def rest_pose(self, num_frames: int = 1):
        return self.rig.rest_pose(num_frames)

    def sample_dofs(self, times) -> np.ndarray:
        """Φ: (F, D) float32 at ``times`` ((F,) time codes), the rig's DOF order: keyed DOFs
        sampled as USD interpolates (linear or held, clamped outside the keys), others their
        default; plus every keyed group's ``gain · curve(value)`` added to its members' columns
        (:mod:`rig.groups`; the push clamps the sums, see :meth:`evaluate_dofs`)."""
        t = np.atleast_1d(np.asarray(times, np.float64))
        if t.ndim != 1 or not np.all(np.isfinite(t)):
            raise RigError(f"sample_dofs: times must be a finite (F,) array, got {times!r}", file=self.controls.file)
        phi = np.repeat(self.dofs.defaults()[None], t.size, axis=0)
        for n, tr in self._keyed.items():
            phi[:, self.dofs.index(n)] = sample_track(tr, t, "linear", self.controls.held)
        if self._keyed_groups:
            phi = phi.astype(np.float64)  # sum in float64, round once
            for group, value, cols in self._group_values(t):
                phi[:, cols] += group.contributions(value)
            phi = phi.astype(np.float32)
        return phi

    def _group_values(self, t: np.ndarray):
        """(group, (F,) float64 keyed value, Φ columns of its members) per keyed group at ``t``."""
        return [(g, sample_track(tr, t, "linear", self.controls.held).astype(np.float64), cols)
                for g, tr, cols in self._keyed_groups]

    def sample_groups(self, times) -> dict:
        """Keyed group name -> (F,) float64: its value at ``times``, clamped to its range."""
        t = np.atleast_1d(np.asarray(times, np.float64))
        return {g.name: np.clip(v, g.minimum, g.maximum) for g, v, _ in self._group_values(t)}

    def sample_pose(self, times):
        """The SkelAnimation's pose at ``times`` with the DOFs (keys → expressions) applied on top."""
        return self._apply(self._output_values(self.sample_dofs(times), times), self.rig.sample_pose(times))

    def evaluate(self, times, space: str = "mesh", attributes: bool = True) -> RigFrames:
        """The DOFs at ``times`` applied on the SkelAnimation's pose, evaluated: one
        MeshFrames per mesh, with the shading attributes the ``attribute`` DOFs drive, and
        the render DOFs' values (:class:`RigFrames` ``render_values``)."""
        phi = self.sample_dofs(times)
        vals = self._output_values(phi, times)
        pose = self._apply(vals, self.rig.sample_pose(times))
        dofs = self._attribute_values(vals) if attributes else None
        meshes = self.rig.evaluate_pose(pose, space, attribute_dofs=dofs, attributes=attributes, times=times)
        return RigFrames(meshes, self._render_values(vals))

    def evaluate_pose(self, pose, space: str = "mesh", attribute_dofs: dict | None = None,
                      attributes: bool = True, times=None):
        """:meth:`rig.rig.Rig.evaluate_pose` (the pose already carries the DOFs)."""
        return self.rig.evaluate_pose(pose, space, attribute_dofs=attribute_dofs, attributes=attributes,
                                      times=times)

    def prepare_transforms(self, times) -> None:
        """:meth:`rig.rig.Rig.prepare_transforms`."""
        self.rig.prepare_transforms(times)

    # ------------------------------------------------------------- push model
    def _phi(self, phi) -> np.ndarray:
        a = np.asarray(phi, dtype=np.float32)
        if a.ndim == 1:
            a = a[None]
        if a.ndim != 2 or a.shape[1] != len(self.dofs):
            raise RigError(f"Φ has shape {a.shape}; rig {self.spec.name!r} wants (F, {len(self.dofs)}) "
                           f"({', '.join(self.dofs.names[:4])}, …)", file=self.controls.file)
        return a

    def evaluate_dofs(self, phi, times=None) -> dict:
        """Push Φ (F, D) into the DOFs and run the expressions; returns name -> drjit ``Float``
        (width F) for the free DOFs that are read and every computed DOF (unevaluated).

        A free DOF whose column is not finite, or a computed DOF that is NaN or ±inf at some
        frame, is a RigError naming the DOF, the frame (``times`` (F,), the time codes of Φ's
        rows, when given; else the row) and the expression. The check of the computed DOFs
        is one drjit reduction over the batch.
        """
        from .backend import Float, UInt32, dr

        a = self._phi(phi)
        F = a.shape[0]
        if times is not None and np.size(times) != F:
            raise RigError(f"{np.size(times)} times for {F} rows of Φ", file=self.controls.file)
        cols = [i for _, i in self._free]
        if cols and not np.isfinite(a[:, cols]).all():
            row, k = np.argwhere(~np.isfinite(a[:, cols]))[0]
            name = self._free[k][0]
            at = self.character.frame_of(np.atleast_1d(times)[row]) if times is not None else f"row {row}"
            raise RigError(f"DOF {name!r} is {a[row, cols[k]]} at {at} of Φ (DOF values must be finite)",
                           file=self.controls.file, prim=self.controls.prim)
        flat = Float(np.ascontiguousarray(a.T).reshape(-1))  # column-major: column i at [i·F, (i+1)·F)
        lane = dr.arange(UInt32, F)
        F_op = dr.opaque(UInt32, F)  # not a literal: one kernel serves every F
        env = {}
        for name, i in self._free:
            v = dr.gather(Float, flat, lane + F_op * i)
            if name in self._clamp:
                v = dr.clip(v, *self._clamp[name])
            env[name] = v
        frames = None if times is None else self.character.frames_of(np.atleast_1d(times))
        return self.expressions.run_drjit(env, self._clamp, check=True, frames=frames)

    def _output_values(self, phi, times=None) -> np.ndarray:
        """(F, K) float32: the values of the pose-acting DOFs (``self._outputs`` order);
        ``times``: Φ's time codes, for :meth:`evaluate_dofs`'s errors."""
        from .backend import Float, UInt32, dr

        a = self._phi(phi)
        F, K = a.shape[0], len(self._outputs)
        held = np.broadcast_to(np.array([d.default for d in self._held_defaults], np.float32),
                               (F, len(self._held_defaults)))
        if K == 0:
            return np.array(held)
        env = self.evaluate_dofs(a, times)
        out = dr.zeros(Float, F * K)
        lane = dr.arange(UInt32, F) * K
        for k, d in enumerate(self._outputs):
            dr.scatter(out, env[d.name], lane + k)
        vals = np.array(out, dtype=np.float32).reshape(F, K)
        return np.concatenate([vals, held], axis=1) if self._held_defaults else vals

    def pose_from_dofs(self, phi, base=None):
        """A :class:`rig.rig.Pose` for Φ (F, D): the DOFs applied on ``base`` (a Pose of F
        frames; default the rest pose) by the rules in the module docstring."""
        return self._apply(self._output_values(phi), base)

    def _apply(self, vals: np.ndarray, base=None):
        """The Pose of output DOF values ``vals`` (F, K) on ``base``."""
        from .rig import Pose

        F = vals.shape[0]
        if base is None:
            base = self.rig.rest_pose(F)
        if base.num_frames != F:
            raise RigError(f"base pose has {base.num_frames} frames, Φ has {F}", file=self.controls.file)
        host = base.numpy()
        w = host["blend_shape_weights"]
        for k, c in self._shape_out:
            w[:, c] += vals[:, k]
        tr = host["translations"]
        for k, j, axis in self._tr_out:
            tr[:, j] += vals[:, k, None] * np.asarray(axis, np.float32)
        if self._rot_out:
            ro = host["rotations"].astype(np.float64)
            for k, j, axis in self._rot_out:
                ro[:, j] = quat_multiply(ro[:, j], axis_angle_quat(axis, vals[:, k]))
            host["rotations"] = ro.astype(np.float32)
        return Pose(host["translations"], host["rotations"], host["scales"], w)

    def attributes_from_dofs(self, phi) -> dict:
        """``attribute`` DOFs for Φ: attribute name -> (F,) float32 (summed when several DOFs
        target one attribute; the shading stage clamps blush/wrinkle to [0, 1])."""
        return self._attribute_values(self._output_values(phi))

    def _attribute_values(self, vals: np.ndarray) -> dict:
        out: dict = {}
        for k, target in self._attr_out:
            out[target] = out.get(target, 0.0) + vals[:, k]
        return out

    @property
    def render_dofs(self) -> tuple[Dof, ...]:
        """The rig's ``light``, ``material`` and ``skinLayer`` DOFs, in DOF order."""
        return tuple(d for d in self.dofs if d.kind in RENDER_KINDS)

    def render_values(self, phi) -> dict:
        """Render DOFs for Φ: DOF name -> (F,) float32 (keyed or computed, clamped like any DOF)."""
        return self._render_values(self._output_values(phi))

    def _render_values(self, vals: np.ndarray) -> dict:
        return {name: np.ascontiguousarray(vals[:, k]) for k, name in self._render_out}

    def sample_attributes(self, times) -> dict:
        """``attributes_from_dofs(sample_dofs(times))``."""
        return self.attributes_from_dofs(self.sample_dofs(times))

    # ------------------------------------------------------------------ explain
    def __repr__(self) -> str:
        c = self.controls
        free = [n for n in self.dofs.names if n not in self.expressions.by_target]
        lines = [f"ControlledRig(rig {self.spec.name!r} of {c.prim}: {len(self.dofs)} DOFs, {len(free)} free, "
                 f"{len(self.expressions)} expressions, {len(self._keyed)} keyed"
                 + (f", {len(c.groups)} groups ({len(self._keyed_groups)} keyed)" if c.groups else "") + ")"]
        lines += ["  " + line for line in repr(self.rig).splitlines()]
        return "\n".join(lines)


def load_rig(source, skel_root: str | None = None, rig: RigSpec | str | None = None):
    """The character in ``source`` (path or Usd.Stage) ready to evaluate.

    Returns a :class:`rig.rig.Rig` when the character has no Controls prim (and
    ``rig`` is None), else a :class:`ControlledRig` using ``rig`` (a rig name,
    a :class:`RigSpec` from any character with the same DOF names, or None for
    ``facerender:activeRig`` / the first of ``facerender:rigs``).
    """
    from .rig import Rig
    from .usd_import import open_stage

    stage, file = open_stage(source)
    base = Rig.from_usd(stage, skel_root=skel_root)
    controls = read_controls(stage, base.character.skel_root, file)
    if controls is None:
        if rig is not None:
            raise RigError("the character has no controls prim (facerender:dofs), so no rig "
                           f"{getattr(rig, 'name', rig)!r}", file=file, prim=base.character.skel_root)
        return base
    return ControlledRig(base, controls, rig)


__all__ = ["RigSpec", "Controls", "ControlledRig", "RigFrames", "load_rig", "read_controls", "write_controls", "key_dofs",
           "key_groups",
           "find_controls_prim", "axis_angle_quat", "NS", "CONTROLS_PRIM"]
