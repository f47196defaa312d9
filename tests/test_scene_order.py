"""The built scene keeps the shot's lights in the shot's order, build after build.

Mitsuba picks the emitter of a light sample as ``floor(u · count)`` over its emitter
list, so that list's order is part of a frame's noise pattern. Mitsuba 3.9.1's
``load_dict`` optimisations returned the lights (shapes it instantiates from dicts)
in an order that changed from one load to the next: a fresh process rendered one of
two images (README, Known problems). These builds are in one process, where that
order changed too; each renders the same frame with the same seed.
"""

from __future__ import annotations

import numpy as np
from pxr import Gf, Usd, UsdGeom, UsdLux

from pipeline.render.frame_loop import RenderOptions, ShotRenderer
from pipeline.scene.emitters import light_key
from shot_builders import tiny_shot

BUILDS = 6
SEED = 7
# Rect lights around the quad (x = 2, facing +Z), each its own colour: a swapped pair
# lights a pixel differently.
RECTS = (((2.0, 0.0, 4.0), (1.0, 0.2, 0.2)), ((5.0, 1.0, 3.0), (0.2, 1.0, 0.2)),
         ((-1.0, -1.0, 3.0), (0.2, 0.2, 1.0)), ((2.0, 3.0, 3.0), (1.0, 1.0, 0.2)),
         ((2.0, -3.0, 3.0), (0.2, 1.0, 1.0)))


def many_lights_shot(path):
    """tiny_shot with five coloured RectLights beside its DistantLight, aimed at the quad."""
    tiny_shot(path)
    stage = Usd.Stage.Open(str(path))
    for i, (position, colour) in enumerate(RECTS):
        light = UsdLux.RectLight.Define(stage, f"/Rect{i}")
        light.CreateColorAttr(Gf.Vec3f(*colour))
        light.CreateIntensityAttr(20.0)
        xform = UsdGeom.Xformable(light)
        xform.AddTransformOp().Set(Gf.Matrix4d().SetLookAt(Gf.Vec3d(*position), Gf.Vec3d(2, 0, 0),
                                                          Gf.Vec3d(0, 1, 0)).GetInverse())
    stage.Save()
    return path


def _emitter_name(emitter) -> str:
    """The scene key of an emitter: its shape's for an area light, its own otherwise."""
    shape = emitter.get_shape()
    return shape.id() if shape is not None else emitter.id()


def test_lights_keep_the_shot_order_and_the_pixels_in_every_build(tmp_path):
    shot = many_lights_shot(tmp_path / "lights.usda")
    orders, images = [], []
    for _ in range(BUILDS):
        renderer = ShotRenderer(shot, RenderOptions(spp=4, progress=False))
        renderer._ensure_scene([1])
        handle = renderer._handle
        orders.append([_emitter_name(e) for e in handle.scene.emitters()])
        handle.set_frame(renderer.evaluate([1]), 0, 0)
        images.append(handle.render_beauty(SEED, renderer.shot.spp))
    expected = [light_key(i, light) for i, light in enumerate(renderer.shot.lights)]
    assert len(expected) == 1 + len(RECTS)
    for order in orders:
        assert order == expected
    lit = images[0][..., 3] > 0
    assert lit.sum() > 50 and images[0][lit, :3].mean() > 0.01, "the quad should be lit and in view"
    for image in images[1:]:
        np.testing.assert_array_equal(image, images[0])
