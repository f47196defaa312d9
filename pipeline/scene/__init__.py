"""The Mitsuba scene of a shot and the frame loop over it: sensor, emitters, scene build, per-frame update, render passes, denoise.
May import rig, shading, pipeline.shot, pipeline.output and the leaf modules pipeline.farm.frames / pipeline.farm.jobs."""
