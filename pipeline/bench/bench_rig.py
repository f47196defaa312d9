"""``facerender bench rig``: ms per frame of the Dr.Jit rig against UsdSkel's C++ and NumPy.

The workload: the ICT face (``scenes/assets/ict_face/ict_face.usdc``,
26,719 points, 67 blend shapes -- 57 sparse expressions and 10 dense identity
shapes -- 6 joints, 2 influences per point), referenced into an in-memory stage
with a 240-frame SkelAnimation authored here (head turn and nod, jaw, both eyes,
the first 12 shapes' weights: 80,269 of the 636,521 stored offsets). Each
peer does the same work: time codes in, skinned points *and* normals out,
in mesh space (what ``UsdSkel.BakeSkinning`` writes). The shading attributes
(blush, wrinkle) are not part of the workload — UsdSkel has none — so the
project evaluates with ``attributes=False``.

- ``project``: ``Rig.evaluate(times)`` for all F frames at once, forced to
  completion (``dr.eval`` + ``dr.sync_thread``); one warm-up call first so JIT
  compilation is excluded; the first (cold) call is reported separately.
- ``usdskel``: UsdSkel's C++ per frame: SkeletonQuery skinning transforms,
  AnimQuery weights, BlendShapeQuery sub-shape weights and deformed points
  (and normals, through the same C++ routine with the normal offsets), then
  ``UsdSkel.SkinPointsLBS`` / ``SkinNormalsLBS`` (multi-threaded,
  ``inSerial=False``; :func:`measure_one_thread` adds F = 1 with one thread
  on each side). Per-asset parts (offsets, indices, influences) are
  resolved once, outside the timed loop, as the project resolves once.
- ``numpy``: :mod:`rig.numpy_reference`, pose sampled with pxr then NumPy
  deformation, batched over the F frames.

The median of ``repeats`` samples is reported, in ms per frame, the peers' samples
interleaved (one of each in turn, the first peer rotating), each after a pause (and
one untimed call of that peer where a sample is several short calls); beside it each peer's process CPU time per frame
(``cpu_ms``: on a machine shared with other jobs, wall time is mostly waiting for a
core, and CPU time says what the work costs). Both sides end
with the points and normals of all F frames in host memory: UsdSkel's in
NumPy arrays, the project's in drjit arrays (on the LLVM backend these are
host memory; ``MeshFrames.numpy()`` would add one copy, which the renderer
never makes). ``write floor``: NumPy filling the same number of output bytes
(points + normals, F·N·3 float32 each) in warm memory, in the same run —
what writing the output alone costs any peer, so usdskel / floor is the
largest ratio this machine allows.

The expression layer (:mod:`rig.controls`): at the largest F (240 by
default) the same stage with the character's controls keyed on every frame
(emotions, the valence/arousal axes, gaze and head AUs; the ``facs`` rig's
expressions all run) is evaluated through ``ControlledRig.evaluate(times)``
(DOF sampling, expressions in drjit, pose composition, then the rig) and
against ``Rig.evaluate_pose`` fed the very poses that produces. The ratio
controlled / direct − 1 is the expressions' overhead (goal ≤ 10 %); best of
at least 9 interleaved runs, as the difference is smaller than the noise of
single runs on a shared 2-core machine.

The DOF groups (:mod:`pipeline.bench.bench_rig_groups`): at the largest F the five ICT
groups keyed through the ``shapes`` rig, against their 12 members keyed directly to the
same values.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import sys
import time
from pathlib import Path

import numpy as np

import rig.backend  # noqa: F401  (libLLVM before drjit)
from pipeline.bench.bench_args import positive_int_list
from pipeline.bench.bench_rig_groups import format_groups, measure_groups

REPO = Path(__file__).resolve().parents[2]
ICT_ASSET = REPO / "scenes" / "assets" / "ict_face" / "ict_face.usdc"
ICT_ROOT = "/ICTFace"
ANIM_PATH = ICT_ROOT + "/BenchAnimation"
NUM_BENCH_SHAPES = 12
DEFAULT_FRAMES = 240
PEERS = ("project", "usdskel", "numpy")
INNER_FRAMES = 16  # a timed sample covers at least this many frames (F = 1: 16 calls)


# --------------------------------------------------------------------------
# The benchmark stage
# --------------------------------------------------------------------------

def build_bench_stage(asset: str | Path = ICT_ASSET, num_frames: int = DEFAULT_FRAMES,
                      skel_root: str = ICT_ROOT, num_shapes: int | None = NUM_BENCH_SHAPES):
    """An in-memory stage referencing ``asset`` with a ``num_frames`` SkelAnimation.

    Time codes 1 … num_frames at 24 fps. Joints: rest transforms with
    rotations layered on (neck/head turn and nod, jaw open/close, eyes
    looking around, in degrees of a few tens); weights of the first
    ``num_shapes`` blend shapes of the first skinned mesh (None: all of
    them), each a phase-shifted sine in [0, 1]. Returns the ``Usd.Stage``.
    """
    from pxr import Gf, Sdf, Usd, UsdSkel, Vt

    asset = Path(asset)
    if not asset.is_file():
        raise FileNotFoundError(f"{asset}: the ICT face asset is missing (run the ICT importer)")
    stage = Usd.Stage.CreateInMemory("bench_rig.usda")
    stage.SetStartTimeCode(1)
    stage.SetEndTimeCode(num_frames)
    stage.SetTimeCodesPerSecond(24)
    stage.SetFramesPerSecond(24)
    prim = stage.DefinePrim(skel_root)
    prim.GetReferences().AddReference(str(asset), skel_root)
    stage.SetDefaultPrim(prim)
    layer = Sdf.Layer.FindOrOpen(str(asset))
    for key in ("upAxis", "metersPerUnit"):  # stage metadata does not come through a reference
        if layer.pseudoRoot.HasInfo(key):
            stage.SetMetadata(key, layer.pseudoRoot.GetInfo(key))

    skel = next((UsdSkel.Skeleton(p) for p in Usd.PrimRange(prim) if p.IsA(UsdSkel.Skeleton)), None)
    if skel is None:
        raise ValueError(f"{asset}: no Skeleton under {skel_root}")
    joints = list(skel.GetJointsAttr().Get())
    rest = list(skel.GetRestTransformsAttr().Get() or [Gf.Matrix4d(1)] * len(joints))
    mesh = next(p for p in Usd.PrimRange(prim) if p.HasAPI(UsdSkel.BindingAPI)
                and UsdSkel.BindingAPI(p).GetBlendShapesAttr().HasAuthoredValue())
    shapes = list(UsdSkel.BindingAPI(mesh).GetBlendShapesAttr().Get())[:num_shapes]

    anim = UsdSkel.Animation.Define(stage, ANIM_PATH)
    anim.CreateJointsAttr(Vt.TokenArray(joints))
    anim.CreateBlendShapesAttr(Vt.TokenArray(shapes))
    translations, rotations, scales = [], [], []
    for m in rest:
        t, r, s = UsdSkel.DecomposeTransform(m)
        translations.append(Gf.Vec3f(t))
        rotations.append(Gf.Quatd(r))
        scales.append(Gf.Vec3h(s))
    anim.CreateTranslationsAttr(Vt.Vec3fArray(translations))
    anim.CreateScalesAttr(Vt.Vec3hArray(scales))
    leaf = [j.split("/")[-1] for j in joints]
    x, y, z = Gf.Vec3d(1, 0, 0), Gf.Vec3d(0, 1, 0), Gf.Vec3d(0, 0, 1)
    rot_attr = anim.CreateRotationsAttr()
    w_attr = anim.CreateBlendShapeWeightsAttr()
    for f in range(1, num_frames + 1):
        s = 2.0 * np.pi * (f - 1) / max(num_frames, 1)
        extra = {
            "neck": Gf.Rotation(y, 15 * np.sin(s)) * Gf.Rotation(x, 5 * np.sin(2 * s)),
            "head": Gf.Rotation(y, 25 * np.sin(s + 0.3)) * Gf.Rotation(x, 12 * np.sin(2 * s)),
            "jaw": Gf.Rotation(x, 10 + 10 * np.sin(3 * s)),
            "eye_L": Gf.Rotation(y, 20 * np.sin(4 * s)) * Gf.Rotation(x, 8 * np.cos(3 * s)),
            "eye_R": Gf.Rotation(y, 20 * np.sin(4 * s)) * Gf.Rotation(x, 8 * np.cos(3 * s)),
            "root": Gf.Rotation(z, 3 * np.sin(s)),
        }
        quats = []
        for name, q in zip(leaf, rotations):
            r = extra.get(name)
            q_f = (r.GetQuat() * q) if r is not None else q
            quats.append(Gf.Quatf(q_f))
        rot_attr.Set(Vt.QuatfArray(quats), f)
        w = 0.5 + 0.5 * np.sin(s * (1 + np.arange(len(shapes)) % 3) + np.arange(len(shapes)))
        w_attr.Set(Vt.FloatArray([float(v) for v in w]), f)
    UsdSkel.BindingAPI.Apply(skel.GetPrim()).CreateAnimationSourceRel().SetTargets(
        [Sdf.Path(ANIM_PATH)])
    return stage


# --------------------------------------------------------------------------
# The UsdSkel peer
# --------------------------------------------------------------------------

class UsdSkelPeer:
    """UsdSkel's C++ skinning, driven per frame from Python.

    Resolves once: skeleton/animation queries, blend-shape sub-shape point and
    normal offsets and point indices, joint influences, rest points/normals.
    ``evaluate(times)`` → per mesh (points (F, N, 3), normals (F, N, 3) | None)
    float32, mesh space.
    """

    def __init__(self, stage, skel_root: str = ICT_ROOT):
        from pxr import Gf, Usd, UsdGeom, UsdSkel

        self.serial = False  # True: the skinning calls' inSerial (one thread)
        self._cache = UsdSkel.Cache()
        root = UsdSkel.Root(stage.GetPrimAtPath(skel_root))
        self._cache.Populate(root, Usd.PrimDefaultPredicate)
        bindings = [b for b in self._cache.ComputeSkelBindings(root, Usd.PrimDefaultPredicate)
                    if b.GetSkinningTargets()]
        binding = bindings[0]
        self._skel_query = self._cache.GetSkelQuery(binding.GetSkeleton())
        self._anim_query = self._skel_query.GetAnimQuery()
        self._skel_prim = self._skel_query.GetPrim()
        self._meshes = []
        for sq in binding.GetSkinningTargets():
            prim = sq.GetPrim()
            mesh = UsdGeom.Mesh(prim)
            normals = None
            if mesh.GetNormalsAttr().HasAuthoredValue() and \
                    mesh.GetNormalsInterpolation() in ("vertex", "varying"):
                normals = mesh.GetNormalsAttr().Get()
            bsq = UsdSkel.BlendShapeQuery(UsdSkel.BindingAPI(prim)) if sq.HasBlendShapes() else None
            entry = dict(
                prim=prim, query=sq, points=mesh.GetPointsAttr().Get(), normals=normals,
                influences=sq.ComputeJointInfluences(),
                num_influences=sq.GetNumInfluencesPerComponent(),
                geom_bind=sq.GetGeomBindTransform(),
                bsq=bsq, mapper=sq.GetBlendShapeMapper(), joint_mapper=sq.GetJointMapper())
            entry["geom_bind_inv_t"] = entry["geom_bind"].ExtractRotationMatrix().GetInverse().GetTranspose()
            if bsq is not None:
                entry["point_indices"] = bsq.ComputeBlendShapePointIndices()
                entry["point_offsets"] = bsq.ComputeSubShapePointOffsets()
                # Python lacks ComputeSubShapeNormalOffsets: same sub-shape order by hand.
                entry["normal_offsets"] = self._sub_shape_normal_offsets(bsq, entry["point_offsets"])
            self._meshes.append(entry)
        self._xf = UsdGeom.XformCache()
        self._identity = Gf.Matrix4d(1)

    @staticmethod
    def _sub_shape_normal_offsets(bsq, point_offsets):
        from pxr import Vt

        out = []
        for i in range(bsq.GetNumSubShapes()):
            inbetween = bsq.GetInbetween(i)
            if inbetween:
                value = inbetween.GetNormalOffsets()
            elif len(point_offsets[i]):  # the primary shape (null shapes have no offsets)
                value = bsq.GetBlendShape(bsq.GetBlendShapeIndex(i)).GetNormalOffsetsAttr().Get()
            else:
                value = None
            out.append(value if value is not None else Vt.Vec3fArray())
        return out

    def evaluate(self, times):
        from pxr import Gf, UsdSkel, Vt

        times = [float(t) for t in np.asarray(times).reshape(-1)]
        results = [(np.empty((len(times), len(m["points"]), 3), np.float32),
                    None if m["normals"] is None else
                    np.empty((len(times), len(m["normals"]), 3), np.float32))
                   for m in self._meshes]
        for f, t in enumerate(times):
            xforms = self._skel_query.ComputeSkinningTransforms(t)
            inv_t = Vt.Matrix3dArray([m.ExtractRotationMatrix().GetInverse().GetTranspose()
                                      for m in xforms])
            weights = self._anim_query.ComputeBlendShapeWeights(t) if self._anim_query else None
            self._xf.SetTime(t)
            skel_world = self._xf.GetLocalToWorldTransform(self._skel_prim)
            for k, m in enumerate(self._meshes):
                points = Vt.Vec3fArray(m["points"])
                normals = None if m["normals"] is None else Vt.Vec3fArray(m["normals"])
                if m["bsq"] is not None and weights is not None:
                    w = m["mapper"].Remap(weights)
                    sub_w, shape_i, sub_i = m["bsq"].ComputeSubShapeWeights(w)
                    m["bsq"].ComputeDeformedPoints(sub_w, shape_i, sub_i, m["point_indices"],
                                                   m["point_offsets"], points)
                    if normals is not None:
                        # = ComputeDeformedNormals minus its renormalisation, which
                        # SkinNormalsLBS's final normalisation makes redundant.
                        m["bsq"].ComputeDeformedPoints(sub_w, shape_i, sub_i, m["point_indices"],
                                                       m["normal_offsets"], normals)
                jx, jn = xforms, inv_t
                if m["joint_mapper"] is not None:
                    jx = m["joint_mapper"].RemapTransforms(xforms)
                    jn = Vt.Matrix3dArray([x.ExtractRotationMatrix().GetInverse().GetTranspose()
                                           for x in jx])
                idx, wts = m["influences"]
                UsdSkel.SkinPointsLBS(m["geom_bind"], jx, idx, wts, m["num_influences"], points,
                                      self.serial)
                if normals is not None:
                    UsdSkel.SkinNormalsLBS(m["geom_bind_inv_t"], jn, idx, wts,
                                           m["num_influences"], normals, self.serial)
                p = np.asarray(points)
                n = None if normals is None else np.asarray(normals)
                skel_to_mesh = skel_world * self._xf.GetLocalToWorldTransform(m["prim"]).GetInverse()
                if not Gf.IsClose(skel_to_mesh, self._identity, 1e-12):
                    a = np.asarray(skel_to_mesh)
                    p = p @ a[:3, :3] + a[3, :3]
                    if n is not None:
                        n = n @ np.linalg.inv(a[:3, :3]).T
                results[k][0][f] = p
                if n is not None:
                    results[k][1][f] = n
        return results


# --------------------------------------------------------------------------
# The project and NumPy peers
# --------------------------------------------------------------------------

class ProjectPeer:
    """``rig.rig.Rig`` on the bench stage; ``evaluate`` forces the kernels to finish."""

    def __init__(self, stage, skel_root: str = ICT_ROOT):
        from rig.rig import Rig

        self.rig = Rig.from_usd(stage, skel_root=skel_root)

    def evaluate(self, times):
        from rig.backend import dr

        frames = self.rig.evaluate(np.asarray(times, dtype=np.float64), space="mesh", attributes=False)
        arrays = [a for m in frames for a in (m.points, m.normals) if a is not None]
        dr.eval(*arrays)
        dr.sync_thread()
        return frames

    @staticmethod
    def to_numpy(frames):
        return [m.numpy() for m in frames]


class NumpyPeer:
    """:mod:`rig.numpy_reference`: pose sampled with pxr, deformation in NumPy."""

    def __init__(self, stage, skel_root: str = ICT_ROOT):
        from rig.numpy_reference import UsdReader

        self.reader = UsdReader(stage, skel_root)

    def evaluate(self, times):
        from rig.numpy_reference import evaluate

        return evaluate(self.reader.rig, self.reader.sample(times))


# --------------------------------------------------------------------------
# The expression layer
# --------------------------------------------------------------------------

EXPRESSION_GOAL = 0.10  # the expressions may add at most 10 % to the rig at F = 240
CONTROLS_PRIM = ICT_ROOT + "/Controls"


def key_bench_controls(stage, num_frames: int = DEFAULT_FRAMES) -> None:
    """Key the character's high-level controls on every frame 1 … num_frames: the six
    emotions (phase-shifted sines in [0, 1]), valence/arousal on a circle, gaze and
    head AUs, two sided AUs. Needs the asset's Controls prim (rig/facs.py)."""
    from rig.controls import key_dofs

    f = np.arange(1, num_frames + 1, dtype=np.float64)
    s = 2.0 * np.pi * (f - 1) / max(num_frames, 1)
    curves = {
        "joy": 0.5 + 0.5 * np.sin(s), "sadness": 0.5 + 0.5 * np.sin(s + 1.0),
        "anger": 0.5 + 0.5 * np.sin(2 * s + 2.0), "fear": 0.5 + 0.5 * np.sin(2 * s + 3.0),
        "disgust": 0.5 + 0.5 * np.sin(3 * s + 4.0), "surprise": 0.5 + 0.5 * np.sin(3 * s + 5.0),
        "valence": np.cos(s), "arousal": np.sin(s),
        "AU61": np.clip(np.sin(4 * s), 0, 1), "AU62": np.clip(-np.sin(4 * s), 0, 1),
        "AU63": np.clip(np.cos(3 * s), 0, 1), "AU51": np.clip(np.sin(s), 0, 1),
        "AU12_L": 0.5 + 0.5 * np.sin(5 * s), "AU45_R": np.clip(np.sin(7 * s), 0, 1),
    }
    key_dofs(stage, CONTROLS_PRIM, {n: list(zip(f, v)) for n, v in curves.items()})


