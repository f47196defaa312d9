"""``facerender bench render``: where a frame's time goes, per quality preset, and whether
anything is compiled again after the first frame.

The workload: a shot (default ``scenes/default.usda``), a few of its frames
(default 2-5), rendered through the same calls :meth:`pipeline.render.frame_loop.
ShotRenderer._frame` makes — ``_ensure_scene``, the rig's ``evaluate`` for the
batch, ``SceneHandle.set_frame``, ``SceneHandle.render_layers``, the layered EXR
and the PNG preview (:mod:`pipeline.output.image_io`) — into a scratch folder that is
removed afterwards. Per frame, in ms:

- ``rig``: the rig's ``evaluate`` of the whole batch (outputs forced:
  ``dr.eval`` + ``dr.sync_thread``), divided by the batch's frame count. The
  first call (JIT compilation) is the warm-up; the steady figure is a second
  call on the same frames, as the next batch of a longer shot would be.
- ``maps``, ``update``: ``handle.timings`` after ``set_frame`` (skin-map blending;
  everything else it did: gathers, camera/lights, ``update()``).
- ``render``: the ``mi.render`` calls inside ``render_layers`` (beauty + AOVs, and
  the one-sample data pass), each forced to completion.
- ``write``: the layered EXR and the PNG preview (its sRGB conversion included).
- ``other``: the rest of the frame (AOV layers assembled in NumPy, denoising when
  the shot asks, header, checksum); ``total`` is the whole frame plus its rig share.

The first rendered frame is the warm-up: steady figures are medians over the
others; its own total (with the whole first rig call) is printed beside them.
The overhead share is (rig + maps + update) / total at ``preview``; the goal
is < 10 %.

Kernels: Dr.Jit's kernel history (``dr.JitFlag.KernelHistory``) is recorded
for every step. A JIT kernel counts as *compiled* when it was neither an
in-memory nor an on-disk cache hit (drjit-core sets ``cache_hit`` on either,
``cache_disk`` on a disk load only). Because the disk cache outlives the
process, a kernel that is recompiled every frame would show as "compiled" on
the first run only; so the kernels *new* after the first frame (not in this
process's in-memory cache: compiled or loaded from disk) are counted too. Both
must be 0: a steady frame reuses the first frame's kernels. Non-zero counts
list the kernels (quality, frame, step, hash, size, operation count) and how
their IR differs from the most similar kernel the first frame compiled in the
same step, which usually names the baked-in literal.

Motion blur: the same shot with its camera's shutter opened (``shutter:open`` /
``shutter:close`` = -0.25 / 0.25 time codes, a 180° shutter, in a scratch layer over the
shot) at ``preview``, the first three of the frames above by default, each rendered through
:meth:`ShotRenderer.render` (rig, sub-frame passes, EXR: the whole frame as a job renders it),
beside the same frames with the shutter closed, at the same total spp, the two alternating
frame by frame: ms per frame (median after the warm-up frame), their ratio, and the kernels
compiled after the first frame.

    facerender bench render [--shot scenes/default.usda] [--frames 2-5] [--width W --height H --spp N]
                            [--qualities preview,final] [--final-spp 16] [--texture-resolution R]
                            [--motion-frames SPEC] [--motion-samples 8] [--json]
"""

from __future__ import annotations

import argparse
import difflib
import json
import os
import platform
import statistics
import sys
import tempfile
import time
from contextlib import contextmanager
from pathlib import Path

import rig.backend  # noqa: F401  (libLLVM before drjit)
from rig.backend import dr

REPO = Path(__file__).resolve().parents[2]
DEFAULT_SHOT = REPO / "scenes" / "default.usda"
DEFAULT_FRAMES = "2-5"
DEFAULT_QUALITIES = ("preview", "final")
DEFAULT_FINAL_SPP = 16  # final is slow (volumetric skin, refractive eyes): fewer samples by default
STAGES = ("rig", "maps", "update", "render", "write")
OVERHEAD_STAGES = ("rig", "maps", "update")
OVERHEAD_GOAL = 0.10
SHOWN_KERNELS = 5  # new kernels listed per quality when there are any
DEFAULT_MOTION_FRAMES = "auto"  # the first three frames of --frames
DEFAULT_MOTION_SAMPLES = 8
BENCH_SHUTTER = (-0.25, 0.25)  # time codes around the frame: a 180° shutter at 1 time code a frame


