"""``facerender info``: a rig explained in text — joints, shapes, DOFs, expressions, what drives what.

:func:`describe` loads every character (SkelRoot) of a shot or asset with
:func:`rig.controls.load_rig` and prints, per character: the rig's joints,
blend-shape channels and meshes (``Rig.__repr__``); then, when it has
controls, the active rig's DOFs in Φ order with kind, target, range, default
and whether they are keyed or computed; its expressions in evaluation order;
and for each high-level control (a free DOF that feeds an expression) every
DOF it drives transitively, grouped into shapes, joints, attributes and render
targets; the render targets (the lights, materials and skin layers the
``light`` / ``material`` / ``skinLayer`` DOFs drive, :mod:`rig.dof`); and the
character's named DOF groups (:mod:`rig.groups`) with their range, the rigs
that can key them, and each member's gain and curve.
"""

from __future__ import annotations

import re


def _skel_roots(stage) -> list[str]:
    from pxr import Usd, UsdSkel

    return [str(p.GetPath()) for p in Usd.PrimRange(stage.GetPseudoRoot(), Usd.TraverseInstanceProxies())
            if p.IsA(UsdSkel.Root)]


def describe_rig(rig) -> str:
    """The text for one loaded rig (a ``Rig`` or a ``ControlledRig``)."""
    from .controls import ControlledRig

    lines = []
    if not isinstance(rig, ControlledRig):
        lines.append(repr(rig))
        lines.append("  controls: none (drive it through the SkelAnimation; no facerender:dofs under the SkelRoot)")
        return "\n".join(lines)
    base = rig.rig
    lines.append(repr(base))
    lines.append(f"  joints ({base.num_joints}): " + ", ".join(base.joint_names))
    lines.append(f"  blend shapes ({len(base.blend_shape_names)}): " + ", ".join(
        _family_label(run) if len(run) > 1 else run[0] for run in _families(base.blend_shape_names)))
    c = rig.controls
    others = [r for r in c.rigs if r != rig.spec.name]
    lines.append(f"controls {c.prim}: rig {rig.spec.name!r}"
                 + (f" (other rigs: {', '.join(f'{r} ({len(c.rigs[r].dofs)} DOFs)' for r in others)})" if others else ""))
    if rig.spec.doc:
        lines.append(f"  {rig.spec.doc}")
    graph = rig.expressions
    keyed = set(c.animation)
    lines.append(f"  DOFs ({len(rig.dofs)}, Φ column = DOF[i]; {len(graph)} computed by expressions, "
                 f"{len(keyed & set(rig.dofs.names))} keyed):")
    width = max(len(n) for n in rig.dofs.names)
    i = 0
    for run in _families(rig.dofs.names):
        d = rig.dofs[run[0]]
        role = "= expression" if d.name in graph.by_target else ("keyed" if d.name in keyed else "input")
        if len(run) > 1:  # a family (identity000…009, morph_*): one line
            exprs = {graph.by_target[n].text.replace(n[len(MORPH_SHAPE_PREFIX):], "<shape>")
                     for n in run if n in graph.by_target}
            how = f"  = {exprs.pop()}" if len(exprs) == 1 else ""
            lines.append(f"    [{i:3d}–{i + len(run) - 1}] {_family_label(run)}  {len(run)} {d.kind} DOFs  "
                         f"{d.describe_range()}  default {d.default:g}  {role}{how}")
            i += len(run)
            continue
        tgt = f" -> {d.target}" if d.target else ""
        axis = f" axis ({', '.join(f'{a:g}' for a in d.axis)})" if d.axis else ""
        lines.append(f"    [{i:3d}] {d.name:<{width}}  {d.kind}{tgt}{axis}  {d.describe_range()}  "
                     f"default {d.default:g}  {role}")
        i += 1
    lines.append(f"  expressions in evaluation order ({len(graph)}):")
    k = 0
    for run in _families([e.target for e in graph.order]):
        e = graph.by_target[run[0]]
        if len(run) > 1:
            lines.append(f"    {k + 1:3d}–{k + len(run)}. {_family_label(run)} = "
                         + e.text.replace(run[0][len(MORPH_SHAPE_PREFIX):], "<shape>"))
        else:
            lines.append(f"    {k + 1:3d}. {e.target} = {e.text}")
        k += len(run)
    lines.append("  high-level controls and what they drive (transitively):")
    kinds = {d.name: d.kind for d in rig.dofs}
    any_control = False
    for n in rig.dofs.names:
        if n in graph.by_target:
            continue
        driven = graph.drives(n)
        if not driven:
            continue
        any_control = True
        groups = {"shapes": [], "joints": [], "attributes": [], "renderer": [], "via": []}
        for t in driven:
            k = kinds[t]
            key = {"blendShape": "shapes", "rotate": "joints", "translate": "joints",
                   "attribute": "attributes", "light": "renderer", "material": "renderer",
                   "skinLayer": "renderer", "hair": "renderer"}.get(k, "via")
            groups[key].append(t)
        parts = [f"{g}: {', '.join(_family_label(r) if len(r) > 1 else r[0] for r in _families(v))}"
                 for g, v in groups.items() if v]
        lines.append(f"    {n} -> " + "; ".join(parts))
    if not any_control:
        lines.append("    (none: every DOF is keyed directly)")
    lines += _render_target_lines(rig)
    lines += describe_groups(rig)
    return "\n".join(lines)


