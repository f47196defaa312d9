"""Degrees of freedom: the one class every animatable value of a rig is, and their ordered table.

A DOF is a named scalar with a default, a range and a *kind* that says what it
moves once the expressions have run (:mod:`rig.controls` applies them):

==============  =====================================================  ==============
kind            effect on the pose                                     value unit
==============  =====================================================  ==============
``rotate``      joint ``target`` turns by ``value`` about ``axis``      degrees
                (joint-local frame; composes after the animation's
                joint-local rotation: ``R = R_anim · R_dof``)
``translate``   joint ``target`` moves by ``value · axis``              stage units
                (parent space; adds to the animation's translation)
``blendShape``  blend-shape channel ``target`` gets ``+ value``         weight
                (adds to the SkelAnimation's weight for that channel)
``attribute``   per-vertex attribute ``target`` (blush, wrinkle, ...)   [0, 1] usually
                gets ``value``; stored for the shading stage
``control``     nothing by itself: an abstract control that             any
                expressions read (an AU, an emotion, an axis)
``light``       UsdLux light ``target`` (prim path in the shot): its    see below
                emission, by ``parameter``
``material``    UsdShade material ``target`` (prim path in the shot):   see below
                a parameter of its BSDF, by ``parameter``
``skinLayer``   skin layer ``target`` (``blush`` or ``wrinkle``: a      gain
                shading attribute a mesh declares): its mask × value
``hair``        UsdGeom.BasisCurves ``target`` (prim path in the       see below
                shot): its fibres' pigment or roughness, or its
                strands' lift, by ``parameter``
==============  =====================================================  ==============

The last four (:data:`RENDER_KINDS`) drive the renderer, not the pose: their
per-frame values travel with the rig's output (:class:`rig.controls.RigFrames`)
and :meth:`pipeline.scene.handle.SceneHandle.set_frame` writes them through
``mi.traverse`` parameters. ``parameter`` says what the value does:

==========  ===========  ==============================================  =======
kind        parameter    effect of ``value``                             neutral
==========  ===========  ==============================================  =======
light       intensity    emission × value (a gain on ``inputs:intensity``)  1
light       exposure     emission × 2^value (stops on ``inputs:exposure``)  0
light       color        emission × lerp(colorAt0, colorAt1, value)      0
material    tint         base colour × lerp(colorAt0, colorAt1, value)   0
material    roughness    roughness × value, clamped to [0, 1]            1
material    blend        lerp(material, ``blendWith``, value): Mitsuba's  0
                         ``blendbsdf`` between the two BSDFs
skinLayer   (none)       the layer's per-point mask × value, clamped to  1
                         [0, 1] (after the blend shapes and attribute
                         DOFs; the maps, the volume and the AOV follow)
hair        melanin      eumelanin and pheomelanin × value               1
hair        eumelanin    eumelanin × value (Mitsuba's concentration)     1
hair        pheomelanin  pheomelanin × value                             1
hair        tint         fibre colour × lerp(colorAt0, colorAt1, value)  0
                         (a displayColor hair's σ_a follows; a bound
                         UsdPreviewSurface's base colour)
hair        longitudinalRoughness  β_m × value, clamped to [0, 1]        1
hair        azimuthalRoughness     β_n × value, clamped to [0, 1]        1
hair        lift         each bound strand turns about its root toward   0
                         the root's normal by value × its rest angle to
                         it (0: as groomed, 1: straight out), in [0, 1]
==========  ===========  ==============================================  =======

``colorAt0`` / ``colorAt1`` (linear RGB multipliers, default white) are the
``color`` and ``tint`` colours at value 0 and 1. Several DOFs on one light or
material multiply. An unauthored ``default`` is the parameter's neutral value
(the look as authored), not 0. A ``hair`` DOF drives every pigment group of its
curves prim (:mod:`pipeline.scene.dof_targets`).

A full joint rotation is three ``rotate`` DOFs on one joint (axes x, y, z):
rotations on one joint compose in the rig's DOF order,
``R = R_anim · R_dof1 · R_dof2 · R_dof3`` (like ``xformOp:rotateXYZ``, first
listed applied outermost). Scalar DOFs keep the pose vector Φ a plain (F, D)
array and every expression a function of scalars.

Range: ``minimum`` ≤ ``default`` ≤ ``maximum``. With ``clamp`` the value
pushed from Φ and the value an expression computes are clamped to the range;
without it the range is advisory (slider limits shown by ``facerender info``).

Names are identifiers (``[A-Za-z_][A-Za-z0-9_]*``, so they fit a USD property
namespace segment) and may not be a function or constant of the expression
language, nor ``DOF``.
"""