# --------------------------------------------------------------------------
# Instruments
# --------------------------------------------------------------------------

def machine() -> dict:
    """Cores, CPU model (``/proc/cpuinfo``), Dr.Jit threads, backend, and the 1-minute load
    average (other work on a shared machine slows the render step most)."""
    from rig.backend import MITSUBA_VARIANT, USE_CUDA

    model = platform.processor() or "unknown"
    try:
        with open("/proc/cpuinfo", encoding="utf-8") as fh:
            for line in fh:
                if line.startswith("model name"):
                    model = line.split(":", 1)[1].strip()
                    break
    except OSError:
        pass
    try:
        usable = len(os.sched_getaffinity(0))
    except (AttributeError, OSError):
        usable = os.cpu_count()
    try:
        load = float(open("/proc/loadavg", encoding="utf-8").read().split()[0])
    except (OSError, ValueError, IndexError):
        load = None
    return {"cores": os.cpu_count(), "usable_cores": usable, "cpu_model": model, "load_1min": load,
            "drjit_threads": None if USE_CUDA else dr.thread_count(), "platform": platform.platform(),
            "python": platform.python_version(), "backend": "cuda" if USE_CUDA else "llvm",
            "mitsuba_variant": MITSUBA_VARIANT}


class _Clock:
    seconds = 0.0


@contextmanager
def _timed_mi_render():
    """Wrap ``mitsuba.render`` (what ``render_layers`` calls) so each call is forced to
    completion and its seconds added to the yielded clock; restored on exit."""
    import mitsuba

    original = mitsuba.render
    clock = _Clock()

    def timed(*args, **kwargs):
        t0 = time.perf_counter()
        image = original(*args, **kwargs)
        dr.eval(image)  # the kernel the caller's np.array() would launch: same IR
        dr.sync_thread()
        clock.seconds += time.perf_counter() - t0
        return image

    mitsuba.render = timed
    try:
        yield clock
    finally:
        mitsuba.render = original


def _kernels(step: str, frame: int, keep_ir: bool) -> list[dict]:
    """The JIT kernels launched since the last call (the history is drained), tagged with the
    step and frame; their IR kept when ``keep_ir`` or when the kernel was new to the process."""
    out = []
    for e in dr.kernel_history([dr.KernelType.JIT]):
        hit, disk = bool(e.get("cache_hit", True)), bool(e.get("cache_disk", False))
        mode = str(e.get("recording_mode", "")).rsplit(".", 1)[-1]
        k = {"step": step, "frame": frame, "hash": str(e.get("hash", "")), "size": int(e.get("size", 0)),
             "operation_count": int(e.get("operation_count", 0)),
             # a frozen function's replay launches without assembling: no cache lookup at all
             "cache": "memory" if hit and not disk else "disk" if disk else "compiled",
             "recording_mode": mode}
        if (keep_ir or k["cache"] != "memory") and "ir" in e:
            k["ir"] = e["ir"].getvalue()
        out.append(k)
    return out


def _ir_difference(kernel: dict, candidates: list[dict], lines: int = 6) -> str:
    """The lines in which ``kernel``'s IR differs from the most similar earlier kernel of its
    step: preferably one of the same launch size and operation count (a literal baked into a
    kernel changes neither, so the diff then shows just that literal)."""
    ir = kernel.get("ir", "")
    candidates = [c for c in candidates if c.get("ir")]
    if not ir or not candidates:
        return ""
    same = [c for c in candidates if (c["size"], c["operation_count"]) == (kernel["size"], kernel["operation_count"])]
    note = "" if same else "no earlier kernel of its size and op count; nearest "
    candidates = same or candidates

    def body(text):  # the kernel's own name is its hash: leave it out of the comparison
        return [ln.strip() for ln in text.splitlines() if not ln.startswith("define ")]

    mine = body(ir)

    def similarity(c):
        m = difflib.SequenceMatcher(None, mine, body(c["ir"]), autojunk=False)
        return m.ratio() if len(mine) < 3000 else m.quick_ratio()

    best = max(candidates, key=similarity)
    diff = [ln for ln in difflib.unified_diff(body(best["ir"]), mine, lineterm="", n=0)
            if ln[:1] in "+-" and not ln.startswith(("+++", "---"))]
    more = f" … ({len(diff) - lines} more)" if len(diff) > lines else ""
    return f"{note}vs {best['hash'][:12]} (frame {best['frame']}): " + " | ".join(diff[:lines]) + more


