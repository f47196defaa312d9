"""``facerender bench convergence``: how fast a frame's noise falls, ours against Blender Cycles'.

The workload: the default shot's frame 1 at 256², ``preview`` and ``final``, each with the
current sampling recipe and the previous one (:mod:`pipeline.scene.sampling`), and the same
frame in Cycles (Blender 4.5 as the ``bpy`` module, in its own virtualenv, run as a
subprocess: :mod:`pipeline.bench.cycles_render`), all in one run, one after the other,
then the current recipe and Cycles once more in turns, for the time ratio (below).

Per renderer and preset:

- a **reference**: two renders of ``reference spp`` each with seeds of their own; their
  mean is the reference, their difference tells the reference's own noise, which is taken
  out of every figure below (E|x − r|² = σ²(x) + σ²(r) for independent renders);
- a **ladder** of spp, two renders per rung, each with a seed of its own;
- **noise**: the relative RMSE of the luminance (Rec.709) over the character's pixels (the
  object-id pass: pixels where a character's mesh is hit; Cycles is masked by the same
  pixels), RMSE / mean luminance of the reference there;
- the **fit** noise = k · spp^−b by least squares in log–log over the rungs: k is the noise
  at 1 spp, b the exponent (0.5 for independent samples);
- **ns per sample per pixel**: the slope of render seconds against spp over every timed
  render (the fixed cost of a render call is left out; Cycles' too), per pixel;
- **spp and seconds to 2 %**: (k / 0.02)^(1/b) samples, times the cost of a sample;
- **interleaved cost** (with Cycles): the ladder's renders are minutes apart, and on a
  shared machine the load moves between them, so the time ratio to Cycles is read from
  short renders of the current recipe and Cycles taken in turns (ours, Cycles, ours,
  Cycles, … at the same spp and size, several rounds; :func:`interleaved_costs`): the
  median of each renderer's per-round cost and the median of the per-round ratios; time to
  2 % = spp to 2 % × that cost (``seconds_to_goal_interleaved``; the ladder's own figures
  stay in the JSON);
- **fireflies**: the share of a rung's squared error in its brightest 0.1 % of pixels (even
  noise: about 0.001; fireflies: near 1), per rung;
- **FLIP** (NVIDIA's ``flip-evaluator`` package, LDR-FLIP of Andersson et al. 2020 through
  the sRGB display view, averaged over the character) of the frame at ``denoise spp``
  denoised by OIDN with its albedo and normal guides, and raw, against the reference; not
  measured (and said so) without the package (``pip install '.[bench]'``).

The default run is short (a few minutes on an idle 2-core machine); ``--full`` renders the
current recipe's references at 1152 spp (two halves of 576; the previous recipe's at 2 × 256 /
2 × 16, Cycles' at 2 × 256), the ladders up to 256 / 16 and the denoised frames at 64 spp. On a
shared machine timings move with the load: compare ratios from one run (the load is printed).

    facerender bench convergence [--full] [--qualities preview,final] [--no-cycles]
                                 [--cycles-python PATH] [--images DIR] [--json]
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

import rig.backend  # noqa: F401  (libLLVM before drjit)
from pipeline.bench.bench_render import DEFAULT_SHOT, machine

FRAME = 1
SIZE = 256
NOISE_GOAL = 0.02  # relative RMSE at which time-to-noise is read off
LUMINANCE = np.array([0.2126, 0.7152, 0.0722])  # Rec.709
SEEDS_PER_RUNG = 2
BRIGHT_FRACTION = 0.001  # fireflies: the error's share in the brightest 0.1 % of the pixels
# Counts the multijitter sampler keeps exactly (pipeline.scene.sampling.keeps_count).
PLANS = {
    "short": {"ladder": {"preview": (1, 4, 16), "final": (1, 4)},
              "reference": {"preview": 64, "final": 16}, "denoise": {"preview": 16, "final": 16},
              "interleave": {"spp": {"preview": 16, "final": 4}, "rounds": 3}},
    # full: each reference half 576 spp (24², a count multijitter keeps), so the reference (their
    # mean) holds 1152, for FLIP; the previous recipe and Cycles, only compared by their noise,
    # get cheaper references (a reference's own noise is taken out all the same)
    "full": {"ladder": {"preview": (1, 4, 16, 64, 256), "final": (1, 4, 16)},
             "reference": {"preview": 576, "final": 576}, "denoise": {"preview": 64, "final": 64},
             "reference_previous": {"preview": 256, "final": 16}, "reference_cycles": {"preview": 256, "final": 256},
             # final: 64, as a final render call's fixed cost (~3.5 s at 96²) is ~40 % of a 16-spp one
             "interleave": {"spp": {"preview": 64, "final": 64}, "rounds": 7}},
}
BPY_PYTHON_ENV = "FACERENDER_BPY_PYTHON"
DEFAULT_BPY_PYTHON = "/tmp/bpy-venv/bin/python"
CYCLES_SCRIPT = Path(__file__).with_name("cycles_render.py")


# --------------------------------------------------------------------------
# Measures
# --------------------------------------------------------------------------

def luminance(rgba: np.ndarray) -> np.ndarray:
    """(H, W) Rec.709 luminance of (H, W, ≥3) linear pixels."""
    return np.asarray(rgba, np.float64)[..., :3] @ LUMINANCE


class Reference:
    """Two renders of the same frame with independent seeds: their mean is the reference,
    half their squared difference the variance of one of them (per pixel, luminance)."""

    def __init__(self, a: np.ndarray, b: np.ndarray, mask: np.ndarray):
        la, lb = luminance(a), luminance(b)
        self.mask = mask
        self.image = 0.5 * (np.asarray(a, np.float64) + np.asarray(b, np.float64))
        self.lum = 0.5 * (la + lb)
        self.mean = float(self.lum[mask].mean())
        # var(mean of two) = var(one) / 2 = E[(a − b)²] / 4
        self.variance = float(np.mean((la - lb)[mask] ** 2) / 4.0)

    @property
    def noise(self) -> float:
        """The reference's own relative RMSE."""
        return float(np.sqrt(self.variance)) / self.mean

    def noise_of(self, images) -> float:
        """Relative RMSE of renders (each (H, W, ≥3)) against the true image: their mean
        squared error against the reference, less the reference's variance."""
        mse = np.mean([np.mean((luminance(img) - self.lum)[self.mask] ** 2) for img in images])
        return float(np.sqrt(max(mse - self.variance, 0.0))) / self.mean


    def bright_share(self, images, fraction: float = BRIGHT_FRACTION) -> float:
        """The share of the squared error (luminance, against the reference) that the brightest
        ``fraction`` of each render's character pixels carry, averaged over ``images``: about
        ``fraction`` for even noise, near 1 where fireflies make the error."""
        shares = []
        for img in images:
            lum = luminance(img)[self.mask]
            err = (lum - self.lum[self.mask]) ** 2
            top = np.argsort(lum)[-max(1, int(round(fraction * lum.size))):]
            shares.append(float(err[top].sum() / max(err.sum(), 1e-30)))
        return float(np.mean(shares))


