"""``facerender bake``: a UsdSkel shot baked to plain time-sampled geometry.

The output is the input stage flattened into one layer, in which every skinned
mesh carries time-sampled ``points``, ``normals`` and ``extent`` computed by
:meth:`rig.rig.Rig.evaluate` in *mesh space*: the skinned prim's own local
space, the space ``UsdSkel.BakeSkinning`` writes (skinning happens in skel
space; the result is taken to the mesh by skelLocalToWorld ·
inverse(meshLocalToWorld)). Any USD tool then plays the shot without UsdSkel.

What ``UsdSkel.BakeSkinning`` does to the skinning itself, and what we do the
same way (OpenUSD ``pxr/usd/usdSkel/bakeSkinning.cpp``,
``_ConvertSkelRootsToXforms``): every SkelRoot above a baked prim becomes an
``Xform`` (type name changed, specifier ``def``). Skinning in UsdSkel (the
``UsdSkel.Cache``, Hydra's UsdSkelImaging, ``BakeSkinning`` itself) is only
discovered under a SkelRoot, so a UsdSkel-aware viewer no longer skins the
baked points a second time. Bindings (``skel:skeleton``, joint influences,
blend-shape targets) and the Skeleton/SkelAnimation prims stay, inert, as in
BakeSkinning's output. Model ancestors that author ``extentsHint`` get it
recomputed per baked frame (BakeSkinning's ``updateExtentHints``).

Differences from BakeSkinning, on purpose: the default (non-time-sampled)
values stay the rest pose as authored (BakeSkinning overwrites them with the
pose at the default time); samples are written at the time codes of the
whole frames in the range (frame f at time code f · timeCodesPerSecond /
framesPerSecond, the rule ``facerender render`` samples frames by, see
:class:`pipeline.shot.data.Shot`), not also at off-frame animation samples.

An output that the input composes (the input itself under any name, a layer of
its layer stack, a reference, payload or value clip, also one named but
missing) is refused before anything is written.

Order of work: open → refuse an output the input composes → resolve the rig once →
flatten → open the output (:mod:`rig.bake_output`: a crate output streams, a text one
stays in memory) → evaluate chunks of frames (a rig with DOF controls: its pose sampled
once for all of them), the next chunk's kernels running while the last one's samples are
written → (crate) save after each chunk: crate appends the new samples to the file and
memory lets go of them → the rest of the flattened layer copied in (crate) → write →
rename over the target. A failure at any point leaves no output file (and no temporary
one).

Where a whole-process bake of the ICT head (240 frames, all joints and shapes) spends
its time and memory, and what changed (``facerender bench bake``, README): start-up
imports (numpy, pxr, drjit and its libLLVM: ~0.6 s, ~190 MB before the stage opens,
72 MB of it drjit's), resolving the rig (~0.6 s, +70 MB), the kernels (~2 ms a frame
with all 57 shapes), and turning the output into VtArrays, which was the largest
host cost: ``Vt.Vec3fArray.FromNumpy`` converts element by element (0.8 ms per
array, 480 arrays), now one memcpy (:func:`vec3f_array`); numpy's ``min(axis=1)``
for the extents (0.6 s, now 0.04 s, :func:`_extents`); a float32 copy of every chunk
(now views). Memory: the samples (154 MB) no longer all wait in memory for the export.
Issue 19's second round: ``facerender``'s CLI had come to import colour-science and
scipy at start-up (through ``pipeline.shot.settings``, for one --help limit): ~110 MB
and ~1 s of the bake; it no longer does. The device's blend-shape table is one copy of
the offsets (packed records; 10 MB less) and the rig's host layout reads them in place
(9 MB less). Third round (the asset gained 10 dense identity shapes: 67 shapes, 636,521
stored offsets; peak 321 MB against pxr's 288): ``rig.morph.build_layout`` concatenated
and sorted the shapes' pieces, ~3.6x the records' 19 MB alive at once and a fragmented
heap after; it now writes each entry into its slot of the records (1.45x, the rig 24 MB
less anonymous memory), the host layout reads its sub-shape indices from them too
(2.4 MB), and a chunk's samples become VtArrays before the next chunk is launched, so
one chunk of the rig's output is alive instead of two (~12 MB): 288 MB, level with pxr.
Fourth round (wall time; bench bake, fresh processes alternating, load ~5): 3.69 s against
pxr's 3.52 before; every crate save rewrote the whole flattened layer's structure (2,378
specs, ~16 ms a save, 15 saves): the output now streams into a layer of the prim hierarchy
and the sampled attributes only, and the rest is copied in once (:mod:`rig.bake_output`);
the DOF controls' pose is sampled once for the whole bake (one expression kernel, not one a
chunk); the interpreter's teardown of drjit, libLLVM and pxr after a finished bake (~0.2 s)
is skipped (``pipeline.cli`` ends the process with ``os._exit`` once the output is renamed
and stdout flushed); ``build_layout`` scatters whole records; start-up reads no wheel
metadata (``rig.backend``) and imports no shot or manifest modules.
"""

