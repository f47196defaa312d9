"""Geometry outside the SkelRoot (pipeline/shot/props.py, the scene build and the frame loop):
a backdrop, animated props, a PointInstancer, instanceable references and what must not
render, checked by rendering (beauty, objectId and P layers) and against pxr where it
has the answer (``ComputeInstanceTransformsAtTime``); bad input is a ShotError."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from pxr import Gf, Usd, UsdGeom, Vt

from pipeline.render.frame_loop import RenderOptions, ShotRenderer
from pipeline.shot.data import ShotError
from pipeline.shot.reader import read_shot
from rig.transforms import from_usd_matrix
from shot_builders import add_point_instancer, add_quad, instanceable_asset, tiny_shot

FRAMES = (1, 3)
SIZE = dict(width=128, height=96, spp=4)
PEBBLES = [(-3.0, -2.3, 0.0), (-1.5, -2.3, 0.0), (0.0, -2.3, 0.0), (1.5, -2.3, 0.0)]
TURNS = [0.0, 30.0, 45.0, 0.0]  # degrees about +Z: the tiles keep facing the camera
SCALES = [(1, 1, 1), (1.5, 1.5, 1), (0.8, 0.8, 1), (1, 1, 1)]


def _quat_z(degrees: float) -> Gf.Quath:
    h = math.radians(degrees) / 2
    return Gf.Quath(math.cos(h), 0, 0, math.sin(h))


def set_shot(path: Path) -> Path:
    """tiny_shot (its character quad at x 1..3, rising 2 a frame) over frames 1-3, with a set."""
    tiny_shot(path, frames=FRAMES)
    stage = Usd.Stage.Open(str(path))
    add_quad(stage, "/Set/Backdrop", (0, 0, -3), 10, (0.5, 0.5, 0.5))
    slider = add_quad(stage, "/Set/Slider", (-2.5, 1.5, 0.5), 0.4, (0.1, 0.8, 0.1))
    op = UsdGeom.Xformable(slider).AddTranslateOp()
    op.Set(Gf.Vec3d(0, 0, 0), 1)
    op.Set(Gf.Vec3d(2, 0, 0), 3)
    flag = add_quad(stage, "/Set/Flag", (-2.5, -0.5, 0.5), 0.4, (0.8, 0.8, 0.1))
    points = np.array(flag.GetPointsAttr().Get())
    flag.GetPointsAttr().Set(Vt.Vec3fArray.FromNumpy(points.astype(np.float32)), 1)
    flag.GetPointsAttr().Set(Vt.Vec3fArray.FromNumpy((points + [0, 1, 0]).astype(np.float32)), 3)
    inst = add_point_instancer(stage, "/Set/Pebbles", PEBBLES, orientations=[_quat_z(a) for a in TURNS],
                               scales=SCALES, invisible_ids=[3])
    inst.GetPositionsAttr().Set(Vt.Vec3fArray([Gf.Vec3f(x + 0.5, y, z) for x, y, z in PEBBLES]), 3)
    inst.GetPositionsAttr().Set(Vt.Vec3fArray([Gf.Vec3f(*p) for p in PEBBLES]), 1)
    UsdGeom.Xformable(inst).AddTranslateOp().Set(Gf.Vec3d(0, 0, 0.5))
    asset = instanceable_asset(path.parent / "rock.usda")
    for name, x in (("RockA", -1.0), ("RockB", 0.5)):
        rock = UsdGeom.Xform.Define(stage, f"/Set/{name}")
        rock.GetPrim().GetReferences().AddReference(str(asset))
        rock.GetPrim().SetInstanceable(True)
        rock.AddTranslateOp().Set(Gf.Vec3d(x, 2.6, 0))
    UsdGeom.Imageable(add_quad(stage, "/Set/Hidden", (3.6, -2.5, 0.5), 0.3, (1, 1, 1))).MakeInvisible()
    guides = UsdGeom.Xform.Define(stage, "/Set/Guides")
    guides.CreatePurposeAttr(UsdGeom.Tokens.guide)
    add_quad(stage, "/Set/Guides/Geo", (3.6, 2.5, 0.5), 0.3, (1, 1, 1))
    add_quad(stage, "/Set/ProxyGeo", (3.6, 0.0, 0.5), 0.3, (1, 1, 1)).CreatePurposeAttr(UsdGeom.Tokens.proxy)
    add_quad(stage, "/Set/Off", (-3.6, 2.5, 0.5), 0.3, (1, 1, 1)).GetPrim().SetActive(False)
    blink = add_quad(stage, "/Set/Blink", (0.2, 0.0, 0.5), 0.3, (1, 0.5, 0.5))
    blink.CreateVisibilityAttr().Set(UsdGeom.Tokens.inherited, 1)
    blink.GetVisibilityAttr().Set(UsdGeom.Tokens.invisible, 3)
    stage.Save()
    return path


def render_frames(path: Path, frames=FRAMES, aovs=("objectId", "P")):
    """(renderer, {frame: (rgba, layers, {name: object id})}) of ``frames`` rendered in order."""
    renderer = ShotRenderer(path, RenderOptions(progress=False, **SIZE))
    renderer._ensure_scene(frames)
    handle, out = renderer._handle, {}
    for frame in frames:
        handle.set_frame(renderer.evaluate([frame]), 0, frame - renderer.shot.frame_start)
        rgba, layers = handle.render_layers(renderer.shot.seed + frame, aovs)
        out[frame] = (rgba, layers, {name: i for i, name in handle.object_names.items()})
    return renderer, out


@pytest.fixture(scope="module")
def rendered(tmp_path_factory):
    path = set_shot(tmp_path_factory.mktemp("props") / "set.usda")
    renderer, frames = render_frames(path)
    return path, renderer, frames


def _pixels(frame_data, name) -> np.ndarray:
    """(H, W) bool: the pixels whose objectId is the object ``name`` (none if it is not in the scene)."""
    _, layers, ids = frame_data
    return layers["objectId"][..., 0] == ids[name] if name in ids else np.zeros(layers["objectId"].shape[:2], bool)


def _mean_p(frame_data, name) -> np.ndarray:
    sel = _pixels(frame_data, name)
    assert sel.sum() > 4, f"{name} covers {sel.sum()} pixels"
    return frame_data[1]["P"][sel].mean(axis=0)


def test_a_backdrop_behind_the_face_renders(rendered):
    _, _, frames = rendered
    rgba, layers, ids = frames[1]
    backdrop, face = _pixels(frames[1], "/Set/Backdrop"), _pixels(frames[1], "/Char/Quad")
    assert face.sum() > 50 and backdrop.sum() > 0.5 * backdrop.size
    np.testing.assert_allclose(rgba[..., 3], 1.0, atol=1e-6)  # the backdrop fills the frame
    np.testing.assert_allclose(layers["P"][backdrop][:, 2], -3.0, atol=1e-4)
    assert (rgba[backdrop][:, :3] > 0.01).mean() > 0.8  # lit grey (but where the props shadow it)
    grey = rgba[backdrop][:, :3].mean(axis=0)
    assert abs(grey[0] - grey[2]) < 0.1 * grey.mean()
    # the face is in front of it: its pixels are the face's, at z = 0
    np.testing.assert_allclose(layers["P"][face][:, 2], 0.0, atol=1e-4)


def test_animated_props_move_the_expected_way(rendered):
    _, _, frames = rendered
    # A transform keyed +2 in x, time-sampled points +1 in y (stage units, world space).
    np.testing.assert_allclose(_mean_p(frames[3], "/Set/Slider") - _mean_p(frames[1], "/Set/Slider"),
                               [2, 0, 0], atol=0.08)
    np.testing.assert_allclose(_mean_p(frames[3], "/Set/Flag") - _mean_p(frames[1], "/Set/Flag"),
                               [0, 1, 0], atol=0.08)
    # in the image: the slider's pixel centroid moves right, the flag's up (rows decrease)
    col = [np.argwhere(_pixels(frames[f], "/Set/Slider"))[:, 1].mean() for f in FRAMES]
    row = [np.argwhere(_pixels(frames[f], "/Set/Flag"))[:, 0].mean() for f in FRAMES]
    assert col[1] - col[0] > 10 and row[1] - row[0] < -5
    # the static backdrop stays put: where both frames see it, the same plane within a pixel
    # (each frame's seed samples other points inside a pixel; a pixel is 0.084 units there)
    still = _pixels(frames[1], "/Set/Backdrop") & _pixels(frames[3], "/Set/Backdrop")
    np.testing.assert_allclose(frames[1][1]["P"][still], frames[3][1]["P"][still], atol=0.1)


def _pxr_instance_worlds(path: Path, t: float) -> np.ndarray:
    """(I, 4, 4) column-vector world transforms of the pebbles' Geo mesh, by pxr."""
    stage = Usd.Stage.Open(str(path))
    inst = UsdGeom.PointInstancer(stage.GetPrimAtPath("/Set/Pebbles"))
    xforms = inst.ComputeInstanceTransformsAtTime(t, t)
    cache = UsdGeom.XformCache(t)
    above = from_usd_matrix(cache.GetLocalToWorldTransform(inst.GetPrim()))
    below = from_usd_matrix(cache.ComputeRelativeTransform(stage.GetPrimAtPath("/Set/Pebbles/Protos/Tile/Geo"),
                                                           stage.GetPrimAtPath("/Set/Pebbles/Protos/Tile"))[0])
    return np.array([above @ from_usd_matrix(m) @ below for m in xforms])


