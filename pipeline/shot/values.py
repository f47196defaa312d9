"""Authored values checked as they are read: of the schema's type, finite, and
world transforms that compose.

USD reads past a mistyped value quietly: ``string focalLength = "3"`` comes
back as the text ``'3'``, and an xform op of the wrong type prints a Tf error
and counts as the identity. Here either is a :class:`ShotError` that names the
file, the prim, the attribute and the value, before any frame is rendered.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
from pxr import Sdf, Tf, Usd, UsdGeom

from pipeline.shot.data import shot_error
from rig.transforms import from_usd_matrix

# The value types each xform op kind can hold (UsdGeomXformOp's table).
_VEC3 = ("double3", "float3", "half3")
_SCALAR = ("double", "float", "half")
XFORM_OP_TYPES = {
    UsdGeom.XformOp.TypeTranslate: _VEC3, UsdGeom.XformOp.TypeScale: _VEC3,
    UsdGeom.XformOp.TypeRotateX: _SCALAR, UsdGeom.XformOp.TypeRotateY: _SCALAR,
    UsdGeom.XformOp.TypeRotateZ: _SCALAR,
    UsdGeom.XformOp.TypeOrient: ("quatd", "quatf", "quath"),
    UsdGeom.XformOp.TypeTransform: ("matrix4d",),
}
for _op in ("XYZ", "XZY", "YXZ", "YZX", "ZXY", "ZYX"):
    XFORM_OP_TYPES[getattr(UsdGeom.XformOp, f"TypeRotate{_op}")] = _VEC3


def authored_type(attr: Usd.Attribute) -> str:
    """The type the strongest opinion was written with (a schema attribute
    reports the schema's type even when the file says otherwise)."""
    for spec in attr.GetPropertyStack(Usd.TimeCode.Default()):
        if isinstance(spec, Sdf.AttributeSpec):
            return str(spec.typeName)
    return str(attr.GetTypeName())


def typed_value(path: Path, prim: Usd.Prim, attr: Usd.Attribute, time=Usd.TimeCode.Default()):
    """``attr``'s value at ``time`` (None when it has none), checked to be of the
    type the schema (or, off-schema, its own declaration) gives it."""
    value = attr.Get(time)
    expected = str(attr.GetTypeName())
    written = authored_type(attr)
    if value is not None and written != expected and {written, expected} != {"string", "token"}:
        raise shot_error(path, prim.GetPath(), f"{attr.GetName()} = {value!r} is authored as {written}; "
                                               f"it must be a {expected}")
    return value


def finite_number(path: Path, prim: Usd.Prim, attr: Usd.Attribute, time, fallback: float) -> float:
    """A scalar attribute as a finite float (``fallback`` when it has no value)."""
    value = typed_value(path, prim, attr, time)
    if value is None:
        return float(fallback)
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise shot_error(path, prim.GetPath(), f"{attr.GetName()} = {value!r} at time {_time(time)} "
                                               "is not a finite number")
    return float(value)


def _time(time) -> str:
    return "default" if time.IsDefault() else f"{time.GetValue():g}"


def _check_xform_ops(path: Path, prim: Usd.Prim) -> None:
    """Every xform op of ``prim`` and of its ancestors holds a value of its kind's type."""
    while prim and not prim.IsPseudoRoot():
        xformable = UsdGeom.Xformable(prim)
        if xformable:
            for op in xformable.GetOrderedXformOps():
                allowed = XFORM_OP_TYPES.get(op.GetOpType())
                written = authored_type(op.GetAttr())
                if allowed is not None and written not in allowed:
                    raise shot_error(path, prim.GetPath(),
                                     f"{op.GetName()} = {op.Get()!r} is authored as {written}; a "
                                     f"{op.GetOpType().displayName} op takes {' or '.join(allowed)}")
        prim = prim.GetParent()


def world_transforms(path: Path, prim: Usd.Prim, times: list[Usd.TimeCode]) -> np.ndarray:
    """(F, 4, 4) float64 column-vector ``world_from_<prim>``, one per time, each
    checked: finite and with an invertible linear part (a NaN or a zero scale
    anywhere up the hierarchy would render black frames and exit 0)."""
    _check_xform_ops(path, prim)
    cache = UsdGeom.XformCache()
    out = []
    for t in times:
        cache.SetTime(t)
        try:
            m = from_usd_matrix(cache.GetLocalToWorldTransform(prim))
        except Tf.ErrorException as exc:  # pxr's own complaint, as one line naming the prim
            raise shot_error(path, prim.GetPath(), f"its transform at time {_time(t)} cannot be computed: "
                                                   f"{str(exc).strip().splitlines()[-1].strip()}") from None
        if not np.all(np.isfinite(m)):
            raise shot_error(path, prim.GetPath(), f"its world transform at time {_time(t)} is not finite "
                                                   "(NaN or inf in an xform op here or on a parent)")
        if abs(np.linalg.det(m[:3, :3])) < 1e-300:
            raise shot_error(path, prim.GetPath(), f"its world transform at time {_time(t)} is singular "
                                                   "(a zero scale here or on a parent)")
        out.append(m)
    return np.stack(out)


__all__ = ["typed_value", "finite_number", "world_transforms", "authored_type", "XFORM_OP_TYPES"]
