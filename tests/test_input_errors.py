"""Input errors are not faults (issue 18): a broken character ends the job with exit 2 and
one message naming the file, the prim and the value, before any frame renders, never
retried (in this process or on the farm); degenerate meshes are handled, not a Dr.Jit
abort; an animation's unknown joints are said; a reference that does not load is named
as the cause.

Each family is built from the tiny shot (``shot_builders.tiny_shot``: /Char/Skel with one
joint ``j``, /Char/Anim keyed at frames 1-3, /Char/Quad rigidly bound to ``j``).
"""

from __future__ import annotations

import json
import pickle
import subprocess
import sys
import warnings
from pathlib import Path

import pytest
from pxr import Gf, Sdf, Usd, UsdGeom, UsdSkel, Vt

from pipeline.cli import EXIT_BAD_INPUT, main
from pipeline.output.manifest import MANIFEST_NAME
from pipeline.render.frame_loop import RenderOptions, render_shot
from rig.errors import RigError
from rig.expressions import ExpressionError
from rig.usd_import import load_character
from shot_builders import tiny_shot


def _edit(path: Path, fn) -> Path:
    stage = Usd.Stage.Open(str(path))
    fn(stage)
    stage.GetRootLayer().Save()
    return path


def _retype(prim_path: str, name: str, type_name, value):
    """Author ``name`` with another value type, as a text editor would (past the schema)."""
    def fn(stage):
        spec = stage.GetRootLayer().GetPrimAtPath(prim_path)
        if name in spec.attributes:
            spec.RemoveProperty(spec.attributes[name])
        Sdf.AttributeSpec(spec, name, type_name).default = value
    return fn


def _set(prim_path: str, name: str, value, time=None):
    def fn(stage):
        attr = stage.GetPrimAtPath(prim_path).GetAttribute(name)
        attr.Set(value, Usd.TimeCode.Default() if time is None else time)
    return fn


def _with_blend_shape(offsets: int):
    """A dense blend shape on the quad whose offsets count is ``offsets`` (the quad has 4 points)."""
    def fn(stage):
        shape = UsdSkel.BlendShape.Define(stage, "/Char/Quad/Smile")
        shape.CreateOffsetsAttr(Vt.Vec3fArray([(0, 0.1, 0)] * offsets))
        binding = UsdSkel.BindingAPI(stage.GetPrimAtPath("/Char/Quad"))
        binding.CreateBlendShapesAttr(Vt.TokenArray(["smile"]))
        binding.CreateBlendShapeTargetsRel().SetTargets([shape.GetPath()])
    return fn


def _with_dof_expression(expression: str):
    def fn(stage):
        from rig.controls import RigSpec, key_dofs, write_controls
        from rig.dof import Dof, DofTable

        table = DofTable((Dof("t", minimum=-100, maximum=100, clamp=False),
                          Dof("lift", "translate", minimum=-10, maximum=10, clamp=False, target="j",
                              axis=(0, 1, 0))))
        prim = write_controls(stage, "/Char", table, [RigSpec("main", table.names, {"lift": "t"})])
        key_dofs(stage, "/Char/Controls", {"t": [(f, f) for f in (1, 2, 3)]})
        prim.GetAttribute("facerender:rig:main:expr:lift").Set(expression)
    return fn