EXPRESSION_REPEATS = 9  # at least this many interleaved runs: the figure is a small difference


def measure_expressions(asset, num_frames: int, f_count: int, repeats: int) -> dict:
    """Controlled vs direct at F = ``f_count`` (see the module docstring).

    Runs ``max(repeats, EXPRESSION_REPEATS)`` interleaved pairs and keeps the
    best (minimum) of each: the difference being measured is a few per cent,
    less than what other processes on a 2-core machine add to single runs.
    Returns ``{"frames", "controlled", "direct" (ms per frame, best),
    "controls_ms" (best whole call: DOF sampling + expressions + pose),
    "overhead" (controlled / direct - 1), "controls_share" (controls_ms over the
    direct call), "goal", "dofs", "expressions", "cold_ms", "repeats"}``."""
    from rig.backend import dr
    from rig.controls import ControlledRig, load_rig

    stage = build_bench_stage(asset, num_frames)
    key_bench_controls(stage, num_frames)
    crig = load_rig(stage, skel_root=ICT_ROOT)
    if not isinstance(crig, ControlledRig):
        raise FileNotFoundError(f"{asset}: the character has no controls (re-import it: rig/facs.py)")

    def finish(frames):
        dr.eval(*[a for m in frames for a in (m.points, m.normals) if a is not None])
        dr.sync_thread()

    times = np.arange(1, f_count + 1, dtype=np.float64)
    cold_ms, _ = _timed(crig.sample_pose, times)  # compiles the expression kernel
    pose = crig.sample_pose(times)
    finish(crig.rig.evaluate_pose(pose, attributes=False))  # warm-up of the rig's kernels for this F
    controlled, direct, controls = [], [], []
    repeats = max(repeats, EXPRESSION_REPEATS)
    for _ in range(repeats):  # interleaved, so both see the same machine state
        time.sleep(0.05)
        t0 = time.perf_counter()
        finish(crig.evaluate(times, attributes=False))
        controlled.append((time.perf_counter() - t0) * 1e3 / f_count)
        time.sleep(0.05)
        t0 = time.perf_counter()
        finish(crig.rig.evaluate_pose(pose, attributes=False))
        direct.append((time.perf_counter() - t0) * 1e3 / f_count)
        t0 = time.perf_counter()
        crig.sample_pose(times)
        controls.append((time.perf_counter() - t0) * 1e3)
    c, d, k = min(controlled), min(direct), min(controls)
    return {"frames": f_count, "controlled": c, "direct": d, "controls_ms": k,
            "overhead": c / d - 1.0, "controls_share": k / (d * f_count), "goal": EXPRESSION_GOAL,
            "dofs": len(crig.dofs), "expressions": len(crig.expressions), "cold_ms": cold_ms,
            "repeats": repeats}