def fit_power_law(spp, noise) -> tuple[float, float]:
    """(k, b) of noise = k · spp^−b, least squares in log–log (rungs with noise > 0)."""
    spp, noise = np.asarray(spp, np.float64), np.asarray(noise, np.float64)
    keep = noise > 0
    if keep.sum() < 2:
        return float("nan"), float("nan")
    slope, intercept = np.polyfit(np.log(spp[keep]), np.log(noise[keep]), 1)
    return float(np.exp(intercept)), float(-slope)


def sample_cost(spp, seconds) -> float:
    """Seconds per sample (per frame): the slope of seconds against spp (least squares)."""
    spp, seconds = np.asarray(spp, np.float64), np.asarray(seconds, np.float64)
    if len(set(spp.tolist())) < 2:
        return float(seconds.sum() / spp.sum())
    slope, _ = np.polyfit(spp, seconds, 1)
    return float(max(slope, 1e-12))


def flip_error(reference: np.ndarray, test: np.ndarray, mask: np.ndarray) -> float | None:
    """Mean LDR-FLIP over ``mask`` of ``test`` against ``reference`` ((H, W, ≥3) linear), both
    seen through the sRGB display view as the previews are; None without ``flip-evaluator``.
    (HDR-FLIP picks its exposures from the whole image's median, which the empty background
    drags to 0: it then judged a denoiser's 1e-6 residue in the black at +24 stops.)"""
    error = flip_map(reference, test)
    return None if error is None else float(error[mask].mean())


def flip_map(reference: np.ndarray, test: np.ndarray) -> np.ndarray | None:
    """(H, W) per-pixel LDR-FLIP of ``test`` against ``reference`` as :func:`flip_error`'s;
    None without ``flip-evaluator``."""
    try:
        import flip_evaluator
    except ImportError:
        return None
    from shading.colour import linear_to_display

    def view(img):
        rgb = np.ascontiguousarray(np.maximum(img[..., :3], 0.0), np.float32)
        return np.ascontiguousarray(linear_to_display(rgb).astype(np.float32) / 255.0)

    error, _, _ = flip_evaluator.evaluate(view(reference), view(test), "LDR", inputsRGB=True, applyMagma=False,
                                          computeMeanError=False)
    return np.asarray(error).reshape(reference.shape[:2])


