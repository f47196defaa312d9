"""``facerender bench maps``: ms per frame of the skin maps' per-frame work, Dr.Jit against NumPy.

The workload: the ICT face (``scenes/assets/ict_face/ict_face.usdc``), its
``M_Face`` UV tile rasterised once per resolution (:class:`shading.uv_layout.
UVLayout`, 4 texels of padding) and its procedural texture set
(:func:`shading.skin_appearance.face_maps`: the appearance model's melanin and
haemoglobin maps, whose blood the blush raises; from the disk cache at 2048² and up,
:mod:`shading.map_cache`, as the renderer reads them: the table's ``maps s``) — both
built once, outside the timed loop, as the renderer will, and so are the per-texel static inputs of
:class:`shading.fused_maps.FusedMaps` (its ``build``; the NumPy peer's
:func:`shading.fused_maps.static_arrays`). Per frame each peer does the same work:
the surface strain of the frame's deformed points against the rest shape
(:func:`rig.strain.vertex_strain`; the points a smooth, different stretch
every frame), two per-vertex attributes (blush, wrinkle; 26,719 values each,
a different smooth field every frame) and the strain rasterised on the coarse
mask layout (:func:`shading.fused_maps.mask_resolution`: 1024² for 4096² maps)
with the strain's slope matrix formed there, then, per texel of the R × R maps,
the blended albedo (the blush as more haemoglobin, a table lookup), the pore
normals deformed by the strain and blended with the wrinkles (encoded for
Mitsuba's normalmap), and roughness:

- ``project``: :meth:`shading.fused_maps.FusedMaps.frame`, drjit on the CPU (LLVM) or
  GPU, values uploaded, two kernels over texels (coarse fields, one combine over runs of 8
  texels a lane, read and written as packets), synchronised (``dr.sync_thread``) before the
  clock stops; two warm-up frames first so JIT compilation is excluded (the table reports
  kernels compiled after them: 0, and where the frame goes: the kernels' execution times,
  the combine, the coarse pass and the per-vertex ones, :func:`_kernel_split`).
- ``numpy``: :func:`shading.fused_maps.frame_np`, the same work in float32 (the same
  coarse rasterisation and the same per-texel combine, so the ratio compares
  like with like; until this bench's restructuring both peers rasterised every texel,
  :func:`shading.maps.blend_frame` / ``blend_frame_np``). The combine's runs change how our
  lanes share the work, not the work: NumPy's repeats each coarse texel over its texels too.

Both from the same run; the median over frames is reported, in ms per frame, as wall time
and as the process's CPU time per frame (all threads: what the machine's other jobs inflate
less, since they take cores away rather than cycles, though they still slow its memory; on a
quiet machine the wall time of our two threads would be about half of it), and two errors of
the project's first frame: against the NumPy peer (packing and float16 rounding) and against
the full per-texel computation (:func:`shading.maps.blend_frame`, the reference: albedo, the
decoded normal, roughness over the face's texels). Goals (issue 4, on the 2-core development
machine): project ≤ 20 ms at 1024², ≤ 80 ms at 2048²; issue 14: ≤ 120 ms at 4096² with the
strain (``--resolutions 4096``). ``--runs 1`` also times the combine with one lane per texel
(the project's default is runs of 8 texels, :data:`shading.fused_maps.MAX_RUN`; the same maps
bit for bit; one lane per texel was the default until the runs' packet loads and stores),
frames alternating with the project's: an A/B in one process. ``--mitsuba-update`` also
times what a render adds per frame: the three maps written into the skin BSDF's bitmaps
through ``mi.traverse`` and ``params.update()`` (:func:`time_mitsuba_update`). ``--json``
prints one object: ``{"1024": {"project": ms, "project_cpu": ms, "numpy": ms, "numpy_cpu":
ms, "run": B, "kernels": {"combine": ms, "coarse": ms, "per_vertex": ms}}, ...}`` (the
kernels: the project's execution times, median; and ``"reference": ms`` with
``--reference-frames N``: the per-texel path this one replaced, timed in the same run;
``"run_N"``, ``"run_N_cpu"`` with ``--runs N``; ``"mitsuba_update"``, ``"mitsuba_update_cpu"``
with ``--mitsuba-update``).
"""

