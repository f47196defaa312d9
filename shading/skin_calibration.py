"""Measure how bright the ``final`` skin volume renders, to calibrate it to a diffuse colour.

The random-walk inversion in :mod:`shading.materials` (van de Hulst) assumes an
flat slab; the final skin is a blend of a textured surface layer and the
volume behind it, rendered by a path tracer with its own estimator. This module
measures the result by rendering: a large sphere with the final skin surface
(:func:`shading.materials.skin_final_surface`) around the skin medium
(:func:`shading.materials.skin_medium_raw`), seen head-on under a uniform white
environment of radiance 1, where a Lambertian surface of albedo A would read
exactly A. :data:`shading.materials.SKIN_BOUNDARY_RESPONSE`
holds the result for grey inputs; ``skin_medium`` inverts it per channel.

Regenerate the table after changing the boundary, the mean free paths or the
integrator (prints Python to paste into materials.py)::

    .venv/bin/python -m shading.skin_calibration
"""

from __future__ import annotations

import numpy as np

from rig import backend

GRID = (0.05, 0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8, 0.85, 0.9, 0.95, 0.98, 0.999)
SPHERE_RADIUS_CM = 8.0  # large against the mean free paths: a near semi-infinite slab


def measure_response(inputs, spp: int = 4096, seed: int = 0) -> np.ndarray:
    """Rendered diffuse reflectance (K, 3) of the final skin (surface layer and volume) set up
    for grey albedo ``inputs`` (K,) (no calibration applied), mean over the sphere's central
    8×8 pixels. The surface layer has no specular here: the table is about the diffuse part."""
    import mitsuba as mi

    from shading.materials import FINAL_INTEGRATOR, FINAL_MAX_DEPTH, skin_final_surface, skin_medium_raw

    mi.set_variant(backend.MITSUBA_VARIANT)
    out = []
    for a in inputs:
        scene = mi.load_dict({
            "type": "scene", "integrator": {"type": FINAL_INTEGRATOR, "max_depth": FINAL_MAX_DEPTH},
            "sphere": {"type": "sphere", "radius": SPHERE_RADIUS_CM,
                       "bsdf": skin_final_surface({"type": "principled", "base_color": {"type": "rgb", "value": [a] * 3},
                                                   "roughness": 0.5, "specular": 0.0}),
                       "interior": mi.load_dict(skin_medium_raw((a, a, a)))},
            "sky": {"type": "constant", "radiance": {"type": "rgb", "value": 1.0}},
            "sensor": {"type": "perspective", "fov": 5,
                       "to_world": mi.ScalarTransform4f.look_at(origin=[0, 0, 60], target=[0, 0, 0], up=[0, 1, 0]),
                       "film": {"type": "hdrfilm", "width": 8, "height": 8, "rfilter": {"type": "box"}}}})
        img = np.array(mi.render(scene, spp=spp, seed=seed))
        out.append(img[..., :3].reshape(-1, 3).mean(axis=0))
    return np.asarray(out, np.float64)


def main() -> None:
    response = measure_response(GRID)
    print("SKIN_BOUNDARY_RESPONSE = (  # (grey albedo in, rendered R, G, B): shading/skin_calibration.py")
    for a, rgb in zip(GRID, response):
        print(f"    ({a:g}, ({rgb[0]:.4f}, {rgb[1]:.4f}, {rgb[2]:.4f})),")
    print(")")


if __name__ == "__main__":
    main()
