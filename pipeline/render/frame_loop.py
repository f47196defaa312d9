"""Render a shot: build the Mitsuba scene once, then per frame write the rig's
vertex positions and normals, the skin maps (blush and wrinkle blended in)
and the camera and lights through ``mi.traverse`` parameters, ``update()``
once, render with ``seed = shot seed + frame`` (AOV layers beside the beauty,
denoised when the shot asks, the raw render kept beside it: :func:`finish_layers`) and write the layered EXR atomically
(:func:`pipeline.output.image_io.write_exr_layers`, its header contract there).

Two layers:

- :class:`ShotRenderer` is one process's warm state for one shot: the resolved
  shot, the rig and the Mitsuba scene, built on first use and kept. It renders
  a list of frames and reports one :class:`FrameResult` per frame *attempt*
  (an exception in one frame is caught, logged and reported; the other frames
  go on). Both the in-process path below and the farm's Dask tasks
  (:mod:`pipeline.farm.cluster`) render through it, so a frame is the same picture
  whichever process renders it.
- :func:`render_shot` is the in-process job: no cluster, frames in order in
  this process, each failed frame retried ``options.retries`` times, the
  folder's manifest (:mod:`pipeline.output.manifest`) and per-frame logs
  (``<out>/logs/<shot>.####.log``) kept up to date. This is the default of
  ``facerender render`` (and of ``make render``).

Input errors (:data:`INPUT_ERRORS`: a broken rig, an unrenderable shot) are not
faults: every attempt would meet them again. The character is loaded and checked
at every frame of the job before the first one renders
(:meth:`ShotRenderer.prepare`), and one met later still ends the job at once,
unretried (the CLI's exit 2), with the job recorded in the manifest as failed
with its reason; the frames finished before stay.

Frames whose EXR already decodes completely and was rendered with the same
settings (``facerender:settings`` in its header) are skipped (a rerun
resumes; a lost PNG preview is written again from the EXR); ``force`` re-renders them.
Frame logs are written like the images, atomically (never through a symlink). A write that fails (a full disk, a read-only folder)
stops the in-process job with an OSError: every other frame would fail alike.
"""

from __future__ import annotations

import functools
import hashlib
import json
import os
import socket
import time
import traceback
import warnings
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from rig import backend
from rig.controls import RigFrames, load_rig
from rig.errors import RigError
from rig.rig import check_frames, check_geometry
from rig.subdivision import MAX_LEVEL
from pipeline.output import image_io
from pipeline.output.atomic import append_text
from pipeline.shot.limits import check_frame
from pipeline.shot.frames import format_frames, normalise_frames, parse_frame_range
from pipeline.render.jobs import fault_hook_from_env, new_job_id, remove_stale_temporaries
from pipeline.scene import cryptomatte
from pipeline.scene.denoise import denoise
from pipeline.scene.build import build_scene
from pipeline.scene.dof_targets import check_targets, render_drivers
from pipeline.scene.prop_frames import prop_frames
from pipeline.scene.handle import AOV_NAMES, DENOISE_GUIDES, aov_layers
from pipeline.shot.data import QUALITY_LEVELS, Shot, ShotError
from pipeline.shot.reader import read_shot
from pipeline.shot.settings import format_product
from pipeline.shot.shutter import shutter_header, with_motion
from pipeline.scene.motion_blur import render_blurred
from pipeline.output.version_info import git_commit
from shading.colour import DEFAULT_VIEW, check_view, linear_to_display, working_chromaticities

# Frames evaluated by the rig in one batch: large enough to amortise the
# kernel launch, small enough that (F, N, 3) stays a few MB.
RIG_BATCH = 16

# Failed attempts of one frame before it is given up (so 1 + RETRIES attempts).
DEFAULT_RETRIES = 2

LOG_DIR = "logs"
MASK_DIR = "masks"

# Bad input, not a fault: found again on every attempt, so never retried (ExpressionError is a RigError).
INPUT_ERRORS = (RigError, ShotError)


@dataclass(frozen=True)
class RenderOptions:
    """Overrides of the shot's own settings (None = keep the shot's) and job knobs.

    frames: a farm-style spec (``"1-100x2,120"``, see :mod:`pipeline.shot.frames`) or
        an explicit sequence of frames (``(1, 5, 9)``: those frames, *not* a
        range); None renders the shot's own range. Every frame must lie in it.
    retries: failed attempts of a frame before it is marked failed.
    threads: Dr.Jit CPU threads in this process (None: Dr.Jit's default, all cores).
    texture_resolution: texels per side of the skin texture sets (None: the
        materials' own ``facerender:skinMaps:resolution``).
    write_masks: also write each skin group's UV-space blush and wrinkle masks per
        frame (:func:`mask_path`), for inspection.
    quality: ``preview`` or ``final`` (:data:`pipeline.shot.data.QUALITY_LEVELS`), over the
        shot's ``facerender:quality``; denoise: over the shot's ``facerender:denoise``.
    view: the display view of the PNG previews (:func:`shading.colour.display_views`), over
        the shot's ``facerender:view``. Only the previews change: the EXRs stay linear.
    aovs: the AOV layers to write beside the beauty (names of
        :data:`pipeline.scene.handle.AOV_NAMES`; ``()``: the beauty only), over the shot's.
    subdivision_level: over the shot's ``facerender:subdivisionLevel`` (0..
        :data:`rig.subdivision.MAX_LEVEL`; 0 renders the control cages).
    motion_samples: sub-frame passes of a frame whose camera shutter is open, over the
        shot's ``facerender:motionSamples`` (1..64; :mod:`pipeline.shot.shutter`).
    """

    frames: str | Sequence[int] | None = None
    width: int | None = None
    height: int | None = None
    spp: int | None = None
    force: bool = False
    preview: bool = True
    progress: bool = True
    retries: int = DEFAULT_RETRIES
    threads: int | None = None
    texture_resolution: int | None = None
    write_masks: bool = False
    quality: str | None = None
    denoise: bool | None = None
    aovs: Sequence[str] | None = None
    view: str | None = None
    subdivision_level: int | None = None
    motion_samples: int | None = None


