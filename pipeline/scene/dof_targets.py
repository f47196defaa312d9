"""Render DOFs in the Mitsuba scene: the lights, materials, skin layers and hair DOFs drive.

The DOF kinds ``light``, ``material``, ``skinLayer`` and ``hair`` and what their
values do are :mod:`rig.dof`'s (its second table). Here they meet the scene:

- :func:`render_drivers` (when the rigs are loaded): each character's render DOFs
  (:class:`Driver`), their targets resolved: an absolute prim path (``/Key``) is the
  shot's prim, a relative one (``Looks/M_Face``, ``Groom/Brows``) is under the
  character's SkelRoot, so two references to one asset drive their own materials and
  hair. DOF values are keyed (character index, DOF name), so two characters with the
  same DOF names never mix (a skin layer DOF scales its own character's layer only).
- :func:`check_targets` (before the first frame): every light, material and curves prim
  a DOF names is in the shot, else a ShotError naming the Controls prim, the DOF and the path.
- :func:`blend_partners`: the materials a ``blend`` DOF mixes, so that the
  scene build wraps their BSDF in a ``blendbsdf`` (weight 0: the material as
  authored) with the second material's BSDF.
- :class:`DofTargets` (built with the scene handle): each DOF's ``mi.traverse``
  keys, found once. A DOF whose target has no traversable parameter for it (the colour
  of a dome, the base colour a primvar reads, the melanin of a hair coloured by
  ``displayColor``) is a ShotError naming the DOF and the target. Per frame,
  :meth:`DofTargets.frame` turns the rigs' values into parameter writes (lights'
  emission, materials' base colour, roughness and blend weight, the hair BSDF's melanin,
  σ_a and roughness) and into the gains the skin maps take and the lifts the strands take
  (:meth:`pipeline.scene.handle.SceneHandle.set_frame` applies those).

Several DOFs on one light, material or hair parameter multiply — also when they belong to
different characters (two characters dimming one light: the product of their gains);
``lift`` DOFs on one curves prim add (clamped to [0, 1]); two ``blend`` DOFs on one
material are an error naming both. A ``hair`` DOF drives every pigment group (Mitsuba
shape) of its curves prim: ``melanin`` / ``eumelanin`` / ``pheomelanin`` and the two
roughnesses scale the ``hair`` BSDF's own values (a curve with a bound material or a
``displayColor`` has no melanin: an error), ``tint`` scales a ``displayColor`` hair's fibre
colour (its σ_a recomputed, at the authored β_n) or a bound UsdPreviewSurface's base
colour, and ``lift`` turns strands bound to a mesh (``facerender:bindMesh``) about their
roots (:class:`rig.strands.StrandBinding`; free or skinned curves: an error).

Values are plain numbers and colours written as Mitsuba types (which the
scene's parameters hold opaque) and tensors scaled by opaque factors, so no
frame after the first compiles a kernel (tests/test_dof_targets.py counts them).
Mitsuba 3.9.1's parameter key names for them are in this module.
"""

from __future__ import annotations

import dataclasses
import warnings
from dataclasses import dataclass, field

import numpy as np

from pipeline.scene.emitters import emitted_rgb, light_key, mitsuba_form
from pipeline.shot.data import Shot, ShotError, shot_error
from rig.backend import Float, TensorXf, UInt32, dr
from rig.dof import suggest
from shading.hair import AZIMUTHAL_ROUGHNESS, sigma_a_from_colour

# Where a light's emission lives, by Mitsuba form (under the light's key).
KEY_EMISSION = {"point": "intensity.value", "spot": "intensity.value", "directional": "irradiance.value",
                "envmap": "scale", "rectangle": "emitter.radiance.value", "disk": "emitter.radiance.value",
                "sphere": "emitter.radiance.value", "cylinder": "emitter.radiance.value"}
# A material's parameters, by the end of their key under the part's BSDF: a constant
# (``.value``) or a texture's pixels (``.data``).
KEY_BASE_COLOR = (".base_color.value", ".base_color.data")
KEY_ROUGHNESS = (".roughness.value", ".roughness.data")
KEY_BLEND_WEIGHT = "bsdf.weight.value"  # the blendbsdf the build wraps a blended material in
BLENDED = "bsdf.bsdf_1."  # the second material of a blend: never tinted or roughened itself
# The hair BSDF's parameters (under a curve shape's key), by hair DOF parameter.
KEY_HAIR = {"eumelanin": ("bsdf.eumelanin",), "pheomelanin": ("bsdf.pheomelanin",),
            "melanin": ("bsdf.eumelanin", "bsdf.pheomelanin"),
            "longitudinalRoughness": ("bsdf.longitudinal_roughness",),
            "azimuthalRoughness": ("bsdf.azimuthal_roughness",)}