def test_point_instances_land_where_pxr_says(rendered):
    path, renderer, frames = rendered
    props = {p.path: p for p in renderer.shot.props}
    for k, frame in enumerate(FRAMES):
        worlds = _pxr_instance_worlds(path, float(frame))
        for i in range(3):
            name = f"/Set/Pebbles[{i}]/Tile/Geo"
            prop = props[name]
            ours = prop.world_from_mesh[frame - FRAMES[0]] if prop.world_from_mesh is not None \
                else prop.topology.world_from_mesh
            np.testing.assert_allclose(ours, worlds[i], atol=1e-6)
            # rendered: the tile's pixels are centred on pxr's instance (the quad's centre is its origin)
            np.testing.assert_allclose(_mean_p(frames[frame], name), worlds[i][:3, 3], atol=0.06)
        scale = _pixels(frames[frame], "/Set/Pebbles[1]/Tile/Geo").sum() / \
            _pixels(frames[frame], "/Set/Pebbles[0]/Tile/Geo").sum()
        assert 1.5 ** 2 * 0.8 < scale < 1.5 ** 2 * 1.25, scale
    # invisibleIds [3]: that instance is not in the scene at all
    assert not any(p.startswith("/Set/Pebbles[3]") for p in props)
    assert not any("[3]" in n for n in frames[1][2])