from __future__ import annotations

import argparse
import json
import os
import resource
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


def _project_frame(fused, strain_layout, values, points):
    from rig.backend import TensorXf
    from rig.strain import vertex_strain

    strain = vertex_strain(strain_layout, TensorXf(points[None])).array
    return fused.frame(Float(values[0]), Float(values[1]), strain=strain)


def _numpy_frame(fused, strain_layout, static, values, points):
    from rig.strain import strain_np
    from shading.fused_maps import frame_np

    return frame_np(fused, static, values[0], values[1], strain=strain_np(strain_layout, points))


def cpu_ms() -> float:
    """This process's CPU time so far (all its threads, user + system), ms: a frame's work that
    the machine's other jobs slow less than its wall time (they take cores away, not cycles)."""
    usage = resource.getrusage(resource.RUSAGE_SELF)
    return (usage.ru_utime + usage.ru_stime) * 1e3


def _time_project(variants: dict, strain_layout, values, points, warmup=2) -> tuple[dict, int, dict]:
    """Per variant (name -> :class:`FusedMaps`) the (wall ms, CPU ms) of each frame, the variants
    alternating frame by frame (the order turned every frame, so the load weighs on all); the
    kernels compiled after the warm-up (not a memory-cache hit); and per variant each frame's
    kernel times (:func:`_kernel_split`)."""
    for fused in variants.values():
        for f in range(min(warmup, len(values))):
            _project_frame(fused, strain_layout, values[f], points[f])
    dr.sync_thread()
    dr.set_flag(dr.JitFlag.KernelHistory, True)
    dr.kernel_history()  # drain
    times = {name: [] for name in variants}
    kernels = {name: [] for name in variants}
    compiled = 0
    names = list(variants)
    for f in range(len(values)):
        for name in names if f % 2 == 0 else names[::-1]:
            t0, c0 = time.perf_counter(), cpu_ms()
            _project_frame(variants[name], strain_layout, values[f], points[f])
            dr.sync_thread()
            times[name].append(((time.perf_counter() - t0) * 1e3, cpu_ms() - c0))
            history = dr.kernel_history([dr.KernelType.JIT])
            compiled += sum(not e.get("cache_hit", True) for e in history)
            kernels[name].append(_kernel_split(history))
    dr.set_flag(dr.JitFlag.KernelHistory, False)
    return times, compiled, kernels


def _kernel_split(history) -> tuple[float, float, float]:
    """One frame's JIT kernels (launch order) as (combine, coarse pass, the rest) execution ms:
    :meth:`shading.fused_maps.FusedMaps.frame` ends with the coarse pass and then the combine;
    before them run the per-vertex kernels (the strain, the records, the NaN checks)."""
    ms = [float(e.get("execution_time", 0.0)) for e in history]
    if len(ms) < 2:
        raise RuntimeError(f"bench maps: a frame launched {len(ms)} kernel(s), expected the coarse pass "
                           "and the combine")
    return ms[-1], ms[-2], sum(ms[:-2])


def _time_numpy(fused, strain_layout, static, values, points) -> list[tuple[float, float]]:
    times = []
    for f in range(len(values)):
        t0, c0 = time.perf_counter(), cpu_ms()
        _numpy_frame(fused, strain_layout, static, values[f], points[f])
        times.append(((time.perf_counter() - t0) * 1e3, cpu_ms() - c0))
    return times


def _medians(times) -> tuple[float, float]:
    return float(statistics.median(t[0] for t in times)), float(statistics.median(t[1] for t in times))