from __future__ import annotations

import difflib
import math
import re
from dataclasses import dataclass, field

import numpy as np

from .errors import RigError
from .reserved_names import CONSTANTS, FUNCTIONS, KEYWORDS

KINDS = ("rotate", "translate", "blendShape", "attribute", "control", "light", "material", "skinLayer", "hair")
#: Kinds that need a ``target`` (joint path, blend-shape channel, attribute name, prim path, layer).
TARGETED_KINDS = ("rotate", "translate", "blendShape", "attribute", "light", "material", "skinLayer", "hair")
#: Kinds whose value drives the renderer (lights, materials, skin layers, hair), not the pose.
RENDER_KINDS = ("light", "material", "skinLayer", "hair")
#: kind -> parameter -> its neutral value (the default when none is authored).
PARAMETERS = {"light": {"intensity": 1.0, "exposure": 0.0, "color": 0.0},
              "material": {"tint": 0.0, "roughness": 1.0, "blend": 0.0},
              "skinLayer": {"gain": 1.0},
              "hair": {"melanin": 1.0, "eumelanin": 1.0, "pheomelanin": 1.0, "tint": 0.0,
                       "longitudinalRoughness": 1.0, "azimuthalRoughness": 1.0, "lift": 0.0}}
#: The skin layers a ``skinLayer`` DOF may scale (shading attributes the skin maps read).
SKIN_LAYERS = ("blush", "wrinkle")
#: Kinds that need an ``axis``.
AXIS_KINDS = ("rotate", "translate")

_NAME = re.compile(r"[A-Za-z_][A-Za-z0-9_]*\Z")


def reserved_names() -> frozenset[str]:
    """Names a DOF may not have: the expression language's functions and constants, ``DOF``."""
    return frozenset(FUNCTIONS) | frozenset(CONSTANTS) | frozenset(KEYWORDS) | {"DOF"}


def suggest(name: str, candidates) -> str:
    """``" (did you mean 'x'?)"`` for the nearest candidate by difflib, else ``""``."""
    near = difflib.get_close_matches(name, list(candidates), n=1, cutoff=0.6)
    if not near:  # case slips ("au12" for "AU12") score low in difflib
        low = {c.lower(): c for c in candidates}
        near = difflib.get_close_matches(name.lower(), list(low), n=1, cutoff=0.6)
        near = [low[n] for n in near]
    return f" (did you mean {near[0]!r}?)" if near else ""