@dataclass(frozen=True)
class FrameResult:
    """One frame attempt (or a skip). ``path`` is the frame's EXR."""

    frame: int
    path: Path
    skipped: bool
    seconds: float
    status: str = "done"  # "done" or "failed"
    attempt: int = 1
    worker: str = ""
    checksum: str = ""  # "sha256:<hex>" of the EXR file
    error: str = ""  # one line; the traceback is in the log
    log: str = ""  # the frame's log, relative to the output folder
    shot: str = ""

    @property
    def ok(self) -> bool:
        return self.status == "done"


class FramesFailed(RuntimeError):
    """Some frames failed every attempt; the others were rendered.

    results: the final result of every frame of the job."""

    def __init__(self, results: list[FrameResult]):
        self.results = results
        self.failed = [r for r in results if not r.ok]
        by_shot: dict[str, list[int]] = {}
        for r in self.failed:
            by_shot.setdefault(r.shot, []).append(r.frame)
        what = "; ".join(f"{shot}: frames {format_frames(frames)}" for shot, frames in by_shot.items())
        super().__init__(f"{len(self.failed)} frame(s) failed after retries ({what}); see the logs "
                         f"in {self.failed[0].path.parent / LOG_DIR if self.failed else LOG_DIR}")


def frame_path(out_dir: Path, shot_name: str, frame: int, ext: str = "exr", pattern: str | None = None) -> Path:
    """``out_dir/<shot>.####.<ext>``, or with a render product's ``pattern`` its file name
    for ``frame`` (:func:`pipeline.shot.settings.format_product`; only the name: the folder is
    ``out_dir``), the extension swapped for ``ext``."""
    if pattern:
        name = Path(format_product(pattern, frame)).name
        return Path(out_dir) / (name if ext == "exr" else str(Path(name).with_suffix(f".{ext}")))
    return Path(out_dir) / f"{shot_name}.{frame:04d}.{ext}"


def mask_path(out_dir: Path, shot_name: str, subset: str, frame: int) -> Path:
    """UV-space blush/wrinkle masks of one skin group (``--write-masks``)."""
    return Path(out_dir) / MASK_DIR / f"{shot_name}.{subset}.{frame:04d}.exr"


def log_path(out_dir: Path, shot_name: str, frame: int) -> Path:
    return Path(out_dir) / LOG_DIR / f"{shot_name}.{frame:04d}.log"


def apply_options(shot: Shot, opts: RenderOptions) -> Shot:
    """The shot with ``opts``' width/height/spp/quality/denoise/aovs/view/motion-samples overrides (the frame range is
    checked by :func:`select_frames`, not changed: camera samples stay per shot frame)."""
    changes = {}
    if opts.quality is not None:
        if opts.quality not in QUALITY_LEVELS:
            raise ValueError(f"--quality {opts.quality!r}: choose one of {', '.join(QUALITY_LEVELS)}")
        changes["quality"] = opts.quality
    if opts.denoise is not None:
        changes["denoise"] = bool(opts.denoise)
    if opts.view is not None:
        changes["view"] = check_view(opts.view, "--view")
    if opts.subdivision_level is not None:
        if not 0 <= opts.subdivision_level <= MAX_LEVEL:
            raise ValueError(f"--subdivision-level {opts.subdivision_level}: choose 0..{MAX_LEVEL}")
        changes["subdivision_level"] = int(opts.subdivision_level)
    if opts.aovs is not None:
        unknown = [a for a in opts.aovs if a not in AOV_NAMES]
        if unknown:
            raise ValueError(f"--aovs: unknown AOV(s) {', '.join(unknown)}; known: {', '.join(AOV_NAMES)}")
        changes["aovs"] = tuple(a for a in AOV_NAMES if a in opts.aovs)
    origin = dict(shot.origin)
    for name in ("width", "height", "spp"):
        value = getattr(opts, name)
        if value is not None:
            changes[name], origin[name] = value, f"--{name}"
    shot = replace(shot, **changes, origin=origin)
    shot = with_motion(shot, opts.motion_samples)  # the passes split the spp decided above
    check_frame(shot, origin, preview=opts.preview)  # sizes and memory, before any frame (ShotError)
    return shot


def select_frames(shot: Shot, frames: str | Sequence[int] | None) -> tuple[int, ...]:
    """The frames to render: ``frames`` (spec or list), or the shot's range."""
    wanted = normalise_frames(frames)
    if wanted is None:
        return tuple(shot.frames)
    outside = [f for f in wanted if not shot.frame_start <= f <= shot.frame_end]
    if outside:
        raise ShotError(f"{shot.path}: frames {format_frames(outside)} are outside the shot's range "
                        f"{shot.frame_start}-{shot.frame_end}")
    return wanted


