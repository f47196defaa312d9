"""facerender.rig: a UsdSkel character resolved once into plain arrays and
evaluated per frame in Dr.Jit (skeleton, blend shapes, linear blend skinning)."""

from . import backend  # noqa: F401  (chooses libLLVM before anything imports drjit)
