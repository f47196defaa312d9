"""Golden renders of the default character: render, compare, regenerate.

The references live in ``tests/data/golden/`` (EXRs named as the renderer
names them, ``default.####.exr``, a ``manifest.json`` written by
``facerender bless`` and the gate's ``thresholds.toml``). Regenerate them after
an intended change to the look, the rig or the renderer, with one command:

    .venv/bin/python tests/golden.py --bless      (or: make golden)

and commit the changed files with a note on why. ``--check`` renders and
compares exactly as the test does, printing the diff table; failures (of the
test or of ``--check``) leave the renders, the references, the per-frame
difference EXRs and an HTML report under ``tests/artifacts/golden/``.

Cases (frames of ``scenes/default.usda``): neutral (1), joy (16, the smile)
and turn (40, the head turned and the jaw dropped). Settings: 128×128, 128 spp,
the shot's seed (``facerender:seed`` + frame) and box filter, so a rerun on the
same machine is bit-identical and a different seed stays inside the default
thresholds (see ``tests/data/golden/thresholds.toml`` for the measured margins).
"""

from __future__ import annotations

import argparse
import shutil
import sys
import tempfile
from pathlib import Path

TESTS = Path(__file__).resolve().parent
REPO = TESTS.parent
if str(REPO) not in sys.path:  # run as a script: make the project importable
    sys.path.insert(0, str(REPO))

import rig.backend  # noqa: E402,F401  (libLLVM before drjit / mitsuba)

from pxr import Gf, Sdf, Usd  # noqa: E402

DEFAULT_SHOT = REPO / "scenes" / "default.usda"
GOLDEN_DIR = TESTS / "data" / "golden"
ARTIFACTS = TESTS / "artifacts" / "golden"

CASES = {"neutral": 1, "joy": 16, "turn": 40}  # name -> frame of the default shot
WIDTH = HEIGHT = 128
SPP = 128

FACE_SURFACE = "/Shot/Character/Looks/M_Face/PreviewSurface"
KEY_LIGHT = "/Shot/Lights/Key"
SETTINGS = "/Render/Settings"

# Stage metadata lives on the root layer, so a layer that sublayers the
# default shot must repeat it (frame range, units, up axis, settings path).
_STAGE_METADATA = ("startTimeCode", "endTimeCode", "framesPerSecond", "timeCodesPerSecond", "upAxis",
                   "metersPerUnit", "defaultPrim", "renderSettingsPrimPath")


def render_options(frames):
    from pipeline.render.frame_loop import RenderOptions

    # The renderer's own beauty: no AOV layers (their one-sample data passes are not
    # noise-gated the same way) and no denoiser (the shot asks for one).
    return RenderOptions(frames=tuple(frames), width=WIDTH, height=HEIGHT, spp=SPP,
                         force=True, progress=False, preview=False, aovs=(), denoise=False)


def render_frames(out_dir: Path, shot: Path = DEFAULT_SHOT, frames=tuple(CASES.values())) -> list[Path]:
    """Render ``frames`` of ``shot`` at the golden settings into ``out_dir``; returns the EXR paths.
    One job, so one scene build for all of them (each frame's pixels are the same as a job of
    that frame alone: its own seed, the same scene)."""
    from pipeline.render.frame_loop import render_shot

    results = render_shot(shot, out_dir, render_options(frames))
    assert [r.frame for r in results] == list(frames), [r.frame for r in results]
    return [r.path for r in results]


def shot_variant(path: Path, *, seed: int | None = None, albedo_scale: float | None = None,
                 key_light_offset: tuple[float, float, float] | None = None,
                 base: Path = DEFAULT_SHOT) -> Path:
    """A shot layer at ``path`` that sublayers ``base`` and overrides one thing:
    the render seed; the face's ``inputs:diffuseColor`` × ``albedo_scale``;
    or the key light moved by ``key_light_offset`` (world units, cm)."""
    layer = Sdf.Layer.CreateNew(str(path))
    source = Sdf.Layer.FindOrOpen(str(base))
    for key in _STAGE_METADATA:
        if source.pseudoRoot.HasInfo(key):
            layer.pseudoRoot.SetInfo(key, source.pseudoRoot.GetInfo(key))
    layer.subLayerPaths.append(str(base))
    stage = Usd.Stage.Open(layer)
    stage.SetEditTarget(layer)
    if seed is not None:
        stage.GetPrimAtPath(SETTINGS).GetAttribute("facerender:seed").Set(int(seed))
    if albedo_scale is not None:
        _scale_albedo(stage, albedo_scale)
    if key_light_offset is not None:
        attr = stage.GetPrimAtPath(KEY_LIGHT).GetAttribute("xformOp:transform")
        m = Gf.Matrix4d(attr.Get())
        m.SetTranslateOnly(m.ExtractTranslation() + Gf.Vec3d(*key_light_offset))
        attr.Set(m)
    layer.Save()
    return path


