"""The rendered skin's colour over two regions of the face, for the blush and pallor render tests.

Regions are boxes in the head mesh's rest space (cm, y up, facing +z), picked by the rendered
``P`` pass and the face's ``materialId`` (1): the cheeks beside the nose and the forehead above
the brows. Colours are the beauty's mean over a region, as CIELAB (D65, linear Rec.709 in).
"""

from __future__ import annotations

import numpy as np

from shading.colour import colour

#: (|x|, y, z) ranges, cm
CHEEKS = ((2.0, 6.0), (-1.5, 2.5), (7.0, 20.0))
FOREHEAD = ((0.0, 3.0), (6.5, 11.0), (6.0, 20.0))
REGIONS = {"cheeks": CHEEKS, "forehead": FOREHEAD}


def lab(rgb) -> np.ndarray:
    """Linear Rec.709 → CIELAB (D65)."""
    return colour.XYZ_to_Lab(colour.sRGB_to_XYZ(np.clip(rgb, 0, None), apply_cctf_decoding=False))


def region_lab(shot, frames, size: int = 96, spp: int = 16, texture_resolution: int = 256, seed: int = 3) -> dict:
    """{(region name, index into ``frames``): CIELAB (3,)} of ``shot`` rendered at ``preview``
    (``size``², ``spp``, not denoised, the same seed at every frame so noise cancels in differences).
    Asserts each region covers more than 40 pixels."""
    from pipeline.render.frame_loop import RenderOptions, ShotRenderer

    renderer = ShotRenderer(shot, RenderOptions(width=size, height=size, spp=spp,
                                                texture_resolution=texture_resolution, denoise=False))
    renderer._ensure_scene()
    handle, rig = renderer._handle, renderer._rig
    geometry = rig.evaluate(np.asarray(frames, np.float64), space="world")
    mesh_from_world = np.linalg.inv(rig.meshes[0].world_from_mesh)
    out = {}
    for i, frame in enumerate(frames):
        handle.set_frame(geometry, i, frame - renderer.shot.frame_start)
        beauty, layers = handle.render_layers(seed=seed, aovs=("P", "materialId"))
        P = layers["P"] @ mesh_from_world[:3, :3].T + mesh_from_world[:3, 3]
        x, y, z = P[..., 0], P[..., 1], P[..., 2]
        for name, ((xa, xb), (ya, yb), (za, zb)) in REGIONS.items():
            m = (layers["materialId"][..., 0] == 1) & (np.abs(x) > xa) & (np.abs(x) < xb) & (y > ya) & (y < yb) \
                & (z > za) & (z < zb)
            assert m.sum() > 40, f"{name}: too few pixels at frame {frame}"
            out[name, i] = lab(np.asarray(beauty)[..., :3][m].mean(axis=0))
    return out