def summarise(name: str, ref: Reference, rungs: dict, timings: list, pixels: int, denoised=None) -> dict:
    """The figures of one renderer and preset (see the module docstring).
    rungs: spp -> [images]; timings: [(spp, seconds)]; denoised: {raw, denoised, spp} or None."""
    spp = sorted(rungs)
    noise = [ref.noise_of(rungs[n]) for n in spp]
    bright = [ref.bright_share(rungs[n]) for n in spp]
    k, b = fit_power_law(spp, noise)
    per_sample = sample_cost(*zip(*timings))
    spp_goal = (k / NOISE_GOAL) ** (1.0 / b) if np.isfinite(k) and b > 0 else float("nan")
    out = {"renderer": name, "ladder": spp, "noise": noise, "noise_at_1spp": k, "exponent": b,
           "ns_per_sample_per_pixel": 1e9 * per_sample / pixels, "spp_to_goal": spp_goal,
           "seconds_to_goal": spp_goal * per_sample, "reference_noise": ref.noise, "bright_share": bright,
           "timings": [list(t) for t in timings]}
    if denoised is not None:
        out.update(denoise_spp=denoised["spp"], flip_denoised=flip_error(ref.image, denoised["denoised"], ref.mask),
                   flip_raw=flip_error(ref.image, denoised["raw"], ref.mask))
    return out


# --------------------------------------------------------------------------
# facerender
# --------------------------------------------------------------------------

def _frame_scene(shot_path: Path, quality: str, recipe: str, size: int, texture_resolution):
    """(renderer, scene handle) of frame 1 at ``quality`` with the sampling ``recipe``."""
    from pipeline.render.frame_loop import RenderOptions, ShotRenderer
    from pipeline.scene.build import build_scene

    if size < 1:  # (the frame loop would name its own --width, which these benches do not have)
        raise ValueError(f"--size {size} must be at least 1")
    opts = RenderOptions(frames=(FRAME,), width=size, height=size, quality=quality, progress=False,
                         texture_resolution=texture_resolution)
    renderer = ShotRenderer(shot_path, opts)
    renderer.prepare([FRAME])
    handle = build_scene(renderer.shot, renderer._rigs, texture_resolution, sampling_name=recipe)
    handle.set_frame(renderer.evaluate([FRAME], check=False), 0, FRAME - renderer.shot.frame_start)
    return renderer, handle


def character_mask(handle) -> np.ndarray:
    """(H, W) bool: the pixels whose one-sample data pass hits a character's mesh."""
    rig_meshes = {p.mesh_path for p in handle.parts if not p.static}
    ids = [i for i, path in handle.object_names.items() if path in rig_meshes]
    object_id = handle.render_data(0, ["objectId"])["objectId"][..., 0]
    return np.isin(np.rint(object_id).astype(int), ids)


def _timed(fn, *args):
    t0 = time.perf_counter()
    out = fn(*args)
    return out, time.perf_counter() - t0


def measure_facerender(shot_path: Path, quality: str, recipe: str, plan: dict, size: int = SIZE,
                       texture_resolution=None, mask=None) -> tuple[dict, np.ndarray, object]:
    """(figures, the mask used, the scene handle) of one preset and recipe."""
    from pipeline.scene.denoise import denoise
    from pipeline.scene.guides import LOOK_THROUGH_SPP, look_through_guides
    from pipeline.scene.sampling import keeps_count, sampling

    _, handle = _frame_scene(shot_path, quality, recipe, size, texture_resolution)
    sampler = str(handle.scene.sensors()[0].sampler()).split("[")[0].strip()
    counts = (*plan["ladder"][quality], plan["reference"][quality], plan["denoise"].get(quality) or 1)
    if not all(keeps_count(sampling(recipe).sampler, n) for n in counts):
        raise ValueError(f"{counts}: a count the recipe's sampler would round")
    mask = character_mask(handle) if mask is None else mask
    handle.render_beauty(7, 1)  # warm-up: the kernels
    timings, rungs = [], {}
    for n in plan["ladder"][quality]:
        for s in range(SEEDS_PER_RUNG):
            img, seconds = _timed(handle.render_beauty, 1000 * n + s, n)
            rungs.setdefault(n, []).append(img)
            timings.append((n, seconds))
    halves = []
    for s in (1, 2):
        img, seconds = _timed(handle.render_beauty, 10 ** 7 + s, plan["reference"][quality])
        halves.append(img)
        timings.append((plan["reference"][quality], seconds))
    ref = Reference(*halves, mask)
    images = {"reference": ref.image, "low": rungs[plan["ladder"][quality][1]][0]}
    denoised = None
    if plan["denoise"].get(quality):  # (a plan without it: the noise figures only)
        n = plan["denoise"][quality]
        raw = handle.render_beauty(99, n)
        if quality == "final":  # as the frame loop: final's guides look past the see-through layers
            guides = look_through_guides(handle, 99, min(n, LOOK_THROUGH_SPP))
            clean = denoise(np.maximum(raw[..., :3], 0.0), guides["albedo"], guides["N"], clean_aux=True)
        else:
            guides = handle.render_guides(99, min(n, 16), ("albedo", "N"))
            clean = denoise(np.maximum(raw[..., :3], 0.0), guides["albedo"], guides["N"])
        denoised = {"spp": n, "raw": raw, "denoised": clean}
        images.update(denoised=clean, raw=raw)
    figures = summarise(f"facerender {recipe}", ref, rungs, timings, size * size, denoised)
    figures.update(sampler=sampler, integrator=str(handle.scene.integrator()).split("[")[0].strip(), images=images)
    return figures, mask, handle


# --------------------------------------------------------------------------
# Cycles
# --------------------------------------------------------------------------

