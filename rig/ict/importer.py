"""Convert the ICT FaceKit head (OBJ neutral + 57 expression OBJs) into a UsdSkel character.

``import_ict(source_dir, out_dir)`` reads the ICT FaceKit ``FaceXModel`` folder and writes
``ict_face.usdc`` (plus the upstream ``LICENSE`` copied verbatim and a generated
``ATTRIBUTION.md``) into ``out_dir``. The result is the project's default character
(``scenes/assets/ict_face/``). Uses numpy and ``pxr``; of the rest of rig only
:func:`rig.facs.author_facs` (the controls).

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

The steps, one module each: read the OBJs and the MTL (:mod:`~rig.ict.obj`), place the
joints and derive the skin weights (:mod:`~rig.ict.rigging`, on the kernels of
:mod:`~rig.ict.geometry` and :mod:`~rig.ict.fitting`), make the sparse blend shapes
(:mod:`~rig.ict.blend_shapes`) with their blush and wrinkle offsets
(:mod:`~rig.ict.blush_wrinkle`), colour the vertices and materials (:mod:`~rig.ict.look`),
write and check the stage (:mod:`~rig.ict.usd_writer`) and ATTRIBUTION.md
(:mod:`~rig.ict.attribution`). :mod:`~rig.ict.facekit` names the source's files and groups.
"""

from __future__ import annotations

import math
import os
import re
import tempfile
from dataclasses import replace
from pathlib import Path

import numpy as np

from .attribution import attribution_markdown
from .blend_shapes import EPSILON_CM, NORMAL_EPSILON, SparseShape, make_shape, with_attributes
from .blush_wrinkle import FaceContext, flush_region, pallor_region, shape_attributes
from .facekit import (ASSET_NAME, EXPRESSIONS, J_EYE_L, J_EYE_R, LID_LAYERS, MTL_NAME, NEUTRAL_OBJ, SCLERA, SKIN_GROUPS,
                      UPSTREAM, IctImportError)
from .geometry import fan_triangles, polygon_vertex_normals
from .identity_shapes import IDENTITY_COUNT, identity_shapes
from .obj import ObjMesh, group_vertices, read_expression_points, read_mtl, read_neutral_obj
from .rigging import DerivedRig, derive_rig
from .usd_writer import write_stage

