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
    facerender bench denoise --clean-reference DIR [--raw-spp 1024] [--reference-frames 4] [--size 128]
                             [--texture-resolution 1024] [--spp 64] [--more-spp N] [--seeds 3] [--crops DIR] [--json]

``--clean-reference DIR`` runs the study the issue asks for instead (:func:`clean_reference_study`):
is ``final`` at 64 spp denoised as close to a clean reference (``--reference-frames`` raw frames
of ``--raw-spp`` each, kept in DIR so a stopped run loses none) as a raw 1024-spp frame of
another seed is, and how far from that raw frame, beside the floor: raw 1024-spp frames of
different seeds against each other.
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
                                              flip_map, luminance)

from pipeline.scene.guides import LOOK_THROUGH_SPP, look_through_guides

DENOISE_SEED = 99  # bench convergence's denoised frame's seed: the same raw frame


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
           "OIDN, guides 16 spp prefiltered, cleanAux (pipeline until now)": denoise(raw, *pre, clean_aux=True),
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
    picks = [f"raw {spp} spp", "OIDN, guides 16 spp", "OIDN, guides 16 spp prefiltered, cleanAux (pipeline until now)",
             "OIDN, guides 256 spp, cleanAux",
             "OIDN, look-through 16 prefiltered, cleanAux", "OIDN LDR (sRGB), guides 16 spp"]
    return picks + ([f"raw {base_spp} spp", f"OIDN at {base_spp} spp, guides 16 spp prefiltered"] if base_spp else [])


# --------------------------------------------------------------------------
# Crops for the eye
# --------------------------------------------------------------------------

# The default shot's frontal framing, as fractions of the frame (rows, columns): where the
# forehead, the brows, the eyes, a cheek and the lips lie in its frame 1.
FACE_REGIONS = {"forehead": ((0.15, 0.27), (0.33, 0.67)), "brows": ((0.27, 0.345), (0.29, 0.71)),
                "eyes": ((0.345, 0.43), (0.31, 0.69)), "cheek": ((0.44, 0.58), (0.27, 0.44)),
                "lips": ((0.58, 0.68), (0.38, 0.62))}


def face_regions(shape) -> dict[str, tuple[slice, slice]]:
    """Boxes (rows, columns) of :data:`FACE_REGIONS` in a frame of ``shape`` (H, W, …)."""
    h, w = shape[:2]
    return {name: (slice(int(r0 * h), int(r1 * h)), slice(int(c0 * w), int(c1 * w)))
            for name, ((r0, r1), (c0, c1)) in FACE_REGIONS.items()}


def write_crops(path: Path, reference: np.ndarray, frames: dict, zoom: int = 4, pick=None,
                reference_last: bool = False) -> str:
    """One PNG (display view, ``zoom``× nearest): a row per face region, the reference then
    each frame of ``frames`` (``pick``: the names to show, default all) left to right (the
    reference last with ``reference_last``), grey gaps between; ``path`` with ``.txt``
    beside it names the columns."""
    from pipeline.output.image_io import write_png
    from shading.colour import linear_to_display

    path.parent.mkdir(parents=True, exist_ok=True)
    names = [*(pick or frames), "reference"] if reference_last else ["reference", *(pick or frames)]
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


# --------------------------------------------------------------------------
# Against a clean reference: is 64 spp denoised as close as 1024 spp raw?
# --------------------------------------------------------------------------

