"""``facerender bench denoise``: which denoiser set-up brings a frame closest to its reference.

The frame and the reference are ``facerender bench convergence``'s (the default shot's
frame 1, the current sampling recipe; ``--frames`` reads the reference and the character
mask that ``bench convergence --images DIR`` saved, so no reference is rendered twice). The
beauty is rendered at ``--spp`` (and the higher ``--base-spp``), with the bench's seed, and
denoised by OIDN (:mod:`pipeline.scene.denoise`) in each of the variants below; every
variant's FLIP (LDR-FLIP through the sRGB view over the character, as the convergence
bench's) and relative RMSE of the luminance against the reference is printed beside the
raw frame's, all from one run:

- the guides (albedo, shading normal) at 16 (the pipeline's), 64 and 256 spp;
- guides that **look through** the see-through layers (the eye occlusion, eye blend,
  lacrimal and tear film, the cornea, lash cards where transparent) to the first surface
  behind them (:func:`look_through_guides`), instead of Mitsuba's first hit;
- OIDN's ``cleanAux`` with high-spp guides, and guides **prefiltered** by OIDN itself (its
  recommended two-pass mode, :func:`pipeline.scene.denoise.prefilter_guides`), then
  ``cleanAux``;
- LDR input (the sRGB-encoded frame, OIDN's ``srgb``) against HDR;
- no guides;
- a higher base spp.

``--seeds N`` renders every variant N times with seeds of their own and gives the means
(and each seed's figures in the JSON): the differences between variants are small.

``--crops DIR`` writes side-by-side crops (reference, raw, each variant) of the forehead,
a cheek, the eyes and the brows, enlarged, for judging by eye.

    facerender bench denoise --frames DIR/convergence_final_frames.npz [--quality final]
                             [--size 96] [--texture-resolution 1024] [--spp 64] [--crops DIR] [--json]
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

import rig.backend  # noqa: F401  (libLLVM before drjit)
from pipeline.bench.bench_convergence import (DEFAULT_SHOT, Reference, _frame_scene, character_mask, flip_error,
                                              luminance)

DENOISE_SEED = 99  # bench convergence's denoised frame's seed: the same raw frame
LOOK_THROUGH_LAYERS = 8  # see-through layers a guide ray passes at most (eye: occlusion, tear film, cornea, …)


# --------------------------------------------------------------------------
# Guides that look through the see-through layers
# --------------------------------------------------------------------------

def see_through_shapes(handle) -> np.ndarray:
    """(max registry id + 1,) uint32: 1 for the shapes whose material is a see-through layer
    (opacity below opaque, an opacity primvar or map: masks and the cornea/tear-film blends);
    the skin (whose final boundary is index-matched, not see-through) and opaque parts 0."""
    from shading.materials import OPAQUE_ABOVE

    table = np.zeros(max(handle._shape_ids.values(), default=0) + 1, np.uint32)
    for part in handle.parts:
        material = handle.shot.materials.get(part.material)
        if material is None or part.skin is not None:
            continue
        if material.opacity < OPAQUE_ABOVE or material.opacity_primvar or "opacity" in material.textures:
            table[handle._shape_ids[part.key]] = 1
    return table


def look_through_guides(handle, seed: int, spp: int) -> dict[str, np.ndarray]:
    """{"albedo", "N"} (H, W, 3) float32 like :meth:`SceneHandle.render_guides`, but a camera
    ray that meets a see-through layer goes on where the layer's BSDF lets it: through (its
    null or delta-reflection lobe: straight on) or refracted (delta transmission: the cornea,
    so the iris lands where the beauty shows it), up to :data:`LOOK_THROUGH_LAYERS` layers;
    the albedo (``eval_diffuse_reflectance``) and shading normal are the first surface that
    the BSDF's sample does not pass. Camera rays as the beauty's (box filter, the lens)."""
    import drjit as dr
    import mitsuba as mi

    scene = handle.scene
    sensor = scene.sensors()[0]
    w, h = (int(v) for v in sensor.film().crop_size())
    n = w * h * spp
    sampler = sensor.sampler().clone()
    sampler.set_sample_count(spp)
    sampler.set_samples_per_wavefront(spp)
    sampler.seed(seed, n)
    idx = dr.arange(mi.UInt32, n)
    pixel = idx // spp
    pos = mi.Vector2f(mi.Float(pixel % w), mi.Float(pixel // w)) + sampler.next_2d()
    ray, _ = sensor.sample_ray(sensor.shutter_open(), 0.5, pos / mi.ScalarVector2f(w, h), sampler.next_2d())
    table = mi.UInt32(see_through_shapes(handle))
    albedo, normal = mi.Color3f(0.0), mi.Vector3f(0.0)
    active = mi.Bool(True)
    ctx = mi.BSDFContext()
    passing = mi.UInt32(+(mi.BSDFFlags.Null | mi.BSDFFlags.DeltaReflection | mi.BSDFFlags.DeltaTransmission))
    for _ in range(LOOK_THROUGH_LAYERS + 1):
        si = scene.ray_intersect(ray, active)
        active &= si.is_valid()
        shape = dr.reinterpret_array(mi.UInt32, si.shape)
        layer = active & (dr.gather(mi.UInt32, table, shape, active & (shape < dr.width(table))) == 1)
        bsdf = si.bsdf(ray)
        bs, _ = bsdf.sample(ctx, si, sampler.next_1d(), sampler.next_2d(), layer)
        passes = layer & ((bs.sampled_type & passing) != 0)
        stop = active & ~passes
        albedo[stop] = bsdf.eval_diffuse_reflectance(si, stop)
        normal[stop] = si.sh_frame.n
        refract = passes & ((bs.sampled_type & mi.UInt32(+mi.BSDFFlags.DeltaTransmission)) != 0)
        ray = si.spawn_ray(dr.select(refract, si.to_world(bs.wo), ray.d))
        active &= passes
    out = {}
    for name, value in (("albedo", albedo), ("N", normal)):
        arr = np.array(value, np.float32).reshape(3, h, w, spp) if np.array(value).shape[0] == 3 \
            else np.array(value, np.float32).reshape(h, w, spp, 3).transpose(3, 0, 1, 2)
        out[name] = np.ascontiguousarray(arr.mean(axis=-1).transpose(1, 2, 0))
    return out


# --------------------------------------------------------------------------
# The study
# --------------------------------------------------------------------------

def relative_rmse(reference: np.ndarray, image: np.ndarray, mask: np.ndarray, reference_noise: float = 0.0) -> float:
    """Relative RMSE of the luminance over ``mask`` against ``reference``, less the
    reference's own relative noise (E|x − r|² = E|x − truth|² + σ²(r), x and r independent)."""
    ref = luminance(reference)[mask]
    mse = np.mean((luminance(image)[mask] - ref) ** 2) - (reference_noise * ref.mean()) ** 2
    return float(np.sqrt(max(mse, 0.0)) / ref.mean())


