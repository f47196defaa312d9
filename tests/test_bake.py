"""rig.bake.bake_usd against UsdSkel.BakeSkinning (the oracle) on a copy of the same stage."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from pxr import Gf, Usd, UsdGeom, UsdSkel

import synthetic_rigs
from rig import bake
from rig.errors import RigError
from test_numpy_reference import ict_animated_stage

# Points: 1e-5 × the mesh's bounding-box diagonal (float32 storage, double vs
# single precision matrices). Normals: compared as directions to 1e-5. In mesh
# space under a scaled transform BakeSkinning's normals are not unit length (it
# applies skel_to_mesh's inverse transpose after normalising), while
# Rig.evaluate returns unit normals; renderers normalise, so the direction is
# what must agree.
POINT_TOL = 1e-5
NORMAL_TOL = 1e-5


def _unit(v):
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def _world(points, prim, t):
    m = np.asarray(UsdGeom.XformCache(t).GetLocalToWorldTransform(prim))
    return points @ m[:3, :3] + m[3, :3]


def _bake_with_usdskel(src: str, start: float, end: float) -> Usd.Stage:
    oracle = Usd.Stage.Open(Usd.Stage.Open(src).Flatten())
    assert UsdSkel.BakeSkinning(oracle.Traverse(), Gf.Interval(start, end))
    return oracle


def assert_baked_like_usdskel(src: str, baked_path: Path):
    """Every baked mesh, every baked frame: ours == BakeSkinning's (see the tolerances)."""
    ours = Usd.Stage.Open(str(baked_path))
    start, end = ours.GetStartTimeCode(), ours.GetEndTimeCode()
    oracle = _bake_with_usdskel(src, start, end)
    checked = 0
    for prim in ours.Traverse():
        if not prim.IsA(UsdGeom.Mesh) or not UsdGeom.Mesh(prim).GetPointsAttr().GetNumTimeSamples():
            continue
        mine, ref = UsdGeom.Mesh(prim), UsdGeom.Mesh(oracle.GetPrimAtPath(prim.GetPath()))
        times = mine.GetPointsAttr().GetTimeSamples()
        assert times == [float(t) for t in np.arange(start, end + 0.5)], prim.GetPath()
        ref_has_points = ref.GetPointsAttr().GetNumTimeSamples() > 0
        for t in times:
            p = np.asarray(mine.GetPointsAttr().Get(t))
            if ref_has_points:  # deformed points: compare in mesh space
                q = np.asarray(ref.GetPointsAttr().Get(t))
                a, b = p, q
            else:  # rigid binding: BakeSkinning bakes xformOp:transform instead
                a, b = _world(p, prim, t), _world(np.asarray(ref.GetPointsAttr().Get(t)),
                                                  ref.GetPrim(), t)
            diag = float(np.linalg.norm(b.max(0) - b.min(0)))
            err = float(np.abs(a - b).max())
            assert err <= POINT_TOL * diag, f"{prim.GetPath()} t={t}: points off by {err} (diag {diag})"
            extent = np.asarray(mine.GetExtentAttr().Get(t))
            np.testing.assert_allclose(extent, [p.min(0), p.max(0)], atol=1e-6)
            if ref.GetNormalsAttr().GetNumTimeSamples():
                n, m = np.asarray(mine.GetNormalsAttr().Get(t)), np.asarray(ref.GetNormalsAttr().Get(t))
                err = float(np.abs(_unit(n) - _unit(m)).max())
                assert err <= NORMAL_TOL, f"{prim.GetPath()} t={t}: normals off by {err}"
            checked += 1
    assert checked, "no baked meshes found"
    return ours


@pytest.fixture(scope="module")
def full_rig_file(tmp_path_factory):
    return synthetic_rigs.save(synthetic_rigs.full_rig_stage(),
                               tmp_path_factory.mktemp("bake") / "full_rig.usda")