# (id, edit, words the message must carry besides the file name)
FAMILIES = [
    ("joint-index-out-of-range", _set("/Char/Quad", "primvars:skel:jointIndices", Vt.IntArray([5])),
     ["</Char/Quad>", "joint index 5"]),
    ("nan-points", _set("/Char/Quad", "points", Vt.Vec3fArray([(1, -1, 0), (3, float("nan"), 0), (3, 1, 0), (1, 1, 0)])),
     ["</Char/Quad>", "points", "nan"]),
    ("inf-weights", _set("/Char/Quad", "primvars:skel:jointWeights", Vt.FloatArray([float("inf")])),
     ["</Char/Quad>", "jointWeights", "inf"]),
    ("nan-bind", _set("/Char/Skel", "bindTransforms", Vt.Matrix4dArray([Gf.Matrix4d(float("nan"))])),
     ["</Char/Skel>", "bindTransforms", "nan"]),
    ("inf-rest", _set("/Char/Skel", "restTransforms", Vt.Matrix4dArray([Gf.Matrix4d(1).SetTranslate(Gf.Vec3d(0, float("inf"), 0))])),
     ["</Char/Skel>", "restTransforms", "inf"]),
    ("inf-translation-at-the-last-frame", _set("/Char/Anim", "translations", Vt.Vec3fArray([(0, float("inf"), 0)]), 3),
     ["</Char/Anim>", "translations at time 3", "inf"]),
    ("duplicate-joints", _set("/Char/Skel", "joints", Vt.TokenArray(["j", "j"])),
     ["</Char/Skel>", "'j' is listed twice"]),
    ("misordered-joints", _set("/Char/Skel", "joints", Vt.TokenArray(["j/k", "j"])),
     ["</Char/Skel>", "j/k"]),
    ("blend-shape-offsets-count", _with_blend_shape(3),
     ["</Char/Quad/Smile>", "offsets has 3 entries", "4 points"]),
    ("translations-count", _set("/Char/Anim", "translations", Vt.Vec3fArray([(0, 0, 0), (0, 1, 0)]), 1),
     ["</Char/Anim>", "translations"]),
    ("string-points", _retype("/Char/Quad", "points", Sdf.ValueTypeNames.String, "3"),
     ["</Char/Quad>", "'points'", "string", "point3f[]"]),
    ("bool-translations", _retype("/Char/Anim", "translations", Sdf.ValueTypeNames.Bool, True),
     ["</Char/Anim>", "'translations'", "bool", "float3[]"]),
    ("float4-joint-indices", _retype("/Char/Quad", "primvars:skel:jointIndices", Sdf.ValueTypeNames.Float4,
                                     Gf.Vec4f(1, 2, 3, 4)),
     ["</Char/Quad>", "'primvars:skel:jointIndices'", "float4", "int[]"]),
    ("string-normals-primvar", _retype("/Char/Quad", "primvars:normals", Sdf.ValueTypeNames.String, "up"),
     ["</Char/Quad>", "'primvars:normals'", "string", "normal3f[]"]),
    ("dof-nan-at-the-last-frame", _with_dof_expression("sqrt(2.5 - t)"),
     ["</Char/Controls>", "DOF 'lift' is NaN at frame 3"]),
    ("bad-expression", _with_dof_expression("t ** 2"),
     ["</Char/Controls>", "'**' is not an operator"]),
]


def _nothing_rendered(out: Path) -> None:
    finals = [p.name for p in out.rglob("*") if p.is_file() and p.suffix in (".exr", ".png")] if out.exists() else []
    assert not finals, finals
    assert not (out / "logs").exists() or not any((out / "logs").iterdir()), "a frame was attempted"


@pytest.mark.parametrize("edit, words", [pytest.param(e, w, id=i) for i, e, w in FAMILIES])
def test_an_input_error_exits_2_before_any_frame_unretried(tmp_path, capsys, edit, words):
    shot = _edit(tiny_shot(tmp_path / "shot.usda"), edit)
    out = tmp_path / "out"
    code = main(["-q", "render", str(shot), "-o", str(out), "--spp", "1", "--retries", "2"])
    err = capsys.readouterr().err
    assert code == EXIT_BAD_INPUT, err
    assert "Traceback" not in err and "failed after" not in err, err
    lines = [line for line in err.splitlines() if line.startswith("facerender render: error:")]
    assert len(lines) == 1, err  # the message once, not once per frame
    for w in ["shot.usda", *words]:
        assert w in lines[0], (w, err)
    _nothing_rendered(out)  # found at set-up: frame 1 is not rendered for an error at frame 3


def test_an_input_error_met_mid_job_ends_it_unretried_and_is_recorded(tmp_path):
    shot = tiny_shot(tmp_path / "shot.usda")
    out = tmp_path / "out"
    calls = []

    def fault(name, frame, attempt, path):  # an input error only a frame meets
        calls.append((frame, attempt))
        if frame == 2:
            raise RigError("made-up input error", file=str(shot), prim="/Char/Quad")

    with pytest.raises(RigError, match="made-up input error"):
        render_shot(shot, out, RenderOptions(spp=1, retries=2, progress=False, preview=False), fault=fault)
    assert calls == [(1, 1), (2, 1)]  # one attempt of frame 2; frame 3 never started
    manifest = json.loads((out / MANIFEST_NAME).read_text())
    frames = manifest["shots"]["shot"]["frames"]
    assert frames["1"]["status"] == "done" and (out / "shot.0001.exr").is_file()
    assert frames["2"]["status"] != "done" and frames["3"]["status"] == "pending"
    assert not (out / "shot.0002.exr").exists() and not (out / "shot.0003.exr").exists()
    job = manifest["jobs"][-1]
    assert "made-up input error" in job["error"] and job.get("finished")
    assert not [p for p in out.iterdir() if p.name.startswith(".")]  # no temporary left