def _ldr_denoise(beauty, albedo, normal, clean_aux=False):
    """OIDN in LDR mode on the sRGB-encoded frame, decoded back to linear."""
    import colour

    from pipeline.scene.denoise import denoise

    encoded = colour.cctf_encoding(np.clip(beauty, 0.0, 1.0), function="sRGB").astype(np.float32)
    out = denoise(encoded, albedo, normal, clean_aux=clean_aux, hdr=False, srgb=True)
    return colour.cctf_decoding(np.clip(out, 0.0, 1.0), function="sRGB").astype(np.float32)


def variants(handle, spp: int, base_spp: int, seed: int = DENOISE_SEED) -> dict:
    """name -> (H, W, 3) linear frame: the raw frames and each denoised variant (module docstring),
    all rendered with ``seed``."""
    from pipeline.scene.denoise import denoise, prefilter_guides

    raw = np.maximum(handle.render_beauty(seed, spp)[..., :3], 0.0)
    guides = {n: handle.render_guides(seed, n, ("albedo", "N")) for n in (16, 64, 256)}
    through = {n: look_through_guides(handle, seed, n) for n in (16, 64)}
    pre = prefilter_guides(guides[16]["albedo"], guides[16]["N"])
    out = {f"raw {spp} spp": raw,
           "OIDN, no guides": denoise(raw),
           "OIDN, guides 16 spp": denoise(raw, guides[16]["albedo"], guides[16]["N"]),
           "OIDN, guides 64 spp": denoise(raw, guides[64]["albedo"], guides[64]["N"]),
           "OIDN, guides 256 spp": denoise(raw, guides[256]["albedo"], guides[256]["N"]),
           "OIDN, guides 256 spp, cleanAux": denoise(raw, guides[256]["albedo"], guides[256]["N"], clean_aux=True),
           "OIDN, guides 16 spp prefiltered, cleanAux (pipeline)": denoise(raw, *pre, clean_aux=True),
           "OIDN, look-through guides 16 spp": denoise(raw, through[16]["albedo"], through[16]["N"]),
           "OIDN, look-through guides 64 spp": denoise(raw, through[64]["albedo"], through[64]["N"]),
           "OIDN, look-through 16 prefiltered, cleanAux": denoise(raw, *prefilter_guides(through[16]["albedo"],
                                                                                         through[16]["N"]),
                                                                 clean_aux=True),
           "OIDN LDR (sRGB), guides 16 spp": _ldr_denoise(raw, guides[16]["albedo"], guides[16]["N"])}
    if base_spp:
        base = np.maximum(handle.render_beauty(seed, base_spp)[..., :3], 0.0)
        out[f"raw {base_spp} spp"] = base
        out[f"OIDN at {base_spp} spp, guides 16 spp prefiltered"] = denoise(base, guides[16]["albedo"], guides[16]["N"],
                                                                             prefilter=True)
    return out, {"guides 16": guides[16], "look-through 16": through[16]}


