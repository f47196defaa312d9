"""Shot values checked when the shot is read (pipeline.shot.values, camera, lights,
settings) and frame sizes before any frame (pipeline.shot.limits): each a ShotError
naming file, prim, attribute and value, exit 2 through the command line."""

from __future__ import annotations

import math
import resource
import subprocess
import sys
from pathlib import Path

import pytest
from pxr import Gf, Sdf, Usd, UsdRender

from pipeline.cli import main
from pipeline.shot.data import ShotError
from pipeline.shot.limits import BASE_RESIDENT, bytes_per_pixel, check_bounds, frame_memory
from pipeline.shot.reader import read_shot
from shot_builders import tiny_shot

REPO = Path(__file__).resolve().parents[1]


def _edit(shot: Path, edit) -> Path:
    stage = Usd.Stage.Open(str(shot))
    edit(stage)
    stage.GetRootLayer().Save()
    return shot


def _retype(shot: Path, prim: str, name: str, type_name, value) -> Path:
    """``name`` rewritten in the layer with another type, as a text editor would."""
    layer = Sdf.Layer.FindOrOpen(str(shot))
    spec = layer.GetPrimAtPath(prim)
    spec.RemoveProperty(spec.attributes[name])
    Sdf.AttributeSpec(spec, name, type_name).default = value
    layer.Save()
    return shot


def _set(prim, name, value, time=None):
    def edit(stage):
        attr = stage.GetPrimAtPath(prim).GetAttribute(name)
        attr.Set(value) if time is None else attr.Set(value, time)
    return edit


def _keys(prim, name, samples):
    def edit(stage):
        attr = stage.GetPrimAtPath(prim).GetAttribute(name)
        attr.Clear()
        for t, v in samples.items():
            attr.Set(v, t)
    return edit


def _add_op(stage, prim, kind, type_name, value) -> None:
    """An xform op appended to ``prim``'s order (a parent of the light or the camera itself)."""
    p = stage.GetPrimAtPath(prim)
    p.CreateAttribute(f"xformOp:{kind}", type_name).Set(value)
    order = p.GetAttribute("xformOpOrder")
    order = order if order else p.CreateAttribute("xformOpOrder", Sdf.ValueTypeNames.TokenArray, variability=Sdf.VariabilityUniform)
    order.Set(list(order.Get() or []) + [f"xformOp:{kind}"])


BAD_SHOTS = {
    "nan camera at frame 2": (_keys("/Cam", "xformOp:translate", {1: Gf.Vec3d(0, 0, 12), 2: Gf.Vec3d(0, math.nan, 12)}),
                              ("/Cam", "time 2", "not finite")),
    "inf light transform": (lambda s: _add_op(s, "/Sun", "translate", Sdf.ValueTypeNames.Double3,
                                              Gf.Vec3d(math.inf, 0, 0)), ("/Sun", "not finite")),
    "zero scale": (lambda s: _add_op(s, "/Cam", "scale", Sdf.ValueTypeNames.Float3, Gf.Vec3f(0, 1, 1)),
                   ("/Cam", "singular")),
    "inverted clipping": (_set("/Cam", "clippingRange", Gf.Vec2f(10, 1)), ("/Cam", "clippingRange", "(10, 1)")),
    "zero clipping": (_set("/Cam", "clippingRange", Gf.Vec2f(0, 0)), ("/Cam", "clippingRange")),
    "zero focal length": (_set("/Cam", "focalLength", 0.0), ("/Cam", "focalLength = 0")),
    "nan aperture": (_set("/Cam", "horizontalAperture", math.nan), ("/Cam", "horizontalAperture", "nan")),
    "180 degree fov": (_set("/Cam", "focalLength", 1e-30), ("/Cam", "field of view", "180")),
    "nan fstop": (_set("/Cam", "fStop", math.nan), ("/Cam", "fStop")),
    "negative focus distance": (_set("/Cam", "focusDistance", -3.0), ("/Cam", "focusDistance = -3")),
    "png product": (lambda s: _product(s, "frame.####.png"), ("/Render/Product", "frame.####.png", ".exr")),
    "txt product": (lambda s: _product(s, "$F4.txt"), ("/Render/Product", ".exr")),
    "dot-dot product": (lambda s: _product(s, "shot.####/.."), ("/Render/Product", ".exr")),
    "huge seed": (lambda s: s.GetPrimAtPath("/Render/Settings").CreateAttribute(
        "facerender:seed", Sdf.ValueTypeNames.Int64).Set(2**40), ("/Render/Settings", "facerender:seed")),
}


