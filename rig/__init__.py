"""facerender.rig: UsdSkel characters (skeleton, blend shapes, skinning, DOF controls) resolved once, evaluated per
frame in Dr.Jit, and the ICT importer (rig.ict). May import numpy, drjit, pxr, tqdm; never shading or pipeline."""

from . import backend  # noqa: F401  (chooses libLLVM before anything imports drjit)