@dataclass(frozen=True)
class Dof:
    """One degree of freedom (immutable).

    name: identifier. kind: one of :data:`KINDS`. default: the value when
    nothing keys or drives it. minimum, maximum: the range (floats, may be
    ±inf when ``clamp`` is False). clamp: clamp pushed and computed values to
    the range. target: joint path (``rotate``/``translate``), blend-shape
    channel (``blendShape``), attribute name (``attribute``); None for
    ``control``; a light, material or curves prim path (``light``/``material``/``hair``), a layer
    of :data:`SKIN_LAYERS` (``skinLayer``). axis: unit (3,) tuple for
    ``rotate``/``translate`` (normalised on construction), None otherwise. doc:
    one line for ``facerender info``. parameter: what a render DOF drives (a key
    of ``PARAMETERS[kind]``; ``skinLayer``: ``gain``, also when None). colors:
    ((3,), (3,)) linear RGB at value 0 and 1 (``color``/``tint``; default white).
    blend_with: the second material's path (``blend``).
    """

    name: str
    kind: str = "control"
    default: float = 0.0
    minimum: float = 0.0
    maximum: float = 1.0
    clamp: bool = True
    target: str | None = None
    axis: tuple[float, float, float] | None = None
    doc: str = ""
    parameter: str | None = None
    colors: tuple | None = None
    blend_with: str | None = None

    def __post_init__(self):
        where = f"DOF {self.name!r}"
        if not isinstance(self.name, str) or not _NAME.match(self.name):
            raise RigError(f"DOF name {self.name!r} is not an identifier ([A-Za-z_][A-Za-z0-9_]*)")
        if self.name in reserved_names():
            raise RigError(f"{where}: the name is reserved by the expression language")
        if self.kind not in KINDS:
            raise RigError(f"{where}: unknown kind {self.kind!r}{suggest(str(self.kind), KINDS)}; "
                           f"known: {', '.join(KINDS)}")
        for key in ("default", "minimum", "maximum"):
            v = getattr(self, key)
            try:
                v = float(v)
            except (TypeError, ValueError):
                raise RigError(f"{where}: {key} must be a number, got {v!r}") from None
            object.__setattr__(self, key, v)
        if math.isnan(self.default) or math.isinf(self.default):
            raise RigError(f"{where}: default must be finite, got {self.default!r}")
        if math.isnan(self.minimum) or math.isnan(self.maximum) or not self.minimum <= self.maximum:
            raise RigError(f"{where}: range [{self.minimum}, {self.maximum}] is empty or NaN")
        if self.clamp and not self.minimum <= self.default <= self.maximum:
            raise RigError(f"{where}: default {self.default} lies outside its clamped range "
                           f"[{self.minimum}, {self.maximum}]")
        object.__setattr__(self, "clamp", bool(self.clamp))
        if self.kind in TARGETED_KINDS:
            if not self.target or not isinstance(self.target, str):
                raise RigError(f"{where}: kind {self.kind!r} needs a target "
                               f"({'joint path' if self.kind in AXIS_KINDS else self.kind + ' name'})")
        elif self.target:
            raise RigError(f"{where}: a 'control' DOF has no target, got {self.target!r}")
        if self.kind in AXIS_KINDS:
            if self.axis is None:
                raise RigError(f"{where}: kind {self.kind!r} needs an axis (x, y, z)")
            a = np.asarray(self.axis, dtype=np.float64).reshape(-1)
            n = float(np.linalg.norm(a)) if a.size == 3 and np.all(np.isfinite(a)) else 0.0
            if n < 1e-9:
                raise RigError(f"{where}: axis must be a finite non-zero (x, y, z), got {self.axis!r}")
            object.__setattr__(self, "axis", tuple(float(v) for v in a / n))
        elif self.axis is not None:
            raise RigError(f"{where}: kind {self.kind!r} takes no axis, got {self.axis!r}")
        self._check_render_fields(where)

    def _check_render_fields(self, where: str) -> None:
        """parameter / colors / blend_with: only on the render kinds, and consistent."""
        if self.kind not in RENDER_KINDS:
            extra = [k for k in ("parameter", "colors", "blend_with") if getattr(self, k) is not None]
            if extra:
                raise RigError(f"{where}: kind {self.kind!r} takes no {extra[0]} (only light, material, "
                               f"skinLayer, hair DOFs do)")
            return
        params = PARAMETERS[self.kind]
        if self.kind == "skinLayer":
            if self.target not in SKIN_LAYERS:
                raise RigError(f"{where}: skin layer {self.target!r} is not one of {', '.join(SKIN_LAYERS)}"
                               f"{suggest(str(self.target), SKIN_LAYERS)}")
            object.__setattr__(self, "parameter", self.parameter or "gain")
        if self.parameter not in params:
            raise RigError(f"{where}: a {self.kind} DOF needs a parameter, one of {', '.join(params)}; "
                           f"got {self.parameter!r}{suggest(str(self.parameter), params)}")
        if self.colors is not None:
            if self.parameter not in ("color", "tint"):
                raise RigError(f"{where}: colorAt0/colorAt1 are for the color and tint parameters, "
                               f"not {self.parameter!r}")
            c = np.asarray(self.colors, np.float64)
            if c.shape != (2, 3) or not np.all(np.isfinite(c)) or np.any(c < 0):
                raise RigError(f"{where}: colorAt0/colorAt1 must be two finite RGB colours >= 0, "
                               f"got {self.colors!r}")
            object.__setattr__(self, "colors", tuple(tuple(float(v) for v in row) for row in c))
        elif self.parameter in ("color", "tint"):
            object.__setattr__(self, "colors", ((1.0, 1.0, 1.0), (1.0, 1.0, 1.0)))
        if (self.parameter == "blend") != bool(self.blend_with):
            raise RigError(f"{where}: " + ("a blend needs blendWith, the second material's path"
                                           if self.parameter == "blend" else
                                           f"blendWith is for the blend parameter, not {self.parameter!r}"))

    @property
    def unit(self) -> str:
        """"deg" (rotate), "stage units" (translate), "" otherwise."""
        return {"rotate": "deg", "translate": "stage units"}.get(self.kind, "")

    def clamped(self, value):
        """``value`` (float, numpy array or drjit Float) clamped to the range when ``clamp``."""
        if not self.clamp:
            return value
        if isinstance(value, np.ndarray):
            return np.clip(value, self.minimum, self.maximum)
        if isinstance(value, (int, float)):
            return min(max(float(value), self.minimum), self.maximum)
        from .backend import dr

        return dr.clip(value, self.minimum, self.maximum)

    def describe_range(self) -> str:
        """"[0, 1] clamped" / "[-30, 30] deg" (advisory when not clamped)."""
        unit = f" {self.unit}" if self.unit else ""
        return f"[{self.minimum:g}, {self.maximum:g}]{unit}{' clamped' if self.clamp else ''}"