def crop_pick(spp: int, base_spp: int) -> list[str]:
    """The columns of denoise_main.png: the raw frames and the variants worth comparing by eye."""
    picks = [f"raw {spp} spp", "OIDN, guides 16 spp", "OIDN, guides 16 spp prefiltered, cleanAux (pipeline)",
             "OIDN, guides 256 spp, cleanAux",
             "OIDN, look-through 16 prefiltered, cleanAux", "OIDN LDR (sRGB), guides 16 spp"]
    return picks + ([f"raw {base_spp} spp", f"OIDN at {base_spp} spp, guides 16 spp prefiltered"] if base_spp else [])


# --------------------------------------------------------------------------
# Crops for the eye
# --------------------------------------------------------------------------

# The default shot's frontal framing, as fractions of the frame (rows, columns): where the
# forehead, the brows, the eyes and a cheek lie in its frame 1.
FACE_REGIONS = {"forehead": ((0.15, 0.27), (0.33, 0.67)), "brows": ((0.27, 0.345), (0.29, 0.71)),
                "eyes": ((0.345, 0.43), (0.31, 0.69)), "cheek": ((0.44, 0.58), (0.27, 0.44))}


def face_regions(shape) -> dict[str, tuple[slice, slice]]:
    """Boxes (rows, columns) of :data:`FACE_REGIONS` in a frame of ``shape`` (H, W, …)."""
    h, w = shape[:2]
    return {name: (slice(int(r0 * h), int(r1 * h)), slice(int(c0 * w), int(c1 * w)))
            for name, ((r0, r1), (c0, c1)) in FACE_REGIONS.items()}


def write_crops(path: Path, reference: np.ndarray, frames: dict, zoom: int = 4, pick=None) -> str:
    """One PNG (display view, ``zoom``× nearest): a row per face region, the reference then
    each frame of ``frames`` (``pick``: the names to show, default all) left to right, grey
    gaps between; ``path`` with ``.txt`` beside it names the columns."""
    from pipeline.output.image_io import write_png
    from shading.colour import linear_to_display

    path.parent.mkdir(parents=True, exist_ok=True)
    names = ["reference", *(pick or frames)]
    images = {"reference": reference[..., :3], **frames}
    rows = []
    for rs, cs in face_regions(reference.shape).values():
        tiles = []
        for name in names:
            tile = linear_to_display(np.maximum(images[name][rs, cs, :3], 0.0).astype(np.float32))
            tile = np.repeat(np.repeat(tile, zoom, axis=0), zoom, axis=1)
            tiles += [tile, np.full((tile.shape[0], 3, 3), 128, np.uint8)]
        rows.append(np.concatenate(tiles[:-1], axis=1))
    width = max(r.shape[1] for r in rows)
    rows = [np.pad(r, ((0, 3), (0, width - r.shape[1]), (0, 0)), constant_values=128) for r in rows]
    write_png(path, np.concatenate(rows, axis=0))
    path.with_suffix(".txt").write_text("rows: " + ", ".join(FACE_REGIONS) + "; columns: " + " | ".join(names) + "\n")
    return str(path)


def _mean(values):
    values = [v for v in values if v is not None]
    return float(np.mean(values)) if values else None