# --------------------------------------------------------------------------
# Measuring
# --------------------------------------------------------------------------

def _timed(fn, *args):
    t0 = time.perf_counter()
    out = fn(*args)
    return (time.perf_counter() - t0) * 1e3, out


def _max_diff(a, b) -> dict:
    """Max abs difference of points/normals over all meshes and frames, plus the scale."""
    out = {"points": 0.0, "normals": 0.0, "bbox_diagonal": 0.0}
    for (pa, na), (pb, nb) in zip(a, b):
        out["points"] = max(out["points"], float(np.abs(pa - pb).max()))
        if na is not None and nb is not None:
            out["normals"] = max(out["normals"], float(np.abs(na - nb).max()))
        diag = float(np.linalg.norm(pb.reshape(-1, 3).max(0) - pb.reshape(-1, 3).min(0)))
        out["bbox_diagonal"] = max(out["bbox_diagonal"], diag)
    return out


def measure_one_thread(project: ProjectPeer, usdskel: UsdSkelPeer, num_frames: int, repeats: int) -> dict:
    """F = 1 with one thread on each side (what a farm worker per core runs): drjit's
    pool at 1 thread (``dr.set_thread_count(1)``, restored after) against UsdSkel's
    skinning with ``inSerial=True``; ms per frame, median of ``repeats`` samples of
    16 calls, the peers alternating sample by sample. On a 2-core machine shared
    with other jobs the 2-thread F = 1 call mostly waits for its pool's threads."""
    from rig.backend import USE_CUDA, dr

    if USE_CUDA:
        return {}
    threads = dr.thread_count()
    samples = {"project": [], "usdskel": []}
    try:
        dr.set_thread_count(1)
        usdskel.serial = True
        for peer in (project, usdskel):
            peer.evaluate(np.array([1.0]))  # warm-up (a new pool)
        for r in range(repeats):
            for name, peer in (("project", project), ("usdskel", usdskel)):
                t0 = time.perf_counter()
                for c in range(INNER_FRAMES):
                    peer.evaluate(np.array([1.0 + ((r * INNER_FRAMES + c) * 37) % num_frames]))
                samples[name].append((time.perf_counter() - t0) * 1e3 / INNER_FRAMES)
    finally:
        dr.set_thread_count(threads)
        usdskel.serial = False
    return {k: statistics.median(v) for k, v in samples.items()}


