"""facerender.rig.ict: the ICT FaceKit importer (OBJ/MTL folder in, UsdSkel character with controls out).
May import numpy, pxr, tqdm and rig.facs (the controls it authors); never shading or pipeline."""

from .importer import (ASSET_NAME, EPSILON_CM, EXPRESSIONS, JOINTS, NEUTRAL_OBJ, NORMAL_EPSILON, IctImportError,
                       import_ict)

__all__ = ["import_ict", "EXPRESSIONS", "EPSILON_CM", "NORMAL_EPSILON", "JOINTS", "NEUTRAL_OBJ", "ASSET_NAME",
           "IctImportError"]
