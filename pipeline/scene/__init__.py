"""The Mitsuba scene of a shot and the frame loop over it: sensor, emitters, build, per-frame handle, denoise.
May import rig, shading, pipeline.shot, pipeline.output, and pipeline.farm's leaves frames and jobs."""