KEY_SIGMA_A = "bsdf.sigma_a.value"  # a displayColor hair's absorption (no melanin)
PATH_KINDS = ("light", "material", "hair")  # kinds whose target (and blendWith) is a prim path


@dataclass(frozen=True)
class Bound:
    """One render DOF of one character: ``dof`` with its target (and ``blendWith``) resolved to
    shot prim paths; ``key`` = (character index, DOF name) into the frame's values; ``where`` =
    (file, Controls prim) for errors."""

    dof: object
    owner: int
    where: tuple

    @property
    def key(self) -> tuple:
        return self.owner, self.dof.name

    @property
    def name(self) -> str:
        return self.dof.name


@dataclass(frozen=True)
class Driver:
    """A character whose rig has render DOFs: its index in the shot's characters, the rig and
    its DOFs as :class:`Bound`."""

    owner: int
    rig: object
    dofs: tuple


def _render_dofs(rig) -> tuple:
    return tuple(getattr(rig, "render_dofs", ()))


def resolve_path(path: str | None, root: str) -> str | None:
    """A DOF's target path in the shot: absolute as authored, relative under ``root`` (the
    character's SkelRoot: ``Looks/M`` -> ``<root>/Looks/M``; ``..`` and ``.`` segments apply)."""
    if path is None or path.startswith("/"):
        return path
    parts = [p for p in root.strip("/").split("/") if p]
    for segment in path.split("/"):
        if segment == "..":
            parts = parts[:-1]
        elif segment not in ("", "."):
            parts.append(segment)
    return "/" + "/".join(parts)


def render_drivers(shot: Shot, rigs) -> list[Driver]:
    """The characters of ``rigs`` (in the shot's character order) that have render DOFs, each
    DOF's paths resolved (:func:`resolve_path`) against its character's SkelRoot."""
    out = []
    for owner, rig in enumerate(rigs):
        dofs = _render_dofs(rig)
        if not dofs:
            continue
        controls = rig.controls
        where = (controls.file or str(shot.path), controls.prim)
        root = getattr(rig.character, "skel_root", None) or controls.prim.rsplit("/", 1)[0]
        bound = []
        for d in dofs:
            if d.kind in PATH_KINDS:
                d = dataclasses.replace(d, target=resolve_path(d.target, root),
                                        blend_with=resolve_path(d.blend_with, root))
            bound.append(Bound(d, owner, where))
        out.append(Driver(owner, rig, tuple(bound)))
    return out


def _bound(drivers) -> list[Bound]:
    return [b for driver in drivers for b in driver.dofs]


def check_targets(shot: Shot, drivers) -> None:
    """ShotError (naming the Controls prim, the DOF and the path) for a render DOF whose light,
    material, ``blendWith`` material or curves prim the shot does not have."""
    lights = [light.path for light in shot.lights]
    curves = [c.path for c in getattr(shot, "curves", ())]
    for b in _bound(drivers):
        d, (file, prim) = b.dof, b.where
        if d.kind == "light" and d.target not in lights:
            raise shot_error(file, prim, f"DOF {d.name!r} targets light {d.target!r}, which the shot does not "
                                         f"have{suggest(d.target, lights)} (lights: {', '.join(lights) or 'none'})")
        if d.kind == "hair" and d.target not in curves:
            raise shot_error(file, prim, f"DOF {d.name!r} targets curves {d.target!r}, which the shot does not "
                                         f"have{suggest(d.target, curves)} (BasisCurves: "
                                         f"{', '.join(curves) or 'none'})")
        for path in (d.target, d.blend_with) if d.kind == "material" else ():
            if path is not None and path not in shot.materials:
                raise shot_error(file, prim, f"DOF {d.name!r} names material {path!r}, which the shot does not "
                                             f"have{suggest(path, shot.materials)}")