def test_an_input_error_on_the_farm_ends_the_job_with_exit_2(tmp_path, capsys):
    shot = _edit(tiny_shot(tmp_path / "shot.usda"),
                 _set("/Char/Quad", "primvars:skel:jointIndices", Vt.IntArray([7])))
    out = tmp_path / "out"
    code = main(["-q", "render", str(shot), "-o", str(out), "--spp", "1", "--retries", "2", "--workers", "1",
                 "--chunk", "1"])
    err = capsys.readouterr().err
    assert code == EXIT_BAD_INPUT, err
    lines = [line for line in err.splitlines() if line.startswith("facerender render: error:")]
    assert len(lines) == 1 and "failed after" not in err, err
    for w in ("shot.usda", "</Char/Quad>", "joint index 7"):
        assert w in lines[0], err
    _nothing_rendered(out)
    manifest = json.loads((out / MANIFEST_NAME).read_text())
    assert "joint index 7" in manifest["jobs"][-1]["error"]
    assert all(f["status"] == "pending" for f in manifest["shots"]["shot"]["frames"].values())


def test_rig_errors_cross_processes_whole():
    err = pickle.loads(pickle.dumps(RigError("bad", file="a.usda", prim="/X")))
    assert (str(err), err.file, err.prim, err.problem) == ("a.usda: </X>: bad", "a.usda", "/X", "bad")
    exp = pickle.loads(pickle.dumps(ExpressionError("oops", "t +", 3, target="lift", file="a.usda", prim="/C")))
    assert type(exp) is ExpressionError and exp.target == "lift" and exp.position == 3 and "oops" in str(exp)


# ------------------------------------------------------------------ degenerate geometry

def _empty_quad(stage):
    mesh = UsdGeom.Mesh(stage.GetPrimAtPath("/Char/Quad"))
    mesh.GetPointsAttr().Set(Vt.Vec3fArray())
    mesh.GetFaceVertexCountsAttr().Set(Vt.IntArray())
    mesh.GetFaceVertexIndicesAttr().Set(Vt.IntArray())
    mesh.GetNormalsAttr().Set(Vt.Vec3fArray())


def _second_quad(stage):
    """/Char/Quad2: a copy of the quad at x = -2 (so the character keeps a mesh when one empties)."""
    Sdf.CopySpec(stage.GetRootLayer(), "/Char/Quad", stage.GetRootLayer(), "/Char/Quad2")
    UsdGeom.Mesh(stage.GetPrimAtPath("/Char/Quad2")).GetPointsAttr().Set(
        Vt.Vec3fArray([(-3, -1, 0), (-1, -1, 0), (-1, 1, 0), (-3, 1, 0)]))


def _facerender(*args, cwd=None):
    # A subprocess: a Dr.Jit abort would show as a negative return code, not kill the tests.
    return subprocess.run([sys.executable, "-m", "pipeline.cli", "-q", *map(str, args)], capture_output=True,
                          text=True, timeout=300, cwd=cwd)


@pytest.mark.parametrize("command", ["render", "bake"])
def test_a_character_whose_only_mesh_is_empty_is_an_error_not_an_abort(tmp_path, command):
    shot = _edit(tiny_shot(tmp_path / "shot.usda"), _empty_quad)
    target = tmp_path / ("out" if command == "render" else "baked.usda")
    extra = ["--spp", "1", "--retries", "0"] if command == "render" else []
    proc = _facerender(command, shot, "-o", target, *extra)
    assert proc.returncode == EXIT_BAD_INPUT, (proc.returncode, proc.stderr)
    assert "Traceback" not in proc.stderr
    for w in ("shot.usda", "</Char>", "/Char/Quad", "no faces"):
        assert w in proc.stderr, proc.stderr
    assert not target.exists() or not any(target.glob("*.exr"))


@pytest.mark.parametrize("command", ["render", "bake"])
def test_an_empty_mesh_beside_others_is_skipped_with_a_warning(tmp_path, command):
    shot = tiny_shot(tmp_path / "shot.usda")
    _edit(shot, _second_quad)
    _edit(shot, _empty_quad)
    target = tmp_path / ("out" if command == "render" else "baked.usda")
    extra = ["--spp", "1", "--frames", "1"] if command == "render" else []
    proc = _facerender(command, shot, "-o", target, *extra)
    assert proc.returncode == 0, (proc.returncode, proc.stderr)
    assert "</Char/Quad>: mesh has no faces" in proc.stderr and "skipped" in proc.stderr
    if command == "render":
        assert (target / "shot.0001.exr").is_file()
    else:
        baked = Usd.Stage.Open(str(target))
        assert len(UsdGeom.Mesh(baked.GetPrimAtPath("/Char/Quad2")).GetPointsAttr().GetTimeSamples()) == 3


