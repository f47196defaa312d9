"""Fitting the ICT rig to a head scan (``facerender fit-scan``): the scan's OBJ, its
landmarks, the three registration steps (similarity, identity coefficients, non-rigid
refinement), the parts that follow rigidly, and the fit's error.

numpy, scipy and pxr only; no shading or pipeline imports (the rig layer).
"""
