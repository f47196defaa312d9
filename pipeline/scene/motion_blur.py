"""Render one motion-blurred frame: its sub-frame passes, averaged.

The schedule (which time codes, how many samples each, which seeds) is
:mod:`pipeline.shot.shutter`'s; here each sub-frame sample of the rig's output is written
into the scene (:meth:`SceneHandle.set_frame`, so the same ``mi.traverse`` writes as a
sharp frame: 0 kernels compiled after the first frame) and rendered. What each layer holds:

- **averaged over the shutter** (pass k weighs 1/N, its slice of the open time): the
  beauty ``R G B A`` (alpha is the shutter-averaged coverage), and the denoiser guides
  ``albedo`` and ``N``, whose min(spp, 16) samples are split over the passes like the
  beauty's. So the guides blur as the beauty does, and OIDN, given the blurred beauty
  with them, keeps the streaks instead of reading them as noise.
- **Cryptomatte**: the passes' camera-ray samples are one pixel's samples (the beauty's
  own at spp <= 16, as for a sharp frame), ranked together: a matte covers the object's
  streak, the way a compositor pulls a blurred object out of a blurred beauty.
- **from the shutter's centre**, one sample per pixel, not averaged: ``Z``, ``distance``,
  ``P``, ``uv``, ``objectId``, ``materialId``, ``blush``, ``wrinkle`` (and the skin masks
  of ``--write-masks``). An average depth or id across a moving edge is neither surface;
  the compositor's tools that read them (depth merges, ZDefocus, id mattes, vector blur,
  re-lighting from P) expect one surface per pixel at the frame's nominal instant, which
  for a centred shutter (open = -close) is the frame's own time code: those layers are
  then the sharp frame's.

The scene is left at the shutter's centre, so the frame's data and masks describe it.
"""

from __future__ import annotations

import numpy as np

from pipeline.scene import cryptomatte
from pipeline.scene.handle import CRYPTO_SPP, GUIDE_AOVS, GUIDE_SPP, SceneHandle
from pipeline.shot.shutter import pass_seed, split_samples, timeline_index


def render_blurred(handle: SceneHandle, geometry, first: int, frame_index: int, seed: int, aovs,
                   with_centre: bool = True) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    """Frame ``frame_index`` (0 = the shot's first) of ``handle``'s shot, motion blurred.

    geometry: the rig's world-space output for a batch holding this frame's M sub-frame
        samples at batch indices ``first`` .. ``first + M - 1``, in the order of
        ``shot.motion.time_codes`` (:class:`pipeline.shot.data.Motion`).
    seed: the frame's seed (pass k renders with :func:`pipeline.shot.shutter.pass_seed`).
    aovs: names of :data:`pipeline.scene.handle.AOV_NAMES`.
    with_centre: also put the scene at the shutter's centre when no pass is there (for
        even N) although no data layer is wanted (``--write-masks`` reads its maps).
    Returns what :meth:`SceneHandle.render_layers` returns for a sharp frame.
    """
    shot = handle.shot
    motion = shot.motion
    n = motion.passes
    guide_spp = split_samples(min(shot.spp, GUIDE_SPP), n)
    crypto_spp = split_samples(min(shot.spp, CRYPTO_SPP), n)
    types = [a for a in cryptomatte.TYPES if a in aovs]
    wants_data = bool(_data_aovs(aovs))
    rgba = np.zeros((shot.height, shot.width, 4), np.float64)
    guides: dict[str, np.ndarray] = {}
    guide_weight = 0.0
    crypto: list[np.ndarray] = []
    data: dict[str, np.ndarray] = {}
    # The pass at the centre goes last, so the scene ends there (see the module docstring).
    order = [k for k in range(n) if k != motion.centre] + ([motion.centre] if motion.centre < n else [])
    for k in order:
        handle.set_frame(geometry, first + k, timeline_index(shot, frame_index, k))
        s = pass_seed(seed, k)
        rgba += handle.render_beauty(s, motion.spp[k])
        for name, img in handle.render_guides(s, guide_spp[k], aovs).items():
            guides[name] = guides.get(name, 0.0) + img.astype(np.float64)
        guide_weight += 1.0 if guide_spp[k] else 0.0
        if types and crypto_spp[k]:
            crypto.append(handle.crypto_samples(s, crypto_spp[k]))
        if k == motion.centre and wants_data:
            data = handle.render_data(seed, aovs)
    if motion.centre == n and (wants_data or with_centre):
        handle.set_frame(geometry, first + n, timeline_index(shot, frame_index, n))
        data = handle.render_data(seed, aovs)
    layers = {name: (img / guide_weight).astype(np.float32) for name, img in guides.items()}
    layers.update(data)
    if types:
        layers.update(handle.crypto_layers(crypto, types))
    return (rgba / n).astype(np.float32), layers


def _data_aovs(aovs) -> list[str]:
    """The AOVs of ``aovs`` that come from the one-sample data pass."""
    return [a for a in aovs if a not in GUIDE_AOVS and a not in cryptomatte.TYPES]


__all__ = ["render_blurred"]