from __future__ import annotations

import math
import os
import tempfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from rig.bake_output import BakeOutput, open_output
from rig.errors import RigError
from rig.usd_import import check_composition, open_stage

__all__ = ["bake_usd", "bake_times", "vec3f_array", "CHUNK_FRAMES"]

# Frames evaluated per Rig.evaluate call: bounds memory (ICT face: 16 frames ×
# 26,719 points × (points + normals) × 3 floats ≈ 10 MB of output per chunk; one chunk
# of output and one of VtArrays are alive at once, see _write_samples). With 67 shapes,
# fresh processes alternating (load ~3.5): 12 → 281 MB but 12 % slower (B = 8 frames per
# lane, 4 padding lanes, 5 more saves), 16 → 288 MB. Whole-process
# bake of 240 frames (issue 19, kernels cached, load ~22, 3 runs each): 32 → 271 MB peak,
# 24 → 259 MB, 16 → 248 MB, wall level within the noise (median 21.9, 19.4, 20.5 s).
# 16 keeps B = 16 frames per lane with no padding lanes (24 would pad to 32).
CHUNK_FRAMES = 16
_SUFFIXES = (".usd", ".usda", ".usdc")
_EPS = 1e-9


def bake_times(start: float, end: float, step: float = 1.0) -> np.ndarray:
    """(F,) float64 time codes of the whole frames in [start, end]: k · step for whole k,
    step = timeCodesPerSecond / framesPerSecond (the time codes one frame spans). A start
    on a frame (the common case) gives start, start + step, … ≤ end; one between two
    frames begins at the next frame, where a render of the shot samples too."""
    first = math.ceil(start / step - _EPS)
    last = math.floor(end / step + _EPS)
    return step * np.arange(first, last + 1, dtype=np.float64)


def _skel_roots(stage, in_path: Path) -> list[str]:
    from pxr import UsdSkel

    roots = [str(p.GetPath()) for p in stage.Traverse() if p.IsA(UsdSkel.Root)]
    if not roots:
        raise RigError("no SkelRoot prim: nothing to bake", file=in_path)
    return roots


def _frame_range(stage, rigs, in_path: Path, frames, roots) -> tuple[float, float]:
    """Validated (start, end): default = the animation range; must lie within what the stage gives."""
    anim = [r.time_range for r in rigs if r.time_range is not None]
    spans = [(float(a), float(b)) for a, b in anim]
    stage_span = None
    if stage.HasAuthoredTimeCodeRange():
        stage_span = (float(stage.GetStartTimeCode()), float(stage.GetEndTimeCode()))
        spans.append(stage_span)
    where = dict(file=in_path, prim=roots[0] if len(roots) == 1 else None)

    if frames is None:
        if anim:
            return min(a for a, _ in anim), max(b for _, b in anim)
        if stage_span is not None:
            return stage_span
        raise RigError("the skeleton has no animation and the stage no authored time code "
                       "range: pass frames=(start, end)", **where)

    try:
        start, end = frames
        start, end = float(start), float(end)
    except (TypeError, ValueError):
        raise RigError(f"frames must be (start, end) time codes, got {frames!r}", **where) from None
    if not (math.isfinite(start) and math.isfinite(end)):
        raise RigError(f"frames must be finite time codes, got ({start}, {end})", **where)
    if end < start:
        raise RigError(f"frame range ends before it starts: ({start:g}, {end:g})", **where)
    if spans:
        lo, hi = min(a for a, _ in spans), max(b for _, b in spans)
        if start < lo - _EPS or end > hi + _EPS:
            raise RigError(f"frame range ({start:g}, {end:g}) lies outside what the stage gives "
                           f"({lo:g}, {hi:g}) (animation and authored time code range)", **where)
    return start, end