PAUSE_S = 0.2  # before each sample: the previous peer's thread pools stop spinning


def interleaved_samples(peers: dict, repeats: int, calls: int, f_count: int, times_for,
                        pause: float = PAUSE_S):
    """Time ``peers`` (name -> object with ``evaluate(times)``) sample by sample in turn,
    the first peer rotating, so that a change in the machine's load falls on all of them
    alike. Before each sample a pause of ``pause`` s (the thread pools of the previous
    peer -- OpenBLAS, TBB, drjit's -- spin for a while after their last job and would
    steal a core) and, when a sample is several short calls, one untimed call of that
    peer (its own pool awake when the timed calls start; a single long call pays the
    wake-up once, a negligible part of it); a sample is ``calls`` calls on the frames
    ``times_for(i)`` gives.
    Returns ({name: [wall ms per frame, one per sample]}, {name: [process CPU ms per
    frame]}), ``repeats`` samples each."""
    wall = {name: [] for name in peers}
    cpu = {name: [] for name in peers}
    names = list(peers)
    for r in range(repeats):
        for name in names[r % len(names):] + names[:r % len(names)]:
            peer = peers[name]
            time.sleep(pause)
            if calls > 1:
                peer.evaluate(times_for(r * calls + calls))
            c0, t0 = time.process_time(), time.perf_counter()
            for c in range(calls):
                peer.evaluate(times_for(r * calls + c))
            wall[name].append((time.perf_counter() - t0) * 1e3 / (calls * f_count))
            cpu[name].append((time.process_time() - c0) * 1e3 / (calls * f_count))
    return wall, cpu