def _force(geometry) -> None:
    arrays = []
    for m in geometry:
        if m is not None:  # (a static prop)
            arrays += [m.points, m.normals, *m.attributes.values()]
    dr.eval(*[a for a in arrays if a is not None])
    dr.sync_thread()


# --------------------------------------------------------------------------
# One quality preset
# --------------------------------------------------------------------------

def _frame(renderer, out_dir: Path, geometry, i: int, frame: int, clock: _Clock, kernels: list,
           keep_ir: bool) -> dict:
    """Frame ``frame`` (index ``i`` of the batch) as ``ShotRenderer._frame`` renders it; seconds per step."""
    from pipeline.render import frame_loop as render_mod
    from pipeline.output import image_io
    from shading.colour import linear_to_display

    shot, handle = renderer.shot, renderer._handle
    t0 = time.perf_counter()
    handle.set_frame(geometry, i, frame - shot.frame_start)
    row = {"frame": frame, "maps": handle.timings["maps"], "update": handle.timings["update"]}
    kernels += _kernels("set_frame", frame, keep_ir)
    clock.seconds = 0.0
    rgba, layers = handle.render_layers(shot.seed + frame, render_mod.frame_aovs(shot))
    row["render"] = clock.seconds
    kernels += _kernels("render", frame, keep_ir)
    t2 = time.perf_counter()
    rgba, layers, header = render_mod.finish_layers(shot, handle, rgba, layers)  # denoising, when asked
    row["denoise"] = time.perf_counter() - t2
    path = renderer.frame_path(out_dir, frame)
    meta = render_mod._metadata(shot, frame, time.perf_counter() - t0, "bench-render", "bench-render")
    meta.update({"facerender:settings": render_mod.settings_text(renderer.settings), **header})
    t3 = time.perf_counter()
    image_io.write_exr_layers(path, rgba, layers, meta)
    image_io.write_png(renderer.frame_path(out_dir, frame, "png"), linear_to_display(rgba[..., :3]))
    row["write"] = time.perf_counter() - t3
    kernels += _kernels("write", frame, keep_ir)
    render_mod.file_checksum(path)
    row["frame_seconds"] = time.perf_counter() - t0
    return row


