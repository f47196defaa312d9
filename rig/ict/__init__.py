"""facerender.rig.ict: the ICT FaceKit importer (OBJ/MTL folder in, UsdSkel character with controls out).
May import numpy, pxr, tqdm and rig.facs (the controls it authors); never shading or pipeline."""

from .blend_shapes import EPSILON_CM, NORMAL_EPSILON
from .facekit import ASSET_NAME, EXPRESSIONS, JOINTS, NEUTRAL_OBJ, IctImportError
from .importer import import_ict

__all__ = ["import_ict", "EXPRESSIONS", "EPSILON_CM", "NORMAL_EPSILON", "JOINTS", "NEUTRAL_OBJ", "ASSET_NAME",
           "IctImportError"]
