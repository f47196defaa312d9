"""What a command writes never destroys what it reads, or anything outside its output.

Real files, real symlinks, real command lines (``pipeline.cli.main`` in this process):

- ``facerender bake`` refuses an output that its input composes (the input itself, by
  a symlink, a hard link or another spelling; a sublayer, a reference, a payload, a
  reference in a variant or of a reference, a value clip, a layer named but missing),
  naming the output and the layer;
- frame logs, the manifest and the images replace a symlink planted at their name (or
  at their temporary name) instead of writing through it;
- a rerun that skips a complete frame puts back its lost PNG preview from the EXR;
- a corrupt manifest: ``status`` names the file and the key (exit 2); a render moves it
  aside and rebuilds it from the EXRs, also when no frame needs rendering.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import OpenImageIO as oiio
import pytest
from pxr import Sdf, Usd

from pipeline.cli import EXIT_BAD_INPUT, main
from shot_builders import tiny_shot

MANIFEST = "facerender.manifest.json"


def _render(shot: Path, out: Path, *extra: str) -> int:
    return main(["-q", "render", str(shot), "-o", str(out), "--spp", "2", *extra])


@pytest.fixture(scope="module")
def rendered(tmp_path_factory):
    """The tiny shot rendered once (frames 1-2, previews on): its shot file and folder."""
    root = tmp_path_factory.mktemp("safety")
    shot = tiny_shot(root / "tiny.usda")
    out = root / "out"
    assert _render(shot, out, "--frames", "1-2") == 0
    return shot, out


@pytest.fixture
def folder(rendered, tmp_path):
    """A private copy of the rendered folder (the shot stays where the manifest says)."""
    shot, done = rendered
    out = tmp_path / "out"
    shutil.copytree(done, out, symlinks=True)
    return shot, out


def _outside(tmp_path: Path) -> Path:
    victim = tmp_path / "elsewhere" / "precious.txt"
    victim.parent.mkdir()
    victim.write_text("not facerender's\n")
    return victim


# ---------------------------------------------------------------------- bake


def _layer(path: Path, text: str) -> Path:
    path.write_text("#usda 1.0\n" + text)
    return path


@pytest.fixture
def rig_file(tmp_path):
    """A rig that bakes (the tiny shot's character), beside the files that compose it."""
    return tiny_shot(tmp_path / "rig.usda")


def _bake(capsys, src: Path, out: Path | str) -> tuple[int, str]:
    code = main(["-q", "bake", str(src), "-o", str(out)])
    return code, capsys.readouterr().err


def _refused(capsys, src: Path, out: Path | str, protected: Path, *named: str) -> str:
    before = protected.read_bytes()
    code, err = _bake(capsys, src, out)
    assert code == EXIT_BAD_INPUT, err
    assert "Traceback" not in err and "would overwrite" in err, err
    for name in named:
        assert name in err, f"{name!r} not in {err!r}"
    assert protected.read_bytes() == before, "the bake wrote over a layer its input composes"
    assert not [p for p in protected.parent.iterdir() if p.name.startswith(".")], "a temporary file stayed"
    return err


def test_bake_refuses_its_input_under_another_name(rig_file, tmp_path, capsys):
    _refused(capsys, rig_file, rig_file, rig_file, "rig.usda", "the input itself")
    (tmp_path / "sub").mkdir()
    _refused(capsys, rig_file, tmp_path / "sub" / ".." / "rig.usda", rig_file, "the input itself")
    os.symlink(rig_file, tmp_path / "alias.usda")
    _refused(capsys, rig_file, tmp_path / "alias.usda", rig_file, "alias.usda")
    _refused(capsys, tmp_path / "alias.usda", rig_file, rig_file, "rig.usda")
    os.link(rig_file, tmp_path / "hard.usda")
    _refused(capsys, rig_file, tmp_path / "hard.usda", rig_file, "hard.usda")
    cwd = os.getcwd()
    try:  # a relative spelling of the same file
        os.chdir(tmp_path / "sub")
        _refused(capsys, rig_file, Path("../rig.usda"), rig_file, "../rig.usda")
    finally:
        os.chdir(cwd)


def test_bake_refuses_a_layer_its_input_composes(rig_file, tmp_path, capsys):
    props = _layer(tmp_path / "props.usda", '(defaultPrim = "Props")\ndef Xform "Props" {}\n')
    hat = _layer(tmp_path / "hat.usda", '(defaultPrim = "Hat")\ndef Xform "Hat" {}\n')
    lower = _layer(tmp_path / "lower.usda", '(defaultPrim = "Lower")\ndef Xform "Lower" {}\n')
    inner = _layer(tmp_path / "inner.usda", '(defaultPrim = "Inner")\ndef Xform "Inner" {}\n')
    nest = _layer(tmp_path / "nest.usda",
                  '(defaultPrim = "Nest")\ndef Xform "Nest" (references = @./inner.usda@) {}\n')
    shot = _layer(tmp_path / "shot.usda", f"""(
    subLayers = [@./rig.usda@]
    startTimeCode = 1
    endTimeCode = 3
)
def Xform "Props" (references = @./props.usda@) {{}}
def Xform "Hat" (payload = @hat.usda@) {{}}
def Xform "Look" (
    variantSets = "v"
    variants = {{ string v = "a" }}
) {{
    variantSet "v" = {{
        "a" {{ }}
        "b" (references = @{lower}@) {{ }}
    }}
}}
def Xform "Deep" (references = @./nest.usda@) {{}}
def Xform "Later" (references = @./not_yet.usda@) {{}}
def Xform "Clipped" (
    clips = {{
        dictionary default = {{
            asset[] assetPaths = [@./clip.usda@]
            string primPath = "/Src"
            double2[] active = [(1, 0)]
        }}
    }}
) {{}}
""")
    clip = _layer(tmp_path / "clip.usda", 'def Xform "Src" {\n    double3 xformOp:translate.timeSamples = '
                                          '{ 1: (0, 0, 0), 2: (1, 0, 0) }\n}\n')
    _refused(capsys, shot, rig_file, rig_file, "rig.usda", "shot.usda", "a sublayer, reference or payload")
    _refused(capsys, shot, props, props, "props.usda", "shot.usda")
    _refused(capsys, shot, hat, hat, "hat.usda")
    _refused(capsys, shot, lower, lower, "lower.usda")  # in a variant that is not selected
    _refused(capsys, shot, inner, inner, "inner.usda", "nest.usda")  # a reference of a reference
    _refused(capsys, shot, clip, clip, "clip.usda", "value clip")
    os.symlink(props, tmp_path / "props_link.usda")
    _refused(capsys, shot, tmp_path / "props_link.usda", props, "props_link.usda")
    # a file the input names but that is missing would compose once written
    code, err = _bake(capsys, shot, tmp_path / "not_yet.usda")
    assert code == EXIT_BAD_INPUT and "not_yet.usda" in err and "shot.usda" in err, err
    assert not (tmp_path / "not_yet.usda").exists()

    # an unloaded payload is still part of what the input names
    stage = Usd.Stage.Open(str(shot), Usd.Stage.LoadNone)
    assert not any(Path(layer.realPath).name == "hat.usda" for layer in stage.GetUsedLayers())
    from rig.bake import _check_not_composed
    from rig.errors import RigError

    with pytest.raises(RigError, match="hat.usda"):
        _check_not_composed(stage, shot, hat)

    # and another name bakes, once every layer the input names exists (a missing one is an error);
    # in a fresh process, as a user's next command: this one's USD caches remember the lookup
    _layer(tmp_path / "not_yet.usda", "")
    code, err = _bake(capsys, shot, tmp_path / "baked.usdc")
    assert code == EXIT_BAD_INPUT and "not_yet.usda" in err and "has no defaultPrim" in err, err
    _layer(tmp_path / "not_yet.usda", '(defaultPrim = "Hat")\ndef Xform "Hat" {}\n')
    proc = subprocess.run([sys.executable, "-m", "pipeline.cli", "-q", "bake", str(shot), "-o",
                           str(tmp_path / "baked.usdc")], capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr
    assert Sdf.Layer.FindOrOpen(str(tmp_path / "baked.usdc")) is not None


# ---------------------------------------------------------------------- links in the output folder


def test_a_symlink_at_a_frame_log_is_replaced_not_followed(rendered, tmp_path, capsys):
    shot, _ = rendered
    out = tmp_path / "out"
    victim = _outside(tmp_path)
    (out / "logs").mkdir(parents=True)
    os.symlink(victim, out / "logs" / "tiny.0001.log")
    # and at the temporary names this process will use (they are predictable)
    os.symlink(victim, out / "logs" / f".tiny.0002.log.tmp{os.getpid()}")
    os.symlink(victim, out / f".tiny.0002.tmp{os.getpid()}.exr")
    os.symlink(victim, out / f".{MANIFEST}.tmp{os.getpid()}")
    assert _render(shot, out, "--frames", "1-2") == 0
    assert victim.read_text() == "not facerender's\n"
    for name in ("tiny.0001.log", "tiny.0002.log"):
        log = out / "logs" / name
        assert not log.is_symlink() and log.is_file()
        assert f"frame {int(name[5:9])} attempt 1: done" in log.read_text()
    assert not [p.name for p in out.rglob(".*")], "a temporary name (or the planted link) stayed"

    # logs still accumulate attempts across jobs
    assert _render(shot, out, "--frames", "1", "--force") == 0
    assert (out / "logs" / "tiny.0001.log").read_text().count("attempt 1: done") == 2
    assert victim.read_text() == "not facerender's\n"


def test_a_symlink_at_the_manifest_is_replaced_not_followed(folder, tmp_path):
    shot, out = folder
    victim = tmp_path / "elsewhere.json"
    victim.write_text((out / MANIFEST).read_text())
    before = victim.read_text()
    (out / MANIFEST).unlink()
    os.symlink(victim, out / MANIFEST)
    assert _render(shot, out, "--frames", "1-3") == 0
    assert victim.read_text() == before
    assert not (out / MANIFEST).is_symlink()
    assert set(json.loads((out / MANIFEST).read_text())["shots"]["tiny"]["frames"]) == {"1", "2", "3"}


# ---------------------------------------------------------------------- previews


def _pixels(path: Path) -> np.ndarray:
    buf = oiio.ImageBuf(str(path))
    return buf.get_pixels(oiio.UINT8)


def test_a_lost_preview_comes_back_from_the_exr_without_rendering(folder, capsys):
    shot, out = folder
    original = _pixels(out / "tiny.0001.png")
    exr_before = (out / "tiny.0001.exr").read_bytes()
    (out / "tiny.0001.png").unlink()
    (out / "tiny.0002.png").write_bytes(b"\x89PNG cut short")  # a preview that does not decode

    assert _render(shot, out, "--frames", "1-2", "--no-preview") == 0  # previews off: left alone
    assert not (out / "tiny.0001.png").exists()

    assert _render(shot, out, "--frames", "1-2") == 0
    assert "0 frame(s) rendered, 2 already complete" in capsys.readouterr().out
    assert (out / "tiny.0001.exr").read_bytes() == exr_before  # not rendered again
    # the EXR holds half floats: the preview may differ from the first by one code value
    np.testing.assert_allclose(_pixels(out / "tiny.0001.png").astype(int), original.astype(int), atol=1)
    assert _pixels(out / "tiny.0002.png") is not None and _pixels(out / "tiny.0002.png").shape == original.shape
    assert not [p.name for p in out.glob(".*")]


# ---------------------------------------------------------------------- corrupt manifests


def _corrupt(out: Path, change) -> str:
    data = json.loads((out / MANIFEST).read_text())
    change(data)
    text = json.dumps(data)
    (out / MANIFEST).write_text(text)
    return text


def _status(capsys, out: Path) -> tuple[int, str, str]:
    code = main(["status", str(out)])
    captured = capsys.readouterr()
    return code, captured.out, captured.err


@pytest.mark.parametrize("frames", ["1-2", "1-3"], ids=["nothing-to-render", "one-to-render"])
def test_a_corrupt_manifest_is_moved_aside_and_rebuilt(folder, capsys, frames):
    shot, out = folder
    text = _corrupt(out, lambda d: d["shots"]["tiny"].update(frames=None))

    code, _, err = _status(capsys, out)
    assert code == EXIT_BAD_INPUT
    assert MANIFEST in err and 'shots["tiny"]["frames"] is null' in err and "Traceback" not in err, err

    with pytest.warns(UserWarning, match=r'shots\["tiny"\]\["frames"\] is null.*moved it aside'):
        assert _render(shot, out, "--frames", frames) == 0
    aside = list(out.glob(f"{MANIFEST}.corrupt-*"))
    assert len(aside) == 1 and aside[0].read_text() == text  # kept as it was, for whoever looks
    rebuilt = json.loads((out / MANIFEST).read_text())
    records = rebuilt["shots"]["tiny"]["frames"]
    want = {"1", "2"} if frames == "1-2" else {"1", "2", "3"}
    assert set(records) == want and all(r["status"] == "done" for r in records.values())
    assert records["1"]["checksum"].startswith("sha256:") and records["1"]["settings"]["spp"] == 2
    code, printed, err = _status(capsys, out)
    assert code == 0, err
    assert f"{len(want)} done, 0 failed, 0 pending" in printed
    assert f"moved aside as corrupt: {aside[0].name}" in printed


@pytest.mark.parametrize("change, named", [
    (lambda d: d.update(format="facerender-manifest/9"), 'format is "facerender-manifest/9"'),
    (lambda d: d.update(shots=[]), "shots is [], expected an object"),
    (lambda d: d["jobs"][0].update(frames=[1]), 'jobs[0]["frames"] is [1], expected a string'),
    (lambda d: d["shots"]["tiny"]["frames"]["1"].update(seconds="1.5"),
     'shots["tiny"]["frames"]["1"]["seconds"] is "1.5", expected a number'),
    (lambda d: d["shots"]["tiny"]["frames"]["1"].update(status="finished"), '["status"] is "finished"'),
    (lambda d: d["shots"]["tiny"]["frames"].update({"x": {}}), 'has the key "x"'),
    (lambda d: d["shots"]["tiny"]["frames"]["1"].update(file="../../etc/passwd"), "inside the output folder"),
], ids=["format", "shots", "job-frames", "seconds", "status", "frame-key", "file"])
def test_status_names_the_key_and_the_value(folder, capsys, change, named):
    _, out = folder
    _corrupt(out, change)
    code, _, err = _status(capsys, out)
    assert code == EXIT_BAD_INPUT and MANIFEST in err and named in err, err
    if not named.startswith("format"):  # the format is right: never "format is X, expected X"
        assert "format is" not in err, err


def test_a_manifest_that_is_not_json(folder, capsys):
    shot, out = folder
    (out / MANIFEST).write_text('{"format": "facerender-manifest/1", "shots": {')
    code, _, err = _status(capsys, out)
    assert code == EXIT_BAD_INPUT and MANIFEST in err and "not JSON" in err, err
    with pytest.warns(UserWarning, match="moved it aside"):
        assert _render(shot, out, "--frames", "1-2") == 0
    assert main(["status", str(out)]) == 0


def test_a_header_that_is_not_a_number_does_not_stop_a_rerun(folder, capsys):
    """``facerender:renderSeconds`` only informs the manifest: a frame whose header holds
    text there is still complete (no bare float() of it)."""
    shot, out = folder
    exr = out / "tiny.0001.exr"
    buf = oiio.ImageBuf(str(exr))
    spec = buf.spec()
    spec.attribute("facerender:renderSeconds", "quick")
    buf.specmod().attribute("facerender:renderSeconds", "quick")
    assert buf.write(str(out / "tmp.exr"))
    os.replace(out / "tmp.exr", exr)
    (out / MANIFEST).unlink()
    _corrupt_free = _render(shot, out, "--frames", "1-3")
    assert _corrupt_free == 0
    assert "1 frame(s) rendered, 2 already complete" in capsys.readouterr().out
    assert json.loads((out / MANIFEST).read_text())["shots"]["tiny"]["frames"]["1"]["seconds"] == 0.0


@pytest.mark.slow
def test_on_the_farm_too_a_corrupt_manifest_is_rebuilt_and_a_lost_preview_restored(folder, capsys):
    """The Dask driver reads the folder as the in-process job does: frames on disk outside
    this job's list (2) are back in the rebuilt manifest, and frame 1's lost preview returns."""
    shot, out = folder
    _corrupt(out, lambda d: d["shots"]["tiny"].update(frames=None))
    (out / "tiny.0001.png").unlink()
    with pytest.warns(UserWarning, match="moved it aside"):
        assert _render(shot, out, "--frames", "1", "--workers", "1") == 0
    assert "0 frame(s) rendered, 1 already complete" in capsys.readouterr().out
    records = json.loads((out / MANIFEST).read_text())["shots"]["tiny"]["frames"]
    assert set(records) == {"1", "2"} and all(r["status"] == "done" for r in records.values())
    assert (out / "tiny.0001.png").is_file() and _pixels(out / "tiny.0001.png").size > 0