def measure(shot_path, frames, quality: str, *, width=None, height=None, spp=None,
            texture_resolution=None) -> dict:
    """Render ``frames`` of ``shot_path`` at ``quality``; ms per step (see the module docstring)."""
    from pipeline.render.frame_loop import RenderOptions, ShotRenderer, select_frames

    opts = RenderOptions(frames=frames, width=width, height=height, spp=spp, quality=quality,
                         texture_resolution=texture_resolution, progress=False)
    renderer = ShotRenderer(shot_path, opts)
    todo = select_frames(renderer.shot, opts.frames)
    if len(todo) < 2:
        raise ValueError(f"--frames {frames}: need at least 2 frames (the first is the warm-up)")
    t0 = time.perf_counter()
    renderer._ensure_scene()
    dr.sync_thread()
    build = time.perf_counter() - t0
    first_kernels, later = [], []
    was = dr.flag(dr.JitFlag.KernelHistory)
    dr.set_flag(dr.JitFlag.KernelHistory, True)
    dr.kernel_history_clear()
    try:
        with tempfile.TemporaryDirectory(prefix="facerender-bench-render-") as tmp, _timed_mi_render() as clock:
            t0 = time.perf_counter()
            geometry = renderer.evaluate(todo, check=False)
            _force(geometry)
            rig_first_call = time.perf_counter() - t0
            first_kernels += _kernels("rig", todo[0], True)
            first = _frame(renderer, Path(tmp), geometry, 0, todo[0], clock, first_kernels, True)
            first["rig"] = rig_first_call  # the whole first call: the first frame waits for it
            # The steady rig: the same batch again (what the next batch of a longer shot costs).
            t0 = time.perf_counter()
            geometry = renderer.evaluate(todo, check=False)
            _force(geometry)
            rig_steady = (time.perf_counter() - t0) / len(todo)
            later += _kernels("rig", todo[1], False)
            rows = []
            for i, frame in enumerate(todo[1:], 1):
                row = _frame(renderer, Path(tmp), geometry, i, frame, clock, later, False)
                row["rig"] = rig_steady
                rows.append(row)
    finally:
        dr.set_flag(dr.JitFlag.KernelHistory, was)
    for row in [first, *rows]:
        row["total"] = row["rig"] + row.pop("frame_seconds")
        row["other"] = max(0.0, row["total"] - sum(row[s] for s in STAGES))
    ms = lambda s: 1e3 * s  # noqa: E731
    per_frame = [{k: (v if k == "frame" else ms(v)) for k, v in r.items()} for r in rows]
    median = {k: float(statistics.median(r[k] for r in per_frame)) for k in (*STAGES, "other", "denoise", "total")}
    new = [k for k in later if k["cache"] != "memory" and k["recording_mode"] != "Replay"]
    explained = []
    for i, k in enumerate(new[:4 * SHOWN_KERNELS]):
        same_step = [c for c in first_kernels + new[:i] if c["step"] == k["step"]]
        explained.append({**{key: k[key] for key in ("frame", "step", "hash", "size", "operation_count", "cache")},
                          "ir_difference": _ir_difference(k, same_step)})
    # Those matching an earlier kernel of their size first: their diff is the cause.
    shown = sorted(explained, key=lambda e: e["ir_difference"].startswith("no earlier"))[:SHOWN_KERNELS]
    return {
        "quality": renderer.shot.quality, "spp": renderer.shot.spp, "width": renderer.shot.width,
        "height": renderer.shot.height, "frames": list(todo), "warmup_frame": todo[0],
        "ms_per_frame": median, "per_frame": per_frame,
        "first_frame": {k: (v if k == "frame" else ms(v)) for k, v in first.items()},
        "scene_build_ms": ms(build), "rig_first_call_ms": ms(rig_first_call),
        "kernels_first_frame": len(first_kernels),
        "kernels_first_frame_compiled": sum(k["cache"] == "compiled" for k in first_kernels),
        "kernels_launched_after_first": len(later),
        "kernels_compiled_after_first": sum(k["cache"] == "compiled" for k in new),
        "kernels_new_after_first": len(new),
        "new_kernels": shown,
    }


# --------------------------------------------------------------------------
# Motion blur
# --------------------------------------------------------------------------

def open_shutter_shot(shot_path: Path, out_dir: Path, shutter=BENCH_SHUTTER) -> Path:
    """A layer over ``shot_path`` that opens its camera's shutter: ``out_dir/<shot>-blur.usda``.
    The stage metadata the shot's root layer holds (frame range, rates, settings prim) is copied:
    a sublayer's is not the stage's."""
    from pxr import Sdf, Usd

    from pipeline.shot.reader import read_shot

    camera = read_shot(shot_path).camera.path
    source = Sdf.Layer.FindOrOpen(str(shot_path))
    layer = Sdf.Layer.CreateNew(str(out_dir / f"{Path(shot_path).stem}-blur.usda"))
    layer.subLayerPaths.append(str(Path(shot_path).resolve()))
    for key in ("startTimeCode", "endTimeCode", "framesPerSecond", "timeCodesPerSecond", "renderSettingsPrimPath",
                "upAxis", "metersPerUnit"):
        if source.pseudoRoot.HasInfo(key):
            layer.pseudoRoot.SetInfo(key, source.pseudoRoot.GetInfo(key))
    stage = Usd.Stage.Open(layer)
    prim = stage.OverridePrim(camera)
    for name, value in zip(("shutter:open", "shutter:close"), shutter):
        prim.CreateAttribute(name, Sdf.ValueTypeNames.Double).Set(float(value))
    layer.Save()
    return Path(layer.realPath)


def _frame_ms(renderer, frame: int, out_dir: Path) -> float:
    """ms of ``frame`` rendered by one call (the whole frame: rig, passes, EXR)."""
    t0 = time.perf_counter()
    (result,) = renderer.render([frame], out_dir)
    if not result.ok:
        raise RuntimeError(f"frame {frame}: {result.error}")
    return 1e3 * (time.perf_counter() - t0)


