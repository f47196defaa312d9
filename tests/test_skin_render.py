"""Skin texture sets in the renderer, tested by rendering: faceVarying UVs split into
Mitsuba vertices, the tangent-space convention of the normal maps in Mitsuba, and a
measured blush in the cheeks of a joyful frame's rendered albedo."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from pipeline.render.frame_loop import RenderOptions, ShotRenderer
from pipeline.scene.build import split_vertices
from rig.usd_import import load_character
from shading.materials import Material, skin_bsdf
from shading.uv_layout import face_corner_uvs, mitsuba_texcoords

REPO = Path(__file__).resolve().parents[1]
ICT = REPO / "scenes" / "assets" / "ict_face" / "ict_face.usdc"
EMOTIONS = REPO / "scenes" / "emotions.usda"
NEUTRAL_FRAME, JOY_FRAME = 1, 16  # scenes/make_emotions_shot.py: joy = 1 at 10..16, head still


def test_split_vertices_keep_every_corner_uv():
    mesh = load_character(ICT).meshes[0].topology
    faces = np.arange(mesh.num_faces)  # all groups: the UV charts meet at seams (face / back of head)
    point_ids, tris, st = split_vertices(mesh, faces)
    assert len(point_ids) == len(st) and tris.max() < len(point_ids)
    # every triangle corner's vertex carries that corner's own point and UV
    counts = np.asarray(mesh.face_vertex_counts, np.int64)
    starts = np.concatenate([[0], np.cumsum(counts)[:-1]])
    first = starts[faces[0]]  # face 0's fan: corners (0, 1, 2)
    corner_uv = face_corner_uvs(mesh)[[first, first + 1, first + 2]]
    corner_pt = mesh.face_vertex_indices[[first, first + 1, first + 2]]
    np.testing.assert_array_equal(point_ids[tris[0]], corner_pt)
    np.testing.assert_array_equal(st[tris[0]], corner_uv)
    # seams split: more vertices than points, but no duplicate (point, uv) pair
    assert len(point_ids) > len(np.unique(point_ids))
    assert len(np.unique(np.column_stack([point_ids, st]), axis=0)) == len(point_ids)


def _quad_brightness(tilt, light_dir):
    """A quad facing +z (u along +x, USD v along +y) with a constant normal map tilted by
    ``tilt`` (tangent space), lit by a directional light from ``light_dir``."""
    import mitsuba as mi

    from rig import backend

    mi.set_variant(backend.MITSUBA_VARIANT)
    n = np.asarray(tilt, np.float64) / np.linalg.norm(tilt)
    R = 4
    bsdf = skin_bsdf(Material("/quad"), mi.TensorXf(np.full((R, R, 3), 0.5, np.float32)),
                     mi.TensorXf(np.full((R, R, 1), 0.9, np.float32)),
                     mi.TensorXf(np.tile((0.5 * n + 0.5).astype(np.float32), (R, R, 1))))
    props = mi.Properties()
    props["bsdf"] = mi.load_dict(bsdf)
    mesh = mi.Mesh("quad", 4, 2, props, has_vertex_normals=False, has_vertex_texcoords=True)
    p = mi.traverse(mesh)
    p["vertex_positions"] = mi.Float(np.float32([-1, -1, 0, 1, -1, 0, 1, 1, 0, -1, 1, 0]))
    p["faces"] = mi.UInt32(np.uint32([0, 1, 2, 0, 2, 3]))
    p["vertex_texcoords"] = mi.Float(mitsuba_texcoords(np.array([[0, 0], [1, 0], [1, 1], [0, 1]], float)).ravel())
    p.update()
    scene = mi.load_dict({
        "type": "scene", "quad": mesh, "integrator": {"type": "direct"},
        "sensor": {"type": "perspective", "fov": 30,
                   "to_world": mi.ScalarTransform4f.look_at(origin=[0, 0, 5], target=[0, 0, 0], up=[0, 1, 0]),
                   "film": {"type": "hdrfilm", "width": 8, "height": 8, "rfilter": {"type": "box"}}},
        "sun": {"type": "directional", "direction": list(-np.asarray(light_dir, float)),
                "irradiance": {"type": "rgb", "value": 1.0}}})
    return float(np.array(mi.render(scene, spp=4))[..., 0].mean())


@pytest.mark.parametrize("tilt, towards, away", [
    ((0.5, 0, 1), (1, 0, 0.3), (-1, 0, 0.3)),   # x along +u
    ((0, 0.5, 1), (0, 1, 0.3), (0, -1, 0.3)),   # y along +v (USD's v, up; Mitsuba's texcoords flip it)
])
def test_normal_maps_tilt_the_way_the_maps_say(tilt, towards, away):
    lit, unlit = _quad_brightness(tilt, towards), _quad_brightness(tilt, away)
    assert lit > 1.5 * unlit + 0.01, (lit, unlit)


@pytest.fixture(scope="module")
def emotions_albedo():
    renderer = ShotRenderer(EMOTIONS, RenderOptions(width=96, height=96, spp=4, texture_resolution=256))
    renderer._ensure_scene()
    handle, rig = renderer._handle, renderer._rig
    geometry = rig.evaluate(np.array([NEUTRAL_FRAME, JOY_FRAME], np.float64), space="world")
    out = []
    for i, frame in enumerate((NEUTRAL_FRAME, JOY_FRAME)):
        handle.set_frame(geometry, i, frame - renderer.shot.frame_start)
        _, layers = handle.render_layers(seed=7, aovs=("albedo", "P", "materialId", "blush"))
        out.append(layers)
    world_from_mesh = rig.meshes[0].world_from_mesh
    return out, np.linalg.inv(world_from_mesh)


def _region(layers, mesh_from_world, box):
    """Pixels of the face material whose surface point (mesh space, cm) lies in ``box``."""
    P = layers["P"] @ mesh_from_world[:3, :3].T + mesh_from_world[:3, 3]
    x, y, z = P[..., 0], P[..., 1], P[..., 2]
    (xa, xb), (ya, yb), (za, zb) = box
    return (layers["materialId"][..., 0] == 1) & (np.abs(x) > xa) & (np.abs(x) < xb) & (y > ya) & (y < yb) \
        & (z > za) & (z < zb)


def test_joy_blushes_the_cheeks_in_the_rendered_albedo(emotions_albedo):
    (neutral, joy), mesh_from_world = emotions_albedo
    cheeks = (2.0, 6.0), (-1.5, 2.5), (7.0, 20.0)
    forehead = (0.0, 3.0), (6.5, 11.0), (6.0, 20.0)
    for name, box in (("cheeks", cheeks), ("forehead", forehead)):
        assert _region(neutral, mesh_from_world, box).sum() > 40, f"{name}: too few pixels to measure"
    c0, c1 = (_region(layers, mesh_from_world, cheeks) for layers in (neutral, joy))
    f0, f1 = (_region(layers, mesh_from_world, forehead) for layers in (neutral, joy))
    a0, a1 = neutral["albedo"][c0].mean(axis=0), joy["albedo"][c1].mean(axis=0)
    redness = lambda a: a[0] / a[1]  # noqa: E731  R/G rises as haemoglobin absorbs green
    print(f"cheek albedo neutral {a0.round(4)} joy {a1.round(4)}; R/G {redness(a0):.4f} -> {redness(a1):.4f}")
    assert redness(a1) > 1.03 * redness(a0)
    # more haemoglobin (shading.skin_spectral): green absorbed, red far less
    assert a1[1] < 0.97 * a0[1] and 1 - a1[0] / a0[0] < 0.5 * (1 - a1[1] / a0[1])
    # the forehead changes far less: joy's blush is on the cheeks; only the shot's fading
    # whole-face flush (0.13 at frame 16, 0.6 of it on the forehead) reaches it
    b0, b1 = neutral["albedo"][f0].mean(axis=0), joy["albedo"][f1].mean(axis=0)
    assert abs(redness(b1) / redness(b0) - 1.0) < 0.25 * (redness(a1) / redness(a0) - 1.0)
    # the screen-space blush layer agrees: on the cheeks in joy, nowhere in neutral
    assert neutral["blush"].max() == 0.0 and joy["blush"][..., 0][c1].mean() > 0.15


def test_a_skin_albedo_from_a_texture_file_replaces_the_procedural_one(tmp_path):
    """An asset that provides the skin's albedo as a file: the file is the base map (blush
    and wrinkle still blend into it), not the procedural one."""
    import OpenImageIO as oiio
    from pxr import Sdf, Usd, UsdShade

    colour8 = (60, 120, 200)
    png = tmp_path / "albedo.png"
    out = oiio.ImageOutput.create(str(png))
    assert out.open(str(png), oiio.ImageSpec(16, 16, 3, "uint8"))
    assert out.write_image(np.full((16, 16, 3), colour8, np.uint8)) and out.close()
    stage = Usd.Stage.CreateNew(str(tmp_path / "textured.usda"))
    src = Usd.Stage.Open(str(EMOTIONS))
    for key in ("startTimeCode", "endTimeCode", "framesPerSecond", "upAxis", "metersPerUnit",
                "renderSettingsPrimPath"):
        stage.SetMetadata(key, src.GetMetadata(key))
    stage.GetRootLayer().subLayerPaths.append(str(EMOTIONS))
    looks = "/Shot/Character/Looks/M_Face"
    surface = UsdShade.Shader(stage.OverridePrim(f"{looks}/PreviewSurface"))
    tex = UsdShade.Shader.Define(stage, f"{looks}/AlbedoFile")
    tex.CreateIdAttr("UsdUVTexture")
    tex.CreateInput("file", Sdf.ValueTypeNames.Asset).Set(png.name)
    tex.CreateOutput("rgb", Sdf.ValueTypeNames.Float3)
    surface.CreateInput("diffuseColor", Sdf.ValueTypeNames.Color3f).ConnectToSource(tex.ConnectableAPI(), "rgb")
    stage.GetRootLayer().Save()

    renderer = ShotRenderer(tmp_path / "textured.usda", RenderOptions(width=64, height=64, spp=2, texture_resolution=64))
    renderer._ensure_scene()
    face = next(p for p in renderer._handle.parts if p.name == "M_Face")
    assert face.skin is not None and face.skin.from_files == ["albedo"]
    geometry = renderer._rig.evaluate(np.array([NEUTRAL_FRAME], np.float64), space="world")
    renderer._handle.set_frame(geometry, 0, 0)
    _, layers = renderer._handle.render_layers(seed=1, aovs=("albedo", "materialId"))
    on_face = layers["materialId"][..., 0] == 1
    want = ((np.asarray(colour8) / 255 + 0.055) / 1.055) ** 2.4  # sRGB decoding of the file
    np.testing.assert_allclose(np.median(layers["albedo"][on_face], axis=0), want, rtol=0.02)


def test_joy_blushes_the_final_skin_volume():
    """At final quality the blush also colours the skin's scattering volume
    (shading.skin_volume): under the cheeks its single-scattering albedo loses green
    in joy; under the forehead it stays."""
    renderer = ShotRenderer(EMOTIONS, RenderOptions(width=16, height=16, spp=1, quality="final",
                                                    texture_resolution=256))
    renderer._ensure_scene()
    handle, rig = renderer._handle, renderer._rig
    (volume,) = handle.volumes  # one skin tone: face and back of the head share it
    geometry = rig.evaluate(np.array([NEUTRAL_FRAME, JOY_FRAME], np.float64), space="world")
    rest = rig.meshes[0].rest_points  # mesh space, cm

    def ids(box):
        (xa, xb), (ya, yb), (za, zb) = box
        x, y, z = rest.T
        return np.flatnonzero((np.abs(x) > xa) & (np.abs(x) < xb) & (y > ya) & (y < yb) & (z > za) & (z < zb))

    regions = {"cheeks": ids(((2.0, 6.0), (-1.5, 2.5), (7.0, 20.0))),  # the boxes of the albedo test above
               "forehead": ids(((0.0, 3.0), (6.5, 11.0), (6.0, 20.0)))}
    albedo = {}
    for i, frame in enumerate((NEUTRAL_FRAME, JOY_FRAME)):
        handle.set_frame(geometry, i, frame - renderer.shot.frame_start)
        grid, lo, inv = (handle.params[k] for k in volume.keys)
        grid = grid.numpy()
        R = grid.shape[0]
        points = geometry[0].points.numpy()[i]
        normals = geometry[0].normals.numpy()[i]
        for name, pid in regions.items():
            under = points[pid] - 0.3 * normals[pid]  # 3 mm into the skin
            v = np.clip(np.floor((under - np.asarray(lo).ravel()) * float(np.asarray(inv).ravel()[0]) * R), 0, R - 1)
            v = v.astype(int)
            albedo[name, frame] = grid[v[:, 2], v[:, 1], v[:, 0]].mean(axis=0)
    c0, c1 = albedo["cheeks", NEUTRAL_FRAME], albedo["cheeks", JOY_FRAME]
    f0, f1 = albedo["forehead", NEUTRAL_FRAME], albedo["forehead", JOY_FRAME]
    print(f"volume albedo under the cheeks: neutral {c0.round(4)} joy {c1.round(4)}")
    assert len(regions["cheeks"]) > 50 and len(regions["forehead"]) > 50
    assert c1[1] < c0[1] - 0.01 and abs(c1[0] - c0[0]) < 0.5 * abs(c1[1] - c0[1])  # green absorbed, red far less
    assert np.abs(f1 - f0).max() < 0.3 * (c0[1] - c1[1])  # the forehead changes far less