@pytest.mark.parametrize("counts, indices, words", [
    ([2], [0, 1], "faceVertexCounts has 2 at face 0; a face needs at least 3 vertices"),
    ([4, 0], [0, 1, 2, 3], "faceVertexCounts has 0 at face 1"),
    ([-1, 5], [0, 1, 2, 3], "faceVertexCounts has -1 at face 0"),
    ([3], [0, 1, 2, 3], "faceVertexCounts sums to 3 but faceVertexIndices has 4 entries"),
    ([4], [0, 1, 2, 9], "faceVertexIndices has index 9, outside [0, 4)"),
    ([4], [], "faceVertexCounts sums to 4 but faceVertexIndices has 0 entries"),
    ([], [0, 1, 2, 3], "faceVertexCounts sums to 0 but faceVertexIndices has 4 entries"),
])
def test_degenerate_topology_is_refused_naming_the_mesh(tmp_path, counts, indices, words):
    def fn(stage):
        mesh = UsdGeom.Mesh(stage.GetPrimAtPath("/Char/Quad"))
        mesh.GetFaceVertexCountsAttr().Set(Vt.IntArray(counts))
        mesh.GetFaceVertexIndicesAttr().Set(Vt.IntArray(indices))

    shot = _edit(tiny_shot(tmp_path / "shot.usda"), fn)
    with pytest.raises(RigError) as info:
        load_character(shot)
    assert str(info.value).startswith(f"{shot}: </Char/Quad>: ") and words in str(info.value), str(info.value)


def test_a_mesh_with_faces_but_no_points_is_an_error(tmp_path):
    shot = _edit(tiny_shot(tmp_path / "shot.usda"), _set("/Char/Quad", "points", Vt.Vec3fArray()))
    with pytest.raises(RigError, match=r"</Char/Quad>: faceVertexIndices has index 0, outside \[0, 0\)"):
        load_character(shot)


# ------------------------------------------------------------------ animation joints

def test_animation_joints_the_skeleton_lacks_are_warned_and_ignored(tmp_path):
    def fn(stage):
        anim = UsdSkel.Animation(stage.GetPrimAtPath("/Char/Anim"))
        anim.GetJointsAttr().Set(Vt.TokenArray(["j", "tail", "ear/L"]))
        for t in (1, 2, 3):
            anim.GetTranslationsAttr().Set(Vt.Vec3fArray([(0, 2 * (t - 1), 0), (5, 5, 5), (6, 6, 6)]), t)
        anim.GetRotationsAttr().Set(Vt.QuatfArray([Gf.Quatf(1)] * 3))
        anim.GetScalesAttr().Set(Vt.Vec3hArray([Gf.Vec3h(1, 1, 1)] * 3))

    shot = _edit(tiny_shot(tmp_path / "shot.usda"), fn)
    with pytest.warns(UserWarning) as caught:
        character = load_character(shot)
    text = " ".join(str(w.message) for w in caught)
    for w in ("</Char/Anim>", "'tail'", "'ear/L'", "</Char/Skel>", "ignored"):
        assert w in text, text
    assert character.animation.joints == ("j", "tail", "ear/L")  # kept: UsdSkel maps by name


def test_a_joint_listed_twice_in_the_animation_is_an_error(tmp_path):
    def fn(stage):
        anim = UsdSkel.Animation(stage.GetPrimAtPath("/Char/Anim"))
        anim.GetJointsAttr().Set(Vt.TokenArray(["j", "j"]))
        for t in (1, 2, 3):
            anim.GetTranslationsAttr().Set(Vt.Vec3fArray([(0, 0, 0)] * 2), t)
        anim.GetRotationsAttr().Set(Vt.QuatfArray([Gf.Quatf(1)] * 2))
        anim.GetScalesAttr().Set(Vt.Vec3hArray([Gf.Vec3h(1, 1, 1)] * 2))

    shot = _edit(tiny_shot(tmp_path / "shot.usda"), fn)
    with pytest.raises(RigError, match=r"</Char/Anim>: joints lists 'j' twice"):
        load_character(shot)


# ------------------------------------------------------------------ referenced assets

