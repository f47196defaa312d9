"""The ``facerender bench`` commands (rig, farm, maps, render, volume) and their shared argument types.
May import everything in rig, shading and pipeline; nothing imports them but the CLI and the tests."""
