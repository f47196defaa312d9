"""Running jobs: frame specs, job files and plans, job ids and the fault hook, the Dask workers and driver.
May import rig, shading, pipeline.shot, .scene and .output; frames and jobs import nothing from pipeline."""