def _part_material(handle, part, key: str, out: dict) -> None:
    """Part ``part``'s material inputs into ``out`` under ``key`` (Cycles' Principled BSDF:
    :mod:`pipeline.bench.cycles_render` reads them)."""
    from shading.materials import final_albedo_gain

    shot = handle.shot
    material = shot.materials.get(part.material)
    base = material.diffuse_color if material is not None else (0.18, 0.18, 0.18)
    out[key + "base"] = np.asarray(base, np.float32)
    out[key + "roughness"] = np.float32(material.roughness if material is not None else 0.5)
    out[key + "metallic"] = np.float32(material.metallic if material is not None else 0.0)
    out[key + "ior"] = np.float32(max(material.ior, 1.01) if material is not None else 1.5)
    out[key + "opacity"] = np.float32(material.opacity if material is not None else 1.0)
    if part.skin is not None:
        albedo = np.array(handle.params[part.map_keys["albedo"]], np.float32)
        if shot.quality == "final":  # the surface layer's map carries the calibration's gain
            albedo = albedo / final_albedo_gain(material.diffuse_color).astype(np.float32)
        out[key + "albedo_map"] = albedo
        out[key + "roughness_map"] = np.array(handle.params[part.map_keys["roughness"]], np.float32)
        out[key + "subsurface"] = np.float32(1.0 if shot.quality == "final" else 0.0)
    if material is None:
        return
    for primvar, name in ((material.diffuse_primvar, "color_attr"), (material.opacity_primvar, "opacity_attr")):
        param = f"{part.key}.vertex_{primvar}"
        if primvar and param in handle.params.keys():
            values = np.array(handle.params[param], np.float32)
            out[key + name] = values.reshape(-1, 3) if name == "color_attr" else values.reshape(-1)
    if shot.quality == "final" and material.ior > 1.01 and (material.opacity < 1.0 or material.opacity_primvar):
        out[key + "refract"] = np.float32(1.0)  # the clear part is glass, as the dielectric blend at final


def export_scene(handle, path: Path) -> Path:
    """Write the Mitsuba scene as it stands (the frame set) for :mod:`pipeline.bench.cycles_render`:
    world-space triangles of every part, materials, the curves (:mod:`pipeline.bench.cycles_curves`),
    the camera, rect lights and the dome. Lights of other kinds are left out (the default shot
    has none)."""
    from pipeline.bench.cycles_curves import export_curves
    from pipeline.scene.emitters import emitted_rgb, mitsuba_form, placement

    shot, params = handle.shot, handle.params
    out: dict = {"part_count": np.int64(len(handle.parts)), "resolution": np.array([shot.width, shot.height]),
                 "max_depth": np.int64(shot.max_depth if shot.quality == "preview" else -1),
                 "quality": np.array(shot.quality)}
    for i, part in enumerate(handle.parts):
        key = f"p{i}_"
        out[key + "positions"] = np.array(params[f"{part.key}.vertex_positions"], np.float32).reshape(-1, 3)
        out[key + "faces"] = np.array(params[f"{part.key}.faces"], np.int64).reshape(-1, 3)
        for name, param in (("normals", "vertex_normals"), ("uv", "vertex_texcoords")):
            if f"{part.key}.{param}" in params.keys():
                values = np.array(params[f"{part.key}.{param}"], np.float32)
                out[key + name] = values.reshape(-1, 3 if name == "normals" else 2)
        _part_material(handle, part, key, out)
    export_curves(handle, out)
    index = FRAME - shot.frame_start
    cam = shot.camera
    out.update(camera_world=np.asarray(cam.world_from_camera[index]),
               camera_focal_mm=np.float64(cam.focal_length[index]),
               camera_aperture_mm=np.float64(cam.horizontal_aperture[index]),
               camera_clip=np.array([cam.near, cam.far], np.float64))
    rects = [light for light in shot.lights if mitsuba_form(light) == "rectangle"]
    out["rect_count"] = np.int64(len(rects))
    for j, light in enumerate(rects):
        out[f"rect{j}_world"] = np.asarray(light.world_from_light[index])
        out[f"rect{j}_size"] = np.array([light.params["width"], light.params["height"]], np.float64)
        out[f"rect{j}_radiance"] = emitted_rgb(light)
    domes = [light for light in shot.lights if mitsuba_form(light) == "envmap" and light.params.get("texture")]
    if domes:
        out.update(dome_texture=np.array(str(domes[0].params["texture"])),
                   dome_rgb=np.asarray(domes[0].rgb, np.float64),
                   dome_rotation=placement(domes[0], index)[1])
    np.savez(path, **out)
    return path


def bpy_python(explicit: str | None = None) -> Path | None:
    """The Python of the virtualenv that has bpy: ``--cycles-python``, else
    $FACERENDER_BPY_PYTHON, else /tmp/bpy-venv/bin/python; None when it is not there."""
    path = Path(explicit or os.environ.get(BPY_PYTHON_ENV) or DEFAULT_BPY_PYTHON)
    return path if path.is_file() else None