def _product(stage, name: str) -> None:
    product = UsdRender.Product.Define(stage, "/Render/Product")
    product.CreateProductNameAttr(name)
    UsdRender.Settings(stage.GetPrimAtPath("/Render/Settings")).GetProductsRel().SetTargets([product.GetPath()])


RETYPED = {
    "string focalLength": ("/Cam", "focalLength", Sdf.ValueTypeNames.String, "35", ("focalLength", "string")),
    "string resolution": ("/Render/Settings", "resolution", Sdf.ValueTypeNames.String, "640x480",
                          ("resolution", "'640x480'", "int2")),
    "string translate op": ("/Cam", "xformOp:translate", Sdf.ValueTypeNames.String, "0 0 12",
                            ("xformOp:translate", "string")),
    "bool clippingRange": ("/Cam", "clippingRange", Sdf.ValueTypeNames.Bool, True, ("clippingRange", "bool")),
}


@pytest.mark.parametrize("case", sorted(BAD_SHOTS))
def test_bad_values_are_shot_errors(tmp_path, capsys, case):
    edit, names = BAD_SHOTS[case]
    shot = _edit(tiny_shot(tmp_path / "bad.usda"), edit)
    with pytest.raises(ShotError) as err:
        read_shot(shot)
    for name in ("bad.usda",) + names:
        assert name in str(err.value), (name, str(err.value))
    assert main(["-q", "render", str(shot), "-o", str(tmp_path / "out"), "--no-preview"]) == 2
    printed = capsys.readouterr().err
    assert all(n in printed for n in names) and "Traceback" not in printed, printed
    assert not list((tmp_path / "out").glob("*.exr"))


@pytest.mark.parametrize("case", sorted(RETYPED))
def test_values_of_the_wrong_type_are_shot_errors(tmp_path, capsys, case):
    prim, name, type_name, value, names = RETYPED[case]
    shot = _retype(tiny_shot(tmp_path / "typed.usda"), prim, name, type_name, value)
    with pytest.raises(ShotError) as err:
        read_shot(shot)
    for n in ("typed.usda", prim) + names:
        assert n in str(err.value), (n, str(err.value))
    assert main(["-q", "render", str(shot), "-o", str(tmp_path / "out")]) == 2
    assert name in capsys.readouterr().err


def test_product_folders_are_dropped_with_a_warning(tmp_path):
    shot = _edit(tiny_shot(tmp_path / "p.usda"), lambda s: _product(s, "../../elsewhere/p.####.exr"))
    with pytest.warns(UserWarning, match="written as 'p.####.exr' in the output folder"):
        assert read_shot(shot).product_pattern == "../../elsewhere/p.####.exr"
    from pipeline.render.frame_loop import frame_path

    assert frame_path(tmp_path / "out", "p", 3, pattern="../../elsewhere/p.####.exr") == tmp_path / "out/p.0003.exr"


def test_memory_model():
    everything = ("albedo", "N", "Z", "P", "uv", "objectId", "materialId", "blush", "wrinkle")
    assert bytes_per_pixel(()) == 190  # beauty + preview
    assert bytes_per_pixel((), preview=False) == 100
    assert bytes_per_pixel(("albedo", "N"), preview=False) == 250
    assert bytes_per_pixel(everything) == 561
    assert bytes_per_pixel(everything, denoise=True) > 1000
    resident, address = frame_memory(32, 24, everything)
    assert resident == BASE_RESIDENT + 561 * 32 * 24 and address > resident
    # the Cryptomatte id pass: its own cost, not a data layer's
    assert bytes_per_pixel(everything + ("CryptoObject", "CryptoMaterial")) == 561 + 400 + 2 * 100


