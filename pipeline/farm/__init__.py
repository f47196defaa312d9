"""Running a job's frames: frame specs, job files, job ids and the fault hook, Dask workers and their driver.
May import rig, shading and every other pipeline package; frames and jobs import nothing from pipeline."""
