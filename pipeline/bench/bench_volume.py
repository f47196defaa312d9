"""``facerender bench volume``: what colouring the final skin's volume by the maps costs,
beside Mitsuba's own ``homogeneous`` medium (one colour per skin tone), from one run.

The workload: one frame of a shot (default: frame 16 of ``scenes/default.usda``, a
smile) at ``final`` quality, built twice through :func:`pipeline.scene.build.build_scene`,
once per ``skin_medium`` (``maps``, the renderer's own: :mod:`shading.skin_volume`;
``homogeneous``).
Both are moved to the frame by ``set_frame`` and rendered (the beauty only, the same
seed) in alternation, ``--repeats`` times each after a warm-up; medians are printed
with their ratio. Also printed: the time ``set_frame`` spends building the volume's
grid (inside its ``maps`` figure), and the mean colour of the covered pixels of each,
which agree as far as the maps average to the tone.

    facerender bench volume [--shot scenes/default.usda] [--frame 16] [--width 256 --height 256]
                            [--spp 16] [--repeats 3] [--json]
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
from rig.backend import dr

REPO = Path(__file__).resolve().parents[2]
DEFAULT_SHOT = REPO / "scenes" / "default.usda"


def run(shot=DEFAULT_SHOT, frame: int = 16, width: int = 256, height: int = 256, spp: int = 16,
        repeats: int = 3, texture_resolution: int | None = None) -> dict:
    """The figures (see the module docstring) as a dict; ``texture_resolution``: the skin maps'
    texels per side (None: the preset's, 4096² for the face at final)."""
    import mitsuba as mi

    from pipeline.bench.bench_render import machine
    from pipeline.render.frame_loop import RenderOptions, ShotRenderer
    from pipeline.scene.build import build_scene

    if repeats < 1 or spp < 1 or width < 1 or height < 1:
        raise ValueError("--repeats, --spp, --width and --height must be at least 1")
    renderer = ShotRenderer(shot, RenderOptions(width=width, height=height, spp=spp, quality="final",
                                                texture_resolution=texture_resolution, progress=False))
    shot_ = renderer.shot
    if not shot_.frame_start <= frame <= shot_.frame_end:
        raise ValueError(f"--frame {frame} is outside the shot's range {shot_.frame_start}-{shot_.frame_end}")
    renderer._ensure_scene()  # the renderer's own scene: skin_medium="maps"
    rig_ = renderer._rig
    geometry = rig_.evaluate(np.array([frame], np.float64), space="world")
    handles = {"maps": renderer._handle, "homogeneous": build_scene(shot_, rig_, texture_resolution, skin_medium="homogeneous")}
    grid_ms = {}
    for kind, handle in handles.items():
        handle.set_frame(geometry, 0, frame - shot_.frame_start)
        handle.set_frame(geometry, 0, frame - shot_.frame_start)  # the second is the steady one
        grid_ms[kind] = 1e3 * handle.timings["maps"]

    def render(kind):
        t0 = time.perf_counter()
        image = mi.render(handles[kind].scene, seed=1, spp=spp)
        dr.eval(image)
        dr.sync_thread()
        return time.perf_counter() - t0, np.asarray(image)

    seconds = {kind: [] for kind in handles}
    colour = {}
    for kind in handles:  # warm-up: the first render of each compiles its kernels
        render(kind)
    for _ in range(repeats):
        for kind in handles:
            s, image = render(kind)
            seconds[kind].append(s)
            covered = image[..., 3] > 0.99
            colour[kind] = image[covered][:, :3].mean(axis=0).tolist()
    ms = {kind: 1e3 * statistics.median(v) for kind, v in seconds.items()}
    return {"shot": str(shot), "frame": frame, "width": width, "height": height, "spp": spp, "repeats": repeats,
            "render_ms": ms, "render_ratio_maps_to_homogeneous": ms["maps"] / ms["homogeneous"],
            "set_frame_maps_ms": grid_ms, "mean_colour": colour,
            "colour_ratio_maps_to_homogeneous": (np.asarray(colour["maps"]) / np.asarray(colour["homogeneous"]))
            .tolist(), "machine": machine()}


def format_report(r: dict) -> str:
    m = r["machine"]
    lines = [f"facerender bench volume: {r['shot']}, frame {r['frame']} at {r['width']}x{r['height']}, "
             f"{r['spp']} spp, final, beauty only; median of {r['repeats']}",
             f"machine: {m['cpu_model']}, {m['usable_cores']} cores, {m['mitsuba_variant']}, "
             f"load {m['load_1min']} at the end",
             f"render, skin volume coloured by the maps (facerender_skin_volume): {r['render_ms']['maps']:8.1f} ms",
             f"render, one colour per tone (Mitsuba homogeneous):                  "
             f"{r['render_ms']['homogeneous']:8.1f} ms",
             f"ratio maps / homogeneous: {r['render_ratio_maps_to_homogeneous']:.3f}x",
             f"set_frame maps step: {r['set_frame_maps_ms']['maps']:.1f} ms with the volume grid, "
             f"{r['set_frame_maps_ms']['homogeneous']:.1f} ms without",
             "mean colour of covered pixels: maps " + " ".join(f"{v:.4f}" for v in r["mean_colour"]["maps"])
             + ", homogeneous " + " ".join(f"{v:.4f}" for v in r["mean_colour"]["homogeneous"])
             + " (ratio " + " ".join(f"{v:.3f}" for v in r["colour_ratio_maps_to_homogeneous"]) + ")"]
    return "\n".join(lines)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="facerender bench volume", description=__doc__.split("\n\n")[0])
    p.add_argument("--shot", default=str(DEFAULT_SHOT))
    p.add_argument("--frame", type=int, default=16)
    p.add_argument("--width", type=int, default=256)
    p.add_argument("--height", type=int, default=256)
    p.add_argument("--spp", type=int, default=16)
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--texture-resolution", type=int, default=None,
                   help="skin maps' texels per side (default: the preset's)")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    args = p.parse_args(argv)
    try:
        result = run(Path(args.shot), args.frame, args.width, args.height, args.spp, args.repeats,
                     args.texture_resolution)
    except (ValueError, FileNotFoundError) as exc:
        print(f"facerender bench volume: {exc}", file=sys.stderr)
        return 2
    print(json.dumps(result) if args.json else format_report(result))
    return 0


if __name__ == "__main__":
    sys.exit(main())
