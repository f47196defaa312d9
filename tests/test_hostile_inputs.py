"""Hostile inputs, generated: every one is a clear error or a correct render, never a crash.

Seeded mutations of the small test shot (``shot_builders.tiny_shot``), each run through
the command line in this process (``pipeline.cli.main``):

- every rig, camera and settings attribute, and a prop's and a PointInstancer's outside the
  SkelRoot (:func:`_with_props`), set to NaN, inf, empty, huge, negative or of the wrong type;
- DOF expressions from the grammar fuzzer, up to the parser's limits and past them;
- the shot file truncated at random offsets;
- manifests with fields of the wrong type.

For every input: the exit status is one the README documents (0, 1 or 2), no traceback
is printed, nothing partial has a final name, a render that claims success wrote finite
pixels, and an input error names the file and the prim or key.
"""

from __future__ import annotations

import json
import math
import random
import re
from pathlib import Path

import numpy as np
import OpenImageIO as oiio
import pytest
from pxr import Sdf, Usd, Vt

from pipeline.cli import main
from rig.expressions import MAX_DEPTH
from shot_builders import add_point_instancer, add_quad, tiny_shot
from test_expression_fuzz import mutate, nested_to, valid

SEED = 18
DOCUMENTED_EXITS = {0, 1, 2}

# (prim, attribute, time-sampled): what a mutation may touch
RIG_ATTRIBUTES = [
    ("/Char/Quad", "points", False),
    ("/Char/Quad", "normals", False),
    ("/Char/Quad", "faceVertexCounts", False),
    ("/Char/Quad", "faceVertexIndices", False),
    ("/Char/Quad", "primvars:skel:jointIndices", False),
    ("/Char/Quad", "primvars:skel:jointWeights", False),
    ("/Char/Quad", "primvars:skel:geomBindTransform", False),
    ("/Char/Skel", "joints", False),
    ("/Char/Skel", "bindTransforms", False),
    ("/Char/Skel", "restTransforms", False),
    ("/Char/Anim", "joints", False),
    ("/Char/Anim", "translations", True),
    ("/Char/Anim", "rotations", False),
    ("/Char/Anim", "scales", False),
]
CAMERA_ATTRIBUTES = [
    ("/Cam", "focalLength", False),
    ("/Cam", "horizontalAperture", False),
    ("/Cam", "clippingRange", False),
    ("/Cam", "xformOp:translate", False),
    ("/Cam", "shutter:open", False),
    ("/Cam", "shutter:close", False),
]
SETTINGS_ATTRIBUTES = [
    ("/Render/Settings", "resolution", False),
    ("/Render/Settings", "facerender:samplesPerPixel", False),
]
# Geometry outside the SkelRoot (_with_props adds it)
PROP_ATTRIBUTES = [
    ("/Set/Prop", "points", True),
    ("/Set/Prop", "faceVertexCounts", False),
    ("/Set/Prop", "faceVertexIndices", False),
    ("/Set/Prop", "xformOp:translate", True),
    ("/Set/Pebbles", "protoIndices", False),
    ("/Set/Pebbles", "positions", True),
    ("/Set/Pebbles", "orientations", False),
    ("/Set/Pebbles", "scales", False),
]
MUTATIONS = ("nan", "inf", "empty", "huge", "negative", "wrong_type")


def _with_props(shot: Path) -> Path:
    """The shot plus an animated prop (its points and transform keyed at frames 1 and 2) and a
    PointInstancer of three instances (positions keyed), beside the character."""
    from pxr import Gf, UsdGeom

    stage = Usd.Stage.Open(str(shot))
    prop = add_quad(stage, "/Set/Prop", (-2, 0, 0), 0.5, (0.2, 0.6, 0.2))
    points = prop.GetPointsAttr().Get()
    for t in (1, 2):
        prop.GetPointsAttr().Set(points, t)
    op = UsdGeom.Xformable(prop).AddTranslateOp()
    op.Set(Gf.Vec3d(0, 0, 0), 1)
    op.Set(Gf.Vec3d(0.5, 0, 0), 2)
    inst = add_point_instancer(stage, "/Set/Pebbles", [(-2, -2, 0), (0, -2, 0), (2, -2, 0)],
                               orientations=[Gf.Quath(1, 0, 0, 0)] * 3, scales=[(1, 1, 1)] * 3)
    positions = inst.GetPositionsAttr().Get()
    for t in (1, 2):
        inst.GetPositionsAttr().Set(positions, t)
    stage.Save()
    return shot