def test_bake_matches_bake_skinning_on_synthetic_rig(full_rig_file, tmp_path):
    out = bake.bake_usd(full_rig_file, tmp_path / "baked.usdc", progress=False)
    assert out == tmp_path / "baked.usdc"
    ours = assert_baked_like_usdskel(full_rig_file, out)
    src = Usd.Stage.Open(full_rig_file)
    assert (ours.GetStartTimeCode(), ours.GetEndTimeCode()) == (1.0, 11.0)  # the animation range
    assert ours.GetFramesPerSecond() == src.GetFramesPerSecond()
    assert ours.GetTimeCodesPerSecond() == src.GetTimeCodesPerSecond()
    # normals are baked for vertex and faceVarying meshes alike
    for path in ("/Char/Geo/Face", "/Char/Cap"):
        assert UsdGeom.Mesh(ours.GetPrimAtPath(path)).GetNormalsAttr().GetNumTimeSamples() == 11


def test_baked_file_has_no_live_skinning(full_rig_file, tmp_path):
    out = bake.bake_usd(full_rig_file, tmp_path / "baked.usda", frames=(2, 5), progress=False)
    stage = Usd.Stage.Open(str(out))
    assert (stage.GetStartTimeCode(), stage.GetEndTimeCode()) == (2.0, 5.0)
    assert not [p for p in stage.Traverse() if p.IsA(UsdSkel.Root)]
    assert stage.GetPrimAtPath("/Char").GetTypeName() == "Xform"
    face = UsdGeom.Mesh(stage.GetPrimAtPath("/Char/Geo/Face"))
    assert not UsdSkel.Root.Find(face.GetPrim())
    assert face.GetPointsAttr().GetTimeSamples() == [2.0, 3.0, 4.0, 5.0]
    # a UsdSkel-aware consumer finds nothing to skin: baking again changes nothing
    before = np.asarray(face.GetPointsAttr().Get(3.0))
    assert UsdSkel.BakeSkinning(stage.Traverse(), Gf.Interval(2, 5))
    np.testing.assert_array_equal(np.asarray(face.GetPointsAttr().Get(3.0)), before)
    # and plain UsdGeom plays it: world-space bounds move between frames
    cache = UsdGeom.BBoxCache(2.0, [UsdGeom.Tokens.default_])
    b2 = cache.ComputeWorldBound(face.GetPrim()).ComputeAlignedRange()
    cache.SetTime(5.0)
    b5 = cache.ComputeWorldBound(face.GetPrim()).ComputeAlignedRange()
    assert b2 != b5


@pytest.mark.parametrize("frames, words", [
    ((5, 2), ["ends before it starts", "5", "2"]),
    ((math.nan, 3), ["finite", "nan"]),
    ((1, math.inf), ["finite", "inf"]),
    ((1, 99), ["outside", "99", "(1, 11)"]),
    ((-20, 3), ["outside", "-20"]),
    (("one", 3), ["(start, end)", "one"]),
    ((1, 2, 3), ["(start, end)"]),
])
def test_bad_frame_ranges_rejected(full_rig_file, tmp_path, frames, words):
    out = tmp_path / "baked.usdc"
    with pytest.raises(RigError) as err:
        bake.bake_usd(full_rig_file, out, frames=frames, progress=False)
    text = str(err.value)
    assert "full_rig.usda" in text, text
    for w in words:
        assert w in text, text
    assert not out.exists()
    assert list(tmp_path.iterdir()) == []


def test_bad_paths_rejected(full_rig_file, tmp_path):
    with pytest.raises(RigError, match=r"missing\.usda: file not found"):
        bake.bake_usd(tmp_path / "missing.usda", tmp_path / "out.usdc", progress=False)
    with pytest.raises(RigError, match=r"\.usda, \.usdc or \.usd"):
        bake.bake_usd(full_rig_file, tmp_path / "out.abc", progress=False)
    with pytest.raises(RigError, match="output folder does not exist"):
        bake.bake_usd(full_rig_file, tmp_path / "nope" / "out.usdc", progress=False)


