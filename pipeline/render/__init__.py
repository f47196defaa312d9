"""A job's frame loop in this process (scene once; per frame rig, scene update, render, write; retries), job ids,
the fault hook and stale-temporary cleanup. May import rig, shading, pipeline.shot, .scene and .output."""
