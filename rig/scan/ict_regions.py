"""The ICT FaceKit's vertex ranges (0-based, inclusive; upstream's documentation, copied in
``ict-facekit/SOURCE.md``), as the fit needs them: which vertices are skin it may bend,
which carry scan data, and which parts follow rigidly."""

from __future__ import annotations

import numpy as np

FACE = (0, 9408)
HEAD_NECK = (9409, 11247)
MOUTH_SOCKET = (11248, 13293)
EYE_SOCKET_L, EYE_SOCKET_R = (13294, 13677), (13678, 14061)
GUMS_TONGUE = (14062, 17038)
TEETH = (17039, 21450)
EYEBALL_L, EYEBALL_R = (21451, 23020), (23021, 24590)
LACRIMAL_L, LACRIMAL_R = (24591, 24794), (24795, 24998)
EYE_BLEND_L, EYE_BLEND_R = (24999, 25022), (25023, 25046)
OCCLUSION_L, OCCLUSION_R = (25047, 25198), (25199, 25350)
LASHES_L, LASHES_R = (25351, 26034), (26035, 26718)
VERTEX_COUNT = 26719

#: The skin the non-rigid refinement bends (one connected sheet with the sockets inside).
SKIN = (FACE[0], EYE_SOCKET_R[1])
#: The vertices that take scan data: the face and the back of the head and neck.
DATA = (FACE[0], HEAD_NECK[1])


def span(r: tuple[int, int]) -> np.ndarray:
    """(K,) int64 vertex indices of an inclusive range."""
    return np.arange(r[0], r[1] + 1)


def eyeball_sphere(points: np.ndarray, ball: tuple[int, int]) -> tuple[np.ndarray, float]:
    """(centre (3,), radius) of the eyeball ``ball`` (a range, e.g. :data:`EYEBALL_L`) in
    ``points`` (N, 3): its vertices' mean and their largest distance from it."""
    v = points[span(ball)]
    centre = v.mean(0)
    return centre, float(np.linalg.norm(v - centre, axis=1).max())


#: Parts that follow the skin rigidly: name -> (ranges of the part, ranges of the skin anchoring it).
RIGID_PARTS: dict[str, tuple[tuple[tuple[int, int], ...], tuple[tuple[int, int], ...]]] = {
    "eye_L": ((EYEBALL_L, LACRIMAL_L, EYE_BLEND_L, OCCLUSION_L, LASHES_L), (EYE_SOCKET_L,)),
    "eye_R": ((EYEBALL_R, LACRIMAL_R, EYE_BLEND_R, OCCLUSION_R, LASHES_R), (EYE_SOCKET_R,)),
    "mouth": ((GUMS_TONGUE, TEETH), (MOUTH_SOCKET,)),
}