def time_mitsuba_update(fused, strain_layout, values, points) -> list[tuple[float, float]]:
    """(wall ms, CPU ms) per frame of what a render adds to the maps: the three maps written into
    the skin BSDF's bitmaps (:func:`shading.materials.skin_bsdf`, preview) through ``mi.traverse``
    and ``params.update()``, synchronised. (Mitsuba 3.9.1's bitmap repacks a 3-channel tensor to
    4 channels and back and takes its mean on every update.)"""
    import mitsuba as mi

    from pipeline.scene.handle import KEY_MAP_SUFFIXES
    from shading.materials import Material, skin_bsdf

    mi.set_variant(rig.backend.MITSUBA_VARIANT)
    maps = _project_frame(fused, strain_layout, values[0], points[0])
    bsdf = skin_bsdf(Material(path="/bench/Skin"), maps["albedo"], maps["roughness"], maps["normal"])
    params = mi.traverse(mi.load_dict({"type": "scene", "skin": {"type": "rectangle", "bsdf": bsdf}}))
    keys = {name: next(k for k in params.keys() if k.endswith(suffix)) for name, suffix in KEY_MAP_SUFFIXES.items()}
    times = []
    for f in range(len(values)):
        maps = _project_frame(fused, strain_layout, values[f], points[f])
        for name, key in keys.items():
            params[key] = maps[name]
        dr.sync_thread()
        t0, c0 = time.perf_counter(), cpu_ms()
        params.update()
        dr.sync_thread()
        times.append(((time.perf_counter() - t0) * 1e3, cpu_ms() - c0))
    return times[1:] if len(times) > 1 else times  # the first: the bitmaps' own first update


def agreement(fused, strain_layout, static, maps, values, points) -> tuple[float, float]:
    """(largest |project − numpy| over the outputs of one frame; largest |project − reference|
    over the face's texels of the albedo, the decoded normal and roughness, the reference
    :func:`shading.maps.blend_frame` rasterising every texel)."""
    from rig.backend import TensorXf
    from rig.strain import vertex_strain
    from shading.maps import blend_frame, blush_tint

    a = _project_frame(fused, strain_layout, values, points)
    b = _numpy_frame(fused, strain_layout, static, values, points)
    peer = max(float(np.abs(a[k].numpy() - b[k]).max()) for k in b)
    strain = vertex_strain(strain_layout, TensorXf(points[None])).array
    ref = blend_frame(fused.layout, maps.to_device(), Float(values[0]), Float(values[1]), blush_tint(), strain=strain)
    face = fused.layout.covered_np
    got = {"albedo": a["albedo"].numpy(), "normal": a["normal"].numpy() * 2 - 1, "roughness": a["roughness"].numpy()[..., 0]}
    return peer, max(float(np.abs(got[k] - ref[k].numpy())[face].max()) for k in got)


def _time_reference(layout, device_maps, strain_layout, values, points, tint) -> list[float]:
    """ms per frame of the per-texel path the fused one replaced (:func:`shading.maps.blend_frame`
    with the strain, then the normal's encoding and the roughness's (R, R, 1) view), after a warm-up."""
    from rig.backend import TensorXf
    from rig.strain import vertex_strain
    from shading.maps import blend_frame

    def frame(f):
        strain = vertex_strain(strain_layout, TensorXf(points[f][None])).array
        out = blend_frame(layout, device_maps, Float(values[f][0]), Float(values[f][1]), tint, strain=strain)
        dr.eval(dr.fma(out["normal"].array, 0.5, 0.5))

    frame(0)
    dr.sync_thread()
    times = []
    for f in range(len(values)):
        t0 = time.perf_counter()
        frame(f)
        dr.sync_thread()
        times.append((time.perf_counter() - t0) * 1e3)
    return times


