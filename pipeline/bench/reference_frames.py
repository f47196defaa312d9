"""High-spp frames of one seed each, kept on disk: a clean reference built up over runs.

A 128² frame at ``final`` and 1024 spp takes minutes on the 2-core machine, a 4096-spp
reference most of an hour; a run stopped half-way must not lose the frames it finished.
Each frame is rendered once with its own seed and written (atomically) as
``DIR/frame_<quality>_<size>px_<spp>spp_tex<T>_seed<S>.npz``; a later run with the same
scene settings loads it instead of rendering it again. The reference is the mean of
several such frames; their spread gives its own noise (:class:`StackedReference`).
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from pipeline.bench.bench_convergence import luminance

# Seeds of their own: bench convergence's reference halves are 10**7 + 1 and + 2, its ladder
# 1000 · spp + k and the denoised frames 99 + k.
REFERENCE_SEED = 2 * 10 ** 7  # + k: the reference's k-th frame
RAW_SEED = 3 * 10 ** 7  # + k: the raw high-spp frames compared with the reference (not in it)


def frame_path(directory: Path, quality: str, size: int, spp: int, texture_resolution, seed: int) -> Path:
    return Path(directory) / f"frame_{quality}_{size}px_{spp}spp_tex{texture_resolution or 0}_seed{seed}.npz"


def cached_frame(handle, directory: Path, quality: str, size: int, spp: int, texture_resolution, seed: int,
                 log=None) -> np.ndarray:
    """(size, size, 3) float32 linear beauty of ``seed`` at ``spp``: loaded from ``directory``
    when a run rendered it before, otherwise rendered and written there first (through a
    temporary file and a rename, so a killed run leaves no half-written frame)."""
    import time

    path = frame_path(directory, quality, size, spp, texture_resolution, seed)
    if path.exists():
        saved = np.load(path)
        image = saved["beauty"]
        if image.shape != (size, size, 3) or int(saved["spp"]) != spp or int(saved["seed"]) != seed:
            raise ValueError(f"{path}: holds a {image.shape} frame of {int(saved['spp'])} spp, seed "
                             f"{int(saved['seed'])}, not ({size}, {size}, 3) at {spp} spp, seed {seed}")
        return image
    t0 = time.perf_counter()
    image = np.maximum(handle.render_beauty(seed, spp)[..., :3], 0.0).astype(np.float32)
    seconds = time.perf_counter() - t0
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".part")
    with open(tmp, "wb") as f:
        np.savez_compressed(f, beauty=image, spp=np.int64(spp), seed=np.int64(seed), seconds=np.float64(seconds),
                            quality=np.array(quality))
    os.replace(tmp, path)
    if log:
        log(f"rendered {path.name} in {seconds:.0f} s")
    return image


class StackedReference:
    """The mean of ``frames`` (each (H, W, 3), one seed each, the same spp) and its own
    relative noise over ``mask``: the luminance's per-pixel variance across the frames / n
    (the variance of their mean), over the mask, against its mean luminance there."""

    def __init__(self, frames: list[np.ndarray], mask: np.ndarray):
        if len(frames) < 2:
            raise ValueError(f"a stacked reference needs at least 2 frames to tell its noise, got {len(frames)}")
        stack = np.stack([np.asarray(f, np.float64) for f in frames])
        self.image = stack.mean(axis=0)
        self.count = len(frames)
        lum = luminance(stack)
        self.mean = float(luminance(self.image)[mask].mean())
        per_frame_variance = float(lum.var(axis=0, ddof=1)[mask].mean())
        self.frame_noise = float(np.sqrt(per_frame_variance)) / self.mean  # one frame's relative noise
        self.noise = self.frame_noise / np.sqrt(self.count)