def _mutated(value, kind: str, rng: random.Random):
    """``value`` (a Vt array, a Gf value or a number) mutated, in its own type."""
    cls = type(value)
    if isinstance(value, Vt.TokenArray):
        if kind == "empty":
            return Vt.TokenArray([])
        return Vt.TokenArray([rng.choice(["", "a/../b", "j", "j/j", "ĵ"]) for _ in range(len(value) + 1)])
    whole = isinstance(value, (int, Vt.IntArray)) or (hasattr(value, "__getitem__") and isinstance(value[0], int))
    array = np.array(value, dtype=np.float64)
    flat = array.reshape(-1).copy()
    if kind == "empty":
        if hasattr(cls, "FromNumpy"):
            return cls()
        flat[:] = 0  # a fixed-size value has no empty form: all zeros
    else:
        i = rng.randrange(flat.size)
        flat[i] = {"nan": math.nan, "inf": rng.choice([math.inf, -math.inf]),
                   "huge": rng.choice([1e30, 2.0**31, 1e300]),
                   "negative": -abs(flat[i]) - rng.choice([1.0, 1e6])}[kind]
    if whole:  # integers cannot hold NaN or inf: their nearest hostile values instead
        flat = np.clip(np.nan_to_num(flat, nan=-1, posinf=2**31 - 1, neginf=-2**31), -2**31, 2**31 - 1)
    if hasattr(cls, "FromNumpy"):
        return cls.FromNumpy(flat.reshape(array.shape).astype(np.asarray(value).dtype))
    if isinstance(value, (int, float)):
        return cls(flat[0])
    return cls(*(int(v) if whole else float(v) for v in flat))


def _apply(shot: Path, prim_path: str, name: str, kind: str, rng: random.Random) -> None:
    stage = Usd.Stage.Open(str(shot))
    attr = stage.GetPrimAtPath(prim_path).GetAttribute(name)
    assert attr, (prim_path, name)
    if kind == "wrong_type":  # written in the layer as a user's text editor would, past the schema
        layer = stage.GetRootLayer()
        prim_spec = layer.GetPrimAtPath(prim_path)
        if name in prim_spec.attributes:  # (a schema attribute left at its fallback has no spec to remove)
            prim_spec.RemoveProperty(prim_spec.attributes[name])
        type_name, value = rng.choice([(Sdf.ValueTypeNames.String, "3"), (Sdf.ValueTypeNames.Bool, True),
                                       (Sdf.ValueTypeNames.Float4, (1.0, 2.0, 3.0, 4.0))])
        Sdf.AttributeSpec(prim_spec, name, type_name).default = value
        layer.Save()
        return
    time = rng.choice(attr.GetTimeSamples() or [Usd.TimeCode.Default()])
    attr.Set(_mutated(attr.Get(time), kind, rng), time)
    stage.GetRootLayer().Save()


def _cases():
    rng = random.Random(SEED)
    cases = []
    for prim, name, _ in RIG_ATTRIBUTES + CAMERA_ATTRIBUTES + SETTINGS_ATTRIBUTES + PROP_ATTRIBUTES:
        for kind in MUTATIONS:
            cases.append(pytest.param(prim, name, kind, rng.randrange(2**31), id=f"{prim}.{name}-{kind}"))
    return cases


def _outputs_are_whole(out: Path) -> None:
    """No temporary file under a final name; every EXR decodes to finite pixels."""
    if not out.exists():
        return
    for path in out.rglob("*"):
        if path.is_file() and path.suffix == ".exr":
            image = oiio.ImageBuf(str(path))
            pixels = image.get_pixels(oiio.FLOAT)
            assert not image.has_error and pixels is not None, f"{path}: {image.geterror()}"
            assert np.isfinite(pixels).all(), f"{path}: a successful render wrote non-finite pixels"


def _run(argv: list[str], capsys) -> tuple[int, str]:
    code = main(argv)
    err = capsys.readouterr().err
    return code, err


def _check(code: int, err: str, names: tuple[str, ...], out: Path) -> None:
    assert code in DOCUMENTED_EXITS, f"exit {code}: {err}"
    assert "Traceback" not in err, err
    _outputs_are_whole(out)
    if code == 2:
        missing = [n for n in names if n not in err]
        assert not missing, f"the message does not name {missing}: {err}"


@pytest.mark.parametrize("prim, name, kind, seed", _cases())
def test_mutated_attribute(tmp_path, capsys, prim, name, kind, seed):
    shot = tiny_shot(tmp_path / "shot.usda")
    if prim.startswith("/Set/"):
        _with_props(shot)
    _apply(shot, prim, name, kind, random.Random(seed))
    out = tmp_path / "out"
    code, err = _run(["-q", "render", str(shot), "-o", str(out), "--frames", "1-2", "--retries", "0"], capsys)
    # an input error names the file and the prim or the key
    _check(code, err, ("shot.usda", prim if prim != "/Render/Settings" else name.split(":")[-1]), out)
    if code == 1:
        pytest.fail(f"an input error was treated as a failed frame (exit 1): {err}")


def _truncations():
    rng = random.Random(SEED + 1)
    return [pytest.param(fmt, rng.random(), id=f"{fmt}-{i}") for fmt in ("usda", "usdc") for i in range(12)]


