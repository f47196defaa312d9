"""Convert the ICT FaceKit head (OBJ neutral + 57 expression OBJs) into a UsdSkel character.

``import_ict(source_dir, out_dir)`` reads the ICT FaceKit ``FaceXModel`` folder and writes
``ict_face.usdc`` (plus the upstream ``LICENSE`` copied verbatim and a generated
``ATTRIBUTION.md``) into ``out_dir``. The result is the project's default character
(``scenes/assets/ict_face/``). Only numpy and ``pxr`` are used; no rig code.

Stage layout (``upAxis = Y``, ``metersPerUnit = 0.01``: positions are cm, defaultPrim /ICTFace)::

    /ICTFace                     SkelRoot, kind component
    /ICTFace/Skeleton            6 joints: root, neck, head, jaw, eye_L, eye_R
    /ICTFace/Head                Mesh, all 26,719 vertices, skinned (elementSize 2)
    /ICTFace/Head/<M_Name>       GeomSubset per OBJ ``usemtl`` group (familyName materialBind)
    /ICTFace/BlendShapes/<name>  BlendShape per expression OBJ (57), sparse
    /ICTFace/Looks/<M_Name>      Material + UsdPreviewSurface from the MTL

Spaces: the skeleton, the mesh and the blend-shape offsets all live in one space, the
OBJ's own ("skin space" = "skel space" = stage space; ``skel:geomBindTransform`` is the
identity and the skeleton has no transform). Y up, the face looks down +Z, cm.
Order of operations, as UsdSkel defines it: blend shapes first (in skin space), then
linear blend skinning.

"""

from __future__ import annotations

import math
import os
import re
import tempfile
from pathlib import Path

import numpy as np

from .facekit import (ASSET_NAME, EXPRESSIONS, J_EYE_L, J_EYE_R, JOINTS, LID_LAYERS, MTL_NAME, NEUTRAL_OBJ, SCLERA,
                      SKIN_GROUPS, UPSTREAM, IctImportError)
from .geometry import fan_triangles, polygon_vertex_normals
from .rigging import derive_rig
from .blend_shapes import EPSILON_CM, NORMAL_EPSILON, SparseShape, make_shape, with_attributes
from .usd_writer import write_stage
from .attribution import attribution_markdown
from .obj import group_vertices, read_expression_points, read_mtl, read_neutral_obj

__all__ = [
    "import_ict",
    "EXPRESSIONS",
    "EPSILON_CM",
    "NORMAL_EPSILON",
    "JOINTS",
    "NEUTRAL_OBJ",
    "ASSET_NAME",
    "IctImportError",
]

# --------------------------------------------------------------------------- driver


def _upstream_commit(source_dir: Path) -> str:
    note = source_dir / "SOURCE.md"
    if note.is_file():
        m = re.search(r"commit\s+([0-9a-f]{7,40})", note.read_text(errors="replace"))
        if m:
            return m.group(1)
    return "unknown"


def _umask_mode() -> int:
    """0o666 less the process umask: the mode a plain open() would give a new file."""
    mask = os.umask(0)
    os.umask(mask)
    return 0o666 & ~mask