def measure_motion_blur(shot_path, frames, *, samples: int = DEFAULT_MOTION_SAMPLES, width=None, height=None,
                        spp=None, texture_resolution=None) -> dict:
    """ms per frame of ``frames`` of ``shot_path`` at ``preview`` with the shutter open
    (:data:`BENCH_SHUTTER`, ``samples`` sub-frame passes) and closed, same total spp. The two
    alternate frame by frame (closed, open, closed, …), so a shared machine's changing load
    weighs on both alike; kernels are counted over every frame after the two warm-ups."""
    from pipeline.render.frame_loop import RenderOptions, ShotRenderer, select_frames

    opts = RenderOptions(frames=frames, width=width, height=height, spp=spp, quality="preview",
                         texture_resolution=texture_resolution, progress=False, preview=True, force=True,
                         motion_samples=samples)
    with tempfile.TemporaryDirectory(prefix="facerender-bench-blur-") as tmp:
        tmp = Path(tmp)
        renderers = {"closed": ShotRenderer(Path(shot_path), opts),
                     "open": ShotRenderer(open_shutter_shot(Path(shot_path), tmp), opts)}
        todo = select_frames(renderers["closed"].shot, opts.frames)
        if len(todo) < 2:
            raise ValueError(f"--motion-frames {frames}: need at least 2 frames (the first is the warm-up)")
        # Both scenes first: Mitsuba's kernels count the shapes registered in the process, so a
        # scene built after the other's warm-up would make the other compile its kernels anew.
        for renderer in renderers.values():
            renderer._ensure_scene(todo)
        ms = {name: [_frame_ms(renderer, todo[0], tmp / name)] for name, renderer in renderers.items()}
        was = dr.flag(dr.JitFlag.KernelHistory)
        dr.set_flag(dr.JitFlag.KernelHistory, True)
        dr.kernel_history_clear()
        try:
            for frame in todo[1:]:
                for name, renderer in renderers.items():
                    ms[name].append(_frame_ms(renderer, frame, tmp / name))
            kernels = _kernels("frame", todo[-1], False)
        finally:
            dr.set_flag(dr.JitFlag.KernelHistory, was)
    new = [k for k in kernels if k["cache"] != "memory" and k["recording_mode"] != "Replay"]
    out = {}
    for name, renderer in renderers.items():
        motion = renderer.shot.motion
        out[name] = {"ms_per_frame": float(statistics.median(ms[name][1:])), "per_frame_ms": ms[name],
                     "first_frame_ms": ms[name][0], "spp": renderer.shot.spp,
                     "passes": motion.passes if motion is not None else 1,
                     "pass_spp": list(motion.spp) if motion is not None else [renderer.shot.spp]}
    shot = renderers["open"].shot
    out.update(frames=list(todo), width=shot.width, height=shot.height, shutter=list(BENCH_SHUTTER),
               ratio=out["open"]["ms_per_frame"] / out["closed"]["ms_per_frame"],
               kernels_compiled_after_first=sum(k["cache"] == "compiled" for k in new),
               kernels_new_after_first=len(new), kernels_launched_after_first=len(kernels))
    return out


# --------------------------------------------------------------------------
# The report
# --------------------------------------------------------------------------

