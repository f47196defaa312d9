"""Hair in the data layers and Cryptomatte (pipeline/scene/handle.py: the curve shapes are in the id
tables beside the meshes): one vertical strand at z = STRAND_Z, in front of tiny_shot's quad (the plane
z = 0, its centre on the view axis), rendered 48 × 48; the strand's pixels are found geometrically (the
two centre columns, rows inside the quad's), not from the layers under test."""

from __future__ import annotations

import numpy as np
import pytest
from pxr import Usd, UsdGeom, Vt

from pipeline.render.frame_loop import RenderOptions, ShotRenderer
from pipeline.scene import cryptomatte
from shot_builders import tiny_shot

STRAND = "/Hair/Strand"
STRAND_Z, RADIUS = 1.5, 0.2
CAMERA_Z = 12.0  # tiny_shot's camera, looking down -z
AOVS = ("objectId", "materialId", "Z", "P", "N", "uv", "CryptoObject", "CryptoMaterial")


@pytest.fixture(scope="module")
def rendered(tmp_path_factory):
    """(handle, rgba, layers, strand pixels (H, W) bool, plane-only pixels (H, W) bool)."""
    path = tiny_shot(tmp_path_factory.mktemp("hair_aovs") / "shot.usda", quad_x=0.0, rise=0.0)
    stage = Usd.Stage.Open(str(path))
    c = UsdGeom.BasisCurves.Define(stage, STRAND)
    c.CreateTypeAttr("linear")
    c.CreateCurveVertexCountsAttr(Vt.IntArray([2]))
    c.CreatePointsAttr(Vt.Vec3fArray([(0.0, -2.0, STRAND_Z), (0.0, 2.0, STRAND_Z)]))
    c.CreateWidthsAttr(Vt.FloatArray([2 * RADIUS]))
    c.SetWidthsInterpolation("constant")
    stage.Save()
    renderer = ShotRenderer(path, RenderOptions(width=48, height=48, spp=4, progress=False))
    renderer._ensure_scene([1])
    handle = renderer._handle
    handle.set_frame(renderer.evaluate([1]), 0, 0)
    rgba, layers = handle.render_layers(1, AOVS)
    strand = np.zeros((48, 48), bool)
    strand[20:29, 23:25] = True  # pixel centres within 0.08 of x = 0, rows inside the quad's (18.4-29.6)
    plane = np.zeros((48, 48), bool)
    plane[20:29, 19:22] = True  # the quad alone (cols 18.4-29.6), left of the strand (cols 22.7-25.3)
    return handle, rgba, layers, strand, plane


def test_the_strand_carries_its_own_object_and_material_ids(rendered):
    handle, _, layers, strand, plane = rendered
    objects = {name: i for i, name in handle.object_names.items()}
    materials = {name: i for i, name in handle.material_names.items()}
    assert STRAND in objects and f"{STRAND}:hair" in materials
    assert (layers["objectId"][strand, 0] == objects[STRAND]).all()
    assert (layers["objectId"][plane, 0] == objects["/Char/Quad"]).all()
    assert (layers["materialId"][strand, 0] == materials[f"{STRAND}:hair"]).all()


def test_the_strands_cryptomatte_names_cover_its_pixels(rendered):
    handle, rgba, layers, strand, plane = rendered
    for typename, name in (("CryptoObject", STRAND), ("CryptoMaterial", f"{STRAND}:hair")):
        assert name in handle.crypto_header(typename)[f"cryptomatte/{cryptomatte.layer_key(typename)}/manifest"]
        matte = cryptomatte.matte(layers, typename, name)
        assert matte[strand].min() > 0.99
        assert matte[plane].max() == 0.0
    quad = cryptomatte.matte(layers, "CryptoObject", "/Char/Quad")
    np.testing.assert_allclose(quad[plane], 1.0)
    np.testing.assert_allclose((quad + cryptomatte.matte(layers, "CryptoObject", STRAND))[strand], rgba[strand, 3])


def test_z_p_n_and_uv_read_the_strand(rendered):
    """Z is the strand's depth (its front half: CAMERA_Z − STRAND_Z − RADIUS .. CAMERA_Z − STRAND_Z), P
    lies on it, N faces the camera, and uv is the curve's own (u along it, rising with height)."""
    _, _, layers, strand, plane = rendered
    z = layers["Z"][strand, 0]
    assert z.min() >= CAMERA_Z - STRAND_Z - RADIUS - 1e-3 and z.max() <= CAMERA_Z - STRAND_Z + 1e-3, z
    np.testing.assert_allclose(layers["Z"][plane, 0], CAMERA_Z, rtol=1e-5)
    p = layers["P"][strand]
    np.testing.assert_allclose(np.hypot(p[:, 0], p[:, 2] - STRAND_Z), RADIUS, atol=2e-3)  # on its surface
    assert (layers["N"][strand, 2] > 0.5).all()
    u, v = layers["uv"][14:34, 23].T  # rows 14-33: the strand's middle half (it spans rows 11.3-36.7)
    np.testing.assert_allclose(u, (2.0 - (np.arange(14, 34) + 0.5 - 24) / 24 * 3.78) / 4.0, atol=0.04)  # y -> u
    assert ((v > 0) & (v < 1)).all()
