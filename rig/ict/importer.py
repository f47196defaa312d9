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
from .rigging import HEAD_PLANE_MARGIN_CM, JAW_REGION_MOTION_CM, SPINE_DEPTH_FRACTION, DerivedRig, derive_rig
from .look import SKIN_MAP_RESOLUTION, SKIN_MAP_SEED
from .blend_shapes import EPSILON_CM, NORMAL_EPSILON, SparseShape, make_shape, with_attributes
from .usd_writer import write_stage
from .obj import ObjMesh, group_vertices, read_expression_points, read_mtl, read_neutral_obj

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
        "facerender:converter": "rig.ict_import.import_ict",
        "facerender:epsilonCm": float(epsilon),
        "facerender:normalEpsilon": float(NORMAL_EPSILON),
        "facerender:maxDroppedOffsetCm": float(max(s.max_dropped_cm for s in shapes)),
        "facerender:maxDroppedOffsetAllShapesCm": float(dropped_sum.max()),
        "facerender:pointsPerShape": {"min": int(counts.min()), "median": int(np.median(counts)),
                                      "max": int(counts.max())},
    }

    attribution = _attribution(src, mesh, rig, shapes, stats, orientation).encode()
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


def _attribution(src: Path, mesh: ObjMesh, rig: DerivedRig, shapes: list[SparseShape], stats: dict, orientation: str) -> str:
    counts = np.array([len(s.indices) for s in shapes])
    j = rig.joints
    joint_rows = "\n".join(f"| `{name}` | {j[i, 0]:.3f} | {j[i, 1]:.3f} | {j[i, 2]:.3f} |" for i, name in enumerate(JOINTS))
    eye_rows = []
    for s in shapes:
        if "facerender:eyeJoint" in s.custom:
            c = s.custom
            eye_rows.append(
                f"| {s.name} | {c['facerender:eyeballVerticesMoved']} | {c['facerender:eyeRotationDegrees']:.2f} "
                f"| {c['facerender:lidRotationDegrees']:.2f} | {c['facerender:lidRotationResidualCm']:.3f} |"
            )
    jaw = next(s for s in shapes if s.name == "jawOpen").custom
    from .blush_wrinkle import BLUSH_BY_SHAPE, WRINKLE_COMPRESSION, WRINKLE_SMOOTHING

    blush_rows = "\n".join(f"| {n} | " + "; ".join(f"{r}, {side}, {w:g}" for r, side, w in v) + " |"
                           for n, v in BLUSH_BY_SHAPE.items())
    wrinkle_rounds, (wrinkle_lo, wrinkle_hi) = WRINKLE_SMOOTHING, WRINKLE_COMPRESSION
    iod = float(np.linalg.norm(rig.joints[J_EYE_L] - rig.joints[J_EYE_R]))
    commit = stats["facerender:sourceCommit"]
    return f"""# ICT FaceKit default character: attribution and derivation

`ict_face.usdc` is derived from **ICT-FaceKit, USC ICT** (USC Institute for Creative
Technologies), {UPSTREAM}, commit `{commit}`, folder `FaceXModel/`, released under the
MIT license (`LICENSE` beside this file, copied verbatim from the source). Keep both files
with the asset and anything derived from it.

## How it was derived

Generated, not edited by hand: `rig.ict_import.import_ict` (facerender) read
`{NEUTRAL_OBJ}`, the {len(shapes)} expression OBJs and `{MTL_NAME}`, and wrote one UsdSkel
character. Regenerate with

    facerender import-ict /path/to/ICT-FaceKit/FaceXModel -o scenes/assets/ict_face

or `python -c "from rig.ict_import import import_ict; import_ict('/path/to/FaceXModel')"`.

- Stage: Y up, `metersPerUnit = 0.01` (cm), defaultPrim `/ICTFace` (SkelRoot).
- `/ICTFace/Head`: the whole head, {len(mesh.points)} vertices, {len(mesh.face_counts)} polygons
  (quads kept), `subdivisionScheme = none`, `orientation = {orientation}`; `primvars:st`
  faceVarying and indexed exactly as the OBJ (`vt` / `f`); `normals` per vertex,
  area-weighted from the neutral; one GeomSubset per `usemtl` group ({len(mesh.groups)}),
  bound to a UsdPreviewSurface material built from the MTL (roughness from Ns via
  alpha = sqrt(2/(Ns+2)), roughness = sqrt(alpha)); albedos and the opacity of the thin eye
  layers and lash cards come from the importer's `LOOK` table, a look choice (the MTL has
  only greys).
- `/ICTFace/BlendShapes/<name>`: one BlendShape per expression OBJ: offsets = OBJ minus
  neutral, normalOffsets = the expression mesh's normals minus the neutral's, sparse:
  a vertex is kept if it moves more than epsilon = {stats["facerender:epsilonCm"]:g} cm or its unit normal
  changes by more than {NORMAL_EPSILON:g}. Worst dropped motion in one shape:
  {stats["facerender:maxDroppedOffsetCm"]:.2e} cm; all {len(shapes)} shapes at weight 1 together:
  {stats["facerender:maxDroppedOffsetAllShapesCm"]:.2e} cm. Points per shape: min {counts.min()}, median
  {int(np.median(counts))}, max {counts.max()} (of {len(mesh.points)}).
- `/ICTFace/Skeleton`: joints placed from the mesh (cm, skin space = skel space; joint axes
  = stage axes; bindTransforms are the joint positions, restTransforms the offsets from the
  parent):

| joint | x | y | z |
|---|---|---|---|
{joint_rows}

  eye_L/eye_R: least-squares sphere fit of each sclera (radius {rig.eye_radius[J_EYE_L]:.3f} cm, rms
  {rig.eye_fit_rms[J_EYE_L]:.3f} cm); `_L` is the character's own left, +X (M_ScleraLeft lies at
  x > 0 and eyeBlink_L closes the x > 0 lids). jaw: the point, nearest the lower teeth, on
  the screw axis of the rigid motion that jawOpen applies to the lower teeth (Kabsch;
  {jaw["facerender:jawRotationDegrees"]:.2f} deg, residual {rig.jaw_fit[2]:.4f} cm). root: centroid of the neck's bottom
  boundary loop. head and neck: on the mid-plane, {SPINE_DEPTH_FRACTION:g} of the neck's depth (median
  midline nape-to-throat distance, {rig.spine_depth / SPINE_DEPTH_FRACTION:.2f} cm) in front of the nape; head at
  the height of the ear lobe (the atlas / skull base, below and behind the ear), neck
  halfway in height between root and head.
- Skin weights (2 per vertex, sum 1): sclera + iris rigid to their eye joint; the lower
  teeth, lower gums and tongue ({len(rig.jaw_vertices)} vertices: those that jawOpen moves
  rigidly with the lower teeth) rigid to `jaw`; everything else on `head`, fading by
  smoothstep into `neck` and `root` between a plane through the nape at the head joint's
  height (tilted {rig.head_plane_tilt_deg:.2f} deg down to the front, to pass {HEAD_PLANE_MARGIN_CM:g} cm below every
  vertex that jawOpen moves by more than {JAW_REGION_MOTION_CM:g} cm) and the plane of the neck's bottom loop.
  `skel:geomBindTransform` is the identity.
- Shading attributes (`facerender:attributes = [blush, wrinkle]` on the Head; derived by
  `rig/ict_attributes.py`, deterministic): every BlendShape carries
  `facerender:offsets:wrinkle` — the expression's edge compression max(0, 1 − |e'|/|e|),
  the largest per point, {wrinkle_rounds} rounds of neighbour averaging, smoothstep from
  {wrinkle_lo:g} to {wrinkle_hi:g} compression onto 0..1, skin groups only — and the shapes listed below
  `facerender:offsets:blush`: smooth regions placed from the eye centres and the nose tip
  (cheek, nose, brow, forehead; Gaussian fall-off in units of the {iod:.2f} cm eye distance),
  front of the face only. Points that only change an attribute join the shape's
  pointIndices with zero offsets. `primvars:facerender:blush:region` is where the `blush`
  DOF (anger, the `flush` control) shows: cheeks 1, nose 0.8, forehead 0.6, elsewhere on the
  front of the face 0.25.

| shape | blush (region, side, strength) |
|---|---|
{blush_rows}
- The skin groups' materials carry `facerender:skinMaps = "procedural"` (resolution
  {SKIN_MAP_RESOLUTION}, seed {SKIN_MAP_SEED}; wrinkle detail maps on M_Face only): the renderer
  generates their texture set (`shading/skin_textures.py`) and blends blush and wrinkle into
  it every frame.

## Decisions

- **Gaze is applied once, by the eye joints.** The eyeball vertices (sclera, iris) are
  removed from the `eyeLook*` shapes (their lid and skin part is kept) and the eyeball
  rotation each shape applied is fitted (Kabsch about the eye joint) and recorded on the
  BlendShape prim as `customData["facerender:eyeRotation"]` (a quaternion w, x, y, z in
  skel space, with `facerender:eyeJoint`), so a gaze control can turn the joint by the
  same amount. In this source the `eyeLook*` OBJs leave the eyeballs exactly where the
  neutral has them, so those rotations are the identity. The rotation that best fits
  each shape's lid-margin layers about the eye centre (`facerender:lidRotation`) is
  recorded as a hint of the gaze the lids were sculpted for (a fit to soft tissue):

| shape | eyeball vertices moved | eyeball rotation (deg) | lid-layer rotation (deg) | lid fit residual (cm) |
|---|---|---|---|---|
{chr(10).join(eye_rows)}

- No other shape moves an eyeball except PupilDilate_L/R, which scale the iris; they are
  kept as shapes (morphing precedes skinning, so the dilated iris turns with its eye).
  They collapse part of the iris onto polygons of zero area; vertices left without a
  normal by that keep the neutral's normal (normalOffset 0) instead of a zero normal.
- The jaw joint is at rest for every ICT shape: jawOpen/jawLeft/jawRight/jawForward keep
  moving the teeth by morphing. Their rigid jaw motion about the jaw joint is recorded in
  `customData` (`facerender:jawRotation`, `facerender:jawTranslationCm`) for a later jaw
  control that would replace them; never drive both.
- Texture coordinates are kept as ICT has them: u spans 0..7, one unit tile per part.
  ICT ships no texture maps.
- **Controls.** `/ICTFace/Controls` carries the rig's DOFs and expressions
  (`rig.facs.author_facs`, schema in `rig/controls.py`): rig `facs` (default) maps FACS
  action units, the six universal expressions and the valence/arousal axes onto the
  shapes above, the eye/head/neck joints (gaze only through the eye joints; the `eyeLook*`
  lid shapes follow the eye DOFs as correctives) and blush/wrinkle attributes; no DOF turns
  the jaw joint (the jaw shapes open the mouth). Rig `shapes` keys every shape and joint
  DOF directly. All DOFs rest at 0, which adds nothing to a SkelAnimation.
"""