def run(resolutions=DEFAULT_RESOLUTIONS, frames: int = 20, numpy_frames: int = 3, as_json: bool = False,
        asset=ICT_ASSET, out=None, reference_frames: int = 0, runs=(), mitsuba_update: bool = False) -> dict:
    """Measure; print a table (or one JSON object) to ``out`` (None: the current ``sys.stdout``);
    return the figures. runs: combine run lengths (:func:`shading.fused_maps.run_length`'s
    ``max_run``) to time beside the default, alternating frame by frame; mitsuba_update: also
    time the maps' way into Mitsuba's bitmaps (:func:`time_mitsuba_update`)."""
    out = sys.stdout if out is None else out
    from rig.rig import Rig
    from rig.strain import StrainLayout
    from shading.fused_maps import MAX_RUN, FusedMaps, static_arrays
    from shading.maps import blush_tint
    from shading.colour import display_to_linear
    from shading.map_cache import cached_face_maps
    from shading.skin_appearance import DEFAULT_SEED
    from shading.skin_textures import SKIN_TONE_SRGB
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
        maps = cached_face_maps(mesh, layout, DEFAULT_SEED, display_to_linear(np.asarray(SKIN_TONE_SRGB, np.float64)))
        t2 = time.perf_counter()
        fused = FusedMaps.build(mesh, layout, maps.arrays(), tint=tint)
        variants = {"project": fused}
        for b in dict.fromkeys(runs):  # (the default's run length is the project itself)
            other = FusedMaps.build(mesh, layout, maps.arrays(), tint=tint, mask_res=fused.mask_layout.resolution,
                                    max_run=b) if b != MAX_RUN else None
            if other is not None and other.run != fused.run:
                variants[f"run {other.run}"] = other
        proj, compiled, kernels = _time_project(variants, strain_layout, values[:frames], points)
        static = static_arrays(maps.arrays())
        nump = _time_numpy(fused, strain_layout, static, values[:numpy_frames], points)
        r = result[str(R)] = {}
        r["project"], r["project_cpu"] = _medians(proj["project"])
        r["numpy"], r["numpy_cpu"] = _medians(nump)
        r["run"] = fused.run
        r["kernels"] = {part: float(statistics.median(k[i] for k in kernels["project"]))
                        for i, part in enumerate(("combine", "coarse", "per_vertex"))}
        for name, times in proj.items():
            if name != "project":
                r[name.replace(" ", "_")], r[name.replace(" ", "_") + "_cpu"] = _medians(times)
        if reference_frames:
            r["reference"] = float(statistics.median(_time_reference(
                layout, maps.to_device(), strain_layout, values[:reference_frames], points, tint)))
        if mitsuba_update:
            r["mitsuba_update"], r["mitsuba_update_cpu"] = _medians(time_mitsuba_update(
                fused, strain_layout, values[:max(frames, 2)], points))
        peer, ref = agreement(fused, strain_layout, static, maps, values[0], points[0])
        notes[R] = {"layout_s": t1 - t0, "maps_s": t2 - t1, "agree": peer, "ref": ref, "compiled": compiled,
                    "coarse": fused.mask_layout.resolution, "variants": [n for n in variants if n != "project"]}
        del fused, static, variants
    if as_json:
        print(json.dumps(result), file=out)
        return result
    _print_table(result, notes, asset, frames, numpy_frames, reference_frames, out)
    return result