class CyclesSession:
    """One Cycles process (:mod:`pipeline.bench.cycles_render` with ``--serve``) holding the
    frame ``handle`` holds, exported once; :meth:`render` renders one job and waits for it.
    Used as a context manager: the process ends (stdin closed) on leaving it."""

    def __init__(self, handle, python: Path, threads: int):
        self._tmp = tempfile.TemporaryDirectory(prefix="facerender-bench-cycles-")
        tmp = Path(self._tmp.name)
        scene = export_scene(handle, tmp / "scene.npz")
        self._stderr = open(tmp / "stderr.txt", "w+")  # a file, not a pipe: Blender's chatter cannot block it
        self._proc = subprocess.Popen([str(python), str(CYCLES_SCRIPT), str(scene), str(tmp), "--threads", str(threads),
                                       "--serve"], stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                                      stderr=self._stderr, text=True, bufsize=1)
        self.python = python
        self.version = self._answer("blender")["blender"]
        self._answer("serving")

    def _answer(self, key: str) -> dict:
        """The next JSON line on the process' stdout that has ``key`` (Blender prints other lines too)."""
        for line in self._proc.stdout:
            if line.startswith("{") and key in (record := json.loads(line)):
                return record
        self._proc.wait()
        self._stderr.seek(0)
        raise RuntimeError(f"Cycles ({self.python}) failed, exit {self._proc.returncode}: {self._stderr.read()[-2000:]}")

    def render(self, spp: int, seed: int) -> dict:
        """{"spp", "seed", "seconds" (the render call's), "image" (H, W, 4) linear RGBA}."""
        from pipeline.output.image_io import read_image

        self._proc.stdin.write(f"{spp}:{seed}\n")
        self._proc.stdin.flush()
        record = self._answer("spp")
        record["image"] = read_image(record.pop("path"))[0]
        return record

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        if self._proc.poll() is None:
            self._proc.stdin.close()
            self._proc.wait(timeout=60)
        self._stderr.close()
        self._tmp.cleanup()


def measure_cycles(session: CyclesSession, quality: str, plan: dict, mask: np.ndarray, pixels: int) -> dict:
    """Cycles' figures for the frame ``session`` holds (see the module docstring)."""
    ladder, ref_spp = plan["ladder"][quality], plan.get("reference_cycles", plan["reference"])[quality]
    jobs = [(n, 1000 * n + s) for n in ladder for s in range(SEEDS_PER_RUNG)]
    jobs += [(ref_spp, 10 ** 7 + 1), (ref_spp, 10 ** 7 + 2)]
    runs = [session.render(n, seed) for n, seed in jobs]
    images = {(r["spp"], r["seed"]): r["image"] for r in runs}
    rungs = {n: [images[(n, s)] for m, s in jobs if m == n] for n in ladder}
    ref = Reference(images[(ref_spp, 10 ** 7 + 1)], images[(ref_spp, 10 ** 7 + 2)], mask)
    timings = [(r["spp"], r["seconds"]) for r in runs]
    figures = summarise(f"Cycles {session.version}", ref, rungs, timings, pixels)
    figures["images"] = {"reference": ref.image, "low": rungs[ladder[1] if len(ladder) > 1 else ladder[0]][0]}
    return figures


# --------------------------------------------------------------------------
# Interleaved timing
# --------------------------------------------------------------------------

def interleaved_costs(renderers: dict, spp: int, rounds: int, pixels: int) -> dict:
    """Each renderer's cost of a sample, timed in turns so that the machine's load falls on
    them alike: per round every renderer renders ``spp`` and then 1 sample per pixel, the
    renderers taking turns (the first of a round goes last in the next), and a round's cost
    is (t(spp) − t(1)) / (spp − 1) (the fixed cost of a render call left out, as
    :func:`sample_cost` does; a round where t(spp) ≤ t(1), i.e. another process held the
    machine through the 1-sample render, gives no figure: None, left out of the medians).

    renderers: name -> callable(spp, seed) returning the render's seconds; the first is the
    one the ratios are of (ours), the second the one they are to (the peer).
    Returns {"spp", "rounds": [{name: ns per sample per pixel, "ratio": first / second,
    "load_1min"}], "ns_per_sample_per_pixel": {name: median over the rounds}, "ratio": the
    median of the rounds' ratios, "ratio_range": [min, max]}."""
    if spp < 2 or rounds < 1:
        raise ValueError(f"interleaved timing needs spp >= 2 and a round (spp {spp}, rounds {rounds})")
    names = list(renderers)
    out_rounds = []
    for r in range(rounds):
        order = names if r % 2 == 0 else names[::-1]
        seconds = {name: {} for name in names}
        for n in (spp, 1):
            for name in order:
                seconds[name][n] = renderers[name](n, 2 * 10 ** 7 + 10 * r + (n == 1))
        # a render of spp no slower than one of 1: something else held the machine; no figure
        record = {name: 1e9 * (seconds[name][spp] - seconds[name][1]) / (spp - 1) / pixels
                  if seconds[name][spp] > seconds[name][1] else None for name in names}
        record["seconds"] = {name: [seconds[name][spp], seconds[name][1]] for name in names}
        record["ratio"] = record[names[0]] / record[names[1]] \
            if len(names) > 1 and None not in (record[names[0]], record[names[1]]) else None
        record["load_1min"] = round(os.getloadavg()[0], 2)
        out_rounds.append(record)
    ratios = [r["ratio"] for r in out_rounds if r["ratio"] is not None]
    costs = {name: [r[name] for r in out_rounds if r[name] is not None] for name in names}
    return {"spp": spp, "order": names, "rounds": out_rounds, "valid_rounds": len(ratios),
            "ns_per_sample_per_pixel": {name: float(np.median(c)) if c else None for name, c in costs.items()},
            "ratio": float(np.median(ratios)) if ratios else None,
            "ratio_range": [float(min(ratios)), float(max(ratios))] if ratios else None}