@dataclass
class _MeshWriter:
    """Where one mesh's samples go: the rig and mesh it comes from, its attribute specs."""

    rig: int
    mesh: int
    path: str
    points: object  # Sdf.AttributeSpec
    extent: object
    normals: object = None  # created on the first chunk that has normals

    def write(self, layer, times, samples) -> None:
        """Samples for ``times`` ((C,)): ``samples`` from :func:`_vt_samples` (points,
        extents, normals or None: C VtArrays each), mesh space."""
        points, extents, normals = samples
        for k, t in enumerate(times):
            t = float(t)
            layer.SetTimeSample(self.points.path, t, points[k])
            layer.SetTimeSample(self.extent.path, t, extents[k])
            if normals is not None:
                layer.SetTimeSample(self.normals.path, t, normals[k])


def _vt_samples(points: np.ndarray, normals: np.ndarray | None, extents: np.ndarray):
    """(points, extents, normals or None): per frame, a ``Vt.Vec3fArray`` copy of
    (C, N, 3) points and normals (float32 C-contiguous, views of the rig's output are
    fine) and of (C, 2, 3) extents (:func:`_extents`)."""
    return ([vec3f_array(p) for p in points], [vec3f_array(e) for e in extents],
            None if normals is None else [vec3f_array(n) for n in normals])


def vec3f_array(a: np.ndarray):
    """A ``Vt.Vec3fArray`` holding a copy of ``a`` ((M, 3) float32, C-contiguous).

    One memcpy into a fresh array: ``Vt.Vec3fArray.FromNumpy`` converts element by
    element, which took 0.8 ms of the 1.1 ms per array of 26,719 points here (480 arrays
    in a 240-frame bake of the ICT head). The array's buffer is exported read-only
    because a VtArray may share its storage copy-on-write; a fresh one shares it with
    nobody, so writing it before anyone else sees it is safe. Anything unexpected
    (another layout, a copy instead of a view) takes FromNumpy."""
    import ctypes

    from pxr import Vt

    out = Vt.Vec3fArray(len(a))
    view = np.asarray(out)
    if (a.dtype != np.float32 or not a.flags.c_contiguous or view.dtype != np.float32
            or view.shape != a.shape or not view.flags.c_contiguous or view.flags.owndata):
        return Vt.Vec3fArray.FromNumpy(np.ascontiguousarray(a, np.float32))
    if a.size:
        ctypes.memmove(view.ctypes.data, a.ctypes.data, a.nbytes)
    return out


def _extents(points: np.ndarray) -> np.ndarray:
    """(C, 2, 3) float32 [min, max] corners of (C, N, 3) points; NaN where a frame has a
    NaN (numpy's min/max propagate it) and ±inf where one has an inf. Reduced per
    component along the stride-3 rows: numpy's ``min(axis=1)`` over the (N, 3) tail runs
    an inner loop of 3, 15× slower on the ICT head."""
    lo = [points[:, :, c].min(axis=1) for c in range(3)]
    hi = [points[:, :, c].max(axis=1) for c in range(3)]
    return np.ascontiguousarray(np.stack([np.stack(lo, axis=1), np.stack(hi, axis=1)], axis=1), np.float32)


