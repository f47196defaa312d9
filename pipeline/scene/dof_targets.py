"""Render DOFs in the Mitsuba scene: the lights, materials and skin layers DOFs drive.

The DOF kinds ``light``, ``material`` and ``skinLayer`` and what their values do
are :mod:`rig.dof`'s (its second table). Here they meet the scene:

- :func:`check_targets` (when the rig is loaded, before the first frame): every
  light and material a DOF names is in the shot, else a ShotError naming the
  Controls prim, the DOF and the path.
- :func:`blend_partners`: the materials a ``blend`` DOF mixes, so that the
  scene build wraps their BSDF in a ``blendbsdf`` (weight 0: the material as
  authored) with the second material's BSDF.
- :class:`DofTargets` (built with the scene handle): each DOF's ``mi.traverse``
  keys, found once. A DOF whose light or material has no traversable parameter
  for it (the colour of a dome, the base colour a primvar reads) is a ShotError
  naming the DOF and the target. Per frame, :meth:`DofTargets.frame` turns the
  rig's values into parameter writes (lights' emission, materials' base colour,
  roughness and blend weight) and into the gains the skin maps take
  (:meth:`pipeline.scene.handle.SceneHandle.set_frame` applies those).

Values are plain numbers and colours written as Mitsuba types (which the
scene's parameters hold opaque) and tensors scaled by opaque factors, so no
frame after the first compiles a kernel (tests/test_dof_targets.py counts them).
Mitsuba 3.9.1's parameter key names for them are in this module.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass, field

import numpy as np

from pipeline.scene.emitters import emitted_rgb, light_key, mitsuba_form
from pipeline.shot.data import Shot, ShotError, shot_error
from rig.backend import Float, TensorXf, UInt32, dr
from rig.dof import suggest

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


def _render_dofs(rig) -> tuple:
    return tuple(getattr(rig, "render_dofs", ()))


def _where(shot: Shot, rig) -> tuple[str, str]:
    controls = rig.controls
    return controls.file or str(shot.path), controls.prim


def render_rig(shot: Shot, rigs) -> object | None:
    """The rig whose render DOFs the scene writes: the one character's that has any, or None.
    Render DOFs in a shot of several characters are a ShotError naming the rigs' Controls
    prims: a skin layer's gain or a DOF's name would be ambiguous between the characters, so
    facerender supports them in one-character shots only (documented in the README)."""
    driving = [r for r in rigs if _render_dofs(r)]
    if not driving:
        return None
    if len(rigs) > 1:
        file, prim = _where(shot, driving[0])
        raise shot_error(file, prim, f"render DOFs (light, material, skinLayer: "
                                     f"{', '.join(d.name for d in _render_dofs(driving[0]))}) in a shot of "
                                     f"{len(rigs)} characters; facerender supports them with one character only")
    return driving[0]


def check_targets(shot: Shot, rig) -> None:
    """ShotError (naming the Controls prim, the DOF and the path) for a render DOF whose light,
    material or ``blendWith`` material the shot does not have. A rig without render DOFs passes."""
    dofs = _render_dofs(rig)
    if not dofs:
        return
    file, prim = _where(shot, rig)
    lights = [light.path for light in shot.lights]
    for d in dofs:
        if d.kind == "light" and d.target not in lights:
            raise shot_error(file, prim, f"DOF {d.name!r} targets light {d.target!r}, which the shot does not "
                                         f"have{suggest(d.target, lights)} (lights: {', '.join(lights) or 'none'})")
        for path in (d.target, d.blend_with) if d.kind == "material" else ():
            if path is not None and path not in shot.materials:
                raise shot_error(file, prim, f"DOF {d.name!r} names material {path!r}, which the shot does not "
                                             f"have{suggest(path, shot.materials)}")


def blend_partners(shot: Shot, rig) -> dict[str, str]:
    """Material path -> the material a ``blend`` DOF mixes it with. Two blend DOFs on one
    material are a ShotError (one ``blendbsdf`` per material)."""
    out: dict[str, str] = {}
    names: dict[str, str] = {}
    for d in _render_dofs(rig):
        if d.kind == "material" and d.parameter == "blend":
            if d.target in out:
                file, prim = _where(shot, rig)
                raise shot_error(file, prim, f"DOFs {names[d.target]!r} and {d.name!r} both blend material "
                                             f"{d.target!r}; one blend per material")
            out[d.target], names[d.target] = d.blend_with, d.name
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
    return value  # intensity, roughness, gain


@dataclass
class _Param:
    """One parameter that DOFs scale: its key, its value as built, the DOFs and how to combine."""

    key: str
    base: object  # (3,) / scalar numpy value of a constant, or a TensorXf of a texture
    dofs: list = field(default_factory=list)
    clamp: bool = False  # roughness and blend weights stay in [0, 1]

    def factor(self, values: dict, i: int):
        """At frame ``i``: the product of the DOFs' factors; a blend weight is its DOF's value."""
        if self.key.endswith(KEY_BLEND_WEIGHT):
            return np.float64(values[self.dofs[0].name][i])
        return _product(self.dofs, values, i)


class DofTargets:
    """The render DOFs of one scene, resolved to ``mi.traverse`` keys (module docstring).

    params: the scene's SceneParameters; parts: the handle's Parts; dofs: the rig's render
    DOFs (:attr:`rig.controls.ControlledRig.render_dofs`); where: (file, Controls prim) for errors.
    """

    def __init__(self, shot: Shot, params, parts, dofs, where=("", "")):
        self.dofs = tuple(dofs)
        self._where = where
        self.params: dict[str, _Param] = {}
        # part key -> {"tint": [dofs], "roughness": [dofs]} for skin parts (their maps are per frame)
        self.skin: dict[str, dict] = {}
        self.layers: dict[str, list] = {}  # skin layer (blush, wrinkle) -> its gain DOFs
        keys = list(params.keys())
        lights = {light.path: (i, light) for i, light in enumerate(shot.lights)}
        for d in self.dofs:
            if d.kind == "light":
                self._light(d, *lights[d.target], params)
            elif d.kind == "material":
                self._material(d, parts, params, keys)
            else:
                self.layers.setdefault(d.target, []).append(d)
        if self.layers and not any(p.skin is not None for p in parts):
            warnings.warn(f"{where[0]}: {where[1]}: DOF(s) {', '.join(d.name for v in self.layers.values() for d in v)}"
                          " scale a skin layer, but no material of the scene has skin maps "
                          "(facerender:skinMaps): they change nothing")
        self._written: dict[str, object] = {}

    def __bool__(self) -> bool:
        return bool(self.dofs)

    def _error(self, d, what: str) -> ShotError:
        return shot_error(self._where[0], self._where[1], f"DOF {d.name!r} ({d.kind} {d.parameter}) targets "
                                                           f"{d.target!r}, {what}")

    def _add(self, key: str, base, d, clamp: bool = False) -> None:
        self.params.setdefault(key, _Param(key, base, clamp=clamp)).dofs.append(d)

    def _light(self, d, index: int, light, params) -> None:
        form = mitsuba_form(light)
        key = f"{light_key(index, light)}.{KEY_EMISSION[form]}"
        if key not in params:
            raise self._error(d, f"a {light.kind} whose emission has no mi.traverse parameter ({key})")
        if form == "envmap":
            if d.parameter == "color":
                raise self._error(d, "a dome: its colour is in its texture, which has no traversable tint; "
                                     "drive its intensity or exposure")
            base = np.float64(1.0)  # a dome's emission is its texture × scale (1 as built)
        else:
            base = emitted_rgb(light)
        self._add(key, base, d)

    def _material(self, d, parts, params, keys) -> None:
        bound = [p for p in parts if p.material == d.target]
        if not bound:
            raise self._error(d, "a material bound to no mesh of the character")
        for part in bound:
            if part.skin is not None and d.parameter in ("tint", "roughness"):
                self.skin.setdefault(part.key, {}).setdefault(d.parameter, []).append(d)
                continue
            if d.parameter == "blend":
                key = f"{part.key}.{KEY_BLEND_WEIGHT}"
                if key not in params:
                    raise self._error(d, f"a material whose BSDF on {part.key} has no blend weight ({key})")
                self._add(key, np.float64(0.0), d, clamp=True)
                continue
            suffixes = KEY_BASE_COLOR if d.parameter == "tint" else KEY_ROUGHNESS
            own = [k for k in keys if k.startswith(part.key + ".") and not k.startswith(f"{part.key}.{BLENDED}")]
            key = next((k for s in suffixes for k in own if k.endswith(s)), None)
            if key is None:
                what = "base colour" if d.parameter == "tint" else "roughness"
                raise self._error(d, f"a material whose {what} on {part.key} has no mi.traverse parameter "
                                     "(read from a primvar?)")
            value = params[key]
            if key.endswith(".data"):
                base = TensorXf(np.array(value, np.float32))
            else:  # a Color3f reads as (3, 1), a Float as (1,)
                flat = np.array(value, np.float64).reshape(-1)
                base = flat if flat.size == 3 else np.float64(flat[0])
            self._add(key, base, d, clamp=d.parameter == "roughness")

    def frame(self, values: dict, i: int) -> tuple[dict, dict, dict]:
        """Frame ``i`` of a batch's render DOF values (``values``: DOF name -> (F,) float32).

        Returns (parameter writes {key: Mitsuba value} of what changed since the last
        frame, skin part key -> {"tint": (3,), "roughness": float} factors on its maps,
        skin layer -> gain on its per-point mask)."""
        import mitsuba as mi

        writes = {}
        for key, p in self.params.items():
            factor = p.factor(values, i)
            if key.endswith(KEY_BLEND_WEIGHT):
                new = np.clip(factor, 0.0, 1.0)
            elif isinstance(p.base, TensorXf):
                channels = int(p.base.shape[-1])
                scale = np.broadcast_to(np.asarray(factor, np.float64), (channels,))
                new = scaled_channels(p.base, scale)
                if p.clamp:
                    new = TensorXf(dr.clip(new.array, 0.0, 1.0), new.shape)
            else:
                new = np.asarray(p.base * factor, np.float64)
                if p.clamp:
                    new = np.clip(new, 0.0, 1.0)
            seen = factor if isinstance(p.base, TensorXf) else new
            if key in self._written and np.array_equal(self._written[key], seen):
                continue  # write only what changed
            self._written[key] = np.array(seen, copy=True)
            if isinstance(new, TensorXf):
                writes[key] = new
            elif np.ndim(new) == 1:
                writes[key] = mi.Color3f(*(float(c) for c in new))
            else:
                writes[key] = mi.Float(float(new))
        skin = {part: {name: _product(dofs, values, i) for name, dofs in by.items()}
                for part, by in self.skin.items()}
        layers = {layer: float(_product(dofs, values, i)) for layer, dofs in self.layers.items()}
        return writes, skin, layers


def _product(dofs, values: dict, i: int):
    out = np.float64(1.0)
    for d in dofs:
        out = out * _factor(d, float(values[d.name][i]))
    return out


__all__ = ["DofTargets", "check_targets", "render_rig", "blend_partners", "blend_bsdf", "scaled_channels", "KEY_EMISSION"]