def apply_interleaved(rows: dict, timing: dict, pixels: int) -> dict:
    """Each row of ``rows`` (name -> figures) given its interleaved cost: ``interleaved_ns_per_sample_per_pixel``
    and ``seconds_to_goal_interleaved`` (its spp to 2 % times that cost); the ladder's own
    (absolute) figures stay. Returns the time-to-2 % ratio of the first row to the second by
    the interleaved costs: the median over the rounds and their range."""
    for name, row in rows.items():
        ns = timing["ns_per_sample_per_pixel"][name]
        row["interleaved_ns_per_sample_per_pixel"] = ns
        row["seconds_to_goal_interleaved"] = row["spp_to_goal"] * ns * pixels * 1e-9 if ns is not None else None
    ours, theirs = list(rows.values())[:2]
    spp_ratio = ours["spp_to_goal"] / theirs["spp_to_goal"]
    if timing["ratio"] is None:
        return {"spp_ratio": spp_ratio, "time_ratio": None, "time_ratio_by_round": [], "time_ratio_range": None}
    per_round = [spp_ratio * r["ratio"] for r in timing["rounds"] if r["ratio"] is not None]
    return {"spp_ratio": spp_ratio, "time_ratio": spp_ratio * timing["ratio"],
            "time_ratio_by_round": per_round, "time_ratio_range": [min(per_round), max(per_round)]}


# --------------------------------------------------------------------------
# The report
# --------------------------------------------------------------------------

def _save_images(images_dir: Path, quality: str, rows: list) -> list[str]:
    """PNGs (the display view) of each row's reference, low-spp and denoised frames, side by
    side per row: ``images_dir/convergence_<quality>.png``."""
    from pipeline.output.image_io import write_png
    from shading.colour import linear_to_display

    images_dir.mkdir(parents=True, exist_ok=True)
    strips = []
    for row in rows:
        imgs = row.get("images", {})
        tiles = [imgs[k][..., :3] for k in ("low", "raw", "denoised", "reference") if k in imgs]
        tiles += [np.zeros_like(tiles[0])] * (4 - len(tiles))
        strips.append(np.concatenate(tiles, axis=1))
    path = images_dir / f"convergence_{quality}.png"
    write_png(path, linear_to_display(np.concatenate(strips, axis=0).astype(np.float32)))
    return [str(path)]


def _save_frames(images_dir: Path, quality: str, row: dict, mask: np.ndarray, texture_resolution) -> str:
    """The current recipe's reference (float, linear RGBA) and the character mask, for studies
    that compare other frames of the same scene with it: ``convergence_<quality>_frames.npz``."""
    path = images_dir / f"convergence_{quality}_frames.npz"
    np.savez_compressed(path, reference=row["images"]["reference"].astype(np.float32), mask=mask,
                        quality=np.array(quality), texture_resolution=np.int64(texture_resolution or 0),
                        reference_noise=np.float64(row["reference_noise"]))
    return str(path)