def write_floor(shapes, repeats: int) -> float:
    """ms to write output arrays of ``shapes`` ((F, N, 3) each, float32) once, median
    of ``repeats``: NumPy ``fill`` of buffers already in memory (pages faulted in, as
    drjit's allocator reuses its own); the memory-bandwidth floor of any peer."""
    bufs = [np.zeros(sh, np.float32) for sh in shapes]
    samples = []
    for r in range(repeats):
        t0 = time.perf_counter()
        for b in bufs:
            b.fill(float(r + 1))
        samples.append((time.perf_counter() - t0) * 1e3)
    return statistics.median(samples)


def _machine() -> dict:
    from rig.backend import LIBLLVM_PATH, MITSUBA_VARIANT, USE_CUDA

    return {
        "platform": platform.platform(), "python": platform.python_version(),
        "cpus": os.cpu_count(), "backend": "cuda" if USE_CUDA else "llvm",
        "mitsuba_variant": MITSUBA_VARIANT, "libllvm": LIBLLVM_PATH,
    }


def run(frame_counts=(1, DEFAULT_FRAMES), repeats: int = 5, as_json: bool = False,
        asset: str | Path = ICT_ASSET) -> dict:
    """Measure and print; returns the result dict.

    Keys ``"<F>"`` → ``{"project": ms, "usdskel": ms, "numpy": ms}`` (median ms
    per frame). Extra keys: ``"cold_ms"`` (``"<F>"`` → ms of the project's first
    call, whole call), ``"agreement"`` (``"<F>"`` → max abs diffs of
    project/numpy vs usdskel), ``"resolve_ms"`` (per peer, one-off set-up),
    ``"one_thread"`` (:func:`measure_one_thread`: F = 1, ``"project"`` / ``"usdskel"`` ms
    per frame, one thread each; empty on CUDA), ``"write_floor"`` (``"<F>"`` → ms per frame of :func:`write_floor` for the
    same outputs), ``"repeats"``, ``"machine"``, ``"expressions"`` (:func:`measure_expressions` at the
    largest F: controlled vs direct ms per frame and their ``"overhead"`` ratio),
    ``"groups"`` (:func:`pipeline.bench.bench_rig_groups.measure_groups` at the largest F:
    keyed groups vs their members keyed directly), ``"cpu_ms"`` (``"<F>"`` → per peer,
    median process CPU time per frame of the same samples), ``"load"`` (the load average
    at the start).
    Each of the ``repeats`` samples (the peers interleaved) times
    max(1, 16 // F) consecutive calls on different frames; the agreement check
    runs on one extra call per peer. ``as_json`` prints exactly one JSON object;
    otherwise a table with the ratios usdskel/project and numpy/project.
    """
    frame_counts = tuple(int(f) for f in frame_counts)
    if not frame_counts or min(frame_counts) < 1:
        raise ValueError(f"frame counts must be >= 1, got {frame_counts}")
    if repeats < 1:
        raise ValueError(f"repeats must be >= 1, got {repeats}")
    num_frames = max(DEFAULT_FRAMES, max(frame_counts))
    load = list(os.getloadavg()) if hasattr(os, "getloadavg") else None
    stage = build_bench_stage(asset, num_frames)

    resolve_ms = {}
    resolve_ms["project"], project = _timed(ProjectPeer, stage)
    resolve_ms["usdskel"], usdskel = _timed(UsdSkelPeer, stage)
    resolve_ms["numpy"], numpy_peer = _timed(NumpyPeer, stage)

    result: dict = {}
    cold, agreement, floor, cpu_ms = {}, {}, {}, {}
    peers = {"project": project, "usdskel": usdskel, "numpy": numpy_peer}
    for f_count in frame_counts:
        def times_for(r):  # a different window each call (all frames when F = len)
            start = 1 + (r * 37) % max(1, num_frames - f_count + 1)
            return np.arange(start, start + f_count, dtype=np.float64)

        cold_ms, _ = _timed(project.evaluate, times_for(0))  # includes JIT compilation
        cold[str(f_count)] = cold_ms
        outputs = {name: peer.evaluate(times_for(0)) for name, peer in peers.items()}
        agreement[str(f_count)] = {
            "project_vs_usdskel": _max_diff(ProjectPeer.to_numpy(outputs["project"]),
                                            outputs["usdskel"]),
            "numpy_vs_usdskel": _max_diff(outputs["numpy"], outputs["usdskel"]),
        }
        # Short calls are timed several in a row (each on other frames) so that
        # one sample is not a fraction of a millisecond of timer noise.
        calls = max(1, INNER_FRAMES // f_count)
        samples, cpu = interleaved_samples(peers, repeats, calls, f_count, times_for)
        result[str(f_count)] = {p: statistics.median(v) for p, v in samples.items()}
        cpu_ms[str(f_count)] = {p: statistics.median(v) for p, v in cpu.items()}
        shapes = [a.shape for m in outputs["usdskel"] for a in m if a is not None]
        floor[str(f_count)] = write_floor(shapes, max(repeats, 3)) / f_count

    result["expressions"] = measure_expressions(asset, num_frames, max(frame_counts), repeats)
    result["groups"] = measure_groups(lambda: build_bench_stage(asset, num_frames), num_frames,
                                      max(frame_counts), repeats, ICT_ROOT)
    result["one_thread"] = measure_one_thread(project, usdskel, num_frames, repeats)
    result["cold_ms"] = cold
    result["write_floor"] = floor
    result["cpu_ms"] = cpu_ms
    result["load"] = load
    result["agreement"] = agreement
    result["resolve_ms"] = resolve_ms
    result["repeats"] = repeats
    result["machine"] = _machine()
    if as_json:
        print(json.dumps(result))
    else:
        print(format_table(result, frame_counts))
    return result


def format_table(result: dict, frame_counts) -> str:
    """The human-readable report of a :func:`run` result."""
    lines = ["facerender bench rig: ICT face, points + normals, mesh space (ms per frame, "
             f"median of {result['repeats']})", ""]
    head = f"{'F':>5} {'project':>10} {'usdskel':>10} {'numpy':>10} " \
           f"{'usdskel/project':>16} {'numpy/project':>14} {'cold call ms':>13} " \
           f"{'write floor':>12} {'usdskel/floor':>14}"
    lines += [head, "-" * len(head)]
    for f in frame_counts:
        r = result[str(f)]
        lines.append(f"{f:>5} {r['project']:>10.3f} {r['usdskel']:>10.3f} {r['numpy']:>10.3f} "
                     f"{r['usdskel'] / r['project']:>16.2f} {r['numpy'] / r['project']:>14.1f} "
                     f"{result['cold_ms'][str(f)]:>13.1f} {result['write_floor'][str(f)]:>12.3f} "
                     f"{r['usdskel'] / result['write_floor'][str(f)]:>14.1f}")
    cpu = result.get("cpu_ms") or {}
    for f in frame_counts:
        c = cpu.get(str(f))
        if c:
            lines.append(f"  F={f} process CPU ms per frame: project {c['project']:.3f}, usdskel "
                         f"{c['usdskel']:.3f} (usdskel/project {c['usdskel'] / c['project']:.2f}), "
                         f"numpy {c['numpy']:.3f}")
    if result.get("load"):
        lines.append("  load average (1, 5, 15 min) at start: " + ", ".join(f"{x:.1f}" for x in result["load"]))
    lines += ["", "agreement with usdskel (max abs diff; points in stage units):"]
    for f in frame_counts:
        a = result["agreement"][str(f)]
        lines.append(f"  F={f}: project points {a['project_vs_usdskel']['points']:.3g} "
                     f"normals {a['project_vs_usdskel']['normals']:.3g}; "
                     f"numpy points {a['numpy_vs_usdskel']['points']:.3g} "
                     f"normals {a['numpy_vs_usdskel']['normals']:.3g} "
                     f"(bbox diagonal {a['numpy_vs_usdskel']['bbox_diagonal']:.3g})")
    one = result.get("one_thread")
    if one:
        lines.append(f"F=1, one thread each (drjit pool of 1, UsdSkel inSerial=True): project {one['project']:.3f} "
                     f"vs usdskel {one['usdskel']:.3f} ms/frame: {one['usdskel'] / one['project']:.1f}x")
    ex = result.get("expressions")
    if ex:
        lines.append(f"expressions (F={ex['frames']}, {ex['expressions']} expressions over {ex['dofs']} DOFs, "
                     f"controls keyed every frame; best of {ex['repeats']}): controlled {ex['controlled']:.3f} "
                     f"ms/frame vs direct {ex['direct']:.3f} ms/frame: overhead {100 * ex['overhead']:+.1f} % "
                     f"(goal <= {100 * ex['goal']:.0f} %); the controls alone {ex['controls_ms']:.1f} ms per call "
                     f"= {100 * ex['controls_share']:.1f} % of the direct call")
    if result.get("groups"):
        lines.append(format_groups(result["groups"]))
    rm = result["resolve_ms"]
    lines.append(f"one-off resolve ms: project {rm['project']:.0f}, usdskel {rm['usdskel']:.0f}, "
                 f"numpy {rm['numpy']:.0f}")
    m = result["machine"]
    lines.append(f"machine: {m['platform']}, {m['cpus']} CPUs, backend {m['backend']}")
    return "\n".join(lines)


def main(argv=None) -> int:
    """``facerender bench rig [--json] [--frames 1,240] [--repeats N] [--asset PATH]``."""
    parser = argparse.ArgumentParser(prog="facerender bench rig", description=__doc__.split("\n")[0])
    parser.add_argument("--json", action="store_true", help="print exactly one JSON object")
    parser.add_argument("--frames", type=positive_int_list("--frames"), default=(1, DEFAULT_FRAMES),
                        help="comma-separated frame counts F (default 1,240)")
    parser.add_argument("--repeats", type=int, default=5, help="runs per measurement (median)")
    parser.add_argument("--asset", default=str(ICT_ASSET), help="the character asset")
    args = parser.parse_args(argv)
    try:
        run(args.frames, args.repeats, args.json, args.asset)
    except FileNotFoundError as err:
        print(f"facerender bench rig: {err}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
