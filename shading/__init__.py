"""facerender.shading: materials, texture maps and colour management."""

import rig.backend  # noqa: F401  (libLLVM must be chosen before drjit loads)