def oidn_auto_exposure(beauty: np.ndarray) -> float:
    """The input scale OIDN's HDR filter picks for ``beauty`` when none is given (its
    auto-exposure, as OIDN 2 documents and computes it): the image in bins of up to 16 × 16
    pixels, each bin's mean luminance; 0.18 over 2 to the mean log2 of the bins brighter
    than 1e-8 (1 when none is)."""
    h, w = beauty.shape[:2]
    lum = np.asarray(beauty[..., :3], np.float64) @ np.array([0.212671, 0.715160, 0.072169])
    rows, cols = -(-h // 16), -(-w // 16)
    logs = []
    for i in range(rows):
        for j in range(cols):
            r0, r1 = i * h // rows, (i + 1) * h // rows
            c0, c1 = j * w // cols, (j + 1) * w // cols
            mean = lum[r0:r1, c0:c1].mean()
            if mean > 1e-8:
                logs.append(np.log2(mean))
    return float(0.18 / 2.0 ** np.mean(logs)) if logs else 1.0


BEFORE = "until now: 16-spp first-hit guides prefiltered, cleanAux"
PIPELINE = "pipeline: look-through guides 64 spp, cleanAux"  # the frame loop's at final (pipeline.scene.guides)
STUDY_CROP_VARIANTS = (BEFORE, PIPELINE, "look-through guides 16 spp prefiltered, cleanAux",
                       "look-through guides 16 spp, cleanAux, not prefiltered",
                       "look-through 16, normal prefiltered only, cleanAux")
RAW_MIX = (0.1, 0.2)  # shares of the raw frame mixed back into the denoised one (study_variants)


def recipe_seconds(handle, raw: np.ndarray, seed: int) -> dict:
    """Seconds of :data:`BEFORE`'s and :data:`PIPELINE`'s guide pass and OIDN passes on ``raw``
    (the beauty's render left out: the same for both), the one that goes first swapped by the
    seed's parity."""
    from pipeline.scene.denoise import denoise

    def before():
        g = handle.render_guides(seed, 16, ("albedo", "N"))
        denoise(raw, g["albedo"], g["N"], prefilter=True)

    def pipeline():
        g = look_through_guides(handle, seed, LOOK_THROUGH_SPP)
        denoise(raw, g["albedo"], g["N"], clean_aux=True)

    order = [("before", before), ("pipeline", pipeline)][:: 1 if seed % 2 else -1]
    out = {}
    for name, fn in order:
        t0 = time.perf_counter()
        fn()
        out[name] = time.perf_counter() - t0
    return out


def study_variants(handle, seed: int, spp: int, mask: np.ndarray, more_spp: int = 0) -> dict:
    """(frames, input scales, 16-spp guides) of ``seed``; frames: name -> (H, W, 3) linear: the
    raw ``spp`` frame, the pipeline's denoised frame at final (:data:`PIPELINE`: guides past
    the see-through layers, ``cleanAux``), the one before it (:data:`BEFORE`) and the variants
    A/B'd against them on the same raw frame (OIDN's input scale, the guides' spp, the
    normals' space, no guides, some of the raw frame mixed back); with ``more_spp``, the raw
    and the pipeline's denoised frame at that spp too."""
    from pipeline.scene.denoise import denoise, prefilter_guides

    t0 = time.perf_counter()
    raw = np.maximum(handle.render_beauty(seed, spp)[..., :3], 0.0)
    beauty_seconds = time.perf_counter() - t0
    g16 = handle.render_guides(seed, 16, ("albedo", "N"))
    g64 = handle.render_guides(seed, 64, ("albedo", "N"))
    through = look_through_guides(handle, seed, 16)
    through64 = look_through_guides(handle, seed, LOOK_THROUGH_SPP)
    _, through_n = prefilter_guides(through["albedo"], through["N"])
    auto = oidn_auto_exposure(raw)
    face_key = 0.18 / float(luminance(raw)[mask].mean())  # the character's mean at 0.18
    to_world = np.array(handle.scene.sensors()[0].world_transform().matrix, np.float64).reshape(4, 4)[:3, :3]
    camera_n = (g16["N"] @ (to_world / np.linalg.norm(to_world, axis=0))).astype(np.float32)  # R^T n, row-wise
    frames = {f"raw {spp} spp": raw,
            PIPELINE: denoise(raw, through64["albedo"], through64["N"], clean_aux=True),
            BEFORE: denoise(raw, g16["albedo"], g16["N"], prefilter=True),
            "16-spp guides noisy (preview's)": denoise(raw, g16["albedo"], g16["N"]),
            "64-spp guides prefiltered, cleanAux": denoise(raw, g64["albedo"], g64["N"], prefilter=True),
            "input scale x1/4 auto": denoise(raw, g16["albedo"], g16["N"], prefilter=True, input_scale=auto / 4),
            "input scale x4 auto": denoise(raw, g16["albedo"], g16["N"], prefilter=True, input_scale=auto * 4),
            "input scale: face at 0.18": denoise(raw, g16["albedo"], g16["N"], prefilter=True,
                                                 input_scale=face_key),
            "normals in camera space": denoise(raw, g16["albedo"], camera_n, prefilter=True),
            "look-through guides 16 spp prefiltered, cleanAux": denoise(raw, through["albedo"], through["N"],
                                                                        prefilter=True),
            "look-through guides 16 spp noisy": denoise(raw, through["albedo"], through["N"]),
            "look-through guides 16 spp, cleanAux, not prefiltered": denoise(raw, through["albedo"], through["N"],
                                                                             clean_aux=True),
            "look-through 16, normal prefiltered only, cleanAux": denoise(raw, through["albedo"], through_n,
                                                                          clean_aux=True),
            "no guides": denoise(raw)}
    pipeline = frames[PIPELINE]
    for share in RAW_MIX:  # a compositor's denoise mix: some of the raw frame's grain (and detail) back
        frames[f"pipeline, {100 * share:g} % raw mixed back"] = (1.0 - share) * pipeline + share * raw
    if more_spp:
        more = np.maximum(handle.render_beauty(seed, more_spp)[..., :3], 0.0)
        frames.update({f"raw {more_spp} spp": more,
                       f"{more_spp} spp, pipeline denoise": denoise(more, through64["albedo"], through64["N"],
                                                                    clean_aux=True)})
    seconds = {**recipe_seconds(handle, raw, seed), "beauty": beauty_seconds}
    return frames, {"auto": auto, "face_key": face_key, "seconds": seconds}, g16


MOTTLE_SIGMA = 3.0  # px: the Gaussian that keeps only an error's low frequencies (blotches, not grain)


def low_frequency_error(target: np.ndarray, image: np.ndarray, mask: np.ndarray, sigma: float = MOTTLE_SIGMA) -> float:
    """The RMSE over ``mask`` of the luminance difference blurred by a Gaussian of ``sigma``
    px, relative to the target's mean there: mottling (an error spread over several pixels)
    counts in full, pixel-to-pixel grain is mostly averaged out (white noise falls to about
    1 / (2 sigma sqrt(pi)), 0.09 at 3 px). The target's own noise is left in (it is white)."""
    blurred = _blurred_error(target, image, mask, sigma)  # normalised by the blurred mask: its edge not pulled to 0
    return float(np.sqrt(np.mean(blurred[mask] ** 2)) / luminance(target)[mask].mean())


def _blurred_error(target, image, mask, sigma: float = MOTTLE_SIGMA) -> np.ndarray:
    from scipy.ndimage import gaussian_filter

    diff = np.where(mask, luminance(image) - luminance(target), 0.0)
    return gaussian_filter(diff, sigma) / np.maximum(gaussian_filter(mask.astype(np.float64), sigma), 1e-6)


def mottle_kept(target, image, raw, mask) -> float:
    """The correlation over ``mask`` between ``image``'s low-frequency error against ``target``
    and that of the ``raw`` frame it was denoised from: near 1 where the denoiser kept the raw
    frame's blotches as they were, near 0 where it made its own or removed them."""
    a, b = _blurred_error(target, image, mask)[mask], _blurred_error(target, raw, mask)[mask]
    return float(np.corrcoef(a, b)[0, 1])


def _against(image, target, mask, target_noise) -> dict:
    flip = flip_map(target, image)
    regions = {} if flip is None else {name: float(flip[rs, cs][mask[rs, cs]].mean())
                                       for name, (rs, cs) in face_regions(mask.shape).items()}
    return {"flip": None if flip is None else float(flip[mask].mean()),
            "rel_rmse": relative_rmse(target, image, mask, target_noise),
            "low_freq": low_frequency_error(target, image, mask), "flip_regions": regions}


def clean_reference_study(frames_dir: str, quality: str = "final", size: int = 128, texture_resolution=1024,
                          raw_spp: int = 1024, reference_frames: int = 4, spp: int = 64, seeds: int = 3,
                          crops: str | None = None, shot=DEFAULT_SHOT, log=None, more_spp: int = 0) -> dict:
    """The issue's test of "64 spp denoised indistinguishable from 1024 spp raw": a reference
    of ``reference_frames`` × ``raw_spp`` frames (cached in ``frames_dir``:
    :mod:`pipeline.bench.reference_frames`), one more raw ``raw_spp`` frame A (not in it),
    and ``seeds`` frames at ``spp`` denoised each way (:func:`study_variants`). Every frame
    against the reference and against raw A; and the floor: raw A against each of the
    reference's frames, two raw frames' distance from each other. Rel. RMSE has the target's
    own noise taken out (the reference's, or one raw frame's, both from the reference
    frames' spread)."""
    from pipeline.bench.reference_frames import RAW_SEED, REFERENCE_SEED, StackedReference, cached_frame
    from pipeline.scene.sampling import CURRENT

    t0 = time.perf_counter()
    _, handle = _frame_scene(Path(shot), quality, CURRENT, size, texture_resolution)
    mask = character_mask(handle)
    frame = lambda seed: cached_frame(handle, Path(frames_dir), quality, size, raw_spp,  # noqa: E731
                                      texture_resolution, seed, log)
    stack = [frame(REFERENCE_SEED + k) for k in range(reference_frames)]
    ref = StackedReference(stack, mask)
    raw_a = frame(RAW_SEED)
    # The floor: raw A against each of the reference's frames (another seed each; the reference
    # itself plays no part in it), the mean of the pairs.
    rows = {f"raw {raw_spp} spp A": [{"vs_reference": _against(raw_a, ref.image, mask, ref.noise)}],
            f"raw {raw_spp} spp, other seeds (the floor)": [{"vs_raw": _against(other, raw_a, mask, ref.frame_noise)}
                                                            for other in stack]}
    scales, first = [], None
    for k in range(seeds):
        t = time.perf_counter()
        frames, scale, g = study_variants(handle, DENOISE_SEED + k, spp, mask, more_spp)
        scales.append(scale)
        first, guides = (frames, g) if first is None else (first, guides)
        for name, img in frames.items():
            row = {"vs_reference": _against(img, ref.image, mask, ref.noise),
                   "vs_raw": _against(img, raw_a, mask, ref.frame_noise)}
            if not name.startswith("raw"):  # denoised: from the raw frame of its spp
                source = frames[f"raw {more_spp} spp"] if more_spp and name.startswith(f"{more_spp} spp") else \
                    frames[f"raw {spp} spp"]
                row["kept"] = mottle_kept(ref.image, img, source, mask)
            rows.setdefault(name, []).append(row)
        if log:
            log(f"seed {DENOISE_SEED + k}: {time.perf_counter() - t:.0f} s")
    table = [_row(name, per_seed) for name, per_seed in rows.items()]
    result = {"study": "clean reference", "quality": quality, "size": size, "texture_resolution": texture_resolution,
              "spp": spp, "more_spp": more_spp, "seeds": seeds, "raw_spp": raw_spp, "reference_spp": raw_spp * reference_frames,
              "reference_noise": ref.noise, "raw_frame_noise": ref.frame_noise, "input_scales": scales,
              "rows": table, "wall_s": time.perf_counter() - t0, "crops": []}
    if crops:
        result["crops"] = write_study_images(Path(crops), {f"{spp} spp raw": first[f"raw {spp} spp"],
                                                           f"{spp} spp denoised until now": first[BEFORE],
                                                           f"{spp} spp denoised": first[PIPELINE],
                                                           f"{raw_spp} spp raw": raw_a,
                                                           f"reference {raw_spp * reference_frames} spp": ref.image},
                                             mask)
        result["crops"].append(write_guides_image(Path(crops) / "study_guides.png", guides))
        result["crops"].append(write_crops(Path(crops) / "study_crops_variants.png", ref.image, first, zoom=6,
                                           pick=[n for n in STUDY_CROP_VARIANTS if n in first] +
                                           ([f"{more_spp} spp, pipeline denoise"] if more_spp else []),
                                           reference_last=True))
        saved = Path(crops) / "study_frames.npz"  # the first seed's frames, for a closer look
        np.savez_compressed(saved, reference=ref.image.astype(np.float32), mask=mask, raw_a=raw_a,
                            **{f"frame_{k}": v.astype(np.float32) for k, v in enumerate(first.values())},
                            names=np.array(list(first)))
        result["crops"].append(str(saved))
    return result


def write_study_images(directory: Path, frames: dict, mask: np.ndarray) -> list[str]:
    """``study_frame.png``: the frames of ``frames`` (name -> (H, W, 3) linear; the last one
    the reference) side by side, whole, 2× nearest, through the display view; and
    ``study_crops.png``: the face regions at 6× (:func:`write_crops`), the reference last;
    ``study_mottling.png``: each frame's low-frequency error (:func:`write_error_maps`)."""
    from pipeline.output.image_io import write_png
    from shading.colour import linear_to_display

    directory.mkdir(parents=True, exist_ok=True)
    names = list(frames)
    tiles = []
    for name in names:
        tile = linear_to_display(np.maximum(frames[name][..., :3], 0.0).astype(np.float32))
        tiles += [np.repeat(np.repeat(tile, 2, axis=0), 2, axis=1), np.full((2 * tile.shape[0], 4, 3), 128, np.uint8)]
    whole = write_png(directory / "study_frame.png", np.concatenate(tiles[:-1], axis=1))
    (directory / "study_frame.txt").write_text("columns: " + " | ".join(names) + "\n")
    crops = write_crops(directory / "study_crops.png", frames[names[-1]], frames, pick=names[:-1],
                        reference_last=True, zoom=6)
    return [str(whole), crops, write_error_maps(directory / "study_mottling.png", frames, mask)]


MOTTLE_GAIN = 10.0  # the error maps' contrast: +-5 % of the character's mean luminance spans black to white


def write_error_maps(path: Path, frames: dict, mask: np.ndarray) -> str:
    """Each frame of ``frames`` but the last (the reference) as its luminance error against
    the reference, blurred by :data:`MOTTLE_SIGMA` (the low frequencies: mottling), relative
    to the reference's mean over ``mask``, grey = 0, ×:data:`MOTTLE_GAIN`, 2×, side by side."""
    from scipy.ndimage import gaussian_filter

    from pipeline.output.image_io import write_png

    names = list(frames)
    reference = luminance(frames[names[-1]])
    mean = reference[mask].mean()
    weight = np.maximum(gaussian_filter(mask.astype(np.float64), MOTTLE_SIGMA), 1e-6)
    tiles = []
    for name in names[:-1]:
        diff = gaussian_filter(np.where(mask, luminance(frames[name]) - reference, 0.0), MOTTLE_SIGMA) / weight
        grey = np.where(mask, np.clip(0.5 + MOTTLE_GAIN * diff / mean, 0.0, 1.0), 0.0)
        tile = np.repeat(np.repeat((255 * grey + 0.5).astype(np.uint8), 2, axis=0), 2, axis=1)
        tiles += [np.repeat(tile[..., None], 3, axis=2), np.full((tile.shape[0], 4, 3), 128, np.uint8)]
    write_png(path, np.concatenate(tiles[:-1], axis=1))
    path.with_suffix(".txt").write_text(f"luminance error against {names[-1]}, blurred {MOTTLE_SIGMA:g} px, "
                                        f"x{MOTTLE_GAIN:g} of the mean (grey 0); columns: " + " | ".join(names[:-1]) + "\n")
    return str(path)


def write_guides_image(path: Path, guides: dict) -> str:
    """The 16-spp guides as the pipeline gives them to OIDN at final, side by side, 2×: albedo,
    albedo prefiltered, normal (0.5 + 0.5 n), normal prefiltered (display view)."""
    from pipeline.output.image_io import write_png
    from pipeline.scene.denoise import prefilter_guides
    from shading.colour import linear_to_display

    albedo, normal = prefilter_guides(guides["albedo"], guides["N"])
    tiles = []
    for img in (guides["albedo"], albedo, 0.5 + 0.5 * guides["N"], 0.5 + 0.5 * normal):
        tile = linear_to_display(np.clip(img, 0.0, 1.0).astype(np.float32))
        tiles += [np.repeat(np.repeat(tile, 2, axis=0), 2, axis=1), np.full((2 * tile.shape[0], 4, 3), 128, np.uint8)]
    write_png(path, np.concatenate(tiles[:-1], axis=1))
    return str(path)


def format_study(result: dict) -> str:
    """The clean-reference study as a table."""
    def cell(row, key):
        value = row.get(key)
        return f"{value:.4f}" if value is not None else "-"

    lines = [f"facerender bench denoise, clean reference: {result['quality']} {result['size']}x{result['size']}, "
             f"reference {result['reference_spp']} spp (own noise {result['reference_noise']:.4f}; one "
             f"{result['raw_spp']}-spp frame's {result['raw_frame_noise']:.4f}), {result['spp']} spp x "
             f"{result['seeds']} seed(s)",
             f"  {'frame':<48} {'vs reference: FLIP':>18} {'rel. RMSE':>9} {'low-freq':>8}   "
             f"{'vs raw A: FLIP':>14} {'rel. RMSE':>9} {'low-freq':>8}   {'kept':>5}"]
    for row in result["rows"]:
        lines.append(f"  {row['variant']:<48} {cell(row, 'flip_vs_reference'):>18} {cell(row, 'rel_rmse_vs_reference'):>9}"
                     f" {cell(row, 'low_freq_vs_reference'):>8}   {cell(row, 'flip_vs_raw'):>14}"
                     f" {cell(row, 'rel_rmse_vs_raw'):>9} {cell(row, 'low_freq_vs_raw'):>8}   {cell(row, 'mottle_kept'):>5}")
    lines.append("(rel. RMSE: of the luminance over the character, the target's own noise taken out; low-freq: "
                 f"the error blurred by a {MOTTLE_SIGMA:g}-px Gaussian, mottling; kept: its correlation with the raw "
                 f"{result['spp']}-spp frame's, 1 = the raw frame's blotches kept)")
    seconds = [sc["seconds"] for sc in result["input_scales"] if "seconds" in sc]
    if seconds:
        b, p = (float(np.median([sc[k] for sc in seconds])) for k in ("before", "pipeline"))
        beauty = float(np.median([sc["beauty"] for sc in seconds]))
        lines.append(f"  guides + OIDN a frame, median of {len(seconds)}: until now {b:.2f} s, pipeline {p:.2f} s "
                     f"({p / b:.2f}x); the {result['spp']}-spp beauty {beauty:.1f} s")
    regions = list(FACE_REGIONS)
    lines.append(f"  FLIP against the reference by face region: {'frame':<41}" + "".join(f"{r:>9}" for r in regions))
    for row in result["rows"]:
        by_region = row.get("flip_regions_vs_reference")
        if by_region:
            lines.append(f"  {row['variant']:<85}" + "".join(f"{by_region[r]:>9.4f}" for r in regions))
    lines += [f"images: {p}" for p in result["crops"]]
    lines.append(f"wall {result['wall_s']:.0f} s")
    return "\n".join(lines)


def _row(name: str, per_seed: list[dict]) -> dict:
    """A table row: the means over the seeds of each measure (and the seeds' own figures)."""
    row = {"variant": name}
    for target in ("vs_reference", "vs_raw"):
        regions = [s[target]["flip_regions"] for s in per_seed if target in s and s[target]["flip_regions"]]
        if regions:
            row[f"flip_regions_{target}"] = {name: _mean([r[name] for r in regions]) for name in regions[0]}
    kept = [s["kept"] for s in per_seed if "kept" in s]
    if kept:
        row["mottle_kept"], row["mottle_kept_by_seed"] = _mean(kept), kept
    for target in ("vs_reference", "vs_raw"):
        for measure in ("flip", "rel_rmse", "low_freq"):
            values = [s[target][measure] for s in per_seed if target in s]
            if values:
                row[f"{measure}_{target}"] = _mean(values)
                row[f"{measure}_{target}_by_seed"] = values
    return row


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
    parser.add_argument("--clean-reference", metavar="DIR",
                        help="the clean-reference study instead: its raw frames are kept in DIR (and reused)")
    parser.add_argument("--raw-spp", type=int, default=1024, help="the study's raw frames' spp")
    parser.add_argument("--reference-frames", type=int, default=4, help="raw frames the study's reference averages")
    parser.add_argument("--more-spp", type=int, default=0, help="the study's frames at this spp too, raw and denoised")
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args(argv)
    try:
        if args.clean_reference:
            if args.reference_frames < 2 or args.raw_spp < 1 or args.spp < 1 or args.seeds < 1:
                raise ValueError(f"--reference-frames {args.reference_frames} (at least 2), --raw-spp {args.raw_spp}, "
                                 f"--spp {args.spp}, --seeds {args.seeds} (at least 1)")
            log = None if args.json else (lambda m: print(f"  {time.strftime('%H:%M:%S')} {m}", flush=True))
            result = clean_reference_study(args.clean_reference, args.quality, args.size, args.texture_resolution,
                                           args.raw_spp, args.reference_frames, args.spp, args.seeds, args.crops,
                                           log=log, more_spp=args.more_spp)
            print(json.dumps(result) if args.json else format_study(result))
            return 0
        run(args.frames, args.quality, args.size, args.texture_resolution, args.spp, args.base_spp,
            args.reference_spp, args.crops, args.json, seeds=args.seeds)
    except (FileNotFoundError, ValueError) as err:
        print(f"facerender bench denoise: {err}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