def run(shot=DEFAULT_SHOT, frames: str | None = DEFAULT_FRAMES, qualities=DEFAULT_QUALITIES, *, width=None,
        height=None, spp=None, final_spp: int = DEFAULT_FINAL_SPP, texture_resolution=None,
        motion_frames: str | None = DEFAULT_MOTION_FRAMES, motion_samples: int = DEFAULT_MOTION_SAMPLES,
        as_json: bool = False, out=None) -> dict:
    """Measure every preset of ``qualities``; print a table (or one JSON object); return the figures.

    Keys: ``"qualities"`` (``preset`` → :func:`measure`'s dict: ``ms_per_frame`` per step, medians
    over the frames after the warm-up; ``first_frame``; ``kernels_compiled_after_first`` …),
    ``"overhead"`` (share, goal, met; at preview), ``"settings"``, ``"machine"``.
    ``spp`` applies to ``preview`` (None: the shot's), ``final_spp`` to ``final``.
    ``"motion_blur"``: :func:`measure_motion_blur` of ``motion_frames`` (None: not measured)."""
    from pipeline.shot.data import QUALITY_LEVELS

    qualities = tuple(qualities)
    bad = [q for q in qualities if q not in QUALITY_LEVELS]
    if bad or not qualities:
        raise ValueError(f"--qualities {','.join(qualities)}: choose from {', '.join(QUALITY_LEVELS)}")
    if final_spp < 1:
        raise ValueError(f"--final-spp must be at least 1, got {final_spp}")
    shot = Path(shot)
    if not shot.is_file():
        raise FileNotFoundError(f"{shot}: no such shot")
    result = {"qualities": {}}
    t0 = time.perf_counter()
    for q in qualities:
        result["qualities"][q] = measure(shot, frames, q, width=width, height=height,
                                         spp=final_spp if q == "final" else spp,
                                         texture_resolution=texture_resolution)
    result["motion_blur"] = None
    if motion_frames:
        if motion_frames == "auto":
            motion_frames = next(iter(result["qualities"].values()))["frames"][:3]
        result["motion_blur"] = measure_motion_blur(shot, motion_frames, samples=motion_samples, width=width,
                                                    height=height, spp=spp, texture_resolution=texture_resolution)
    wall = time.perf_counter() - t0
    some = next(iter(result["qualities"].values()))
    result["settings"] = {"shot": str(shot), "frames": some["frames"], "warmup_frame": some["warmup_frame"],
                          "width": some["width"], "height": some["height"],
                          "spp": {q: r["spp"] for q, r in result["qualities"].items()},
                          "final_spp": final_spp, "texture_resolution": texture_resolution,
                          "qualities": list(qualities), "wall_s": wall}
    if "preview" in result["qualities"]:
        m = result["qualities"]["preview"]["ms_per_frame"]
        share = sum(m[s] for s in OVERHEAD_STAGES) / m["total"]
        result["overhead"] = {"quality": "preview", "share": share, "goal": OVERHEAD_GOAL,
                              "met": share < OVERHEAD_GOAL}
    else:
        result["overhead"] = None
    result["machine"] = machine()
    out = sys.stdout if out is None else out
    if as_json:
        print(json.dumps(result), file=out)
    else:
        print(format_table(result), file=out)
    return result


def format_table(result: dict) -> str:
    """The human-readable report of a :func:`run` result."""
    s, m = result["settings"], result["machine"]
    frames = s["frames"]
    steady = ",".join(str(f) for f in frames[1:])
    lines = [f"facerender bench render: {s['shot']}, frames {frames[0]}-{frames[-1]} at {s['width']}x{s['height']} "
             f"(frame {s['warmup_frame']} is the warm-up; median of frames {steady}), ms per frame",
             f"machine: {m['cpu_model']}, {m['cores']} cores ({m['usable_cores']} usable), drjit threads "
             f"{m['drjit_threads']}, {m['mitsuba_variant']}, load {m['load_1min']} at the end", ""]
    head = (f"{'quality':<8} {'spp':>4} " + " ".join(f"{c:>8}" for c in (*STAGES, "other", "total"))
            + f" {'1st frame':>10} {'build s':>8}")
    lines += [head, "-" * len(head)]
    for q, r in result["qualities"].items():
        med = r["ms_per_frame"]
        lines.append(f"{q:<8} {r['spp']:>4} " + " ".join(f"{med[c]:>8.1f}" for c in (*STAGES, "other", "total"))
                     + f" {r['first_frame']['total']:>10.0f} {r['scene_build_ms'] / 1e3:>8.1f}")
    lines.append("")
    lines.append("rig: the batch's evaluate / frames (first call "
                 + ", ".join(f"{q} {r['rig_first_call_ms']:.0f} ms" for q, r in result["qualities"].items())
                 + ", in the 1st frame's total); other: AOV assembly, denoise, header, checksum")
    o = result["overhead"]
    if o:
        lines.append(f"overhead at preview: (rig + maps + update) / total = {100 * o['share']:.1f} % "
                     f"(goal < {100 * o['goal']:.0f} %): {'goal met' if o['met'] else 'goal not met'}")
    for q, r in result["qualities"].items():
        ok = r["kernels_compiled_after_first"] == 0 and r["kernels_new_after_first"] == 0
        lines.append(f"kernels compiled after frame 1 ({q}): {r['kernels_compiled_after_first']} "
                     f"(new to the process, disk cache included: {r['kernels_new_after_first']}; "
                     f"{r['kernels_launched_after_first']} launches after frame 1, "
                     f"{r['kernels_first_frame']} in frame 1 of which {r['kernels_first_frame_compiled']} compiled)"
                     + ("" if ok else "  <- should be 0"))
        for k in r["new_kernels"]:
            lines.append(f"    frame {k['frame']} {k['step']}: {k['hash']} size {k['size']} ops "
                         f"{k['operation_count']} ({k['cache']}) {k['ir_difference']}")
    mb = result.get("motion_blur")
    if mb:
        o, c = mb["open"], mb["closed"]
        ok = mb["kernels_compiled_after_first"] == 0 and mb["kernels_new_after_first"] == 0
        lines += ["", f"motion blur at preview, frames {mb['frames'][0]}-{mb['frames'][-1]} (median after the "
                      f"warm-up), whole frames (rig, passes, EXR), shutter {mb['shutter'][0]:g}.."
                      f"{mb['shutter'][1]:g} time codes:",
                  f"  shutter open, {o['passes']} sub-frames of {'/'.join(map(str, sorted(set(o['pass_spp']))))} spp "
                  f"({o['spp']} in all): {o['ms_per_frame']:.0f} ms; shutter closed, {c['spp']} spp: "
                  f"{c['ms_per_frame']:.0f} ms; open / closed = {mb['ratio']:.2f}x",
                  f"  kernels compiled after frame 1 (motion blur): {mb['kernels_compiled_after_first']} (new to the "
                  f"process: {mb['kernels_new_after_first']}; {mb['kernels_launched_after_first']} launches; "
                  "the two shutters alternate frame by frame)" + ("" if ok else "  <- should be 0")]
    lines.append(f"wall {s['wall_s']:.0f} s")
    return "\n".join(lines)


