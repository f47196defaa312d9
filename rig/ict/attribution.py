"""The asset's ATTRIBUTION.md: where the character comes from (ICT-FaceKit, MIT) and how the
importer derived it, with the numbers it measured (joints, fits, sparsity, blush table)."""

from __future__ import annotations

import numpy as np

from .blend_shapes import NORMAL_EPSILON, SparseShape
from .blush_wrinkle import BLUSH_BY_SHAPE, WRINKLE_COMPRESSION, WRINKLE_SMOOTHING
from .facekit import J_EYE_L, J_EYE_R, JOINTS, MTL_NAME, NEUTRAL_OBJ, UPSTREAM
from .look import SKIN_MAP_RESOLUTION, SKIN_MAP_SEED
from .obj import ObjMesh
from .rigging import HEAD_PLANE_MARGIN_CM, JAW_REGION_MOTION_CM, SPINE_DEPTH_FRACTION, DerivedRig


def attribution_markdown(mesh: ObjMesh, rig: DerivedRig, shapes: list[SparseShape], stats: dict,
                         orientation: str) -> str:
    """The asset's ATTRIBUTION.md (Markdown): the source and its license, how the character was
    derived, with the numbers measured on the way (``stats``: the layer's customLayerData), and
    the decisions taken."""
    return (_source_and_license(stats["facerender:sourceCommit"])
            + _mesh_and_shapes(mesh, shapes, stats, orientation)
            + _skeleton_and_weights(rig, shapes)
            + _shading_attributes(rig)
            + _decisions(shapes))


def _source_and_license(commit: str) -> str:
    return f"""# ICT FaceKit default character: attribution and derivation

`ict_face.usdc` is derived from **ICT-FaceKit, USC ICT** (USC Institute for Creative
Technologies), {UPSTREAM}, commit `{commit}`, folder `FaceXModel/`, released under the
MIT license (`LICENSE` beside this file, copied verbatim from the source). Keep both files
with the asset and anything derived from it.

"""


def _mesh_and_shapes(mesh: ObjMesh, shapes: list[SparseShape], stats: dict, orientation: str) -> str:
    counts = np.array([len(s.indices) for s in shapes])
    return f"""## How it was derived

Generated, not edited by hand: `rig.ict.import_ict` (facerender) read
`{NEUTRAL_OBJ}`, the {len(shapes)} expression OBJs and `{MTL_NAME}`, and wrote one UsdSkel
character. Regenerate with

    facerender import-ict /path/to/ICT-FaceKit/FaceXModel -o scenes/assets/ict_face

or `python -c "from rig.ict import import_ict; import_ict('/path/to/FaceXModel')"`.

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
"""


def _skeleton_and_weights(rig: DerivedRig, shapes: list[SparseShape]) -> str:
    j = rig.joints
    joint_rows = "\n".join(f"| `{name}` | {j[i, 0]:.3f} | {j[i, 1]:.3f} | {j[i, 2]:.3f} |" for i, name in enumerate(JOINTS))
    jaw = next(s for s in shapes if s.name == "jawOpen").custom
    return f"""- `/ICTFace/Skeleton`: joints placed from the mesh (cm, skin space = skel space; joint axes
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
"""


def _shading_attributes(rig: DerivedRig) -> str:
    blush_rows = "\n".join(f"| {n} | " + "; ".join(f"{r}, {side}, {w:g}" for r, side, w in v) + " |"
                           for n, v in BLUSH_BY_SHAPE.items())
    wrinkle_rounds, (wrinkle_lo, wrinkle_hi) = WRINKLE_SMOOTHING, WRINKLE_COMPRESSION
    iod = float(np.linalg.norm(rig.joints[J_EYE_L] - rig.joints[J_EYE_R]))
    return f"""- Shading attributes (`facerender:attributes = [blush, wrinkle]` on the Head; derived by
  `rig/ict/blush_wrinkle.py`, deterministic): every BlendShape carries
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

"""


def _decisions(shapes: list[SparseShape]) -> str:
    eye_rows = []
    for s in shapes:
        if "facerender:eyeJoint" in s.custom:
            c = s.custom
            eye_rows.append(
                f"| {s.name} | {c['facerender:eyeballVerticesMoved']} | {c['facerender:eyeRotationDegrees']:.2f} "
                f"| {c['facerender:lidRotationDegrees']:.2f} | {c['facerender:lidRotationResidualCm']:.3f} |"
            )
    return f"""## Decisions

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
  DOF directly. All DOFs rest at 0, which adds nothing to a SkelAnimation. Named groups
  (`rig.facs.FACS_GROUPS`, keyed with the `shapes` rig): `smile` (mouthSmile_L/R, and
  cheekSquint_L/R at half gain coming in late), `blink` (both eyeBlink), `headTurn`,
  `headNod`, `headTilt` (degrees, spread 60/40 over the head and neck joints).
"""