def shot_settings(shot: Shot) -> dict:
    """The settings a frame is rendered with (recorded in the manifest)."""
    from pipeline import __version__

    out = {"width": shot.width, "height": shot.height, "spp": shot.spp, "max_depth": shot.max_depth,
           "seed": shot.seed, "quality": shot.quality, "denoise": shot.denoise, "aovs": list(shot.aovs),
           "variant": backend.MITSUBA_VARIANT, "facerender": __version__}
    if shot.subdivision_level:  # only when set: frames rendered before it existed stay done
        out["subdivision_level"] = shot.subdivision_level
    if shot.motion is not None:  # likewise: a shot without motion blur keeps its settings
        out["motion_samples"] = shot.motion.passes
    return out


def job_settings(shot: Shot, options: RenderOptions) -> dict:
    """:func:`shot_settings` plus the job's own knobs that change the pixels."""
    out = shot_settings(shot)
    if options.texture_resolution is not None:
        out["texture_resolution"] = int(options.texture_resolution)
    if options.write_masks:  # a frame rendered without its masks is not done for a job that wants them
        out["write_masks"] = True
    return out


def configure_threads(threads: int | None) -> None:
    """Dr.Jit's CPU thread pool size for this process (Mitsuba's LLVM variants
    render on it). Call before the first kernel; None keeps Dr.Jit's default."""
    if threads is None:
        return
    if threads < 1:
        raise ValueError(f"render threads must be at least 1, got {threads}")
    if not backend.USE_CUDA and backend.dr.thread_count() != threads:
        backend.dr.set_thread_count(int(threads))