def test_an_instanceable_reference_renders_with_its_material(rendered):
    path, _, frames = rendered
    stage = Usd.Stage.Open(str(path))
    assert stage.GetPrimAtPath("/Set/RockA").IsInstance() and stage.GetPrimAtPath("/Set/RockB").IsInstance()
    rgba = frames[1][0]
    for name, x in (("/Set/RockA/Geo", -1.0), ("/Set/RockB/Geo", 0.5)):
        np.testing.assert_allclose(_mean_p(frames[1], name), [x, 2.6, 0.0], atol=0.06)
        colour = rgba[_pixels(frames[1], name)][:, :3].mean(axis=0)
        assert colour[0] > 3 * colour[1] and colour[0] > 3 * colour[2], colour  # the asset's own red


def test_invisible_guide_proxy_and_inactive_prims_do_not_render(rendered):
    _, renderer, frames = rendered
    names = {p.path for p in renderer.shot.props}
    for gone in ("/Set/Hidden", "/Set/Guides/Geo", "/Set/ProxyGeo", "/Set/Off"):
        assert gone not in names and gone not in frames[1][2]
    # visibility keyed invisible at frame 3: seen at frame 1 only
    assert _pixels(frames[1], "/Set/Blink").sum() > 4
    assert _pixels(frames[3], "/Set/Blink").sum() == 0


def test_animated_props_compile_no_kernel_after_the_first_frame(rendered):
    from pipeline.bench import bench_render

    path, _, _ = rendered
    r = bench_render.measure(path, "1-3", "preview", width=48, height=36, spp=1)
    assert r["kernels_compiled_after_first"] == 0, r["new_kernels"]
    assert r["kernels_new_after_first"] == 0, r["new_kernels"]


def test_double_sided_backs_are_lit_one_sided_backs_are_black(tmp_path):
    """A quad seen from behind (leftHanded: its face turns away from the camera and the
    light, no normals authored): black unless doubleSided."""
    path = tiny_shot(tmp_path / "sides.usda", frames=(1, 1))
    stage = Usd.Stage.Open(str(path))
    for name, x, double in (("One", -2.5, False), ("Two", -0.5, True)):
        mesh = add_quad(stage, f"/Set/{name}", (x, 0, 1), 0.6, (0.8, 0.8, 0.8), double_sided=double)
        mesh.CreateOrientationAttr(UsdGeom.Tokens.leftHanded)  # the same points, facing -Z
        mesh.GetPrim().RemoveProperty("normals")
    stage.Save()
    _, frames = render_frames(path, (1,))
    rgba = frames[1][0]
    one, two = _pixels(frames[1], "/Set/One"), _pixels(frames[1], "/Set/Two")
    assert one.sum() > 10 and two.sum() > 10
    assert rgba[one][:, :3].max() < 1e-4 < rgba[two][:, :3].mean()