@pytest.mark.parametrize("width, height, spp, match", [
    (0, 10, 1, "--width 0 must be at least 1"),
    (10, 2**31, 1, "--height 2147483648 must be at most 2147483647"),
    (10, 10, 2**31, "--spp 2147483648 must be at most"),
    (30000, 30000, 1, "30000×30000 = 900000000 pixels is more than Dr.Jit can index"),
    (4096, 4096, 512, "--width and --height and --spp: 4096×4096 pixels × 512 spp"),
    (10, 10, 2.5, "--spp 2.5 is not a whole number"),
])
def test_bounds(width, height, spp, match):
    with pytest.raises(ShotError, match=match):
        check_bounds(width, height, spp, {"width": "--width", "height": "--height", "spp": "--spp"})


def test_an_authored_resolution_too_big_names_the_attribute(tmp_path, capsys):
    shot = _edit(tiny_shot(tmp_path / "big.usda"), _set("/Render/Settings", "resolution", Gf.Vec2i(30000, 30000)))
    assert main(["-q", "render", str(shot), "-o", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err
    assert "big.usda: /Render/Settings: resolution" in err and "30000×30000" in err, err
    # the command line's size wins over the shot's
    assert main(["-q", "render", str(shot), "-o", str(tmp_path / "out"), "--width", "8", "--height", "6",
                 "--frames", "1", "--spp", "1", "--no-preview"]) == 0


def _render_limited(shot: Path, out: Path, *args: str) -> subprocess.CompletedProcess:
    def limit():
        resource.setrlimit(resource.RLIMIT_AS, (8 << 30, 8 << 30))

    return subprocess.run([sys.executable, "-m", "pipeline.cli", "-q", "render", str(shot), "-o", str(out),
                           "--frames", "1", *args], preexec_fn=limit, capture_output=True, text=True, cwd=REPO,
                          timeout=300)


def test_frames_too_big_for_memory_are_refused_before_rendering(tmp_path):
    shot = tiny_shot(tmp_path / "tiny.usda")
    r = _render_limited(shot, tmp_path / "out", "--width", "16000", "--height", "16000")
    assert r.returncode == 2, (r.returncode, r.stderr)  # not a signal (negative) nor a crash
    assert "--width and --height: a 16000×16000 frame" in r.stderr and "GiB" in r.stderr, r.stderr
    assert "RLIMIT_AS" in r.stderr and "8.0 GiB" in r.stderr, r.stderr
    assert not (tmp_path / "out").exists() or not list((tmp_path / "out").glob("*.exr"))
    for args, named in ((("--width", "30000", "--height", "30000"), "--width and --height"),
                        (("--spp", "99999999999"), "--spp")):
        r = _render_limited(shot, tmp_path / "out", *args)
        assert r.returncode == 2 and named in r.stderr and "Traceback" not in r.stderr, r.stderr


@pytest.mark.parametrize("argv, named", [
    (["render", "s.usda", "--spp", "99999999999"], "--spp"),
    (["render", "s.usda", "--width", "0"], "--width"),
    (["render", "s.usda", "--height", "1e3"], "--height"),
    (["render", "s.usda", "--retries", "-1"], "--retries"),
    (["render", "s.usda", "--chunk", "0"], "--chunk"),
    (["turntable", "s.usda", "--frames", "0"], "--frames"),
])
def test_command_line_sizes_and_counts_are_checked_by_name(capsys, argv, named):
    with pytest.raises(SystemExit) as exit_:
        main(argv)
    assert exit_.value.code == 2 and f"argument {named}:" in capsys.readouterr().err


def test_an_infinite_pool_threshold_names_the_key():
    from pipeline.review.diff import DiffError, Thresholds

    with pytest.raises(DiffError, match="threshold pool = inf must be a whole number"):
        Thresholds(pool=math.inf)