def _print_table(result, notes, asset, frames, numpy_frames, reference_frames, out) -> None:
    print(f"facerender bench maps — {asset.name} {FACE_SUBSET}, surface strain + coarse blush / wrinkle / strain + "
          f"albedo (haemoglobin) / strained normal / roughness per texel, ms per frame (median; project {frames} frames, "
          f"numpy {numpy_frames}; load {os.getloadavg()[0]:.1f}); cpu: the process's CPU time per frame (all threads)",
          file=out)
    print(f"backend: {rig.backend.MITSUBA_VARIANT}", file=out)
    print(f"{'R':>6} {'coarse':>6} {'run':>3} {'project':>9} {'cpu':>7} {'numpy':>9} {'cpu':>8} {'numpy/project':>14} "
          f"{'goal':>6} {'max|diff|':>10} {'max|ref|':>9} {'compiled':>8} {'layout s':>9} {'maps s':>7}", file=out)
    for R, n in notes.items():
        r = result[str(R)]
        goal = GOALS_MS.get(R)
        goal_s = f"{goal:.0f}" if goal else "-"
        print(f"{R:>6} {n['coarse']:>6} {r['run']:>3} {r['project']:>9.2f} {r['project_cpu']:>7.1f} {r['numpy']:>9.1f} "
              f"{r['numpy_cpu']:>8.1f} {r['numpy'] / r['project']:>13.1f}x {goal_s:>6} {n['agree']:>10.1e} "
              f"{n['ref']:>9.1e} {n['compiled']:>8} {n['layout_s']:>9.2f} {n['maps_s']:>7.2f}", file=out)
        k = r["kernels"]
        print(f"{'':>6} where the project's time goes (kernel execution, median ms a frame): combine "
              f"{k['combine']:.2f}, coarse pass {k['coarse']:.2f}, per-vertex kernels (strain, records, checks) "
              f"{k['per_vertex']:.2f}", file=out)
        for name in n["variants"]:
            key = name.replace(" ", "_")
            print(f"{'':>6} the combine in runs of {name[4:]} texel(s), frames alternating with the project's: "
                  f"{r[key]:.2f} ms, cpu {r[key + '_cpu']:.1f} ms ({r[key] / r['project']:.2f}x the project's wall, "
                  f"{r[key + '_cpu'] / r['project_cpu']:.2f}x its cpu)", file=out)
        if "reference" in r:
            print(f"{'':>6} the per-texel path it replaced (shading.maps.blend_frame, {reference_frames} frames): "
                  f"{r['reference']:.2f} ms ({r['reference'] / r['project']:.1f}x the project's)", file=out)
        if "mitsuba_update" in r:
            print(f"{'':>6} then into Mitsuba (the three bitmaps through mi.traverse, params.update()): "
                  f"{r['mitsuba_update']:.2f} ms, cpu {r['mitsuba_update_cpu']:.1f} ms", file=out)


def main(argv=None) -> int:
    """``facerender bench maps [--json] [--resolutions 1024,2048] [--frames N] [--runs 1] [--mitsuba-update]
    [--asset PATH]``."""
    parser = argparse.ArgumentParser(prog="facerender bench maps", description=__doc__.split("\n")[0])
    parser.add_argument("--json", action="store_true", help="print exactly one JSON object")
    parser.add_argument("--resolutions", type=positive_int_list("--resolutions"), default=DEFAULT_RESOLUTIONS,
                        help="comma-separated map resolutions R (default 1024,2048)")
    parser.add_argument("--frames", type=int, default=20, help="timed frames of the project (median)")
    parser.add_argument("--numpy-frames", type=int, default=3, help="timed frames of the NumPy peer")
    parser.add_argument("--reference-frames", type=int, default=0,
                        help="also time the per-texel path the fused one replaced over this many frames")
    parser.add_argument("--runs", type=positive_int_list("--runs"), default=(),
                        help="also time the combine with at most these many texels a lane (1: one lane per "
                             "texel, the same maps), frames alternating with the project's")
    parser.add_argument("--mitsuba-update", action="store_true",
                        help="also time writing the maps into Mitsuba's bitmaps (mi.traverse, params.update())")
    parser.add_argument("--asset", default=str(ICT_ASSET), help="the character asset")
    args = parser.parse_args(argv)
    if args.frames < 1 or args.numpy_frames < 1:
        parser.error("--frames and --numpy-frames must be >= 1")
    try:
        run(args.resolutions, args.frames, args.numpy_frames, args.json, args.asset,
            reference_frames=max(args.reference_frames, 0), runs=args.runs, mitsuba_update=args.mitsuba_update)
    except FileNotFoundError as err:
        print(f"facerender bench maps: {err}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