def blend_partners(shot: Shot, drivers) -> dict[str, str]:
    """Material path -> the material a ``blend`` DOF mixes it with. Two blend DOFs on one
    material (of one character or two) are a ShotError naming both (one ``blendbsdf`` per material)."""
    out: dict[str, str] = {}
    first: dict[str, Bound] = {}
    for b in _bound(drivers):
        d = b.dof
        if d.kind == "material" and d.parameter == "blend":
            if d.target in out:
                a = first[d.target]
                raise shot_error(b.where[0], b.where[1], f"DOFs {a.name!r} ({a.where[1]}) and {d.name!r} "
                                                         f"({b.where[1]}) both blend material {d.target!r}; "
                                                         "one blend per material")
            out[d.target], first[d.target] = d.blend_with, b
    return out


def blend_bsdf(first: dict, second: dict) -> dict:
    """The BSDF of a material a ``blend`` DOF drives: Mitsuba's ``blendbsdf`` of its own BSDF
    and the second material's, weight 0 (the material as authored) until the DOF moves it."""
    return {"type": "blendbsdf", "weight": 0.0, "bsdf_0": first, "bsdf_1": second}


def scaled_channels(tensor: TensorXf, factors) -> TensorXf:
    """``tensor`` (H, W, C) times per-channel ``factors`` (C,) (opaque: one kernel for every frame)."""
    channels = int(tensor.shape[-1])
    f = Float([float(v) for v in np.asarray(factors, np.float64).reshape(channels)])
    dr.make_opaque(f)
    lane = dr.arange(UInt32, dr.width(tensor.array)) % channels
    return TensorXf(tensor.array * dr.gather(Float, f, lane), tensor.shape)


def _factor(d, value: float):
    """What one DOF multiplies its parameter by at ``value`` (a number or an RGB (3,))."""
    if d.parameter == "exposure":
        return 2.0 ** value
    if d.parameter in ("color", "tint"):
        c0, c1 = (np.asarray(c, np.float64) for c in d.colors)
        return c0 + value * (c1 - c0)
    return value  # intensity, roughness, gain, melanin, hair roughness


def _value(values: dict, b: Bound, i: int) -> float:
    """Frame ``i`` of ``b``'s values: keyed (character, name); a single rig's own output
    (names only, :class:`rig.controls.RigFrames`) is the first character's."""
    v = values.get(b.key)
    if v is None and b.owner == 0:
        v = values[b.name]
    return float(v[i])


@dataclass
class _Param:
    """One parameter that DOFs scale: its key, its value as built, the DOFs and how to combine.
    colour_beta: a displayColor hair's σ_a: ``base`` is the fibre colour, written as σ_a at β_n."""

    key: str
    base: object  # (3,) / scalar numpy value of a constant, or a TensorXf of a texture
    dofs: list = field(default_factory=list)
    clamp: bool = False  # roughness and blend weights stay in [0, 1]
    colour_beta: float | None = None

    def factor(self, values: dict, i: int):
        """At frame ``i``: the product of the DOFs' factors; a blend weight is its DOF's value."""
        if self.key.endswith(KEY_BLEND_WEIGHT):
            return np.float64(_value(values, self.dofs[0], i))
        return _product(self.dofs, values, i)


