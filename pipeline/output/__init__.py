"""What a job leaves on disk: the EXR/PNG contract (image_io), atomic writes, the folder's manifest, version info.
May import rig, shading and pipeline.shot (frame-list text); not the scene, the frame loop or the farm."""