def _update_extents_hints(layer, mesh_paths, times) -> None:
    """Recompute authored extentsHint of model ancestors of baked meshes, per baked time."""
    from pxr import Sdf, Usd, UsdGeom

    stage = Usd.Stage.Open(layer)
    models = {}
    for path in mesh_paths:
        prim = stage.GetPrimAtPath(path).GetParent()
        while prim and not prim.IsPseudoRoot():
            if prim.IsModel():
                attr = UsdGeom.ModelAPI(prim).GetExtentsHintAttr()
                if attr and attr.HasAuthoredValue():
                    models[str(prim.GetPath())] = UsdGeom.ModelAPI(prim)
            prim = prim.GetParent()
    if not models:
        return
    cache = UsdGeom.BBoxCache(Usd.TimeCode.Default(), UsdGeom.Imageable.GetOrderedPurposeTokens(),
                              useExtentsHint=False)
    hints = {p: [] for p in models}
    for t in times:
        cache.SetTime(Usd.TimeCode(float(t)))
        for p, model in models.items():
            hints[p].append(model.ComputeExtentsHint(cache))
    with Sdf.ChangeBlock():
        for p, model in models.items():
            attr = model.GetExtentsHintAttr()
            attr.Clear()
            for t, value in zip(times, hints[p]):
                attr.Set(value, Usd.TimeCode(float(t)))


def bake_usd(in_path, out_path, frames: tuple[float, float] | None = None, *,
             progress: bool = True, chunk_frames: int = CHUNK_FRAMES, shot_frames: bool = False) -> Path:
    """Bake every skinned mesh of ``in_path`` into time samples; write ``out_path``.

    in_path: a USD file with one or more SkelRoots. out_path: ``.usda``,
    ``.usdc`` or ``.usd`` (crate); its folder must exist.
    frames: inclusive (start, end) time codes; None = the animation's range
    (else the stage's authored range). Rejected with :class:`RigError` (naming
    the file and the values): non-numbers, NaN/inf, end < start, a range
    outside the union of the animation's and the stage's authored range.
    Samples: at the whole frames' time codes in the range (:func:`bake_times`; step =
    timeCodesPerSecond / framesPerSecond); a range holding no whole frame is refused. Written per mesh: ``points`` (point3f[], mesh space, stage
    units), ``normals`` (normal3f[], mesh space, where the rig skins normals),
    ``extent``. The output's start/end time codes are the baked range, its
    fps and timeCodesPerSecond those of the input.
    shot_frames: ``frames`` are shot frames, not time codes (frame f is time code
    f · timeCodesPerSecond / framesPerSecond, as ``facerender render`` numbers them;
    ``facerender bake --frames`` passes these).
    progress: a tqdm bar on stderr. chunk_frames: frames per ``Rig.evaluate``.
    Returns the output path. Nothing is left at ``out_path`` if anything fails.
    """
    from rig.controls import load_rig

    in_path = Path(in_path)
    out_path = Path(out_path)
    _check_output(in_path, out_path, chunk_frames)

    # what the output would overwrite is checked first: a layer the input names but lacks is both
    stage, _ = open_stage(in_path, check_composition=False)
    _check_not_composed(stage, in_path, out_path)
    check_composition(stage, str(in_path))
    roots = _skel_roots(stage, in_path)
    # load_rig: characters with DOF controls bake their keyed controls too.
    rigs = [load_rig(stage, skel_root=root) for root in roots]
    tcps = stage.GetTimeCodesPerSecond()
    fps = stage.GetFramesPerSecond()
    step = tcps / fps if tcps > 0 and fps > 0 else 1.0
    if shot_frames and frames is not None:
        try:
            frames = tuple(float(f) * tcps / fps for f in frames)
        except (TypeError, ValueError):
            pass  # _frame_range says what is wrong with them
    start, end = _frame_range(stage, rigs, in_path, frames, roots)
    times = bake_times(start, end, step)
    if times.size == 0:
        raise RigError(f"time codes {start:g}..{end:g} hold no whole frame (a frame every {step:g} time codes "
                       f"at {tcps:g} timeCodesPerSecond and {fps:g} framesPerSecond)", file=in_path)
    layer = _flattened_layer(stage, times, fps, tcps)
    del stage  # (the rigs and the flattened layer hold what the bake needs of it: 0.7 MB)

    fd, tmp_name = tempfile.mkstemp(dir=out_path.parent, prefix=f".{out_path.stem}.",
                                    suffix=out_path.suffix)
    os.close(fd)
    tmp = Path(tmp_name)
    output = None
    try:
        output = open_output(layer, tmp)
        del layer  # (the output holds it: a streamed one copies the rest of it in at the end)
        writers = _mesh_writers(output, rigs, in_path)
        _write_samples(output, rigs, writers, times, in_path, chunk_frames, progress)
        del rigs  # their device tables and outputs go before the rest of the output is copied in,
        _release_device_memory()  # and back to the system, not drjit's cache (the peak, rig.bake_output)
        layer = output.complete()
        _disable_skinning(layer, roots)
        _update_extents_hints(layer, [w.path for w in writers], times)
        output.write()
        os.replace(tmp, out_path)
    except BaseException:
        if output is not None:
            output.discard()
        tmp.unlink(missing_ok=True)
        raise
    return out_path


