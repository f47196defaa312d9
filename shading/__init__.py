"""facerender.shading: materials and their reading from UsdShade, texture maps, skin shading, colour management.
May import rig (the Dr.Jit backend, mesh topology), never pipeline: the pipeline builds on shading, not back."""

import rig.backend  # noqa: F401  (libLLVM must be chosen before drjit loads)
