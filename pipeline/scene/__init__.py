"""The Mitsuba scene of a shot: sensor, emitters, build, the per-frame handle (updates, render passes), denoise.
May import rig, shading and pipeline.shot; nothing later in the pipeline."""