def _broken(tmp_path: Path, how: str) -> Path:
    path = tiny_shot(tmp_path / "bad.usda")
    stage = Usd.Stage.Open(str(path))
    if how.startswith("instancer"):
        inst = add_point_instancer(stage, "/Set/Pebbles", PEBBLES[:2])
        if how == "instancer_index":
            inst.GetProtoIndicesAttr().Set(Vt.IntArray([0, 4]))
        else:
            inst.GetPositionsAttr().Set(Vt.Vec3fArray([Gf.Vec3f(0, 0, 0)]))
        stage.Save()
        return path
    mesh = add_quad(stage, "/Set/Prop", (0, 0, 0), 1.0)
    if how == "nan":
        mesh.GetPointsAttr().Set(Vt.Vec3fArray([(0, 0, 0), (1, 0, 0), (1, float("nan"), 0), (0, 1, 0)]))
    elif how == "nan_later":
        mesh.GetPointsAttr().Set(Vt.Vec3fArray([(0, 0, 0), (1, 0, 0), (1, 1, 0), (0, 1, 0)]), 1)
        mesh.GetPointsAttr().Set(Vt.Vec3fArray([(0, 0, 0), (1, 0, 0), (1, 1, float("inf")), (0, 1, 0)]), 3)
    elif how == "index":
        mesh.GetFaceVertexIndicesAttr().Set(Vt.IntArray([0, 1, 2, 7]))
    elif how == "counts":
        mesh.GetFaceVertexCountsAttr().Set(Vt.IntArray([4, 3]))
    elif how == "singular":
        UsdGeom.Xformable(mesh).AddScaleOp().Set(Gf.Vec3f(1, 0, 1))
    stage.Save()
    return path


@pytest.mark.parametrize("how, prim, value", [
    ("nan", "/Set/Prop", r"non-finite value at element 2"),
    ("nan_later", "/Set/Prop", r"points at time code 2 has a non-finite value at element 2 \(\[1.0, 1.0, inf\]\)"),
    ("index", "/Set/Prop", r"faceVertexIndices has index 7, outside \[0, 4\)"),
    ("counts", "/Set/Prop", r"faceVertexCounts sums to 7 but faceVertexIndices has 4"),
    ("singular", "/Set/Prop", r"singular"),
    ("instancer_index", "/Set/Pebbles", r"protoIndices\[1\] = 4 at time code \S+ is outside the 1 prototypes"),
    ("instancer_count", "/Set/Pebbles", r"positions has 1 entries .* protoIndices has 2"),
])
def test_bad_geometry_is_a_shot_error_naming_file_prim_and_value(tmp_path, how, prim, value):
    path = _broken(tmp_path, how)
    with pytest.raises(ShotError, match=rf"bad\.usda: <?{prim}>?: .*{value}"):
        read_shot(path)


@pytest.mark.parametrize("schema, prim", [(UsdGeom.Sphere, "/Set/Ball"), (UsdGeom.Cube, "/Set/Backdrop")])
def test_other_gprims_outside_a_skelroot_are_warned_about(schema, prim, tmp_path):
    path = tiny_shot(tmp_path / "tiny.usda")
    stage = Usd.Stage.Open(str(path))
    schema.Define(stage, prim)
    stage.Save()
    kind = schema.__name__
    with pytest.warns(UserWarning, match=rf"{prim}: {kind} outside a SkelRoot is not rendered"):
        assert read_shot(path).props == ()


def test_a_shot_without_props_reads_none(tmp_path):
    assert read_shot(tiny_shot(tmp_path / "tiny.usda")).props == ()




def test_a_set_without_a_character_renders(tmp_path):
    """Props alone are a shot (a set, a lookdev plate); a shot with neither is an error."""
    path = tiny_shot(tmp_path / "set.usda", frames=(1, 2))
    stage = Usd.Stage.Open(str(path))
    stage.RemovePrim("/Char")
    add_quad(stage, "/Set/Backdrop", (0, 0, -3), 10, (0.5, 0.5, 0.5))
    stage.Save()
    renderer, frames = render_frames(path, (1, 2))
    assert renderer._rigs == [] and renderer.shot.characters == ()
    np.testing.assert_allclose(frames[2][0][..., 3], 1.0, atol=1e-6)
    assert (_pixels(frames[2], "/Set/Backdrop")).all()
    stage.RemovePrim("/Set")
    stage.Save()
    with pytest.raises(ShotError, match=r"set\.usda: /: nothing to render"):
        read_shot(path)
