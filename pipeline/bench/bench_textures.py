"""``facerender bench textures``: what the skin maps' resolution costs a sample.

One scene of the default shot's frame 1 (the current sampling recipe) is built with the
face's maps at the largest resolution asked; the smaller ones are those maps box-averaged
down (the cost of a lookup depends on the texture's size, not its content), swapped in
through ``mi.traverse``. Each resolution then renders in turns with the others
(:func:`pipeline.bench.bench_convergence.interleaved_costs`: per round, every resolution at
``--spp`` then at 1 sample, the order reversed each round, a round's cost the difference),
so the machine's load falls on all of them alike; the report gives each one's ns per sample
per pixel, the median over the rounds, and its ratio to the smallest resolution's.

    facerender bench textures [--quality final] [--resolutions 4096,1024,16] [--size 64]
                              [--spp 64] [--rounds 5] [--json]
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

import rig.backend  # noqa: F401  (libLLVM before drjit)
from pipeline.bench.bench_convergence import DEFAULT_SHOT, _frame_scene, _timed, interleaved_costs
from pipeline.bench.bench_render import machine


def skin_map_keys(handle) -> list[str]:
    """The parameter keys of the skin groups' bitmaps (albedo, roughness, normal map)."""
    return sorted({key for part in handle.parts if part.skin is not None for key in part.map_keys.values()})


def box_down(texels: np.ndarray, resolution: int) -> np.ndarray:
    """(R, R, C) float32 averaged over blocks down to (resolution, resolution, C); R a multiple of it."""
    r, _, c = texels.shape
    if r % resolution:
        raise ValueError(f"maps of {r}² cannot be box-averaged to {resolution}²")
    f = r // resolution
    return np.ascontiguousarray(texels.reshape(resolution, f, resolution, f, c).mean(axis=(1, 3)), np.float32)


def map_sets(handle, resolutions) -> dict[int, dict]:
    """resolution -> {key: TensorXf}: the built maps for the largest, box-averaged for the others."""
    import mitsuba as mi

    keys = skin_map_keys(handle)
    built = {key: handle.params[key] for key in keys}
    full = max(resolutions)
    sets = {}
    for res in resolutions:
        if res == full:
            sets[res] = built
        else:
            sets[res] = {key: mi.TensorXf(box_down(np.array(value, np.float32), res)) for key, value in built.items()}
    return sets


def run(quality: str = "final", resolutions=(4096, 1024, 16), size: int = 64, spp: int = 64, rounds: int = 5,
        as_json: bool = False, shot=DEFAULT_SHOT) -> dict:
    """Build, time each resolution in turns, print a table or one JSON object; return the figures."""
    from pipeline.scene.sampling import CURRENT

    t0 = time.perf_counter()
    resolutions = sorted({int(r) for r in resolutions}, reverse=True)
    _, handle = _frame_scene(Path(shot), quality, CURRENT, size, max(resolutions))
    sets = map_sets(handle, resolutions)
    shapes = {res: {k: list(v.shape) for k, v in maps.items()} for res, maps in sets.items()}
    current = [None]

    def use(res):
        if current[0] != res:
            for key, value in sets[res].items():
                handle.params[key] = value
            handle.params.update()
            current[0] = res

    def renderer(res):
        def render(n, seed):
            use(res)
            return _timed(handle.render_beauty, seed, n)[1]
        return render

    renderers = {f"{res}²": renderer(res) for res in resolutions}
    for render in renderers.values():  # warm-up: each resolution's kernels
        render(1, 7)
        render(spp, 8)
    timing = interleaved_costs(renderers, spp, rounds, size * size)
    smallest = timing["ns_per_sample_per_pixel"][f"{min(resolutions)}²"]
    result = {"quality": quality, "size": size, "spp": spp, "resolutions": resolutions, "timing": timing,
              "map_shapes": {str(k): v for k, v in shapes.items()},
              "bitmap": _bitmap_description(handle),
              "ratio_to_smallest": {name: (ns / smallest if ns and smallest else None)
                                    for name, ns in timing["ns_per_sample_per_pixel"].items()},
              "wall_s": time.perf_counter() - t0, "machine": machine()}
    if as_json:
        print(json.dumps(result))
    else:
        loads = [r["load_1min"] for r in timing["rounds"]]
        print(f"facerender bench textures: {quality}, {size}x{size}, {rounds} rounds at {spp} spp, load "
              f"{min(loads)}-{max(loads)}; the face's maps: {result['bitmap']}")
        for name, ns in timing["ns_per_sample_per_pixel"].items():
            per_round = ", ".join(f"{r[name]:.0f}" if r[name] is not None else "-" for r in timing["rounds"])
            ratio = result["ratio_to_smallest"][name]
            print(f"  {name:>6}: {ns:.0f} ns/spp/px ({ratio:.2f}x the {min(resolutions)}² maps'; rounds {per_round})")
        print(f"wall {result['wall_s']:.0f} s")
    return result


def _bitmap_description(handle) -> str:
    """The first skin map's bitmap as Mitsuba describes itself (its filter and wrap modes, size)."""
    for key in skin_map_keys(handle)[:1]:
        node = handle.params.properties[key][2]
        return " ".join(str(node).split())
    return "no skin maps"


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="facerender bench textures", description=__doc__.split("\n")[0])
    parser.add_argument("--quality", default="final")
    parser.add_argument("--resolutions", default="4096,1024,16")
    parser.add_argument("--size", type=int, default=64)
    parser.add_argument("--spp", type=int, default=64)
    parser.add_argument("--rounds", type=int, default=5)
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args(argv)
    try:
        run(args.quality, [int(r) for r in args.resolutions.split(",")], args.size, args.spp, args.rounds, args.json)
    except (FileNotFoundError, ValueError) as err:
        print(f"facerender bench textures: {err}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
