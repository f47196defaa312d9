"""Shading attributes (blush, wrinkle) blended by the rig, batched over frames.

Per point i, frame f and declared attribute a (:class:`rig.character.MeshAttribute`)::

    a_f[i] = clamp(rest[i] + Σ_k w_fk Δ_k[i] + dof_f · region[i], 0, 1)

over the same sub-shapes k and sub-shape weights ``w`` (UsdSkel's in-between
rule) as the points (:mod:`rig.morph`): a blend shape moves its attributes
exactly as it moves its points. ``dof_f`` is the frame's value of the
``attribute`` DOFs that target a (:meth:`rig.controls.ControlledRig.attributes_from_dofs`;
0 without controls). The clamp comes after all the blending, as in the
lecture's recipe: two half-strength shapes add before they saturate.

The attribute offsets live in their own small CSR table (by point), not in
the points' deformation kernel: they are few (a region per shape), their sum
needs no skinning, and keeping them out leaves the points' kernel — and its
bench figures — as they were. One kernel per call: one lane per (frame, point).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .backend import Float, TensorXf, UInt32, dr
from .character import SkinnedMesh
from .errors import RigError


def sub_shape_attribute_offsets(mesh: SkinnedMesh):
    """(blend shape index, point indices or None, {name: (M,) offsets}) per sub-shape,
    in :func:`rig.morph.build_layout`'s sub-shape order (each shape's primary,
    then its in-betweens)."""
    for b, bs in enumerate(mesh.blend_shapes):
        yield b, bs.point_indices, bs.attribute_offsets
        for ib in bs.inbetweens:
            yield b, bs.point_indices, ib.attribute_offsets


@dataclass(frozen=True)
class AttributeLayout:
    """The attributes of one mesh, numpy, built once.

    names: (A,) attribute names. rest, region: (A, N) float32.
    row_ptr: (N+1,) uint32; sub: (nnz,) uint32 sub-shape index per entry;
    delta: (A, nnz) float32 (0 where a sub-shape moves another attribute).
    sub_channel: (K,) blend-shape index of every sub-shape (checked against the
    points' layout, so both walk the same sub-shapes).
    """

    names: tuple[str, ...]
    rest: np.ndarray
    region: np.ndarray
    row_ptr: np.ndarray
    sub: np.ndarray
    delta: np.ndarray
    sub_channel: np.ndarray

    @property
    def num_points(self) -> int:
        return int(self.rest.shape[1])

    @classmethod
    def build(cls, mesh: SkinnedMesh) -> "AttributeLayout | None":
        """None when the mesh declares no attributes."""
        if not mesh.attributes:
            return None
        names = tuple(a.name for a in mesh.attributes)
        N = mesh.topology.num_points
        A = len(names)
        pts, subs, deltas, channel = [], [], [], []
        for k, (b, pidx, offsets) in enumerate(sub_shape_attribute_offsets(mesh)):
            channel.append(b)
            if not offsets:
                continue
            M = N if pidx is None else len(pidx)
            d = np.zeros((A, M), np.float32)
            for a, name in enumerate(names):
                if name in offsets:
                    d[a] = offsets[name]
            nz = np.any(d != 0, axis=0)
            idx = np.arange(N) if pidx is None else np.asarray(pidx, np.int64)
            pts.append(idx[nz])
            subs.append(np.full(int(nz.sum()), k, np.int64))
            deltas.append(d[:, nz])
        p = np.concatenate(pts) if pts else np.zeros(0, np.int64)
        s = np.concatenate(subs) if subs else np.zeros(0, np.int64)
        d = np.concatenate(deltas, axis=1) if deltas else np.zeros((A, 0), np.float32)
        order = np.lexsort((s, p))  # by point, then sub-shape: a fixed summation order
        row_ptr = np.zeros(N + 1, np.uint32)
        np.cumsum(np.bincount(p, minlength=N), out=row_ptr[1:])
        return cls(names=names, rest=np.stack([a.rest for a in mesh.attributes]).astype(np.float32),
                   region=np.stack([a.region for a in mesh.attributes]).astype(np.float32),
                   row_ptr=row_ptr, sub=s[order].astype(np.uint32),
                   delta=np.ascontiguousarray(d[:, order], np.float32),
                   sub_channel=np.asarray(channel, np.int32))

    def to_device(self) -> dict:
        return {"rest": [Float(r) for r in self.rest], "region": [Float(r) for r in self.region],
                "row_ptr": UInt32(self.row_ptr), "sub": UInt32(self.sub),
                "delta": [Float(d) for d in self.delta]}


def check_dof_values(names, dof_values: dict | None, num_frames: int, where: dict) -> dict[str, np.ndarray]:
    """(F,) float32 DOF value per attribute in ``names`` (0 when not driven).
    NaN/inf or a length other than 1 or F is a RigError naming the attribute."""
    out = {}
    for name in names:
        v = (dof_values or {}).get(name)
        if v is None:
            out[name] = np.zeros(num_frames, np.float32)
            continue
        v = np.asarray(v, np.float32).reshape(-1)
        if v.size not in (1, num_frames):
            raise RigError(f"attribute DOF value for {name!r} has {v.size} frames, the pose has {num_frames}",
                           **where)
        v = np.broadcast_to(v, (num_frames,))
        if not np.all(np.isfinite(v)):
            bad = int(np.flatnonzero(~np.isfinite(v))[0])
            raise RigError(f"attribute DOF value for {name!r} is {v[bad]} at frame index {bad}", **where)
        out[name] = np.ascontiguousarray(v)
    return out


def blend_attributes(dev: dict, names, num_points: int, subw, frames_stride, num_frames: int,
                     dof_values: dict[str, np.ndarray]) -> dict[str, TensorXf]:
    """Blend and clamp every attribute for F frames (the formula in the module doc).

    dev: :meth:`AttributeLayout.to_device`. subw: flat Float of sub-shape
    weights in :func:`rig.morph.sub_shape_weights`' blocked layout
    (``subw[k·stride + f]``) or None when no sub-shape is active.
    frames_stride: that stride (B·Fb). dof_values: name -> (F,) float32.
    Returns name -> TensorXf (F, N) in [0, 1], evaluated.
    """
    F, N = int(num_frames), int(num_points)
    lane = dr.arange(UInt32, F * N)
    f = lane // N
    p = lane - f * N
    acc = [dr.fma(dr.gather(Float, Float(dof_values[n]), f), dr.gather(Float, dev["region"][a], p),
                  dr.gather(Float, dev["rest"][a], p)) for a, n in enumerate(names)]
    if subw is not None and dr.width(dev["sub"]) > 0:
        stride = dr.opaque(UInt32, int(frames_stride))
        end = dr.gather(UInt32, dev["row_ptr"], p + 1)
        start = dr.gather(UInt32, dev["row_ptr"], p)

        def body(j, acc):
            k = dr.gather(UInt32, dev["sub"], j)
            w = dr.gather(Float, subw, k * stride + f)
            return j + 1, [dr.fma(dr.gather(Float, d, j), w, x) for d, x in zip(dev["delta"], acc)]

        _, acc = dr.while_loop((start, acc), lambda j, acc: j < end, body, labels=("j", "acc"),
                               label="attributes")
    out = [dr.clip(x, 0.0, 1.0) for x in acc]
    dr.eval(out)
    return {n: TensorXf(x, (F, N)) for n, x in zip(names, out)}


def blend_attributes_np(layout: AttributeLayout, subw: np.ndarray, dof_values: dict) -> dict[str, np.ndarray]:
    """numpy reference: subw (F, K) float32 sub-shape weights. Returns name -> (F, N) float32."""
    F = subw.shape[0]
    point = np.repeat(np.arange(layout.num_points), np.diff(layout.row_ptr.astype(np.int64)))
    out = {}
    for a, name in enumerate(layout.names):
        dof = np.asarray(dof_values.get(name, np.zeros(F)), np.float64).reshape(F, 1)
        acc = layout.rest[a][None].astype(np.float64) + dof * layout.region[a][None]
        contrib = subw[:, layout.sub.astype(np.int64)].astype(np.float64) * layout.delta[a][None]
        for f in range(F):
            np.add.at(acc[f], point, contrib[f])
        out[name] = np.clip(acc, 0.0, 1.0).astype(np.float32)
    return out


__all__ = ["AttributeLayout", "blend_attributes", "blend_attributes_np", "check_dof_values",
           "sub_shape_attribute_offsets"]