def run(frames_path: str | None, quality: str = "final", size: int = 96, texture_resolution=None, spp: int = 64,
        base_spp: int = 144, reference_spp: int = 576, crops: str | None = None, as_json: bool = False,
        shot=DEFAULT_SHOT, seeds: int = 1) -> dict:
    """Render, denoise each way, compare with the reference; print a table or one JSON object."""
    from pipeline.scene.sampling import CURRENT

    t0 = time.perf_counter()
    _, handle = _frame_scene(Path(shot), quality, CURRENT, size, texture_resolution)
    if frames_path:
        saved = np.load(frames_path)
        reference, mask, reference_noise = saved["reference"], saved["mask"], float(saved["reference_noise"])
        if reference.shape[:2] != (size, size) or str(saved["quality"]) != quality:
            raise ValueError(f"{frames_path}: a {saved['quality']} reference of {reference.shape[1]}x"
                             f"{reference.shape[0]}, not {quality} at {size}x{size}")
    else:  # two halves with bench convergence's seeds
        mask = character_mask(handle)
        ref = Reference(handle.render_beauty(10 ** 7 + 1, reference_spp), handle.render_beauty(10 ** 7 + 2,
                                                                                                reference_spp), mask)
        reference, reference_noise = ref.image, ref.noise
    per_seed = {}
    for k in range(seeds):  # the first seed is bench convergence's denoised frame's
        frames, g = variants(handle, spp, base_spp, DENOISE_SEED + k)
        guides = g if k == 0 else guides
        crop_frames = frames if k == 0 else crop_frames
        for name, img in frames.items():
            per_seed.setdefault(name, []).append((flip_error(reference, img, mask),
                                                  relative_rmse(reference, img, mask, reference_noise)))
    frames = crop_frames
    rows = [{"variant": name, "flip": _mean([f for f, _ in v]), "rel_rmse": _mean([e for _, e in v]),
             "flip_by_seed": [f for f, _ in v], "rel_rmse_by_seed": [e for _, e in v]} for name, v in per_seed.items()]
    result = {"quality": quality, "size": size, "texture_resolution": texture_resolution, "spp": spp, "seeds": seeds,
              "reference": frames_path or f"2 x {reference_spp} spp", "reference_noise": reference_noise, "rows": rows,
              "wall_s": time.perf_counter() - t0, "crops": []}
    if crops:
        crops = Path(crops)
        result["crops"] = [write_crops(crops / "denoise_all.png", reference, frames),
                           write_crops(crops / "denoise_main.png", reference, frames, pick=crop_pick(spp, base_spp)),
                           write_crops(crops / "denoise_guides.png", guides["guides 16"]["albedo"],
                                       {"look-through albedo": guides["look-through 16"]["albedo"],
                                        "N": 0.5 + 0.5 * guides["guides 16"]["N"],
                                        "look-through N": 0.5 + 0.5 * guides["look-through 16"]["N"]})]
    if as_json:
        print(json.dumps(result))
    else:
        print(f"facerender bench denoise: {quality} {size}x{size}, reference {result['reference']}, "
              f"means over {seeds} seed(s)")
        for r in rows:
            flip = f"{r['flip']:.4f}" if r["flip"] is not None else "-"
            print(f"  {r['variant']:<48} FLIP {flip}  rel. RMSE {r['rel_rmse']:.4f}")
        print("(rel. RMSE: of the luminance over the character, the reference's own noise "
              f"{reference_noise:.4f} taken out)")
        print(f"wall {result['wall_s']:.0f} s")
    return result


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="facerender bench denoise", description=__doc__.split("\n")[0])
    parser.add_argument("--frames", help="bench convergence's convergence_<quality>_frames.npz (its reference)")
    parser.add_argument("--quality", default="final")
    parser.add_argument("--size", type=int, default=96)
    parser.add_argument("--texture-resolution", type=int)
    parser.add_argument("--spp", type=int, default=64)
    parser.add_argument("--base-spp", type=int, default=144, help="the higher base spp (0: none)")
    parser.add_argument("--reference-spp", type=int, default=576, help="each half, without --frames")
    parser.add_argument("--seeds", type=int, default=1, help="frames per variant, each with its own seed (means)")
    parser.add_argument("--crops", metavar="DIR")
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args(argv)
    try:
        run(args.frames, args.quality, args.size, args.texture_resolution, args.spp, args.base_spp,
            args.reference_spp, args.crops, args.json, seeds=args.seeds)
    except (FileNotFoundError, ValueError) as err:
        print(f"facerender bench denoise: {err}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
