"""Author ``scenes/morph_smile.usda``: the ICT head smiling, then morphing into the scanned
character (Lee Perry-Smith) while it smiles, in the close-up camera.

The character is ``assets/morph/ict_to_lps.usdc`` (rig/character_morph.py: the ICT asset
with the ``characterMorph`` DOF into the scanned one; ``make morph`` writes it). Camera,
lights and render settings are the default shot's (copied as make_emotions_shot.py copies
them), the camera moved to the close-up's framing (scenes/closeup.usda). No groom: the
two characters' grooms are grown on their own surfaces and do not morph. Run from the
repository root after ``make morph``:

    .venv/bin/python scenes/make_morph_shot.py
"""

from __future__ import annotations

import sys
from pathlib import Path

from pxr import Gf

HERE = Path(__file__).resolve().parent
for p in (HERE, HERE.parent):
    if str(p) not in sys.path:
        sys.path.insert(0, str(p))

from make_emotions_shot import keyed_shot  # noqa: E402  (the default shot's camera, lights, settings)

ASSET = "./assets/morph/ict_to_lps.usdc"
FIRST, LAST = 1, 48
# the smile ramps in over the first frames and holds; the morph runs 0 -> 1 while smiling
KEYS = {
    "joy": [(1, 0), (10, 1), (48, 1)],
    "characterMorph": [(1, 0), (12, 0), (40, 1), (48, 1)],
}
# scenes/closeup.usda's framing
CLOSEUP_TRANSLATE = (0.0, 2.5, 60.0)
CLOSEUP_ROTATE_X = -3.0


def author(out_path: Path = HERE / "morph_smile.usda") -> Path:
    stage = keyed_shot(out_path, ASSET, KEYS, FIRST, LAST, (
        "facerender morph shot: the ICT FaceKit head (MIT, USC ICT) smiles and morphs into the ICT rig fitted "
        "to the Lee Perry-Smith scan (CC BY 3.0, Lee Perry-Smith, triplegangers.com) through its characterMorph "
        "DOF (shape, joints, maps). Authored by scenes/make_morph_shot.py"))
    cam = stage.GetPrimAtPath("/Shot/Camera")
    cam.GetAttribute("xformOp:translate").Set(Gf.Vec3d(*CLOSEUP_TRANSLATE))
    cam.GetAttribute("xformOp:rotateX").Set(CLOSEUP_ROTATE_X)
    stage.Save()
    return out_path


if __name__ == "__main__":
    print(author())