def _shot_referencing(tmp_path: Path, arc: str, asset: str) -> Path:
    """shot.usda: the tiny shot's character moved to char.usda and brought back by ``arc``
    (reference, payload or sublayer) of the asset path ``asset`` as authored."""
    tiny_shot(tmp_path / "char.usda")
    shot = tmp_path / "shot.usda"
    layer = Sdf.Layer.CreateNew(str(shot))
    if arc == "sublayer":
        layer.subLayerPaths.append(asset)
    else:
        prim = Sdf.CreatePrimInLayer(layer, "/Char")
        prim.specifier = Sdf.SpecifierDef
        if arc == "reference":
            prim.referenceList.Prepend(Sdf.Reference(asset, "/Char"))
        else:
            prim.payloadList.Prepend(Sdf.Payload(asset, "/Char"))
    layer.Save()
    return shot


@pytest.mark.parametrize("arc", ["reference", "payload", "sublayer"])
def test_a_missing_referenced_asset_is_named_as_the_cause(tmp_path, capsys, arc):
    shot = _shot_referencing(tmp_path, arc, "./assets/missing_char.usda")
    code = main(["-q", "render", str(shot), "-o", str(tmp_path / "out")])
    err = capsys.readouterr().err
    assert code == EXIT_BAD_INPUT, err
    assert "SkelRoot" not in err, err
    for w in (f"{arc} @./assets/missing_char.usda@", f"authored in {shot}", "resolves to nothing",
              str(tmp_path / "assets" / "missing_char.usda"), "the file does not exist"):
        assert w in err, (w, err)


def test_a_corrupt_referenced_asset_is_named_with_the_reason(tmp_path, capsys):
    shot = _shot_referencing(tmp_path, "reference", "./broken.usda")
    (tmp_path / "broken.usda").write_text("#usda 1.0\ndef Xform \"Char\" (\n")
    code = main(["-q", "info", str(shot)])
    err = capsys.readouterr().err
    assert code == EXIT_BAD_INPUT, err
    for w in ("reference @./broken.usda@", f"resolves to {tmp_path / 'broken.usda'}", "cannot be read",
              "broken.usda:"):
        assert w in err, (w, err)


def test_a_referenced_asset_that_loads_and_an_unselected_variant_are_fine(tmp_path):
    shot = _shot_referencing(tmp_path, "reference", "./char.usda")

    def fn(stage):  # a variant not selected may reference what does not exist
        vset = stage.GetPrimAtPath("/Char").GetVariantSets().AddVariantSet("lod")
        vset.AddVariant("high")
        vset.AddVariant("low")
        vset.SetVariantSelection("high")
        with vset.GetVariantEditContext():
            stage.DefinePrim("/Char/Extra").GetReferences().AddReference("./nowhere.usda")
        vset.SetVariantSelection("low")

    _edit(shot, fn)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        character = load_character(shot)
    assert character.skel_root == "/Char"


# ------------------------------------------------------------------ overflow

def _overflowing(stage):
    """Finite inputs whose skinned points overflow float32: a point near float32's top, scaled 100×."""
    UsdGeom.Mesh(stage.GetPrimAtPath("/Char/Quad")).GetPointsAttr().Set(
        Vt.Vec3fArray([(3e38, -1, 0), (3, -1, 0), (3, 1, 0), (1, 1, 0)]))
    UsdSkel.Animation(stage.GetPrimAtPath("/Char/Anim")).GetScalesAttr().Set(Vt.Vec3hArray([Gf.Vec3h(100, 1, 1)]))


@pytest.mark.parametrize("command", ["render", "bake"])
def test_geometry_that_overflows_in_skinning_is_an_input_error(tmp_path, capsys, command):
    shot = _edit(tiny_shot(tmp_path / "shot.usda"), _overflowing)
    target = tmp_path / ("out" if command == "render" else "baked.usda")
    extra = ["--spp", "1", "--retries", "2"] if command == "render" else []
    code = main(["-q", command, str(shot), "-o", str(target), *extra])
    err = capsys.readouterr().err
    assert code == EXIT_BAD_INPUT and "failed after" not in err, err
    for w in ("shot.usda", "</Char/Quad>", "not finite at", "overflows float32"):
        assert w in err, (w, err)
    if command == "render":
        _nothing_rendered(target)
    else:
        assert not target.exists() and not list(tmp_path.glob(".baked*"))


def test_a_matrix_beyond_float32_is_refused(tmp_path):
    m = Gf.Matrix4d(1).SetTranslate(Gf.Vec3d(0, 1e300, 0))
    shot = _edit(tiny_shot(tmp_path / "shot.usda"), _set("/Char/Skel", "bindTransforms", Vt.Matrix4dArray([m])))
    with pytest.raises(RigError, match=r"</Char/Skel>: bindTransforms has a value beyond float32's range"):
        load_character(shot)
