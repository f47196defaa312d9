"""The ICT FaceKit as the importer reads it: file names, the 57 expressions, the material
groups it relies on, and the joints the character gets.

Left and right
    The character's own left is +X (it faces +Z with Y up). The data agree with the
    names: ``M_ScleraLeft`` lies at x > 0 and ``eyeBlink_L`` closes the x > 0 lids, so
    ``eye_L`` is the joint at x > 0.
"""

from __future__ import annotations

# --------------------------------------------------------------------------- files

NEUTRAL_OBJ = "generic_neutral_mesh.obj"
MTL_NAME = "ICTFaceModelMaterial.mtl"
ASSET_NAME = "ict_face.usdc"
UPSTREAM = "https://github.com/ICT-VGL/ICT-FaceKit"

#: The 57 expression OBJs: the 53 ARKit-style shapes of ``vertex_indices.json`` plus
#: cheekRaiser_L/R (FACS AU6) and PupilDilate_L/R. The order is the blend-shape order.
EXPRESSIONS: tuple[str, ...] = (
    "browDown_L", "browDown_R", "browInnerUp_L", "browInnerUp_R", "browOuterUp_L",
    "browOuterUp_R", "cheekPuff_L", "cheekPuff_R", "cheekSquint_L", "cheekSquint_R",
    "eyeBlink_L", "eyeBlink_R", "eyeLookDown_L", "eyeLookDown_R", "eyeLookIn_L",
    "eyeLookIn_R", "eyeLookOut_L", "eyeLookOut_R", "eyeLookUp_L", "eyeLookUp_R",
    "eyeSquint_L", "eyeSquint_R", "eyeWide_L", "eyeWide_R", "jawForward", "jawLeft",
    "jawOpen", "jawRight", "mouthClose", "mouthDimple_L", "mouthDimple_R", "mouthFrown_L",
    "mouthFrown_R", "mouthFunnel", "mouthLeft", "mouthLowerDown_L", "mouthLowerDown_R",
    "mouthPress_L", "mouthPress_R", "mouthPucker", "mouthRight", "mouthRollLower",
    "mouthRollUpper", "mouthShrugLower", "mouthShrugUpper", "mouthSmile_L", "mouthSmile_R",
    "mouthStretch_L", "mouthStretch_R", "mouthUpperUp_L", "mouthUpperUp_R", "noseSneer_L",
    "noseSneer_R", "cheekRaiser_L", "cheekRaiser_R", "PupilDilate_L", "PupilDilate_R",
)

# --------------------------------------------------------------------------- skeleton and groups

#: Joint paths, parents before children (UsdSkel joint order).
JOINTS: tuple[str, ...] = (
    "root",
    "root/neck",
    "root/neck/head",
    "root/neck/head/jaw",
    "root/neck/head/eye_L",
    "root/neck/head/eye_R",
)
J_ROOT, J_NECK, J_HEAD, J_JAW, J_EYE_L, J_EYE_R = range(6)

#: Material groups (OBJ ``usemtl``) by role.
EYE_GROUPS = {
    J_EYE_L: ("M_ScleraLeft", "M_IrisLeft"),
    J_EYE_R: ("M_ScleraRight", "M_IrisRight"),
}
SCLERA = {J_EYE_L: "M_ScleraLeft", J_EYE_R: "M_ScleraRight"}
LID_LAYERS = {
    J_EYE_L: ("M_LacrimalFluid", "M_EyeOcclusion"),
    J_EYE_R: ("M_LacrimalFluid", "M_EyeOcclusion"),
}
SKIN_GROUPS = ("M_Face", "M_BackHead")
JAW_CANDIDATE_GROUPS = ("M_Teeth", "M_GumsTongue")
JAW_SHAPES = ("jawOpen", "jawLeft", "jawRight", "jawForward")


class IctImportError(ValueError):
    """Bad or inconsistent ICT FaceKit input; the message names the file and the value."""
