"""facerender.pipeline, in the order a shot's data passes through it: shot (USD -> plain data), scene (the Mitsuba
scene), output (EXR/PNG, manifest), render (a job's frame loop), farm (Dask), review; turntable, bench, cli."""

import rig.backend  # noqa: F401  (libLLVM must be chosen before drjit loads)

__version__ = "0.1.0"