@pytest.mark.parametrize("fmt, fraction", _truncations())
def test_truncated_shot_file(tmp_path, capsys, fmt, fraction):
    shot = tiny_shot(tmp_path / f"source.{fmt}")
    data = shot.read_bytes()
    cut = tmp_path / f"cut.{fmt}"
    cut.write_bytes(data[: int(len(data) * fraction)])
    out = tmp_path / "out"
    code, err = _run(["-q", "render", str(cut), "-o", str(out), "--frames", "1", "--retries", "0"], capsys)
    _check(code, err, ("cut." + fmt,), out)


def _manifest_mutations():
    rng = random.Random(SEED + 2)
    values = [None, 0, -1, 1.5, "x", [], {}, [None], {"1": None}, True, "1-2", [[1]], 1e308]
    cases = []
    for path in (("frames",), ("shots",), ("jobs",), ("version",)):
        for _ in range(3):
            cases.append(pytest.param(path, rng.choice(values), id=f"{'.'.join(path)}-{len(cases)}"))
    return cases


@pytest.fixture(scope="module")
def rendered(tmp_path_factory):
    """One finished render of the tiny shot: its folder and manifest."""
    root = tmp_path_factory.mktemp("rendered")
    shot = tiny_shot(root / "tiny.usda")
    out = root / "out"
    assert main(["-q", "render", str(shot), "-o", str(out), "--frames", "1-2", "--spp", "2"]) == 0
    return shot, out


def _set(data, path, value):
    """``data`` with the field at ``path`` set (at every level where the key is met)."""
    if isinstance(data, dict):
        return {k: (value if k == path[-1] else _set(v, path, value)) for k, v in data.items()}
    if isinstance(data, list):
        return [_set(v, path, value) for v in data]
    return data


@pytest.mark.parametrize("path, value", _manifest_mutations())
def test_manifest_with_fields_of_the_wrong_type(tmp_path, capsys, rendered, path, value):
    import shutil

    shot, done = rendered
    out = tmp_path / "out"
    shutil.copytree(done, out)
    manifest = out / "facerender.manifest.json"
    manifest.write_text(json.dumps(_set(json.loads(manifest.read_text()), path, value)))
    for argv in (["status", str(out)], ["-q", "render", str(shot), "-o", str(out), "--frames", "1-2",
                                        "--spp", "2"]):
        code, err = _run(argv, capsys)
        _check(code, err, ("facerender.manifest.json",), out)


# ------------------------------------------------------------------------ expressions

def _expression_cases():
    """Through the whole command line: the grammar fuzzer's expressions (tests/test_expression_fuzz),
    valid ones up to the nesting limit, the same past it, and mutated ones; the audit's shapes."""
    rng = np.random.default_rng(SEED + 3)
    texts = [valid(rng, int(rng.integers(1, 8))) for _ in range(20)]
    texts += [nested_to(rng, levels) for levels in (MAX_DEPTH, MAX_DEPTH + 1, 4 * MAX_DEPTH)]
    texts += [mutate(rng, valid(rng, 3)) for _ in range(20)]
    texts += [f"{'(' * n}a{')' * n}" for n in (150, 5000)]  # the audit's shapes
    texts += ["+".join(["a"] * n) for n in (1000, 20000)]
    texts += ["-" * 10000 + "a", "sin(" * 400 + "a" + ")" * 400, "π * a", "ａ", "0/0", "sqrt(a - 2)",
              "", "a" * 100000]
    return [pytest.param(t, id=f"expr{i}") for i, t in enumerate(texts)]


def _shot_with_expression(path: Path, text: str) -> Path:
    from rig.controls import RigSpec, key_dofs, write_controls
    from rig.dof import Dof, DofTable

    shot = tiny_shot(path)
    stage = Usd.Stage.Open(str(shot))
    table = DofTable((*(Dof(name, minimum=-3, maximum=3) for name in "abc"),
                      Dof("lift", "translate", minimum=-10, maximum=10, clamp=False, target="j",
                          axis=(0, 1, 0))))
    write_controls(stage, "/Char", table, [RigSpec("main", table.names, {"lift": "a"})])
    key_dofs(stage, "/Char/Controls", {"a": [(1, -0.5), (2, 1.5)], "b": [(1, 2.0)], "c": [(2, -1.0)]})
    # the hostile text goes in as a file would carry it: write_controls checks what it writes
    stage.GetPrimAtPath("/Char/Controls").GetAttribute("facerender:rig:main:expr:lift").Set(text)
    stage.GetRootLayer().Save()
    return shot


@pytest.mark.parametrize("text", _expression_cases())
def test_expression(tmp_path, capsys, text):
    shot = _shot_with_expression(tmp_path / "shot.usda", text)
    out = tmp_path / "out"
    code, err = _run(["-q", "render", str(shot), "-o", str(out), "--frames", "1-2", "--retries", "0",
                      "--spp", "1"], capsys)
    _check(code, err, ("shot.usda", "lift"), out)
    assert code != 1, f"an input error was treated as a failed frame (exit 1): {err}"
