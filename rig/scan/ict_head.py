"""The ICT side of the fit, read from the ICT FaceKit folder: the neutral, its triangles
and edges, the identity basis and the landmark vertices."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..ict.blush_wrinkle import mesh_edges
from ..ict.facekit import NEUTRAL_OBJ, IctImportError
from ..ict.geometry import fan_triangles
from ..ict.obj import ObjMesh, read_neutral_obj
from .errors import ScanFitError
from .ict_regions import VERTEX_COUNT
from .identity_fit import load_identity_basis
from .landmarks import read_ict_landmarks
from .register import IctHead

IDENTITY_BASIS = "identities_000-049.npz"
LANDMARK_FILE = "vertex_indices.json"


def load_ict_head(facekit: str | Path) -> tuple[IctHead, ObjMesh]:
    """The fit's IctHead (cm, skin space) and the neutral ObjMesh from the ICT FaceKit folder."""
    src = Path(facekit)
    try:
        mesh = read_neutral_obj(src / NEUTRAL_OBJ)
    except IctImportError as err:
        raise ScanFitError(str(err)) from None
    if len(mesh.points) != VERTEX_COUNT:  # the fit's vertex ranges are ICT's (ict_regions.py)
        raise ScanFitError(f"{len(mesh.points)} vertices, ICT FaceKit's neutral has {VERTEX_COUNT}", file=mesh.path)
    tris, _ = fan_triangles(mesh.face_counts, mesh.face_vertex_indices)
    edges = mesh_edges(mesh.face_counts, mesh.face_vertex_indices)
    basis = load_identity_basis(src / IDENTITY_BASIS, len(mesh.points))
    landmarks = read_ict_landmarks(src / LANDMARK_FILE, len(mesh.points))
    return IctHead(mesh.points, np.asarray(tris, np.int64), np.asarray(edges, np.int64), basis, landmarks), mesh