__all__ = ["import_ict"]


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
               epsilon: float = EPSILON_CM, progress: bool = True, reshape=None,
               asset_name: str = ASSET_NAME, extra_files: tuple = (), extra_layer_data: dict | None = None,
               attribution_note: str = "", edit_stage=None, identities: int = IDENTITY_COUNT) -> Path:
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
    reshape: ``reshape(name, points) -> points`` gives another identity of the same topology
        (a fitted scan, :mod:`rig.scan`): called with ``"neutral"`` and the neutral's points,
        then with each expression's name and ICT's points of it, (N, 3) cm in and out. The
        joints, weights, blush and wrinkle values are then derived from the reshaped points.
    asset_name, extra_files ((name, bytes) pairs), extra_layer_data, attribution_note: the
        .usdc's name, more files written beside it, more customLayerData, and text appended
        to ATTRIBUTION.md (a derived character's own credits). edit_stage: ``edit_stage(path)``
        edits the written .usdc at its temporary name, before the rename (textures bound).
    identities: how many of ICT's identity shapes (``identities_000-049.npz`` in ``source_dir``,
        :mod:`rig.ict.identity_shapes`) become blend shapes and DOFs ``identity000`` …; none
        when the file is absent.

    Raises IctImportError (a ValueError) naming the file and the value for a missing
    file, an expression whose vertex or face count differs from the neutral's, or an
    unparsable line.
    """
    src = Path(source_dir)
    out = Path(out_dir)
    license_path = _check_source(src, epsilon)
    mesh = read_neutral_obj(src / NEUTRAL_OBJ)
    if reshape is not None:
        mesh = replace(mesh, points=np.asarray(reshape("neutral", mesh.points), np.float64))
    mtl_path = src / (mesh.mtllib or MTL_NAME)
    mtl = read_mtl(mtl_path)
    normals_of = _normals_function(mesh)
    neutral_nrm = _neutral_normals(mesh, normals_of)
    jaw_open_path = src / "jawOpen.obj"
    jaw_open = _reshaped(reshape, "jawOpen", read_expression_points(jaw_open_path, mesh))
    rig = derive_rig(mesh, jaw_open, jaw_open_path)
    orientation, neutral_nrm = _winding(mesh, rig, neutral_nrm)
    lid_layers = _lid_layers(mesh, rig)
    face_ctx = _face_context(mesh, rig)
    shapes, dropped_sum = _convert_expressions(src, mesh, rig, normals_of, neutral_nrm, orientation, lid_layers,
                                               face_ctx, epsilon, progress, {"jawOpen": jaw_open}, reshape)
    all_eyeballs = np.concatenate([rig.eye_vertices[J_EYE_L], rig.eye_vertices[J_EYE_R]])
    ids = identity_shapes(src, mesh.points, neutral_nrm, normals_of, 1.0 if orientation == "rightHanded" else -1.0,
                          rig, epsilon, all_eyeballs, lid_layers, identities)
    stats = {**_layer_data(src, shapes, dropped_sum, epsilon), **(extra_layer_data or {})}
    if ids:
        stats["facerender:identityShapes"] = len(ids)
    attribution = (attribution_markdown(mesh, rig, shapes, stats, orientation) + attribution_note).encode()

    def write_usd(tmp: Path) -> None:
        write_stage(tmp, mesh, neutral_nrm, rig, shapes + ids, mtl, mtl_path, stats, orientation, flush_region(face_ctx),
                    regions={"pallor": pallor_region(face_ctx)})
        if edit_stage is not None:
            edit_stage(tmp)

    files = (("LICENSE", license_path.read_bytes()), ("ATTRIBUTION.md", attribution), *extra_files)
    return _write_outputs(out, write_usd, files, asset_name)


def _reshaped(reshape, name: str, points: np.ndarray) -> np.ndarray:
    """``points`` of shape ``name`` on the reshaped identity (import_ict's ``reshape``)."""
    return points if reshape is None else np.asarray(reshape(name, points), np.float64)


def _check_source(src: Path, epsilon: float) -> Path:
    """Refuse a missing folder, LICENSE or expression OBJ and a bad ``epsilon``; returns the LICENSE's path."""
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
    return license_path


def _normals_function(mesh: ObjMesh):
    """``normals_of(points, fallback=None)``: (N, 3) area-weighted unit vertex normals of
    ``points`` (N, 3) on the neutral's polygons (:func:`rig.ict.geometry.polygon_vertex_normals`)."""
    tris, face_of_tri = fan_triangles(mesh.face_counts, mesh.face_vertex_indices)

    def normals_of(p: np.ndarray, fallback: np.ndarray | None = None) -> np.ndarray:
        return polygon_vertex_normals(p, mesh.face_counts, mesh.face_vertex_indices, tris, face_of_tri, fallback)

    return normals_of


def _neutral_normals(mesh: ObjMesh, normals_of) -> np.ndarray:
    """(N, 3) unit normals of the neutral; every vertex must have one."""
    neutral_nrm = normals_of(mesh.points)
    no_normal = np.flatnonzero(~neutral_nrm.any(axis=1))
    if len(no_normal):
        raise IctImportError(
            f"{mesh.path}: {len(no_normal)} vertices (first: {no_normal[0] + 1}, 1-based) belong to no polygon "
            "of non-zero area, so they have no normal"
        )
    return neutral_nrm


def _winding(mesh: ObjMesh, rig: DerivedRig, neutral_nrm: np.ndarray) -> tuple[str, np.ndarray]:
    """The mesh's ``orientation`` and its outward normals: sclera normals must point away
    from the eyeball centre."""
    sclera = group_vertices(mesh, (SCLERA[J_EYE_L],))
    outward = np.einsum("ij,ij->i", neutral_nrm[sclera], mesh.points[sclera] - rig.joints[J_EYE_L])
    if (outward > 0).mean() > 0.5:
        return "rightHanded", neutral_nrm
    return "leftHanded", -neutral_nrm  # clockwise winding: USD flips the geometric normal


def _lid_layers(mesh: ObjMesh, rig: DerivedRig) -> dict[int, np.ndarray]:
    """Eye joint -> the vertices of the lid-margin layers on that eye's side."""
    lid_layers = {}
    for j in (J_EYE_L, J_EYE_R):
        layer = group_vertices(mesh, LID_LAYERS[j])
        side = np.sign(rig.joints[j, 0])
        lid_layers[j] = layer[np.sign(mesh.points[layer, 0]) == side]
    return lid_layers


def _face_context(mesh: ObjMesh, rig: DerivedRig) -> FaceContext:
    """What the blush and wrinkle derivation shares: skin, edges, landmarks (eye centres, nose tip)."""
    skin = np.zeros(len(mesh.points), bool)
    skin[group_vertices(mesh, SKIN_GROUPS)] = True
    face = group_vertices(mesh, ("M_Face",))
    landmarks = {"eye_left": rig.joints[J_EYE_L], "eye_right": rig.joints[J_EYE_R],
                 "nose_tip": mesh.points[face[np.argmax(mesh.points[face, 2])]]}
    return FaceContext.build(mesh.points, mesh.face_counts, mesh.face_vertex_indices, skin, landmarks)


def _convert_expressions(src: Path, mesh: ObjMesh, rig: DerivedRig, normals_of, neutral_nrm: np.ndarray,
                         orientation: str, lid_layers: dict[int, np.ndarray], face_ctx: FaceContext,
                         epsilon: float, progress: bool,
                         shape_pts: dict[str, np.ndarray], reshape=None) -> tuple[list[SparseShape], np.ndarray]:
    """Every expression OBJ as a sparse blend shape with its blush and wrinkle offsets, in
    EXPRESSIONS order (``shape_pts``: points already read, by name), and (N,) the sum over
    the shapes of the motion each dropped per vertex (cm)."""
    from tqdm import tqdm

    all_eyeballs = np.concatenate([rig.eye_vertices[J_EYE_L], rig.eye_vertices[J_EYE_R]])
    sign = 1.0 if orientation == "rightHanded" else -1.0
    shapes: list[SparseShape] = []
    dropped_sum = np.zeros(len(mesh.points))
    for name in tqdm(EXPRESSIONS, desc="ICT expressions", unit="shape", disable=not progress):
        path = src / f"{name}.obj"
        pts = shape_pts.pop(name) if name in shape_pts else _reshaped(reshape, name, read_expression_points(path, mesh))
        # a vertex left without a normal by the shape (collapsed polygons) keeps the neutral's
        shape_nrm = sign * normals_of(pts, sign * neutral_nrm)
        shape, dropped = make_shape(name, path, pts, shape_nrm, mesh.points, neutral_nrm, rig,
                                    epsilon, all_eyeballs, lid_layers)
        shapes.append(with_attributes(shape, shape_attributes(face_ctx, name, pts)))
        dropped_sum += np.linalg.norm(dropped, axis=1)
    return shapes, dropped_sum


def _layer_data(src: Path, shapes: list[SparseShape], dropped_sum: np.ndarray, epsilon: float) -> dict:
    """The layer's customLayerData: the source, the converter, the sparsity it kept."""
    counts = np.array([len(s.indices) for s in shapes])
    return {
        "facerender:source": UPSTREAM,
        "facerender:sourceCommit": _upstream_commit(src),
        "facerender:converter": "rig.ict.import_ict",
        "facerender:epsilonCm": float(epsilon),
        "facerender:normalEpsilon": float(NORMAL_EPSILON),
        "facerender:maxDroppedOffsetCm": float(max(s.max_dropped_cm for s in shapes)),
        "facerender:maxDroppedOffsetAllShapesCm": float(dropped_sum.max()),
        "facerender:pointsPerShape": {"min": int(counts.min()), "median": int(np.median(counts)),
                                      "max": int(counts.max())},
    }


def _write_outputs(out: Path, write_usd, files, asset_name: str = ASSET_NAME) -> Path:
    """Write the .usdc (``write_usd(path)``) and ``files`` ((name, bytes) pairs) into ``out``:
    everything goes to temporary names first; renames happen only once all are written."""
    out.mkdir(parents=True, exist_ok=True)
    final = out / asset_name
    temps: list[tuple[Path, Path]] = []
    try:
        fd, tmp_name = tempfile.mkstemp(dir=out, prefix=".ict_face.", suffix=".usdc")
        os.close(fd)
        tmp = Path(tmp_name)
        tmp.unlink()  # Usd.Stage.CreateNew wants to create the file itself
        temps.append((tmp, final))
        write_usd(tmp)
        for name, data in files:
            temps.append((_write_temp(out, name, data), out / name))
        for tmp, dst in temps:
            os.replace(tmp, dst)
    except BaseException:
        for tmp, _ in temps:
            tmp.unlink(missing_ok=True)
        raise
    return final