def test_failure_mid_bake_leaves_no_output(full_rig_file, tmp_path, monkeypatch):
    from rig.rig import Rig

    calls = {"n": 0}
    real = Rig.evaluate

    def fail_on_second_chunk(self, times, space="mesh", **kwargs):
        calls["n"] += 1
        if calls["n"] == 2:
            raise RuntimeError("simulated failure in the middle of the bake")
        return real(self, times, space=space, **kwargs)

    monkeypatch.setattr(Rig, "evaluate", fail_on_second_chunk)
    out = tmp_path / "baked.usdc"
    with pytest.raises(RuntimeError, match="simulated"):
        bake.bake_usd(full_rig_file, out, chunk_frames=3, progress=False)
    assert calls["n"] == 2
    assert not out.exists()
    assert list(tmp_path.iterdir()) == []  # no temporary file left behind either


def test_bake_times():
    np.testing.assert_array_equal(bake.bake_times(1, 4), [1, 2, 3, 4])
    np.testing.assert_array_equal(bake.bake_times(0, 1, 0.5), [0, 0.5, 1])
    np.testing.assert_array_equal(bake.bake_times(3, 3), [3])


def test_bake_matches_bake_skinning_on_ict_face(ict_asset, tmp_path):
    src = tmp_path / "ict_anim.usda"
    stage = ict_animated_stage(ict_asset, num_frames=3)  # keep it alive: layers are weak handles
    stage.GetRootLayer().Export(str(src))
    out = bake.bake_usd(src, tmp_path / "ict_baked.usdc", progress=False)
    ours = assert_baked_like_usdskel(str(src), out)
    head = UsdGeom.Mesh(ours.GetPrimAtPath("/ICTFace/Head"))
    assert head.GetPointsAttr().GetTimeSamples() == [1.0, 2.0, 3.0]
    assert head.GetNormalsAttr().GetNumTimeSamples() == 3
    moved = np.asarray(head.GetPointsAttr().Get(3.0)) - np.asarray(head.GetPointsAttr().Get())
    assert np.abs(moved).max() > 1.0  # cm: the head turned; the default value stays the rest pose
    assert ours.GetPrimAtPath("/ICTFace").GetTypeName() == "Xform"


def test_authored_extents_hint_is_rebaked(tmp_path):
    stage = synthetic_rigs.full_rig_stage()
    root = stage.GetPrimAtPath("/Char")
    Usd.ModelAPI(root).SetKind("component")
    UsdGeom.ModelAPI(root).SetExtentsHint([Gf.Vec3f(0), Gf.Vec3f(0)])  # stale on purpose
    src = synthetic_rigs.save(stage, tmp_path / "hinted.usda")
    out = bake.bake_usd(src, tmp_path / "hinted_baked.usdc", frames=(1, 3), progress=False)
    baked = Usd.Stage.Open(str(out))
    hint = UsdGeom.ModelAPI(baked.GetPrimAtPath("/Char")).GetExtentsHintAttr()
    assert hint.GetTimeSamples() == [1.0, 2.0, 3.0]
    cache = UsdGeom.BBoxCache(3.0, UsdGeom.Imageable.GetOrderedPurposeTokens(), useExtentsHint=False)
    expect = UsdGeom.ModelAPI(baked.GetPrimAtPath("/Char")).ComputeExtentsHint(cache)
    np.testing.assert_allclose(np.asarray(hint.Get(3.0)), np.asarray(expect), atol=1e-6)
    assert np.abs(np.asarray(hint.Get(3.0))).max() > 0.1


def test_vec3f_array_copies_exactly_and_owns_its_storage():
    from pxr import Vt

    rng = np.random.default_rng(7)
    a = rng.standard_normal((1001, 3)).astype(np.float32)
    a[5] = [np.nan, np.inf, -0.0]
    first, second = bake.vec3f_array(a), bake.vec3f_array(a)
    assert np.asarray(first).tobytes() == a.tobytes() == np.asarray(Vt.Vec3fArray.FromNumpy(a)).tobytes()
    a[:] = 1.0  # the arrays hold copies: neither the source nor each other
    assert np.asarray(first).tobytes() == np.asarray(second).tobytes() != a.tobytes()
    assert len(bake.vec3f_array(np.zeros((0, 3), np.float32))) == 0
    strided = rng.standard_normal((10, 6)).astype(np.float64)[:, ::2]  # not float32, not contiguous
    np.testing.assert_array_equal(np.asarray(bake.vec3f_array(strided)), strided.astype(np.float32))