def _scale_albedo(stage, scale: float) -> None:
    """The face's diffuseColor × ``scale``: its value, or, where a UsdUVTexture feeds it
    (a scanned character's albedo map), that texture's ``inputs:scale``."""
    from pxr import UsdShade

    surface = UsdShade.Shader(stage.GetPrimAtPath(FACE_SURFACE))
    sources = surface.GetInput("diffuseColor").GetConnectedSources()[0]
    if not sources:
        attr = surface.GetInput("diffuseColor").GetAttr()
        attr.Set(Gf.Vec3f(*(scale * c for c in attr.Get())))
        return
    tex = UsdShade.Shader(sources[0].source.GetPrim())
    old = tex.GetInput("scale").Get() if tex.GetInput("scale") else Gf.Vec4f(1, 1, 1, 1)
    tex.CreateInput("scale", Sdf.ValueTypeNames.Float4).Set(Gf.Vec4f(scale * old[0], scale * old[1], scale * old[2], old[3]))


def save_artifacts(result, renders: Path, artifacts: Path = ARTIFACTS) -> Path:
    """Leave what a failure needs under ``artifacts``: ``<frame>_img.exr`` (test),
    ``<frame>_ref.exr``, ``<frame>_error.exr`` (|A − B|) and ``report/index.html``."""
    import OpenImageIO as oiio

    from pipeline.review.diff import read_image
    from pipeline.review.diff_report import write_report

    artifacts.mkdir(parents=True, exist_ok=True)
    for stale in [*artifacts.glob("*_img.exr"), *artifacts.glob("*_ref.exr"), *artifacts.glob("*_error.exr")]:
        stale.unlink()
    if (artifacts / "report").is_dir():
        shutil.rmtree(artifacts / "report")
    for fr in result.frames:
        label = fr.label()
        if fr.b is not None:
            shutil.copyfile(fr.b, artifacts / f"{label}_img.exr")
        if fr.a is not None:
            shutil.copyfile(fr.a, artifacts / f"{label}_ref.exr")
        if fr.sets:
            a, b = read_image(fr.a), read_image(fr.b)
            if a.spec().nchannels == b.spec().nchannels:
                err = oiio.ImageBufAlgo.absdiff(a, b)
                err.write(str(artifacts / f"{label}_error.exr"), oiio.HALF)
    return write_report(result, artifacts / "report")


def check(out_dir: Path | None = None, references: Path = GOLDEN_DIR, verbose: bool = True):
    """Render the cases and compare them with the references using ``facerender
    diff`` semantics (the references' thresholds.toml); returns the DiffResult.
    On anything but a pass, artefacts are saved under tests/artifacts/golden/."""
    from pipeline.review.diff import PASS, compare, format_table

    renders = out_dir or (ARTIFACTS / "render")
    if renders.exists():
        shutil.rmtree(renders)
    render_frames(renders)
    result = compare(references, renders)
    if verbose:
        print(format_table(result))
    if result.code != PASS:
        index = save_artifacts(result, renders)
        if verbose:
            print(f"artefacts: {ARTIFACTS} (report {index})")
    return result


def bless_golden(references: Path = GOLDEN_DIR) -> dict:
    """Render the cases and bless them as the references (replacing old frames)."""
    from pipeline.review.bless import bless

    with tempfile.TemporaryDirectory() as tmp:
        paths = render_frames(Path(tmp))
        cases = ", ".join(f"{name} = frame {frame}" for name, frame in CASES.items())
        return bless(paths[0].parent, references, replace=True, source_label="tests/golden.py --bless",
                     note=f"{cases} of scenes/default.usda; {WIDTH}x{HEIGHT}, {SPP} spp")


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description="Golden renders of the default character.")
    g = p.add_mutually_exclusive_group(required=True)
    g.add_argument("--bless", action="store_true", help="render and bless as tests/data/golden (then commit)")
    g.add_argument("--check", action="store_true", help="render and compare with tests/data/golden")
    args = p.parse_args(argv)
    if args.bless:
        manifest = bless_golden()
        print(f"blessed {len(manifest['frames'])} frame(s) into {GOLDEN_DIR}")
        return 0
    return check().code


if __name__ == "__main__":
    sys.exit(main())