class DofTargets:
    """The render DOFs of one scene, resolved to ``mi.traverse`` keys (module docstring).

    params: the scene's SceneParameters; parts: the handle's Parts (:attr:`Part.owner` their
    character); drivers: :func:`render_drivers`; hair: the handle's HairParts.
    """

    def __init__(self, shot: Shot, params, parts, drivers=(), hair=()):
        self.dofs = tuple(_bound(drivers))
        self.params: dict[str, _Param] = {}
        # part key -> {"tint": [dofs], "roughness": [dofs]} for skin parts (their maps are per frame)
        self.skin: dict[str, dict] = {}
        self.layers: dict[tuple, list] = {}  # (character, skin layer) -> its gain DOFs
        self.lifts: dict[str, list] = {}  # hair part key -> its lift DOFs
        keys = list(params.keys())
        lights = {light.path: (i, light) for i, light in enumerate(shot.lights)}
        for b in self.dofs:
            d = b.dof
            if d.kind == "light":
                self._light(b, *lights[d.target], params)
            elif d.kind == "material":
                self._material(b, parts, params, keys)
            elif d.kind == "hair":
                self._hair(b, hair, params, keys)
            else:
                self.layers.setdefault((b.owner, d.target), []).append(b)
        for (owner, _), dofs in self.layers.items():
            if not any(p.skin is not None and getattr(p, "owner", 0) == owner for p in parts):
                warnings.warn(f"{dofs[0].where[0]}: {dofs[0].where[1]}: DOF(s) {', '.join(b.name for b in dofs)}"
                              " scale a skin layer, but no material of the character has skin maps "
                              "(facerender:skinMaps): they change nothing")
        self._written: dict[str, object] = {}

    def __bool__(self) -> bool:
        return bool(self.dofs)

    @property
    def keys(self) -> set:
        """The parameter keys the DOFs write (a static shape keeps these in the scene's map)."""
        return set(self.params)

    @staticmethod
    def _error(b: Bound, what: str) -> ShotError:
        d = b.dof
        return shot_error(b.where[0], b.where[1], f"DOF {d.name!r} ({d.kind} {d.parameter}) targets "
                                                   f"{d.target!r}, {what}")

    def _add(self, key: str, base, b: Bound, clamp: bool = False, colour_beta=None) -> None:
        self.params.setdefault(key, _Param(key, base, clamp=clamp, colour_beta=colour_beta)).dofs.append(b)

    def _light(self, b: Bound, index: int, light, params) -> None:
        form = mitsuba_form(light)
        key = f"{light_key(index, light)}.{KEY_EMISSION[form]}"
        if key not in params:
            raise self._error(b, f"a {light.kind} whose emission has no mi.traverse parameter ({key})")
        if form == "envmap":
            if b.dof.parameter == "color":
                raise self._error(b, "a dome: its colour is in its texture, which has no traversable tint; "
                                     "drive its intensity or exposure")
            base = np.float64(1.0)  # a dome's emission is its texture × scale (1 as built)
        else:
            base = emitted_rgb(light)
        self._add(key, base, b)

    def _material(self, b: Bound, parts, params, keys) -> None:
        d = b.dof
        bound = [p for p in parts if p.material == d.target]
        if not bound:
            raise self._error(b, "a material bound to no mesh of the character")
        for part in bound:
            if part.skin is not None and d.parameter in ("tint", "roughness"):
                self.skin.setdefault(part.key, {}).setdefault(d.parameter, []).append(b)
                continue
            if d.parameter == "blend":
                key = f"{part.key}.{KEY_BLEND_WEIGHT}"
                if key not in params:
                    raise self._error(b, f"a material whose BSDF on {part.key} has no blend weight ({key})")
                self._add(key, np.float64(0.0), b, clamp=True)
                continue
            self._scaled_constant(b, part.key, d.parameter, params, keys)

    def _scaled_constant(self, b: Bound, shape_key: str, parameter: str, params, keys) -> None:
        """A material's base colour (``tint``) or roughness on the shape ``shape_key``."""
        suffixes = KEY_BASE_COLOR if parameter == "tint" else KEY_ROUGHNESS
        own = [k for k in keys if k.startswith(shape_key + ".") and not k.startswith(f"{shape_key}.{BLENDED}")]
        key = next((k for s in suffixes for k in own if k.endswith(s)), None)
        if key is None:
            what = "base colour" if parameter == "tint" else "roughness"
            raise self._error(b, f"a material whose {what} on {shape_key} has no mi.traverse parameter "
                                 "(read from a primvar?)")
        value = params[key]
        if key.endswith(".data"):
            base = TensorXf(np.array(value, np.float32))
        else:  # a Color3f reads as (3, 1), a Float as (1,)
            flat = np.array(value, np.float64).reshape(-1)
            base = flat if flat.size == 3 else np.float64(flat[0])
        self._add(key, base, b, clamp=parameter == "roughness")

    def _hair(self, b: Bound, hair, params, keys) -> None:
        """A ``hair`` DOF on every pigment group (curve shape) of its curves prim."""
        d = b.dof
        groups = [h for h in hair if h.curves_path == d.target]
        if not groups:
            raise self._error(b, "curves the scene does not render")
        for h in groups:
            if d.parameter == "lift":
                if h.binding is None:
                    raise self._error(b, "curves not bound to a mesh (facerender:bindMesh): a lift turns "
                                         "strands about their roots on the skin")
                self.lifts.setdefault(h.key, []).append(b)
            elif d.parameter == "tint" and f"{h.key}.{KEY_SIGMA_A}" in params:
                self._add(f"{h.key}.{KEY_SIGMA_A}", np.asarray(h.colour, np.float64), b,
                          colour_beta=AZIMUTHAL_ROUGHNESS)  # (the β_n hair_bsdf builds with)
            elif d.parameter == "tint":
                if f"{h.key}.bsdf.eumelanin" in params:
                    raise self._error(b, "a hair coloured by melanin (facerender:eumelanin/pheomelanin): "
                                         "drive its melanin, eumelanin or pheomelanin")
                self._scaled_constant(b, h.key, "tint", params, keys)
            else:
                self._hair_bsdf(b, h, params)

    def _hair_bsdf(self, b: Bound, h, params) -> None:
        """Melanin or roughness: the hair BSDF's own Float parameters of group ``h``."""
        d = b.dof
        found = [f"{h.key}.{k}" for k in KEY_HAIR[d.parameter]]
        if any(k not in params for k in found):
            raise self._error(b, f"a curve shape ({h.key}) without the hair BSDF's {d.parameter} (a bound "
                                 "material? drive the material instead)")
        if d.parameter in ("melanin", "eumelanin", "pheomelanin") and f"{h.key}.{KEY_SIGMA_A}" in params:
            raise self._error(b, "a hair coloured by displayColor (its absorption σ_a), which has no melanin: "
                                 "drive its tint")
        for key in found:
            self._add(key, np.float64(np.array(params[key]).reshape(-1)[0]), b, clamp="roughness" in key)

    def frame(self, values: dict, i: int) -> tuple[dict, dict, dict, dict]:
        """Frame ``i`` of a batch's render DOF values (``values``: (character, DOF name) -> (F,)
        float32; a single rig's own names read as the first character's).

        Returns (parameter writes {key: Mitsuba value} of what changed since the last
        frame, skin part key -> {"tint": (3,), "roughness": float} factors on its maps,
        (character, skin layer) -> gain on its per-point mask, hair part key -> lift in [0, 1])."""
        writes = {}
        for key, p in self.params.items():
            new, seen = _scaled(p, p.factor(values, i))
            if key in self._written and np.array_equal(self._written[key], seen):
                continue  # write only what changed
            self._written[key] = np.array(seen, copy=True)
            writes[key] = _mitsuba_value(new)
        skin = {part: {name: _product(dofs, values, i) for name, dofs in by.items()}
                for part, by in self.skin.items()}
        layers = {layer: float(_product(dofs, values, i)) for layer, dofs in self.layers.items()}
        lifts = {key: float(np.clip(sum(_value(values, b, i) for b in dofs), 0.0, 1.0))
                 for key, dofs in self.lifts.items()}
        return writes, skin, layers, lifts


