"""facerender.pipeline: shot reading, rendering, image output and the CLI."""

import rig.backend  # noqa: F401  (libLLVM must be chosen before drjit loads)

__version__ = "0.1.0"
