"""Spreading jobs over Dask workers: job files and plans, the worker side and the driver (one progress bar, retries).
May import rig, shading, pipeline.shot, .scene, .output and .render."""
