"""Make ``LeePerrySmith.landmarks.json``: the scan's 68 Multi-PIE landmark vertices.

Run once (``.venv/bin/python scenes/assets/lee_perry_smith/make_landmarks.py``); the
result is committed, and ``facerender fit-scan`` starts from it. How the points were
chosen: the scan is, like ICT, Y up and facing +Z, so a first similarity matches the nose
tips and the nose-to-crown heights (``rig.scan.landmarks.axis_guess``); the full fit
(identity rounds and refinement) then runs from there without landmarks, and each of
ICT's landmark vertices on the fitted head gives the nearest scan vertex. The points were
then checked on the fitted character's render (eye corners, nose, mouth corners, jaw line).
"""

from __future__ import annotations

import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parents[2]))

from rig.scan.ict_head import load_ict_head  # noqa: E402
from rig.scan.landmarks import axis_guess, landmarks_from_fit, write_scan_landmarks  # noqa: E402
from rig.scan.register import FitSettings, register  # noqa: E402
from rig.scan.scan_mesh import read_scan_obj  # noqa: E402

SHARED = HERE.parents[3] / "shared" / "assets"


def main() -> None:
    head, _ = load_ict_head(SHARED / "ict-facekit")
    scan = read_scan_obj(SHARED / "lee-perry-smith" / "LeePerrySmith.obj")
    fit = register(head, scan, None, FitSettings(), initial=axis_guess(head.neutral[:11248], scan.points))
    vertices = landmarks_from_fit(fit.fitted_points[head.landmarks], fit.scan_to_ict.apply(scan.points))
    how = ("nearest scan vertex to each ICT landmark vertex after a landmark-free fit started from the "
           "nose tips and nose-to-crown heights (make_landmarks.py); checked on the fitted render")
    write_scan_landmarks(HERE / "LeePerrySmith.landmarks.json", scan.path.name, vertices, len(scan.points), how)
    print("\n".join(fit.log))


if __name__ == "__main__":
    main()
