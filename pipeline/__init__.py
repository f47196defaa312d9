"""facerender.pipeline, in the order a shot's data passes through it: shot (USD -> plain data), scene (Mitsuba
scene and frame loop), output (EXR/PNG, manifest), farm (jobs, Dask), review (diff, bless); turntable, bench, cli."""

import rig.backend  # noqa: F401  (libLLVM must be chosen before drjit loads)

__version__ = "0.1.0"