def run(shot=DEFAULT_SHOT, qualities=("preview", "final"), *, full: bool = False, cycles: bool = True,
        cycles_python: str | None = None, images: str | None = None, texture_resolution=None,
        size: int = SIZE, as_json: bool = False, out=None) -> dict:
    """Measure each preset of ``qualities`` with the previous and the current recipe, and
    Cycles; print a table (or one JSON object); return the figures (images left out)."""
    from pipeline.scene.sampling import CURRENT, PREVIOUS
    from rig.backend import dr

    plan = PLANS["full" if full else "short"]
    shot = Path(shot)
    if not shot.is_file():
        raise FileNotFoundError(f"{shot}: no such shot")
    python = bpy_python(cycles_python) if cycles else None
    result = {"qualities": {}, "cycles": None, "recipes": {"previous": PREVIOUS, "current": CURRENT},
              "plan": "full" if full else "short", "size": size, "images": []}
    if cycles and python is None:
        result["cycles"] = (f"skipped: no Python with bpy at {cycles_python or os.environ.get(BPY_PYTHON_ENV) or DEFAULT_BPY_PYTHON} "
                            f"(python3.11 -m venv /tmp/bpy-venv && /tmp/bpy-venv/bin/pip install bpy==4.5.0, "
                            f"or --cycles-python / ${BPY_PYTHON_ENV})")
    elif not cycles:
        result["cycles"] = "skipped: --no-cycles"
    t0 = time.perf_counter()
    for q in qualities:
        rows, mask = [], None
        for recipe in (PREVIOUS, CURRENT):
            # the previous recipe is compared by its noise: no denoised frame (FLIP is the current's)
            recipe_plan = dict(plan, reference=plan.get("reference_previous", plan["reference"]), denoise={}) \
                if recipe == PREVIOUS and full else plan
            figures, mask, handle = measure_facerender(shot, q, recipe, recipe_plan, size, texture_resolution, mask)
            rows.append(figures)
            _progress(q, figures)
        block = {}
        if python is not None:
            with CyclesSession(handle, python, threads=dr.thread_count()) as session:
                rows.append(measure_cycles(session, q, plan, mask, size * size))
                result["cycles"] = "measured"
                _progress(q, rows[-1])
                block["interleaved"] = _interleave(handle, session, rows[1], rows[2], plan, q, size)
        if images:
            result["images"] += _save_images(Path(images), q, rows)
            result["images"].append(_save_frames(Path(images), q, rows[1], mask, texture_resolution))
        for row in rows:
            row.pop("images", None)
        result["qualities"][q] = {"rows": rows, "mask_pixels": int(mask.sum()), **block}
    result["wall_s"] = time.perf_counter() - t0
    result["machine"] = machine()
    print(json.dumps(result) if as_json else format_table(result), file=sys.stdout if out is None else out)
    return result


def _interleave(handle, session: CyclesSession, ours: dict, cycles: dict, plan: dict, quality: str,
                size: int) -> dict:
    """The current recipe's and Cycles' per-sample costs timed in turns (:func:`interleaved_costs`),
    put on both rows (:func:`apply_interleaved`); the timing and the time-to-2 % ratio."""
    spp, rounds = plan["interleave"]["spp"][quality], plan["interleave"]["rounds"]
    renderers = {"facerender": lambda n, seed: _timed(handle.render_beauty, seed, n)[1],
                 "cycles": lambda n, seed: session.render(n, seed)["seconds"]}
    timing = interleaved_costs(renderers, spp, rounds, size * size)
    timing.update(apply_interleaved({"facerender": ours, "cycles": cycles}, timing, size * size))
    if timing["ratio"] is None:
        print(f"{quality} interleaved: no valid round of {rounds}", file=sys.stderr, flush=True)
        return timing
    print(f"{quality} interleaved, {rounds} rounds at {spp} spp: ns/spp/px facerender "
          f"{timing['ns_per_sample_per_pixel']['facerender']:.0f}, Cycles {timing['ns_per_sample_per_pixel']['cycles']:.0f}"
          f" (ratio {timing['ratio']:.2f}, rounds {timing['ratio_range'][0]:.2f}-{timing['ratio_range'][1]:.2f}); "
          f"time to 2 % current / Cycles {timing['time_ratio']:.2f}x", file=sys.stderr, flush=True)
    return timing


def _progress(quality: str, row: dict) -> None:
    """One line on stderr as each row is measured (a full run takes a while)."""
    print(f"{quality} {row['renderer']}: noise {row['noise_at_1spp']:.3f} at 1 spp, exponent {row['exponent']:.2f}, "
          f"{row['ns_per_sample_per_pixel']:.0f} ns/spp/px, {row['seconds_to_goal']:.1f} s to 2 %", file=sys.stderr,
          flush=True)


def _ratio(a: float, b: float) -> str:
    return f"{a / b:.2f}x" if b and np.isfinite(a) and np.isfinite(b) else "n/a"


