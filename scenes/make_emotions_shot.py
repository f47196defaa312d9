"""Author ``scenes/emotions.usda``: the ICT character keyed only through its high-level
controls (emotions, the valence/arousal axes and a few action units), no SkelAnimation.

Camera, lights and render settings are the default shot's: this script runs
``make_default_shot.author`` into a temporary folder and copies those prims
(``/Shot/Camera``, ``/Shot/Lights``, ``/Render``) with ``Sdf.CopySpec``, so
the two shots cannot drift apart and no light is written twice. The keys are
time samples on ``facerender:dof:<name>`` of the character's Controls prim
(``rig/controls.py``). Run from the repository root after re-importing the
character:

    .venv/bin/python scenes/make_emotions_shot.py
"""

from __future__ import annotations

import os
import sys
import tempfile
from pathlib import Path

from pxr import Sdf, Usd, UsdGeom

HERE = Path(__file__).resolve().parent
if str(HERE) not in sys.path:
    sys.path.insert(0, str(HERE))
REPO = HERE.parent
if str(REPO) not in sys.path:
    sys.path.insert(0, str(REPO))

import make_default_shot  # noqa: E402  (camera, lights, render settings)

# The ICT head itself (groomed): the emotions shot, and the eye, mouth and skin close-ups that
# sublayer it, judge the importer's own look; the default shot wears the scanned character.
ASSET = "./assets/ict_face/ict_face_groomed.usda"
FIRST, LAST = 1, 48
CONTROLS = "/Shot/Character/Controls"

# Control keys: DOF -> [(frame, value)], linearly interpolated by USD.
KEYS = {
    # joy with a blink, eyes glancing to the character's left
    "joy": [(1, 0), (4, 0), (10, 1), (16, 1), (20, 0)],
    "flush": [(1, 0), (6, 0), (12, 0.4), (18, 0)],
    "AU45": [(1, 0), (11, 0), (13, 1), (15, 0)],
    "AU61": [(1, 0), (6, 0), (10, 0.6), (16, 0.6), (20, 0)],
    # surprise, head slightly up
    "surprise": [(1, 0), (18, 0), (24, 1), (28, 1), (32, 0)],
    "AU53": [(1, 0), (20, 0), (24, 0.5), (30, 0)],
    # a sweep of the emotion axes: sad (relaxed, negative) -> angry/afraid -> disgusted -> neutral
    "valence": [(1, 0), (30, 0), (36, -0.9), (40, -0.7), (44, -0.9), (48, 0)],
    "arousal": [(1, 0), (30, 0), (36, -0.6), (40, 0.8), (44, 0.2), (48, 0)],
    # head down and eyes down with the sadness, a one-sided smirk at the end
    "AU54": [(1, 0), (32, 0), (36, 0.6), (40, 0)],
    "AU64": [(1, 0), (32, 0), (36, 0.5), (40, 0)],
    "AU12_R": [(1, 0), (44, 0), (47, 0.6), (48, 0.6)],
}


def keyed_shot(out_path: Path, asset: str, keys: dict, first: int, last: int, documentation: str):
    """A new shot at ``out_path`` (not yet saved; the caller saves it): ``asset``'s ``/ICTFace``
    referenced at ``/Shot/Character``, its Controls keyed with ``keys`` (DOF -> [(frame,
    value)]) over ``first``..``last``, and the default shot's camera, lights and render settings
    copied in (module docstring). Exits naming the asset when it lacks a keyed DOF."""
    from rig.controls import key_dofs

    asset_stage = Usd.Stage.Open(str(HERE / asset))
    defined = asset_stage.GetPrimAtPath("/ICTFace/Controls").GetAttribute("facerender:dofs").Get()
    missing = sorted(set(keys) - set(defined or ()))
    if missing:
        raise SystemExit(f"{HERE / asset}: the character's controls have no DOFs {missing} (re-import or "
                         "regenerate it)")

    # beside the real shots, so the default shot's relative asset path resolves
    fd, tmp_name = tempfile.mkstemp(dir=HERE, prefix=".keyed_base.", suffix=".usda")
    os.close(fd)
    ref_path = Path(tmp_name)
    ref_path.unlink()  # Usd.Stage.CreateNew wants to create it
    try:
        make_default_shot.author(ref_path)
        src = Sdf.Layer.FindOrOpen(str(ref_path))

        stage = Usd.Stage.CreateNew(str(out_path))
        stage.SetStartTimeCode(first)
        stage.SetEndTimeCode(last)
        stage.SetFramesPerSecond(src.framesPerSecond)
        stage.SetTimeCodesPerSecond(src.timeCodesPerSecond)
        UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.y)
        UsdGeom.SetStageMetersPerUnit(stage, 0.01)
        shot = UsdGeom.Xform.Define(stage, "/Shot")
        stage.SetDefaultPrim(shot.GetPrim())
        char = stage.DefinePrim("/Shot/Character")
        char.GetReferences().AddReference(asset, "/ICTFace")
        key_dofs(stage, CONTROLS, {name: [(f, v) for f, v in k] for name, k in keys.items()})

        dst = stage.GetRootLayer()
        for path in ("/Shot/Camera", "/Shot/Lights", "/Render"):
            if not src.GetPrimAtPath(path):
                raise SystemExit(f"make_default_shot.author wrote no {path}")
            Sdf.CreatePrimInLayer(dst, path)
            if not Sdf.CopySpec(src, path, dst, path):
                raise SystemExit(f"could not copy {path} from the default shot")
        stage.SetMetadata("renderSettingsPrimPath", src.pseudoRoot.GetInfo("renderSettingsPrimPath"))
    finally:
        ref_path.unlink(missing_ok=True)
    stage.GetRootLayer().documentation = documentation
    return stage


def author(out_path: Path = HERE / "emotions.usda") -> Path:
    stage = keyed_shot(out_path, ASSET, KEYS, FIRST, LAST, (
        "facerender emotions shot: ICT FaceKit character (MIT, USC ICT) keyed only through its controls "
        "(joy, surprise, the valence/arousal axes, a few AUs). Authored by scenes/make_emotions_shot.py"))
    stage.Save()
    return out_path


if __name__ == "__main__":
    print(author())
