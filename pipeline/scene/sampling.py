"""How a frame's samples are drawn: the sampler, the preview integrator and how light
samples choose an emitter, as named, versioned recipes (:data:`SAMPLINGS`).

The scene build takes :data:`CURRENT`; ``facerender bench convergence`` renders
:data:`PREVIOUS` beside it, so each change is measured against the one before. What the
recipes change, and why (measured on the default shot's frame 1 at 256², preview):

- **The preview integrator.** Mitsuba's ``path`` stops every shadow ray at the first
  surface, also at a see-through ``mask`` (lash cards, the eye-occlusion and eye-blend
  layers, the preview cornea), and counts each pass through one as a bounce: under the
  lashes and the occlusion layer the lights were reached only by BSDF samples, weighted
  down by MIS as if the light sample had found them, so the eyes rendered a dark ring
  that no spp removes (at ``maxDepth`` 6) or fireflies (at 24). ``volpath`` carries a
  shadow ray through null-scattering surfaces with their transmission (``mask``: 1 − α)
  and does not count a null pass against ``maxDepth``; without media it is the same path
  tracer otherwise. ``final``'s ``volpathmis`` did this already.
- **The sampler.** ``independent`` draws every dimension at random; ``multijitter``
  stratifies each 2D dimension over the pixel's samples (emitter choice, BSDF lobe and
  direction included), which almost halved the noise at 16 spp. It takes a count n
  exactly only when n = ⌊√n⌋ · ⌈n / ⌊√n⌋⌉ (1, 2, 3, 4, 6, 8, 9, 12, 16, 64, 256, 1024;
  not 5, 32, 128, 512) and rounds the others up, so a scene that renders any other
  count keeps ``independent`` (:func:`sampler_dict`).
- **Emitter selection.** Mitsuba picks the emitter of a light sample from a scene-wide
  distribution over the emitters' ``sampling_weight`` (1 each: uniform). With a key, a
  fill, a rim and a dome each got a quarter of the samples, and a quarter alone makes a
  light's estimate's relative deviation √3. ``irradiance`` weighs each light by what it
  sends towards the subject's camera-facing side (:func:`pipeline.scene.emitters.
  selection_weights`), mixed with a uniform share so that no light is starved where it
  matters locally (the rim on the jaw line).
"""

from __future__ import annotations

import math
from dataclasses import dataclass


@dataclass(frozen=True)
class Sampling:
    """One recipe. sampler: the Mitsuba sampler wanted (``independent``, ``multijitter``);
    preview_integrator: ``path`` or ``volpath``; emitter_selection: ``uniform`` (Mitsuba's
    default weights) or ``irradiance`` (:func:`pipeline.scene.emitters.selection_weights`)."""

    name: str
    sampler: str
    preview_integrator: str
    emitter_selection: str
    note: str = ""


SAMPLINGS = {
    "2026.12-uniform": Sampling("2026.12-uniform", "independent", "path", "uniform",
                                "independent samples, path, uniform emitter choice (until issue 20)"),
    "2026.12-stratified": Sampling("2026.12-stratified", "multijitter", "volpath", "irradiance",
                                   "multijitter, volpath (shadow rays through see-through layers), "
                                   "irradiance-weighted emitter choice"),
}
CURRENT = "2026.12-stratified"
PREVIOUS = "2026.12-uniform"

# Samplers a recipe may name: those whose sample count is kept exactly for every count
# (independent) or checked per scene (:func:`sampler_dict`).
SAMPLERS = ("independent", "multijitter")


def sampling(name: str | None = None) -> Sampling:
    """The recipe called ``name`` (None: :data:`CURRENT`); a ValueError listing them otherwise."""
    name = CURRENT if name is None else name
    if name not in SAMPLINGS:
        raise ValueError(f"sampling {name!r}: choose one of {', '.join(SAMPLINGS)}")
    return SAMPLINGS[name]


def keeps_count(sampler: str, count: int) -> bool:
    """Whether Mitsuba's ``sampler`` takes exactly ``count`` samples per pixel when asked for
    ``count``. ``multijitter`` lays the samples on an r × ⌈n / r⌉ grid, r = ⌊√n⌋, and takes
    the whole grid (``multijitter.cpp``, set_sample_count; tests/test_sampling.py asks
    Mitsuba itself for 1–300)."""
    count = int(count)
    if sampler == "independent":
        return True
    if sampler == "multijitter":
        rows = math.isqrt(count)
        return rows * -(-count // rows) == count
    raise ValueError(f"sampler {sampler!r}: choose one of {', '.join(SAMPLERS)}")


def sampler_dict(recipe: Sampling, counts) -> dict:
    """The sensor's sampler for a scene that renders with every sample count of ``counts``
    (the beauty's spp, the guides', the motion-blur passes', 1 for the data pass): the
    recipe's own when it keeps each exactly, else ``independent`` (the frame's header says
    how many samples it holds; that must stay true)."""
    counts = sorted({int(c) for c in counts if int(c) >= 1})
    if all(keeps_count(recipe.sampler, c) for c in counts):
        return {"type": recipe.sampler}
    return {"type": "independent"}


__all__ = ["Sampling", "SAMPLINGS", "CURRENT", "PREVIOUS", "SAMPLERS", "sampling", "keeps_count", "sampler_dict"]