def _release_device_memory() -> None:
    """Give drjit's cached allocations (the freed rigs' tables and outputs) back to the system."""
    from rig.backend import dr

    dr.sync_thread()
    dr.flush_malloc_cache()


def _check_output(in_path: Path, out_path: Path, chunk_frames: int) -> None:
    """Refuse an output that is not a USD file name or has no folder, and a chunk size below 1
    (the input and what it composes: :func:`_check_not_composed`, once the stage is open)."""
    if out_path.suffix.lower() not in _SUFFIXES:
        raise RigError(f"output must end in .usda, .usdc or .usd, got {out_path.name!r}",
                       file=out_path)
    if not out_path.parent.is_dir():
        raise RigError("output folder does not exist", file=out_path.parent)
    if chunk_frames < 1:
        raise ValueError(f"chunk_frames must be >= 1, got {chunk_frames}")


def _same_file(a: str, b: str) -> bool:
    """Whether two paths name one file: equal real paths (symlinks, ``..``, spellings), or
    the same inode where both exist (hard links, a case-insensitive file system)."""
    if os.path.realpath(a) == os.path.realpath(b):
        return True
    try:
        return os.path.samefile(a, b)
    except OSError:
        return False


def _composed_assets(layer) -> list[tuple[str, str]]:
    """(asset path as authored, the file it names) for each sublayer, reference and
    payload ``layer`` names, in every variant, resolved or not: a missing file the
    input names would compose once the bake writes it."""
    from pxr import Ar, Sdf

    out = []
    for asset in layer.GetCompositionAssetDependencies():
        path, _ = Sdf.Layer.SplitIdentifier(asset)  # (file format arguments after the path)
        candidates = {layer.ComputeAbsolutePath(path)}
        resolved = Ar.GetResolver().Resolve(path)  # a search path may find it elsewhere
        if resolved:
            candidates.add(str(resolved))
        out += [(asset, c) for c in candidates if c]
    return out


def _check_not_composed(stage, in_path: Path, out_path: Path) -> None:
    """Refuse an output that the input stage uses: its root layer, any layer of its layer
    stack, references, payloads or value clips (``GetUsedLayers``), and every asset those
    layers name, followed into unloaded payloads and missing files alike. Writing it would
    change the input under the bake, or destroy it."""
    from pxr import Sdf, Tf

    target = str(out_path)
    root = stage.GetRootLayer()
    if root.realPath and _same_file(root.realPath, target):
        raise RigError("output would overwrite the input itself; choose another path", file=out_path)
    used = [layer for layer in stage.GetUsedLayers() if not layer.anonymous]
    # Each layer's named assets first, so that the message names the layer that uses the output.
    seen: set[str] = set()
    todo = list(used)
    while todo:
        layer = todo.pop(0)
        if layer.identifier in seen:
            continue
        seen.add(layer.identifier)
        for asset, path in _composed_assets(layer):
            if _same_file(path, target):
                raise RigError(f"output would overwrite {path}, which {layer.realPath or layer.identifier} "
                               f"composes as {asset!r} (a sublayer, reference or payload); choose another path",
                               file=out_path)
            if os.path.isfile(path):
                try:  # (a payload left unloaded is not among the used layers)
                    dep = Sdf.Layer.FindOrOpen(path)
                except Tf.ErrorException:  # not a layer USD reads: it names nothing further
                    dep = None
                if dep is not None and dep.identifier not in seen:
                    todo.append(dep)
    for layer in used:  # what no layer names as an asset: value clips
        if layer.realPath and _same_file(layer.realPath, target):
            raise RigError(f"output would overwrite a layer the input uses ({layer.realPath}, a value clip); "
                           "choose another path", file=out_path)