#: The character morph's per-shape DOFs and channels (rig/character_morph.py SHAPE_PREFIX).
MORPH_SHAPE_PREFIX = "morph_"
_NUMBERED = re.compile(r"([A-Za-z_]+?)(\d{3})\Z")


def _family(name: str):
    """The family a DOF or channel name belongs to for the listing (None: it stands alone):
    numbered names (``identity007``: ``identity``) and the morph's ``morph_<shape>``."""
    if name.startswith(MORPH_SHAPE_PREFIX):
        return MORPH_SHAPE_PREFIX
    m = _NUMBERED.match(name)
    return m.group(1) if m else None


def _families(names, at_least: int = 4) -> list[list[str]]:
    """``names`` in order, runs of at least ``at_least`` consecutive names of one family grouped."""
    runs: list[list[str]] = []
    for n in names:
        if runs and _family(n) is not None and _family(n) == _family(runs[-1][-1]):
            runs[-1].append(n)
        else:
            runs.append([n])
    out = []
    for run in runs:
        out += [run] if len(run) >= at_least else [[n] for n in run]
    return out


def _family_label(run: list[str]) -> str:
    """``identity000…009`` (a numbered run) or ``morph_browDown_L…morph_PupilDilate_R (57)``."""
    fam = _family(run[0])
    if fam != MORPH_SHAPE_PREFIX:
        return f"{run[0]}…{run[-1][len(fam):]}"
    p = len(MORPH_SHAPE_PREFIX)
    return f"{MORPH_SHAPE_PREFIX}<shape> for {len(run)} shapes ({run[0][p:]} … {run[-1][p:]})"


def _render_target_lines(rig) -> list[str]:
    """The lights, materials, skin layers and hair the rig's render DOFs drive, and how."""
    dofs = rig.render_dofs
    if not dofs:
        return []
    lines = [f"  render targets ({len(dofs)} DOFs; written into the scene per frame):"]
    for d in dofs:
        how = d.parameter
        if d.colors is not None:
            how += " (" + " -> ".join("(" + ", ".join(f"{c:g}" for c in rgb) + ")" for rgb in d.colors) + ")"
        if d.blend_with:
            how += f" with {d.blend_with}"
        where = d.target if d.kind == "skinLayer" or d.target.startswith("/") else \
            f"{d.target} (under {rig.character.skel_root})"  # a relative path: this character's own prim
        lines.append(f"    {d.kind} {where}: {how} <- {d.name}")
    return lines


def describe_groups(rig) -> list[str]:
    """Lines listing the character's DOF groups of a ``ControlledRig`` (none: no lines)."""
    c = rig.controls
    if not c.groups:
        return []
    lines = [f"  groups ({len(c.groups)}; a keyed group adds gain · curve(value) to each member's own value, "
             "then the member clamps):"]
    for g in c.groups.values():
        usable = [r for r, s in c.rigs.items() if all(m in s.dofs and m not in s.expressions for m in g.members)]
        state = "keyed" if g.name in c.group_animation else "not keyed"
        note = "" if rig.spec.name in usable else f"; not with the active rig {rig.spec.name!r}"
        lines.append(f"    {g.name}  {g.describe_range()}  {state}  rigs: {', '.join(usable)}{note}"
                     + (f"  ({g.doc})" if g.doc else ""))
        width = max(len(m) for m in g.members)
        for m, gain, curve in zip(g.members, g.gains, g.curves):
            lines.append(f"      {m:<{width}}  gain {gain:g}  {curve.describe()}")
    return lines


def describe(source) -> str:
    """Text describing every character in ``source`` (a shot or an asset: path or Usd.Stage)."""
    from .controls import load_rig
    from .errors import RigError
    from .usd_import import open_stage

    stage, file = open_stage(source)
    roots = _skel_roots(stage)
    if not roots:
        raise RigError("no SkelRoot in this stage: nothing to describe", file=file)
    blocks = [f"{file}: {len(roots)} character(s)"]
    for root in roots:
        blocks.append(describe_rig(load_rig(stage, skel_root=root)))
    return "\n\n".join(blocks)


__all__ = ["describe", "describe_rig", "describe_groups"]