def main(argv=None) -> int:
    """``facerender bench render [--shot PATH] [--frames 2-5] [--width W --height H --spp N]
    [--qualities preview,final] [--final-spp 16] [--texture-resolution R] [--json]``."""
    parser = argparse.ArgumentParser(prog="facerender bench render", description=__doc__.split("\n")[0])
    parser.add_argument("--json", action="store_true", help="print exactly one JSON object")
    parser.add_argument("--shot", default=str(DEFAULT_SHOT), help="the shot (default scenes/default.usda)")
    parser.add_argument("--frames", default=DEFAULT_FRAMES,
                        help=f"frames to render, the first is the warm-up (default {DEFAULT_FRAMES})")
    parser.add_argument("--width", type=int, help="image width (default: the shot's)")
    parser.add_argument("--height", type=int, help="image height (default: the shot's)")
    parser.add_argument("--spp", type=int, help="samples per pixel at preview (default: the shot's)")
    parser.add_argument("--final-spp", type=int, default=DEFAULT_FINAL_SPP,
                        help=f"samples per pixel at final (default {DEFAULT_FINAL_SPP})")
    parser.add_argument("--qualities", default=",".join(DEFAULT_QUALITIES),
                        help="comma-separated presets (default preview,final)")
    parser.add_argument("--texture-resolution", type=int, metavar="TEXELS",
                        help="texels per side of the skin maps (default: the material's)")
    parser.add_argument("--motion-frames", default=DEFAULT_MOTION_FRAMES,
                        help="frames of the motion-blur comparison, the first the warm-up ('' to skip; default: "
                             "the first three of --frames)")
    parser.add_argument("--motion-samples", type=int, default=DEFAULT_MOTION_SAMPLES,
                        help=f"sub-frame passes of the blurred frames (default {DEFAULT_MOTION_SAMPLES})")
    args = parser.parse_args(argv)
    from pipeline.shot.data import ShotError

    try:
        run(args.shot, args.frames, [q.strip() for q in args.qualities.split(",") if q.strip()],
            width=args.width, height=args.height, spp=args.spp, final_spp=args.final_spp,
            texture_resolution=args.texture_resolution, motion_frames=args.motion_frames or None,
            motion_samples=args.motion_samples, as_json=args.json)
    except (FileNotFoundError, ValueError, ShotError) as err:
        print(f"facerender bench render: {err}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