def _flattened_layer(stage, times: np.ndarray, fps: float, tcps: float):
    """The stage flattened into one layer whose time range is ``times``' first to last."""
    layer = stage.Flatten()
    layer.startTimeCode = float(times[0])
    layer.endTimeCode = float(times[-1])
    layer.framesPerSecond = fps
    layer.timeCodesPerSecond = tcps
    return layer


def _mesh_writers(output: BakeOutput, rigs, in_path: Path) -> list[_MeshWriter]:
    """One writer per skinned mesh of every rig, its points and extent specs ready."""
    from pxr import Sdf

    writers = []
    for r, rig in enumerate(rigs):
        for m, mesh in enumerate(rig.meshes):
            where = dict(file=in_path, prim=mesh.path)
            writers.append(_MeshWriter(
                r, m, mesh.path,
                points=output.attr_spec(mesh.path, "points", Sdf.ValueTypeNames.Point3fArray, where),
                extent=output.attr_spec(mesh.path, "extent", Sdf.ValueTypeNames.Float3Array, where)))
    return writers


def _chunks(times: np.ndarray, chunk_frames: int) -> list[np.ndarray]:
    """``times`` in runs of one length (at most ``chunk_frames``; the last may be shorter),
    as few as fit: 240 frames at 64 are 4 × 60, so every ``Rig.evaluate`` call has the same
    F and one frozen kernel recording serves the whole bake (64 + 64 + 64 + 48 took two)."""
    count = -(-len(times) // chunk_frames)
    size = -(-len(times) // count)
    return [times[a:a + size] for a in range(0, len(times), size)]


def _host_views(frames) -> list[tuple[np.ndarray, np.ndarray | None]]:
    """(points, normals) (F, N, 3) float32 numpy views of the rig's output (no copy;
    the view keeps the drjit array alive). Waits for the kernels that compute them."""
    return [(np.asarray(m.points), None if m.normals is None else np.asarray(m.normals)) for m in frames]


def _write_samples(output: BakeOutput, rigs, writers: list[_MeshWriter], times: np.ndarray, in_path: Path,
                   chunk_frames: int, progress: bool) -> None:
    """Evaluate the rigs ``chunk_frames`` frames at a time (mesh space) and write every mesh's
    samples into ``output``; a mesh's normals spec is made on the first chunk that has normals;
    ``output`` is saved after each chunk (streamed: its samples go to the file).

    Pipelined: a chunk's samples are copied into VtArrays as soon as its kernels finish,
    which lets go of the rig's output; then the next chunk's kernels are launched (drjit's
    LLVM backend runs them on its thread pool) and the copied chunk is written into the
    layer and saved while they run, so the Sdf writing, which is single-threaded Python,
    overlaps the evaluation. One chunk of the rig's output and one of VtArrays are alive
    at once (holding the last chunk's output until the next was launched, as before, was
    one chunk more: 12 MB of the ICT head's peak)."""
    bar = None
    if progress:
        from tqdm import tqdm  # (not imported for a quiet bake: start-up counts in a whole-process bake)

        bar = tqdm(total=len(times) * len(rigs), desc=f"bake {in_path.name}", unit="frame")
    ready = None  # (times, per writer: its samples as VtArrays) of the chunk evaluated last
    evaluators = [_chunk_evaluator(rig, times) for rig in rigs]
    try:
        for chunk in _chunks(times, chunk_frames):
            launched = [evaluate(chunk) for evaluate in evaluators]
            if ready is not None:
                _write_chunk(output, writers, *ready, in_path)
                if bar is not None:
                    bar.update(len(ready[0]) * len(rigs))
            ready = None  # (lets the written chunk's VtArrays go before the next chunk's are made)
            ready = (chunk, _chunk_samples(writers, chunk, [_host_views(frames) for frames in launched],
                                           in_path))
            del launched
        if ready is not None:
            _write_chunk(output, writers, *ready, in_path)
            if bar is not None:
                bar.update(len(ready[0]) * len(rigs))
    finally:
        if bar is not None:
            bar.close()


def _chunk_evaluator(rig, times: np.ndarray):
    """A function: a run of consecutive ``times`` (a :func:`_chunks` chunk) -> the rig's
    MeshFrames at those times (mesh space, no shading attributes), as
    ``rig.evaluate(chunk, space="mesh", attributes=False)`` gives them.

    A rig with DOF controls samples its DOFs, runs its expressions and composes the pose
    once for all ``times`` (:meth:`rig.controls.ControlledRig.sample_pose`; one expression
    kernel for the bake instead of one a chunk, ~8 ms of host work each), and a chunk
    evaluates its rows of that pose: every step is per frame, so the values are the
    same."""
    from rig.controls import ControlledRig
    from rig.rig import Pose

    if not isinstance(rig, ControlledRig):
        return lambda chunk: rig.evaluate(chunk, space="mesh", attributes=False)
    pose = rig.sample_pose(times).numpy()
    first = {float(t): i for i, t in enumerate(times)}

    def evaluate(chunk):
        rows = slice(first[float(chunk[0])], first[float(chunk[0])] + len(chunk))
        return rig.evaluate_pose(Pose(**{k: v[rows] for k, v in pose.items()}), space="mesh",
                                 attributes=False, times=chunk)
    return evaluate


def _chunk_samples(writers: list[_MeshWriter], chunk: np.ndarray, views, in_path: Path) -> list:
    """Every mesh's samples of one chunk as VtArrays (:func:`_vt_samples`), from ``views``
    (per rig: :func:`_host_views`); a frame with a non-finite point is a RigError (checked
    on the chunk's extents, which are NaN/inf exactly where a point is)."""
    out = []
    for w in writers:
        points, normals = views[w.rig][w.mesh]
        extents = _extents(points)
        bad = ~np.isfinite(extents.reshape(len(chunk), -1)).all(axis=1)
        if bad.any():  # finite inputs can still overflow float32
            f = int(np.flatnonzero(bad)[0])
            raise RigError(f"the evaluated points are not finite at time {chunk[f]:g} (a value "
                           "overflows float32 in skinning: check the scales, transforms and "
                           "offsets)", file=in_path, prim=w.path)
        out.append(_vt_samples(points, normals, extents))
    return out


def _write_chunk(output: BakeOutput, writers: list[_MeshWriter], chunk: np.ndarray, samples: list,
                 in_path: Path) -> None:
    """Every mesh's samples of one chunk (:func:`_chunk_samples`, in ``writers``' order) into
    ``output``'s layer, then the output saved (:meth:`rig.bake_output.BakeOutput.save_chunk`)."""
    from pxr import Sdf

    with Sdf.ChangeBlock():
        for w, mesh_samples in zip(writers, samples):
            if mesh_samples[2] is not None and w.normals is None:
                w.normals = output.attr_spec(w.path, "normals", Sdf.ValueTypeNames.Normal3fArray,
                                             dict(file=in_path, prim=w.path))
            w.write(output.layer, chunk, mesh_samples)
    output.save_chunk()


def _disable_skinning(layer, roots: list[str]) -> None:
    """Disable the skinning, as BakeSkinning does: SkelRoot -> Xform."""
    from pxr import Sdf

    for root in roots:
        spec = layer.GetPrimAtPath(root)
        spec.typeName = "Xform"
        spec.specifier = Sdf.SpecifierDef