def _write_temp(folder: Path, name: str, data: bytes) -> Path:
    """Write ``data`` to a new temporary file in ``folder`` (mode as open() would give)."""
    fd, tmp = tempfile.mkstemp(dir=folder, prefix=f".{name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
        os.chmod(tmp, _umask_mode())
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return Path(tmp)


def import_ict(source_dir: str | Path, out_dir: str | Path = "scenes/assets/ict_face", *,
               epsilon: float = EPSILON_CM, progress: bool = True) -> Path:
    """Convert the ICT FaceKit folder into a UsdSkel character; returns the path of the .usdc written.

    source_dir: the ICT FaceKit ``FaceXModel`` folder (``generic_neutral_mesh.obj``, the 57
        expression OBJs of ``EXPRESSIONS``, ``ICTFaceModelMaterial.mtl``, ``LICENSE``).
    out_dir: folder for ``ict_face.usdc``, ``LICENSE`` (copied verbatim) and ``ATTRIBUTION.md``;
        created if missing. Each file is written to a temporary name and renamed into place,
        so a failed conversion leaves the previous files untouched.
    epsilon: cm; a blend shape keeps a vertex that moves more than this (or whose normal
        turns by more than ``NORMAL_EPSILON``). Default ``EPSILON_CM`` = 1e-3 cm (10 um):
        one shape at weight 1 then reproduces its OBJ to within ``epsilon``.
    progress: show a tqdm bar over the expressions.

    Raises IctImportError (a ValueError) naming the file and the value for a missing
    file, an expression whose vertex or face count differs from the neutral's, or an
    unparsable line.
    """
    from tqdm import tqdm

    src = Path(source_dir)
    out = Path(out_dir)
    if not src.is_dir():
        raise IctImportError(f"{src}: ICT FaceKit folder not found")
    if not (epsilon >= 0.0 and math.isfinite(epsilon)):
        raise IctImportError(f"epsilon must be a finite number >= 0 (cm), got {epsilon!r}")
    license_path = src / "LICENSE"
    if not license_path.is_file():
        raise IctImportError(f"{license_path}: file not found (the MIT license must travel with the asset)")
    missing = [src / f"{n}.obj" for n in EXPRESSIONS if not (src / f"{n}.obj").is_file()]
    if missing:
        raise IctImportError(f"{missing[0]}: file not found ({len(missing)} of {len(EXPRESSIONS)} expression OBJs missing)")

    mesh = read_neutral_obj(src / NEUTRAL_OBJ)
    mtl_path = src / (mesh.mtllib or MTL_NAME)
    mtl = read_mtl(mtl_path)
    tris, face_of_tri = fan_triangles(mesh.face_counts, mesh.face_vertex_indices)

    def normals_of(p: np.ndarray, fallback: np.ndarray | None = None) -> np.ndarray:
        return polygon_vertex_normals(p, mesh.face_counts, mesh.face_vertex_indices, tris, face_of_tri, fallback)

    neutral_nrm = normals_of(mesh.points)
    no_normal = np.flatnonzero(~neutral_nrm.any(axis=1))
    if len(no_normal):
        raise IctImportError(
            f"{mesh.path}: {len(no_normal)} vertices (first: {no_normal[0] + 1}, 1-based) belong to no polygon "
            "of non-zero area, so they have no normal"
        )
    jaw_open_path = src / "jawOpen.obj"
    shape_pts = {"jawOpen": read_expression_points(jaw_open_path, mesh)}
    rig = derive_rig(mesh, shape_pts["jawOpen"], jaw_open_path)

    # winding: sclera normals must point away from the eyeball centre
    sclera = group_vertices(mesh, (SCLERA[J_EYE_L],))
    outward = np.einsum("ij,ij->i", neutral_nrm[sclera], mesh.points[sclera] - rig.joints[J_EYE_L])
    if (outward > 0).mean() > 0.5:
        orientation = "rightHanded"
    else:
        orientation = "leftHanded"  # clockwise winding: USD flips the geometric normal
        neutral_nrm = -neutral_nrm

    all_eyeballs = np.concatenate([rig.eye_vertices[J_EYE_L], rig.eye_vertices[J_EYE_R]])
    lid_layers = {}
    for j in (J_EYE_L, J_EYE_R):
        layer = group_vertices(mesh, LID_LAYERS[j])
        side = np.sign(rig.joints[j, 0])
        lid_layers[j] = layer[np.sign(mesh.points[layer, 0]) == side]

    from .blush_wrinkle import FaceContext, flush_region, shape_attributes

    skin = np.zeros(len(mesh.points), bool)
    skin[group_vertices(mesh, SKIN_GROUPS)] = True
    face = group_vertices(mesh, ("M_Face",))
    landmarks = {"eye_left": rig.joints[J_EYE_L], "eye_right": rig.joints[J_EYE_R],
                 "nose_tip": mesh.points[face[np.argmax(mesh.points[face, 2])]]}
    face_ctx = FaceContext.build(mesh.points, mesh.face_counts, mesh.face_vertex_indices, skin, landmarks)

    sign = 1.0 if orientation == "rightHanded" else -1.0
    shapes: list[SparseShape] = []
    dropped_sum = np.zeros(len(mesh.points))
    for name in tqdm(EXPRESSIONS, desc="ICT expressions", unit="shape", disable=not progress):
        path = src / f"{name}.obj"
        pts = shape_pts.pop(name) if name in shape_pts else read_expression_points(path, mesh)
        # a vertex left without a normal by the shape (collapsed polygons) keeps the neutral's
        shape_nrm = sign * normals_of(pts, sign * neutral_nrm)
        shape, dropped = make_shape(name, path, pts, shape_nrm, mesh.points, neutral_nrm, rig,
                                    epsilon, all_eyeballs, lid_layers)
        shapes.append(with_attributes(shape, shape_attributes(face_ctx, name, pts)))
        dropped_sum += np.linalg.norm(dropped, axis=1)

    counts = np.array([len(s.indices) for s in shapes])
    stats = {
        "facerender:source": UPSTREAM,
        "facerender:sourceCommit": _upstream_commit(src),
        "facerender:converter": "rig.ict_import.import_ict",  # the name the committed asset records
        "facerender:epsilonCm": float(epsilon),
        "facerender:normalEpsilon": float(NORMAL_EPSILON),
        "facerender:maxDroppedOffsetCm": float(max(s.max_dropped_cm for s in shapes)),
        "facerender:maxDroppedOffsetAllShapesCm": float(dropped_sum.max()),
        "facerender:pointsPerShape": {"min": int(counts.min()), "median": int(np.median(counts)),
                                      "max": int(counts.max())},
    }

    attribution = attribution_markdown(mesh, rig, shapes, stats, orientation).encode()
    out.mkdir(parents=True, exist_ok=True)
    final = out / ASSET_NAME
    # everything goes to temporary names first; renames happen only once all are written
    temps: list[tuple[Path, Path]] = []
    try:
        fd, tmp_name = tempfile.mkstemp(dir=out, prefix=".ict_face.", suffix=".usdc")
        os.close(fd)
        tmp = Path(tmp_name)
        tmp.unlink()  # Usd.Stage.CreateNew wants to create the file itself
        temps.append((tmp, final))
        write_stage(tmp, mesh, neutral_nrm, rig, shapes, mtl, mtl_path, stats, orientation, flush_region(face_ctx))
        for name, data in (("LICENSE", license_path.read_bytes()), ("ATTRIBUTION.md", attribution)):
            temps.append((_write_temp(out, name, data), out / name))
        for tmp, dst in temps:
            os.replace(tmp, dst)
    except BaseException:
        for tmp, _ in temps:
            tmp.unlink(missing_ok=True)
        raise
    return final