def file_checksum(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            h.update(block)
    return "sha256:" + h.hexdigest()


def local_worker_name() -> str:
    return f"{socket.gethostname()}:{os.getpid()}"


def exr_header(path: Path) -> dict | None:
    """facerender's attributes of a complete EXR (None if it does not decode completely)."""
    try:
        _, spec = image_io.read_image(path)
    except OSError:
        return None
    return _header(spec)


def _header(spec) -> dict:
    keys = ("facerender:job", "facerender:worker", "facerender:renderSeconds", "facerender:settings")
    return {k: spec.getattribute(k) for k in keys}


def _header_seconds(value) -> float:
    """``facerender:renderSeconds`` as a number; 0 when the header holds something else
    (it only informs the manifest: a frame is not rendered again for it)."""
    if isinstance(value, (int, float)) and not isinstance(value, bool) and np.isfinite(value) and value >= 0:
        return float(value)
    return 0.0


def restore_preview(exr: Path, png: Path, pixels: np.ndarray | None = None, spec=None,
                    view: str = DEFAULT_VIEW) -> bool:
    """Write ``png`` from the beauty of the complete EXR ``exr`` when it is missing or does
    not decode (a frame skipped as done keeps its preview; nothing is rendered again).
    ``pixels``/``spec``: the EXR as :func:`pipeline.output.image_io.read_image` gave it, if
    already read; ``view``: the display view. Returns whether it wrote one; a preview that
    cannot be written is a warning."""
    if not png.is_symlink() and image_io.image_is_complete(png):
        return False
    try:
        if pixels is None:
            pixels, spec = image_io.read_image(exr)
        index = {n: i for i, n in enumerate(spec.channelnames)}
        if not all(c in index for c in "RGB"):
            return False
        image_io.write_png(png, linear_to_display(pixels[..., [index["R"], index["G"], index["B"]]], view=view))
    except OSError as exc:
        warnings.warn(f"{png}: cannot write the preview again from {exr.name}: {exc}")
        return False
    return True


def record_frames_on_disk(manifest, shot: Shot, out_dir: Path, settings: dict) -> int:
    """A ``done`` record, from its EXR header, for every frame of ``shot``'s range whose EXR
    decodes completely: what a manifest moved aside as corrupt (``manifest.recovered_from``)
    knew, rebuilt from the files that are the truth. ``settings``: the job's (the shot's
    record). Returns the number of frames recorded."""
    manifest.shot(shot.name, shot.path, settings)
    n = 0
    for f in shot.frames:
        path = frame_path(out_dir, shot.name, f, pattern=shot.product_pattern)
        header = exr_header(path) if path.is_file() else None
        if header is None:
            continue
        fields = dict(status="done", file=path.name, checksum=file_checksum(path),
                      worker=str(header.get("facerender:worker") or ""),
                      seconds=_header_seconds(header.get("facerender:renderSeconds")),
                      job=str(header.get("facerender:job") or ""))
        try:
            rendered_with = json.loads(header.get("facerender:settings") or "")
        except (TypeError, ValueError):
            rendered_with = None
        if isinstance(rendered_with, dict):
            fields["settings"] = rendered_with
        if log_path(out_dir, shot.name, f).is_file():
            fields["log"] = str(log_path(out_dir, shot.name, f).relative_to(out_dir))
        manifest.set_frame(shot.name, f, **fields)
        n += 1
    return n


def settings_text(settings: dict) -> str:
    """The settings as one canonical string (an EXR header attribute: a rerun compares it)."""
    return json.dumps(settings, sort_keys=True, separators=(",", ":"))


def frame_aovs(shot: Shot) -> tuple[str, ...]:
    """The AOVs to render for a frame of ``shot`` (in :data:`AOV_NAMES` order): the shot's,
    and the albedo and normal guides when it is denoised, even where the product omits them."""
    wanted = set(shot.aovs) | ({"albedo", "N"} if shot.denoise else set())
    return tuple(a for a in AOV_NAMES if a in wanted)


def finish_layers(shot: Shot, handle, rgba: np.ndarray, layers: dict) -> tuple[np.ndarray, dict, dict]:
    """A frame's layers as the EXR gets them, from what ``handle.render_layers`` gave.

    Denoised (``shot.denoise``): the main ``R G B A`` is OIDN's result (alpha is
    not denoised) and the render as it came out of the path tracer is kept as
    the ``noisy`` layer. Then only the layers of ``shot.aovs`` stay (a guide
    rendered for the denoiser alone goes). Returns (rgba (H, W, 4), {layer:
    pixels}, header attributes naming the ids: ``facerender:objectIds`` /
    ``materialIds`` and each Cryptomatte type's ``cryptomatte/<key>/…``)."""
    keep = {name for aov in shot.aovs for name in aov_layers(aov)}
    out = {k: v for k, v in layers.items() if k in keep}
    if shot.denoise and DENOISE_GUIDES["albedo"] in layers:
        # final: guides past the eyes' see-through layers at 64 spp, clean enough for cleanAux
        # unfiltered (prefiltering smoothed the pupils away; bench denoise --clean-reference)
        rgb = denoise(np.maximum(rgba[..., :3], 0.0), layers[DENOISE_GUIDES["albedo"]], layers[DENOISE_GUIDES["N"]],
                      clean_aux=True)
    elif shot.denoise:
        # Prefiltered guides (OIDN's two-pass mode) only at final (here: a motion-blurred frame):
        # they lowered final's FLIP 0.0387 -> 0.0373 (bench denoise) but cost three slower
        # filter passes, +3.8 s a 512² frame here, a fifth of a preview frame.
        rgb = denoise(np.maximum(rgba[..., :3], 0.0), layers["albedo"], layers["N"],
                      prefilter=shot.quality == "final")
    if shot.denoise:
        out["noisy"] = rgba
        rgba = np.concatenate([rgb, rgba[..., 3:]], axis=-1)
    header = {"facerender:objectIds": handle.object_names if "objectId" in out else None,
              "facerender:materialIds": handle.material_names if "materialId" in out else None}
    for typename in cryptomatte.TYPES:
        if typename in shot.aovs:
            header.update(handle.crypto_header(typename))
    return rgba, out, header


# A fault hook: called mid-frame (after the render, before the EXR is written)
# with (shot name, frame, attempt, EXR path); it may raise or end the process.
# See pipeline.render.jobs.fault_hook_from_env.
FaultHook = Callable[[str, int, int, Path], None]


class ShotRenderer:
    """One process's warm state for one shot: the resolved shot (with the
    job's width/height/spp overrides), the rig and the Mitsuba scene.

    The rig and scene are built on the first frame and kept, so a farm worker
    that gets several tasks of the same shot builds them once. Not thread-safe:
    one render at a time per process (Dr.Jit's pool does the parallel work).
    """

    def __init__(self, shot_path: str | Path, options: RenderOptions = RenderOptions()):
        self.shot_path = Path(shot_path)
        self.shot = apply_options(read_shot(shot_path), options)
        self.options = options
        if options.texture_resolution is not None and not 16 <= options.texture_resolution <= 8192:
            raise ValueError(f"texture resolution must be 16..8192 texels, got {options.texture_resolution}")
        self.settings = job_settings(self.shot, options)
        self._rigs: list = []  # rig.rig.Rig or rig.controls.ControlledRig, one per shot.characters
        self._checked: set[int] = set()  # frames prepare() has checked
        self._handle = None
        self.frames_rendered = 0
        self.build_seconds = 0.0

    def __repr__(self) -> str:
        state = repr(self._handle) if self._handle is not None else "scene not built yet"
        return f"ShotRenderer({self.shot_path}, {state}, {self.frames_rendered} frame(s) rendered)"

    @property
    def _rig(self):
        """The first character's rig (None before :meth:`prepare`): what single-character
        tools (the benches) use."""
        return self._rigs[0] if self._rigs else None

    def prepare(self, frames: Iterable[int]) -> None:
        """Load the rigs (once, one per character of the shot) and check each at ``frames``
        (shot frames) before any of them renders: the character as
        :func:`rig.usd_import.load_character` checks it,
        then the DOFs, expressions and pose at each frame (:func:`rig.rig.check_frames`; where
        the character's transforms animate, it also samples them at all of these frames, so
        the batches that render them never reach pxr).
        Raises an input error (:data:`INPUT_ERRORS`); frames already checked are not again."""
        if not self._rigs:
            rigs = [load_rig(self.shot.stage, skel_root=root) for root in self.shot.characters]
            check_targets(self.shot, render_drivers(self.shot, rigs))  # what each character's render DOFs name
            self._rigs = rigs
        todo = sorted({int(f) for f in frames} - self._checked)
        for start in range(0, len(todo), 1024):  # (F, J) numbers per chunk: bounded memory on long shots
            times = np.concatenate([self.sample_times(f) for f in todo[start:start + 1024]])
            for rig in self._rigs:
                check_frames(rig, times)
        self._checked.update(todo)

    def evaluate(self, frames: Sequence[int], check: bool = True) -> RigFrames:
        """The scene's per-mesh geometry for shot ``frames`` (one batch), world space, at each
        frame's sample times (:meth:`sample_times`: its own, or a blurred frame's sub-frames),
        concatenated in frame order: each rig's MeshFrames in :attr:`Shot.characters` order,
        then the props' (:func:`pipeline.scene.prop_frames.prop_frames`; None for a static one),
        the order :func:`pipeline.scene.build.build_scene` numbers the meshes in, with the
        render DOFs' values (``render_values``, :class:`rig.controls.RigFrames`). Props are read
        per whole frame, so a blurred frame's sub-frames all see the frame's own props (they
        are not motion-blurred). check: a NaN or inf point is a RigError naming the
        character's file and mesh."""
        times = [self.sample_times(f) for f in frames]
        codes = np.concatenate(times)
        geometry = RigFrames()
        for owner, rig in enumerate(self._rigs):
            meshes = rig.evaluate(codes, space="world")
            if check:
                check_geometry(meshes, codes / self.shot.time_codes_per_frame, rig.character.source)
            geometry += meshes
            # keyed (character, DOF): two characters' DOFs of one name stay apart
            geometry.render_values.update({(owner, n): v for n, v in getattr(meshes, "render_values", {}).items()})
        if self.shot.props:
            index = [f - self.shot.frame_start for f, t in zip(frames, times) for _ in t]
            geometry += prop_frames(self.shot.props, index)
        return geometry

    def sample_times(self, frame: int) -> np.ndarray:
        """The stage time codes ``frame`` is rendered from: its own, or with an open shutter its
        sub-frame samples (:class:`pipeline.shot.data.Motion`), (1,) or (M,) float64."""
        if self.blurred(frame):
            return self.shot.motion.time_codes[frame - self.shot.frame_start]
        return self.shot.time_codes([frame])

    def blurred(self, frame: int) -> bool:
        """Whether ``frame``'s shutter is open (it renders as sub-frame passes)."""
        motion = self.shot.motion
        return motion is not None and bool(motion.blurred[frame - self.shot.frame_start])

    def _batches(self, frames: list[int]) -> list[list[int]]:
        """``frames`` in rig batches: up to RIG_BATCH sharp frames, and each blurred frame alone
        (its M sub-frames are one batch). A blurred batch always has M time codes: the rig's
        kernels depend on the batch's size, so a differently sized batch would compile anew."""
        batches, sharp = [], []
        for f in frames:
            if self.blurred(f):
                batches += ([sharp] if sharp else []) + [[f]]  # in frame order
                sharp = []
                continue
            sharp.append(f)
            if len(sharp) == RIG_BATCH:
                batches.append(sharp)
                sharp = []
        return batches + ([sharp] if sharp else [])

    def _ensure_scene(self, frames: Iterable[int] = ()) -> None:
        t0 = time.perf_counter()
        self.prepare(frames)
        if self._handle is None:
            self._handle = build_scene(self.shot, self._rigs, self.options.texture_resolution)
            if any(part.skin is not None and part.skin.wants_strain for part in self._handle.parts):
                for rig in self._rigs:  # the skin's microstructure follows the surface's strain
                    getattr(rig, "rig", rig).strain_outputs = True
            self.build_seconds = time.perf_counter() - t0

    def render(self, frames: Iterable[int], out_dir: str | Path, *, attempts: dict[int, int] | None = None,
               preview: bool = True, job_id: str = "", worker: str = "", skip: Callable[[int], FrameResult | None]
               | None = None, fault: FaultHook | None = None,
               on_frame: Callable[[FrameResult], None] | None = None) -> list[FrameResult]:
        """Render ``frames`` into ``out_dir``; one result per frame.

        attempts: the attempt number of each frame (for its log; default 1).
        skip: called per frame before rendering; a result means "already done, skip".
        fault: the test hook (see :data:`FaultHook`).
        on_frame: called with each result as soon as it is known.
        A write that fails with OSError is raised (the output folder is unusable), and so is
        an input error (:data:`INPUT_ERRORS`: every frame would meet it; the rig is checked at
        all of ``frames`` before the first renders); any other exception fails only that
        frame's attempt.
        """
        out_dir = Path(out_dir)
        attempts = attempts or {}
        worker = worker or local_worker_name()
        results: list[FrameResult] = []

        def report(result: FrameResult) -> None:
            results.append(result)
            if on_frame is not None:
                on_frame(result)

        todo = []
        for f in frames:
            done = skip(f) if skip is not None else None
            if done is not None:
                report(done)
            else:
                todo.append(int(f))
        for batch in self._batches(todo):
            t0 = time.perf_counter()
            try:
                self._ensure_scene(todo)  # all of this call's frames checked before the first renders
                # Frames are sampled at their time codes (frame · tcps / fps; see Shot), a blurred
                # frame at its sub-frames' (pipeline.shot.shutter), all of the batch in one call.
                geometry = self.evaluate(batch)
            except INPUT_ERRORS:
                raise  # the input, not a fault: not a failed attempt (see above)
            except Exception as exc:  # the whole batch fails this attempt
                text = traceback.format_exc()
                for f in batch:
                    report(self._failed(out_dir, f, attempts.get(f, 1), worker, job_id, exc, text,
                                        time.perf_counter() - t0))
                continue
            rig_seconds = (time.perf_counter() - t0) / len(batch)
            first = np.cumsum([0] + [len(self.sample_times(f)) for f in batch])  # each frame's first sample
            for i, frame in enumerate(batch):
                report(self._frame(out_dir, geometry, int(first[i]), frame, attempts.get(frame, 1), preview, job_id,
                                   worker, fault, rig_seconds))
        return results

    def frame_path(self, out_dir, frame: int, ext: str = "exr") -> Path:
        """Where ``frame`` goes (the render product's pattern, if the shot has one)."""
        return frame_path(out_dir, self.shot.name, frame, ext, self.shot.product_pattern)

    def _frame(self, out_dir, geometry, i, frame, attempt, preview, job_id, worker, fault, rig_seconds):
        shot = self.shot
        path = self.frame_path(out_dir, frame)
        # A line before the work: a worker that dies mid-frame leaves "started" without an outcome.
        self._log(out_dir, frame, attempt, worker, job_id, "started", None)
        t0 = time.perf_counter()
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            try:
                handle = self._handle
                if self.blurred(frame):  # the shutter is open: sub-frame passes
                    rgba, layers = render_blurred(handle, geometry, i, frame - shot.frame_start, shot.seed + frame,
                                                  frame_aovs(shot), with_centre=self.options.write_masks)
                else:
                    handle.set_frame(geometry, i, frame - shot.frame_start)
                    rgba, layers = handle.render_layers(shot.seed + frame, frame_aovs(shot))
                rgba, layers, header = finish_layers(shot, handle, rgba, layers)
                if fault is not None:
                    fault(shot.name, frame, attempt, path)
                seconds = time.perf_counter() - t0
                meta = _metadata(shot, frame, seconds, job_id, worker)
                meta.update({"facerender:settings": settings_text(self.settings), **header})
                # OSError from a write is not caught: the output folder is unusable (see render()).
                if self.options.write_masks:  # before the EXR: a frame whose EXR exists has its masks
                    for part in handle.parts:
                        maps = handle.maps.get(part.key)
                        if maps is not None:
                            # (two characters have groups of the same name: theirs by mesh path then)
                            group = part.name if len(self._rigs) == 1 else part.key
                            image_io.write_masks_exr(mask_path(out_dir, shot.name, group, frame),
                                                     {"blush": np.array(maps["blush_mask"]),
                                                      "wrinkle": np.array(maps["wrinkle_mask"])}, meta)
                image_io.write_exr_layers(path, rgba, layers, meta)
                if preview:
                    image_io.write_png(self.frame_path(out_dir, frame, "png"),
                                       linear_to_display(rgba[..., :3], view=shot.view))
                checksum = file_checksum(path)
            except OSError:
                raise
            except INPUT_ERRORS:
                self._log(out_dir, frame, attempt, worker, job_id, "failed (input error: the job ends, unretried)",
                          traceback.format_exc(), caught)
                raise
            except Exception as exc:
                return self._failed(out_dir, frame, attempt, worker, job_id, exc, traceback.format_exc(),
                                    time.perf_counter() - t0, caught)
        self.frames_rendered += 1
        seconds = time.perf_counter() - t0
        log = self._log(out_dir, frame, attempt, worker, job_id, "done",
                        f"rendered in {seconds:.3f} s (rig {rig_seconds:.3f} s/frame in its batch; scene built in "
                        f"{self.build_seconds:.2f} s, {self.frames_rendered} frame(s) by this process)\n"
                        f"wrote {path.name} {checksum}", caught)
        return FrameResult(frame, path, False, seconds, "done", attempt, worker, checksum, "", log, shot.name)

    def _failed(self, out_dir, frame, attempt, worker, job_id, exc, text, seconds, caught=()):
        error = f"{type(exc).__name__}: {exc}".splitlines()[0][:500]
        log = self._log(out_dir, frame, attempt, worker, job_id, "failed", text, caught)
        return FrameResult(frame, self.frame_path(out_dir, frame), False, seconds, "failed", attempt,
                           worker, "", error, log, self.shot.name)

    def _log(self, out_dir, frame, attempt, worker, job_id, status, body, caught=()) -> str:
        """Append one block per attempt to the frame's log; returns its path
        relative to ``out_dir``. A log that cannot be written is a warning only."""
        path = log_path(out_dir, self.shot.name, frame)
        stamp = time.strftime('%Y-%m-%dT%H:%M:%S%z')
        if body is None:
            lines = [f"--- {self.shot.name} frame {frame} attempt {attempt} started on {worker} ({stamp})"]
            body = ""
        else:
            lines = [f"=== {self.shot.name} frame {frame} attempt {attempt}: {status} ({stamp})",
                     f"worker {worker}, job {job_id or '-'}, shot {self.shot.path}",
                     "settings " + ", ".join(f"{k}={v}" for k, v in self.settings.items())]
            lines += [f"warning: {w.category.__name__}: {w.message}" for w in caught]
            lines += [body.rstrip(), ""]
        try:
            # Atomically, as the frames are written: a symlink planted at the log's name is replaced, not followed.
            append_text(path, "\n".join(lines) + "\n")
        except OSError as exc:
            warnings.warn(f"{path}: cannot write the frame log: {exc}")
        return str(path.relative_to(out_dir))


def skip_if_done(out_dir: Path, shot_name: str, *, force: bool, job_id: str, settings: dict | None = None,
                 pattern: str | None = None, preview: bool = False,
                 view: str = DEFAULT_VIEW) -> Callable[[int], FrameResult | None]:
    """The skip rule of a job: a frame is done when its EXR decodes completely and was
    rendered with ``settings`` (when given; a frame of another resolution, spp, quality …
    is rendered again); with ``force``, only when this job itself wrote it (a task
    rescheduled after a worker died must not render its finished frames again).
    preview: a done frame whose PNG preview is gone gets it back from the EXR, through ``view``.
    The view is not a setting of the frame: a preview of another view is not written again."""
    wanted = settings_text(settings) if settings is not None else None

    def skip(frame: int) -> FrameResult | None:
        path = frame_path(out_dir, shot_name, frame, pattern=pattern)
        try:
            pixels, spec = image_io.read_image(path)
        except OSError:
            return None
        header = _header(spec)
        if force and header.get("facerender:job") != job_id:
            return None
        if wanted is not None and header.get("facerender:settings") != wanted:
            return None
        if preview:
            restore_preview(path, frame_path(out_dir, shot_name, frame, "png", pattern), pixels, spec, view)
        return FrameResult(frame, path, True, _header_seconds(header.get("facerender:renderSeconds")), "done", 0,
                           str(header.get("facerender:worker") or ""), file_checksum(path), "", "", shot_name)

    return skip


def render_shot(shot_path: str | Path, output_dir: str | Path | None = None,
                options: RenderOptions = RenderOptions(), *, fault: FaultHook | None = None) -> list[FrameResult]:
    """Render a shot's frames (``options.frames`` or its range) in this process
    to ``output_dir/<shot>.####.exr`` (+ ``.png`` previews); default folder
    ``renders/<shot>``. Returns the final result of every frame, in frame order.

    A frame that raises is retried ``options.retries`` times; frames that fail
    every attempt raise :class:`FramesFailed` once all others are done. An input
    error (:data:`INPUT_ERRORS`) is raised as it is, unretried: before the job
    starts when :meth:`ShotRenderer.prepare` finds it, else ending the job.
    ``fault`` defaults to the ``FACERENDER_FAULT`` test hook (pipeline.render.jobs).
    """
    from pipeline.output.manifest import Manifest

    renderer = ShotRenderer(shot_path, options)
    shot = renderer.shot
    frames = select_frames(shot, options.frames)
    out_dir = Path(output_dir) if output_dir is not None else Path("renders") / shot.name
    out_dir.mkdir(parents=True, exist_ok=True)
    if options.retries < 0:
        raise ValueError(f"retries must be at least 0, got {options.retries}")
    job_id = new_job_id()
    fault = fault if fault is not None else fault_hook_from_env()

    skip = skip_if_done(out_dir, shot.name, force=options.force, job_id=job_id, settings=renderer.settings,
                        pattern=shot.product_pattern, preview=options.preview, view=shot.view)
    final: dict[int, FrameResult] = {}
    todo = []
    for f in frames:
        done = skip(f)
        if done is not None:
            final[f] = done
        else:
            todo.append(f)
    # Read (and checked) even when nothing is left to render: a corrupt one is moved aside and
    # rebuilt from the EXRs now, not left for `status` to trip over.
    manifest = Manifest.load(out_dir)
    if manifest.recovered_from is not None:
        record_frames_on_disk(manifest, shot, out_dir, renderer.settings)
    if not todo:
        manifest.save()  # (writes only a rebuilt manifest)
        return [final[f] for f in sorted(final)]
    try:
        renderer.prepare(todo)  # input errors before the job starts: nothing rendered, nothing recorded
    except INPUT_ERRORS:
        raise
    except Exception:
        pass  # a fault (not the input): the frame loop meets it again and retries it

    manifest.shot(shot.name, shot.path, renderer.settings)
    for r in final.values():  # frames rendered before manifests (or by hand) get a record
        if (manifest.frame(shot.name, r.frame) or {}).get("status") != "done":
            manifest.set_frame(shot.name, r.frame, status="done", file=r.path.name, checksum=r.checksum,
                               worker=r.worker, seconds=r.seconds, settings=renderer.settings)
    for f in todo:
        manifest.set_frame(shot.name, f, status="pending", job=job_id)
    manifest.begin_job({"id": job_id, "mode": "in-process", "workers": 1, "threads": options.threads,
                        "shots": [str(Path(shot.path).resolve())], "frames": format_frames(todo),
                        "retries": options.retries})
    manifest.save()  # fails early, before any rendering, if the folder is not writable
    configure_threads(options.threads)

    bar = _progress(len(todo), shot.name, options.progress)
    try:
        pending = list(todo)
        for attempt in range(1, options.retries + 2):
            if not pending:
                break
            again = []

            def on_frame(r: FrameResult, attempt=attempt, again=again) -> None:
                # Called as each frame finishes, so the bar and the manifest move with the work.
                record_result(manifest, r, renderer.settings, job_id)
                if r.ok or attempt > options.retries:
                    final[r.frame] = r
                    bar.done(r.ok)
                else:
                    again.append(r.frame)
                    bar.retry()
                manifest.save(at_most_every=1.0)

            renderer.render(pending, out_dir, attempts={f: attempt for f in pending}, preview=options.preview,
                            job_id=job_id, fault=fault, on_frame=on_frame)
            pending = again
    except INPUT_ERRORS as exc:
        # Found mid-job (the scene build, a frame): the job ends, unretried; the frames
        # it did not reach stay pending, the finished ones done.
        manifest.end_job(job_id, rendered=sum(1 for r in final.values() if r.ok and not r.skipped),
                         failed="", error=f"{type(exc).__name__}: {exc}")
        try:
            manifest.save()
        except OSError:
            pass  # the input error is the news; the frames already written are complete
        raise
    except BaseException as exc:
        manifest.end_job(job_id, interrupted=f"{type(exc).__name__}: {exc}")
        try:
            manifest.save()
        except OSError:
            pass  # the same full disk; the frames already written are complete
        raise
    finally:
        bar.close()
    remove_stale_temporaries(out_dir)  # of a process killed in an earlier job
    failed = [r.frame for r in final.values() if not r.ok]
    manifest.end_job(job_id, rendered=sum(1 for r in final.values() if r.ok and not r.skipped),
                     failed=format_frames(failed))
    manifest.save()
    results = [final[f] for f in sorted(final)]
    if failed:
        raise FramesFailed(results)
    return results


def record_result(manifest, r: FrameResult, settings: dict, job_id: str) -> None:
    """One frame attempt's result into the manifest."""
    prev = manifest.frame(r.shot, r.frame) or {}
    if r.skipped:
        if prev.get("status") != "done":
            manifest.set_frame(r.shot, r.frame, status="done", file=r.path.name, checksum=r.checksum,
                               worker=r.worker, seconds=r.seconds, settings=settings)
        return
    attempts = prev.get("attempts", 0) if prev.get("job") == job_id else 0
    fields = dict(status="done" if r.ok else "failed", attempts=max(attempts, 0) + 1, worker=r.worker,
                  seconds=round(r.seconds, 4), settings=settings, file=r.path.name, log=r.log, job=job_id)
    if r.ok:
        fields.update(checksum=r.checksum, error="")
    else:
        fields.update(error=r.error, checksum="")
    manifest.set_frame(r.shot, r.frame, **fields)


@functools.lru_cache(maxsize=1)
def _git_commit() -> str | None:
    return git_commit()  # once per process: it runs git


def _metadata(shot: Shot, frame: int, seconds: float, job_id: str = "", worker: str = "") -> dict:
    import mitsuba as mi

    from pipeline import __version__

    return {
        "framesPerSecond": shot.fps,
        "chromaticities": working_chromaticities(),
        "capDate": time.strftime("%Y:%m:%d %H:%M:%S"),
        "Software": f"facerender {__version__} (Mitsuba {mi.__version__}, {backend.MITSUBA_VARIANT})",
        "HostComputer": socket.gethostname(),
        "facerender:version": __version__,
        "facerender:gitCommit": _git_commit(),
        "facerender:quality": shot.quality,
        "facerender:shot": str(shot.path),
        "facerender:frame": int(frame),
        "facerender:spp": int(shot.spp),
        "facerender:seed": int(shot.seed + frame),
        "facerender:renderSeconds": float(round(seconds, 4)),
        "facerender:job": job_id,
        "facerender:worker": worker,
        **shutter_header(shot, frame - shot.frame_start),
    }


@dataclass
class JobProgress:
    """One aggregated bar for a job: frames done, failed and retried, with ETA."""

    total: int
    desc: str
    enabled: bool = True
    done_n: int = 0
    failed_n: int = 0
    retried_n: int = 0
    _bar: object = field(default=None, repr=False)

    def __post_init__(self):
        if self.enabled:
            from tqdm import tqdm

            self._bar = tqdm(total=self.total, desc=self.desc, unit="frame", dynamic_ncols=True)
            self._postfix()

    def _postfix(self):
        if self._bar is not None:
            self._bar.set_postfix_str(f"done={self.done_n} failed={self.failed_n} retried={self.retried_n}",
                                      refresh=False)

    def done(self, ok: bool = True) -> None:
        if ok:
            self.done_n += 1
        else:
            self.failed_n += 1
        self._postfix()
        if self._bar is not None:
            self._bar.update(1)

    def retry(self) -> None:
        self.retried_n += 1
        self._postfix()
        if self._bar is not None:
            self._bar.refresh()

    def close(self) -> None:
        if self._bar is not None:
            self._bar.close()


def _progress(total: int, name: str, enabled: bool) -> JobProgress:
    return JobProgress(total, f"render {name}", enabled)


__all__ = ["RenderOptions", "FrameResult", "FramesFailed", "ShotRenderer", "render_shot", "parse_frame_range",
           "frame_path", "log_path", "select_frames", "shot_settings", "job_settings", "configure_threads", "skip_if_done",
           "record_result", "record_frames_on_disk", "restore_preview", "JobProgress", "DEFAULT_RETRIES",
           "INPUT_ERRORS", "frame_aovs", "finish_layers"]
