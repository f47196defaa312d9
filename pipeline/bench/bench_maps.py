"""``facerender bench maps``: ms per frame of mask baking + map blending, Dr.Jit against NumPy.

The workload: the ICT face (``scenes/assets/ict_face/ict_face.usdc``), its
``M_Face`` UV tile rasterised once per resolution (:class:`shading.uv_layout.
UVLayout`, 4 texels of padding) and its procedural texture set
(:func:`shading.skin_appearance.face_maps`: the appearance model's melanin and
haemoglobin maps, whose blood the blush raises) — both built once, outside the
timed loop, as the renderer will. Per frame each peer does the same work:
the surface strain of the frame's deformed points against the rest shape
(:func:`rig.strain.vertex_strain`; the points a smooth, different stretch
every frame), two per-vertex attributes (blush, wrinkle; 26,719 values each,
a different smooth field every frame) → two UV masks → blended albedo (the
blush as more haemoglobin, a table lookup per texel), the pore normals
deformed by the strain and blended with the wrinkles, and roughness, all
R × R (:func:`shading.maps.blend_frame`):

- ``project``: drjit on the CPU (LLVM) or GPU, values uploaded, one
  evaluation, synchronised (``dr.sync_thread``) before the clock stops; two
  warm-up frames first so JIT compilation is excluded.
- ``numpy``: :func:`shading.maps.blend_frame_np`, the same formulas in float32.

Both from the same run; the median over frames is reported, in ms per frame.
Goals (issue 4, on the 2-core development machine): project ≤ 20 ms at
1024², ≤ 80 ms at 2048²; issue 14: ≤ 120 ms at 4096² with the strain
(``--resolutions 4096``). ``--json`` prints one object:
``{"1024": {"project": ms, "numpy": ms}, "2048": {...}}``.
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import time
from pathlib import Path

import numpy as np

import rig.backend  # noqa: F401  (libLLVM before drjit)
from pipeline.bench.bench_args import positive_int_list
from rig.backend import Float, dr

REPO = Path(__file__).resolve().parents[2]
ICT_ASSET = REPO / "scenes" / "assets" / "ict_face" / "ict_face.usdc"
FACE_SUBSET = "M_Face"
DEFAULT_RESOLUTIONS = (1024, 2048)
GOALS_MS = {1024: 20.0, 2048: 80.0, 4096: 120.0}
PEERS = ("project", "numpy")


def frame_values(mesh, num_frames: int, seed: int = 7) -> np.ndarray:
    """(num_frames, 2, N) float32 blush and wrinkle values: smooth fields over the
    rest positions, moving from frame to frame, slightly outside [0, 1] in places
    (the kernels clamp)."""
    rng = np.random.default_rng(seed)
    p = mesh.rest_points.astype(np.float64)
    out = np.empty((num_frames, 2, len(p)), np.float32)
    for f in range(num_frames):
        for a in range(2):
            k = rng.normal(size=3) * 0.4
            out[f, a] = 0.5 + 0.6 * np.sin(p @ k + rng.uniform(0, 2 * np.pi))
    return out


def frame_points(mesh, num_frames: int, seed: int = 11) -> np.ndarray:
    """(num_frames, N, 3) float32 deformed points: the rest shape under a smooth stretch field
    that moves from frame to frame (up to about ±15 % strain)."""
    rng = np.random.default_rng(seed)
    p = mesh.rest_points.astype(np.float64)
    out = np.empty((num_frames,) + p.shape, np.float32)
    for f in range(num_frames):
        k = rng.normal(size=(3, 3)) * 0.15
        phase = rng.uniform(0, 2 * np.pi, 3)
        out[f] = p + 0.6 * np.sin(p @ k + phase)
    return out


def _project_frame(layout, strain_layout, device_maps, values, points, tint):
    from rig.backend import TensorXf
    from rig.strain import vertex_strain
    from shading.maps import blend_frame

    strain = vertex_strain(strain_layout, TensorXf(points[None])).array
    return blend_frame(layout, device_maps, Float(values[0]), Float(values[1]), tint, strain=strain)


def _numpy_frame(layout, strain_layout, arrays, values, points, tint):
    from rig.strain import strain_np
    from shading.maps import blend_frame_np

    return blend_frame_np(layout, arrays, values[0], values[1], tint, strain=strain_np(strain_layout, points))


def _time_project(layout, strain_layout, device_maps, values, points, tint, warmup=2) -> list[float]:
    for f in range(min(warmup, len(values))):
        _project_frame(layout, strain_layout, device_maps, values[f], points[f], tint)
    dr.sync_thread()
    times = []
    for f in range(len(values)):
        t0 = time.perf_counter()
        _project_frame(layout, strain_layout, device_maps, values[f], points[f], tint)
        dr.sync_thread()
        times.append((time.perf_counter() - t0) * 1e3)
    return times


def _time_numpy(layout, strain_layout, arrays, values, points, tint) -> list[float]:
    times = []
    for f in range(len(values)):
        t0 = time.perf_counter()
        _numpy_frame(layout, strain_layout, arrays, values[f], points[f], tint)
        times.append((time.perf_counter() - t0) * 1e3)
    return times


def agreement(layout, strain_layout, maps, values, points, tint) -> float:
    """Largest |project − numpy| over all outputs of one frame (float32 rounding only)."""
    a = _project_frame(layout, strain_layout, maps.to_device(), values, points, tint)
    b = _numpy_frame(layout, strain_layout, maps.arrays(), values, points, tint)
    return max(float(np.abs(a[k].numpy() - b[k]).max()) for k in b)


def run(resolutions=DEFAULT_RESOLUTIONS, frames: int = 20, numpy_frames: int = 3, as_json: bool = False,
        asset=ICT_ASSET, out=sys.stdout) -> dict:
    """Measure; print a table (or one JSON object); return the figures."""
    from rig.rig import Rig
    from rig.strain import StrainLayout
    from shading.maps import blush_tint
    from shading.skin_appearance import face_maps
    from shading.uv_layout import UVLayout

    asset = Path(asset)
    if not asset.is_file():
        raise FileNotFoundError(f"{asset}: the ICT face asset is missing (run facerender import-ict)")
    mesh = Rig.from_usd(str(asset)).meshes[0]
    tint = blush_tint()
    values = frame_values(mesh, max(frames, numpy_frames, 1))
    points = frame_points(mesh, max(frames, numpy_frames, 1))
    strain_layout = StrainLayout.build(mesh)
    result, notes = {}, {}
    for R in resolutions:
        t0 = time.perf_counter()
        layout = UVLayout.build(mesh, R, faces=FACE_SUBSET)
        t1 = time.perf_counter()
        maps = face_maps(mesh, layout)
        t2 = time.perf_counter()
        device = maps.to_device()
        proj = _time_project(layout, strain_layout, device, values[:frames], points, tint)
        nump = _time_numpy(layout, strain_layout, maps.arrays(), values[:numpy_frames], points, tint)
        result[str(R)] = {"project": float(statistics.median(proj)), "numpy": float(statistics.median(nump))}
        notes[R] = {"layout_s": t1 - t0, "maps_s": t2 - t1, "agree": agreement(layout, strain_layout, maps, values[0], points[0], tint)}
        del device
    if as_json:
        print(json.dumps(result), file=out)
        return result
    print(f"facerender bench maps — {asset.name} {FACE_SUBSET}, surface strain + mask baking (blush + wrinkle) + "
          f"albedo (haemoglobin) / strained normal / roughness blending, ms per frame (median; project {frames} frames, numpy {numpy_frames})", file=out)
    print(f"backend: {rig.backend.MITSUBA_VARIANT}", file=out)
    print(f"{'R':>6} {'project':>9} {'numpy':>9} {'numpy/project':>14} {'goal':>6} {'max|diff|':>10} "
          f"{'layout s':>9} {'maps s':>7}", file=out)
    for R in resolutions:
        r, n = result[str(R)], notes[R]
        goal = GOALS_MS.get(R)
        goal_s = f"{goal:.0f}" if goal else "-"
        print(f"{R:>6} {r['project']:>9.2f} {r['numpy']:>9.1f} {r['numpy'] / r['project']:>13.1f}x {goal_s:>6} "
              f"{n['agree']:>10.1e} {n['layout_s']:>9.2f} {n['maps_s']:>7.2f}", file=out)
    return result


def main(argv=None) -> int:
    """``facerender bench maps [--json] [--resolutions 1024,2048] [--frames N] [--asset PATH]``."""
    parser = argparse.ArgumentParser(prog="facerender bench maps", description=__doc__.split("\n")[0])
    parser.add_argument("--json", action="store_true", help="print exactly one JSON object")
    parser.add_argument("--resolutions", type=positive_int_list("--resolutions"), default=DEFAULT_RESOLUTIONS,
                        help="comma-separated map resolutions R (default 1024,2048)")
    parser.add_argument("--frames", type=int, default=20, help="timed frames of the project (median)")
    parser.add_argument("--numpy-frames", type=int, default=3, help="timed frames of the NumPy peer")
    parser.add_argument("--asset", default=str(ICT_ASSET), help="the character asset")
    args = parser.parse_args(argv)
    if args.frames < 1 or args.numpy_frames < 1:
        parser.error("--frames and --numpy-frames must be >= 1")
    try:
        run(args.resolutions, args.frames, args.numpy_frames, args.json, args.asset)
    except FileNotFoundError as err:
        print(f"facerender bench maps: {err}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