def _scaled(p: _Param, factor) -> tuple:
    """(the parameter's new value, what tells whether it changed) at ``factor``."""
    if p.key.endswith(KEY_BLEND_WEIGHT):
        new = np.clip(factor, 0.0, 1.0)
        return new, new
    if isinstance(p.base, TensorXf):
        channels = int(p.base.shape[-1])
        new = scaled_channels(p.base, np.broadcast_to(np.asarray(factor, np.float64), (channels,)))
        if p.clamp:
            new = TensorXf(dr.clip(new.array, 0.0, 1.0), new.shape)
        return new, factor
    new = np.asarray(p.base * factor, np.float64)
    if p.clamp:
        new = np.clip(new, 0.0, 1.0)
    if p.colour_beta is not None:  # a tinted fibre colour, as the absorption that gives it
        new = sigma_a_from_colour(new, p.colour_beta)
    return new, new


def _mitsuba_value(new):
    """A parameter value as the Mitsuba type its parameter holds."""
    import mitsuba as mi

    if isinstance(new, TensorXf):
        return new
    if np.ndim(new) == 1:
        return mi.Color3f(*(float(c) for c in new))
    return mi.Float(float(new))


def _product(dofs, values: dict, i: int):
    out = np.float64(1.0)
    for b in dofs:
        out = out * _factor(b.dof, _value(values, b, i))
    return out


__all__ = ["DofTargets", "Driver", "Bound", "check_targets", "render_drivers", "resolve_path", "blend_partners",
           "blend_bsdf", "scaled_channels", "KEY_EMISSION", "KEY_HAIR"]