def format_table(result: dict) -> str:
    """The human-readable report of a :func:`run` result."""
    m = result["machine"]
    lines = [f"facerender bench convergence: frame {FRAME} at {result['size']}x{result['size']}, "
             f"{result['plan']} plan; noise = relative RMSE of luminance over the character, against each "
             "renderer's own reference (its noise taken out)",
             f"machine: {m['cpu_model']}, {m['cores']} cores, drjit threads {m['drjit_threads']}, "
             f"load {m['load_1min']} at the end; Cycles: {result['cycles']}", ""]
    head = (f"{'quality':<8} {'renderer':<30} {'ns/spp/px':>9} {'noise@1':>8} {'exp':>5} {'spp@2%':>8} "
            f"{'s@2%':>8} {'ref':>6} {'FLIP dn':>8} {'FLIP raw':>8} {'bright':>6}  noise by spp")
    lines += [head, "-" * len(head)]
    for q, block in result["qualities"].items():
        for r in block["rows"]:
            flip = lambda k: f"{r[k]:.4f}" if r.get(k) is not None else "-"  # noqa: E731
            ladder = ", ".join(f"{n}: {v:.3f}" for n, v in zip(r["ladder"], r["noise"]))
            lines.append(f"{q:<8} {r['renderer'][:30]:<30} {r['ns_per_sample_per_pixel']:>9.0f} "
                         f"{r['noise_at_1spp']:>8.3f} {r['exponent']:>5.2f} {r['spp_to_goal']:>8.0f} "
                         f"{r['seconds_to_goal']:>8.1f} {r['reference_noise']:>6.3f} {flip('flip_denoised'):>8} "
                         f"{flip('flip_raw'):>8} {r.get('bright_share', [float('nan')])[-1]:>6.3f}  {ladder}")
        rows = block["rows"]
        prev, cur = rows[0], rows[1]
        text = (f"  {q}: time to 2 %: current / previous = {_ratio(cur['seconds_to_goal'], prev['seconds_to_goal'])}")
        if len(rows) > 2:
            cyc = rows[2]
            text += (f"; current / Cycles = {_ratio(cur['seconds_to_goal'], cyc['seconds_to_goal'])}; previous / "
                     f"Cycles = {_ratio(prev['seconds_to_goal'], cyc['seconds_to_goal'])}; noise at 1 spp current / "
                     f"Cycles = {_ratio(cur['noise_at_1spp'], cyc['noise_at_1spp'])}")
        if block.get("interleaved") and block["interleaved"]["ratio"] is not None:
            t = block["interleaved"]
            ns = t["ns_per_sample_per_pixel"]
            lines.append(f"  {q}: interleaved ({len(t['rounds'])} rounds at {t['spp']} spp, load "
                         f"{min(r['load_1min'] for r in t['rounds'])}-{max(r['load_1min'] for r in t['rounds'])}): "
                         f"ns/spp/px current {ns['facerender']:.0f}, Cycles {ns['cycles']:.0f}, ratio {t['ratio']:.2f} "
                         f"(rounds {t['ratio_range'][0]:.2f}-{t['ratio_range'][1]:.2f}); time to 2 % current / Cycles "
                         f"= spp {t['spp_ratio']:.2f}x * cost {t['ratio']:.2f}x = {t['time_ratio']:.2f}x (rounds "
                         f"{t['time_ratio_range'][0]:.2f}-{t['time_ratio_range'][1]:.2f}x)")
        dn = cur.get("denoise_spp")
        lines += [text, f"  (FLIP: the current recipe's frame at {dn} spp, OIDN-denoised with albedo and normal "
                        "guides / raw, against its reference; '-': flip-evaluator not installed; bright: the "
                        "top rung's error share in its brightest 0.1 % of pixels)" if dn else ""]
    for path in result["images"]:
        lines.append(f"images: {path} (rows: previous, current, Cycles; columns: ladder's 2nd rung, raw, "
                     "denoised, reference)" if path.endswith(".png") else f"frames: {path} (the current "
                     "recipe's reference and the character mask)")
    lines.append(f"wall {result['wall_s']:.0f} s")
    return "\n".join(lines)


def main(argv=None) -> int:
    """``facerender bench convergence [--full] [--qualities preview,final] [--no-cycles]
    [--cycles-python PATH] [--images DIR] [--texture-resolution R] [--json]``."""
    parser = argparse.ArgumentParser(prog="facerender bench convergence", description=__doc__.split("\n")[0])
    parser.add_argument("--json", action="store_true", help="print exactly one JSON object")
    parser.add_argument("--shot", default=str(DEFAULT_SHOT), help="the shot (default scenes/default.usda)")
    parser.add_argument("--full", action="store_true",
                        help="1152-spp references (two halves of 576), ladders to 256 (preview) / 16 (final), "
                             "denoised at 64 spp")
    parser.add_argument("--qualities", default="preview,final", help="comma-separated presets")
    parser.add_argument("--no-cycles", action="store_true", help="leave Cycles out")
    parser.add_argument("--cycles-python", help=f"the Python that has bpy (default ${BPY_PYTHON_ENV} or "
                                                f"{DEFAULT_BPY_PYTHON})")
    parser.add_argument("--images", metavar="DIR", help="write PNGs of the frames compared into DIR")
    parser.add_argument("--texture-resolution", type=int, metavar="TEXELS",
                        help="texels per side of the skin maps (default: the material's)")
    parser.add_argument("--size", type=int, default=SIZE, help=f"image width and height (default {SIZE})")
    args = parser.parse_args(argv)
    from pipeline.shot.data import QUALITY_LEVELS, ShotError

    qualities = [q.strip() for q in args.qualities.split(",") if q.strip()]
    try:
        bad = [q for q in qualities if q not in QUALITY_LEVELS]
        if bad or not qualities:
            raise ValueError(f"--qualities {args.qualities}: choose from {', '.join(QUALITY_LEVELS)}")
        if args.size < 8:
            raise ValueError(f"--size {args.size}: at least 8")
        run(args.shot, qualities, full=args.full, cycles=not args.no_cycles, cycles_python=args.cycles_python,
            images=args.images, texture_resolution=args.texture_resolution, size=args.size, as_json=args.json)
    except (FileNotFoundError, ValueError, ShotError) as err:
        print(f"facerender bench convergence: {err}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