def test_extents_and_chunks():
    rng = np.random.default_rng(3)
    p = rng.standard_normal((4, 50, 3)).astype(np.float32)
    p[2, 7, 1] = np.nan
    p[3, 9, 0] = -np.inf
    e = bake._extents(p)
    np.testing.assert_array_equal(e[:2], np.stack([p[:2].min(axis=1), p[:2].max(axis=1)], axis=1))
    assert np.isnan(e[2]).any() and e[3, 0, 0] == -np.inf
    assert [len(c) for c in bake._chunks(np.arange(240.0), 64)] == [60, 60, 60, 60]
    chunks = bake._chunks(np.arange(10.0), 3)
    assert [len(c) for c in chunks] == [3, 3, 3, 1] and np.concatenate(chunks).tolist() == list(range(10))


def test_streamed_crate_output_equals_the_text_one(full_rig_file, tmp_path):
    """A crate output is saved chunk by chunk (its samples leave memory after each save);
    the file must hold exactly what the text output, written whole from memory, holds."""
    outs = {s: bake.bake_usd(full_rig_file, tmp_path / f"baked.{s}", chunk_frames=2, progress=False)
            for s in ("usdc", "usd", "usda")}
    assert outs["usd"].read_bytes()[:8] == b"PXR-USDC" == outs["usdc"].read_bytes()[:8]
    stages = {s: Usd.Stage.Open(str(p)) for s, p in outs.items()}
    text = stages["usda"]
    checked = 0
    for prim in text.Traverse():
        for attr in prim.GetAttributes():
            times = attr.GetTimeSamples()
            for s in ("usdc", "usd"):
                other = stages[s].GetPrimAtPath(prim.GetPath()).GetAttribute(attr.GetName())
                assert other.GetTimeSamples() == times, (s, attr.GetPath())
                for t in times or [Usd.TimeCode.Default()]:
                    assert other.Get(t) == attr.Get(t), (s, attr.GetPath(), t)
            checked += len(times)
        assert stages["usdc"].GetPrimAtPath(prim.GetPath()).GetTypeName() == prim.GetTypeName()
    assert checked > 0
    assert oct(outs["usdc"].stat().st_mode & 0o777) == oct(outs["usda"].stat().st_mode & 0o777)