@dataclass(frozen=True)
class DofTable:
    """DOFs in an explicit, stable order: index i is ``DOF[i]`` and column i of Φ.

    dofs: tuple of :class:`Dof` with unique names. The order is the one
    authored (``facerender:rig:<name>:dofs`` in USD), never sorted.
    """

    dofs: tuple[Dof, ...]
    _index: dict = field(default=None, repr=False, compare=False)

    def __post_init__(self):
        dofs = tuple(self.dofs)
        object.__setattr__(self, "dofs", dofs)
        index: dict[str, int] = {}
        for i, d in enumerate(dofs):
            if not isinstance(d, Dof):
                raise RigError(f"DofTable entry {i} is a {type(d).__name__}, not a Dof")
            if d.name in index:
                raise RigError(f"DOF {d.name!r} is listed twice (positions {index[d.name]} and {i})")
            index[d.name] = i
        object.__setattr__(self, "_index", index)

    def __len__(self) -> int:
        return len(self.dofs)

    def __iter__(self):
        return iter(self.dofs)

    def __contains__(self, name) -> bool:
        return name in self._index

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(d.name for d in self.dofs)

    def index(self, name: str) -> int:
        """Position of ``name``; an unknown name is a RigError with the nearest suggestion."""
        try:
            return self._index[name]
        except KeyError:
            raise RigError(f"unknown DOF {name!r}{suggest(name, self._index)}") from None

    def __getitem__(self, key) -> Dof:
        if isinstance(key, str):
            return self.dofs[self.index(key)]
        return self.dofs[key]

    def subset(self, names) -> "DofTable":
        """The DOFs called ``names``, in that order."""
        return DofTable(tuple(self[n] for n in names))

    def defaults(self) -> np.ndarray:
        """(D,) float32 default values in table order."""
        return np.array([d.default for d in self.dofs], np.float32)


def neutral_value(kind: str, parameter: str | None) -> float:
    """The value of a render DOF that leaves the look as authored (``PARAMETERS``); 0 for other kinds."""
    return PARAMETERS.get(kind, {}).get(parameter or ("gain" if kind == "skinLayer" else ""), 0.0)


__all__ = ["Dof", "DofTable", "KINDS", "TARGETED_KINDS", "AXIS_KINDS", "RENDER_KINDS", "PARAMETERS",
           "SKIN_LAYERS", "neutral_value", "suggest", "reserved_names"]
