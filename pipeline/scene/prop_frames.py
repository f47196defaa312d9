"""The per-frame geometry of the shot's animated props, as the scene handle takes it.

:func:`prop_frames` turns the plain per-frame arrays of :class:`pipeline.shot.props.Prop`
into one :class:`rig.rig.MeshFrames` per animated prop (world space, the layout the
rig hands over), so :meth:`pipeline.scene.handle.SceneHandle.set_frame` writes a prop's
vertices through the same gather and ``mi.traverse`` parameters as a character's.
Static props get None: built once, never written again.
"""

from __future__ import annotations

import numpy as np

from rig.backend import TensorXf
from rig.rig import MeshFrames


def prop_frames(props, indices) -> list:
    """Per prop, its MeshFrames at shot frame ``indices`` (0 = the shot's first frame;
    points and vertex normals (F, N, 3) float32, world space, stage units) or None when
    it is static."""
    out = []
    for prop in props:
        if not prop.animated:
            out.append(None)
            continue
        points, normals = prop.world_frames(indices)
        out.append(MeshFrames(prop.path, TensorXf(np.ascontiguousarray(points)),
                              None if normals is None else TensorXf(np.ascontiguousarray(normals)), "world"))
    return out


__all__ = ["prop_frames"]