def test_bake_command_does_not_load_the_render_stack(full_rig_file, tmp_path):
    """`facerender bake` in a fresh process (what bench bake times and weighs) loads
    neither colour-science, scipy nor Mitsuba: the CLI imports a command's modules
    when that command runs (colour-science and scipy alone were ~1 s and ~110 MB of
    the whole-process bake). The bake itself runs, so its imports are all there."""
    import subprocess
    import sys as _sys

    out = tmp_path / "baked.usdc"
    probe = ("import sys; from pipeline.cli import main; rc = main(['-q', 'bake', sys.argv[1], '-o', sys.argv[2]]); "
             "print(sorted(m for m in ('colour', 'scipy', 'mitsuba', 'dask') if m in sys.modules)); sys.exit(rc)")
    done = subprocess.run([_sys.executable, "-c", probe, str(full_rig_file), str(out)], capture_output=True,
                          text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    assert done.stdout.strip().splitlines()[-1] == "[]", done.stdout
    assert out.is_file()


def _layer_contents(path: Path) -> dict:
    """Spec path -> {field: value} of every spec in the layer at ``path``, time samples as
    {time: value}; plus each prim's children in order (what composition orders by)."""
    from pxr import Sdf

    layer = Sdf.Layer.FindOrOpen(str(path))
    paths = []
    layer.Traverse(layer.pseudoRoot.path, paths.append)
    out = {}
    for p in paths:
        spec = layer.GetObjectAtPath(p)
        if spec is None:  # (a relationship target or connection path: its owner's field lists it)
            continue
        fields = {k: spec.GetInfo(k) for k in spec.ListInfoKeys() if k != "timeSamples"}
        if spec.HasInfo("timeSamples"):
            fields["timeSamples"] = {t: layer.QueryTimeSample(p, t) for t in layer.ListTimeSamplesForPath(p)}
        if p.IsPrimPath() or p == Sdf.Path.absoluteRootPath:
            fields["children"] = [c.name for c in spec.nameChildren]
        out[str(p)] = fields
    return out


def test_streamed_crate_layer_equals_the_text_layer(full_rig_file, tmp_path):
    """The crate output streams its samples into a layer holding only the prim hierarchy and
    the sampled attributes, and copies the rest of the flattened layer in at the end
    (rig.bake_output): every spec, field, time sample and child order must be what the text
    output, the flattened layer written whole from memory, holds. With DOF controls too."""
    from test_controls import controlled_full_stage

    controlled = synthetic_rigs.save(controlled_full_stage(), tmp_path / "controlled.usda")
    for src in (full_rig_file, controlled):
        outs = {s: bake.bake_usd(src, tmp_path / f"{Path(src).stem}_baked.{s}", chunk_frames=3, progress=False)
                for s in ("usdc", "usda")}
        streamed, whole = _layer_contents(outs["usdc"]), _layer_contents(outs["usda"])
        assert streamed.keys() == whole.keys()
        for p in whole:
            assert streamed[p] == whole[p], p
        assert sum(len(f.get("timeSamples", ())) for f in whole.values()) > 0
    assert not [q.name for q in tmp_path.iterdir() if q.name.startswith(".")]  # no temporary files left


def test_bake_with_dof_controls_holds_each_chunks_evaluation(tmp_path):
    """A rig with DOF controls samples its DOFs and expressions once for the whole bake and
    evaluates each chunk's rows of that pose: the baked points and normals are, bit for bit,
    what ``rig.evaluate(chunk)`` gives for the same chunks."""
    from rig.controls import ControlledRig, load_rig
    from test_controls import controlled_full_stage

    src = synthetic_rigs.save(controlled_full_stage(), tmp_path / "controlled.usda")
    out = bake.bake_usd(src, tmp_path / "baked.usdc", chunk_frames=4, progress=False)
    rig = load_rig(src)
    assert isinstance(rig, ControlledRig)
    baked = Usd.Stage.Open(str(out))
    times = bake.bake_times(*rig.time_range)
    checked = 0
    for chunk in bake._chunks(times, 4):
        for mesh in rig.evaluate(chunk, space="mesh", attributes=False):
            prim = UsdGeom.Mesh(baked.GetPrimAtPath(mesh.path))
            points, normals = mesh.numpy()
            for k, t in enumerate(chunk):
                np.testing.assert_array_equal(np.asarray(prim.GetPointsAttr().Get(t)), points[k])
                if normals is not None:
                    np.testing.assert_array_equal(np.asarray(prim.GetNormalsAttr().Get(t)), normals[k])
                checked += 1
    assert checked >= len(times)


def test_bake_command_ends_its_process_after_a_complete_write(full_rig_file, tmp_path):
    """Run as the process's command (the console script), a successful bake ends with
    os._exit once its output is saved and renamed and stdout flushed: the file is whole
    (the same layer an in-process bake writes) and the message printed; a bad input
    still exits 2 with its error through the normal path."""
    import subprocess
    import sys as _sys

    out = tmp_path / "baked.usdc"
    cmd = [_sys.executable, "-m", "pipeline.cli", "bake", str(full_rig_file), "-o", str(out)]
    done = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    assert f"-> {out}" in done.stdout
    reference = bake.bake_usd(full_rig_file, tmp_path / "reference.usdc", progress=False)
    assert _layer_contents(out) == _layer_contents(reference)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["baked.usdc", "reference.usdc"]
    bad = subprocess.run(cmd[:4] + [str(tmp_path / "missing.usda"), "-o", str(tmp_path / "x.usdc")],
                         capture_output=True, text=True, timeout=300)
    assert bad.returncode == 2 and "missing.usda: file not found" in bad.stderr, bad.stderr
    assert not (tmp_path / "x.usdc").exists()
