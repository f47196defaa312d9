"""USD -> Mitsuba for the camera, the lights and the render products.

Shots are ``tiny_shot`` (a 2×2 quad at x = 2 facing +Z, a camera at z = 12
looking down -Z) edited with pxr. Parameter checks read ``Shot`` and the
Mitsuba dicts; the conventions that only a picture proves (depth of field,
dome orientation, per-frame light moves) are checked by tiny renders
(≤ 64×64, ≤ 16 spp).
"""

from __future__ import annotations

import contextlib
import math
import warnings

import numpy as np
import pytest
from pxr import Gf, Sdf, Usd, UsdGeom, UsdLux, UsdRender

from pipeline.output import image_io
from pipeline.scene.sensor import MITSUBA_FROM_USD_CAMERA, camera_updates, sensor_dict
from pipeline.scene.emitters import emitted_rgb, emitter_dicts, light_key, light_updates, procedural_sky, world_area
from pipeline.render.frame_loop import RenderOptions, render_shot
from pipeline.shot.data import DEFAULT_AOVS, ShotError
from pipeline.shot.reader import read_shot
from pipeline.shot.settings import format_product
from rig import backend
from shot_builders import tiny_shot


@contextlib.contextmanager
def edit(path):
    """The stage at ``path``, saved on exit."""
    stage = Usd.Stage.Open(str(path))
    yield stage
    stage.Save()


def _remove_sun(stage):
    stage.RemovePrim("/Sun")


def _read(path):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return read_shot(path)


def _mi():
    import mitsuba as mi

    mi.set_variant(backend.MITSUBA_VARIANT)
    return mi


def _render(path, tmp_path, name, frames=(1, 1), **opts):
    """RGBA of each frame rendered through the whole pipeline."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        results = render_shot(path, tmp_path / name, RenderOptions(frames=frames, progress=False, preview=False,
                                                                  force=True, **opts))
    return [image_io.read_exr_layers(r.path)[0].astype(np.float64) for r in results]


def _lit(rgba) -> float:
    """Mean RGB over the covered pixels."""
    return float(rgba[..., :3][rgba[..., 3] > 0.5].mean())


# --- camera ---------------------------------------------------------------------------------------------------


def _dof_shot(path, f_stop=4.0, focus=6.0):
    tiny_shot(path)
    with edit(path) as stage:
        cam = UsdGeom.Camera(stage.GetPrimAtPath("/Cam"))
        cam.CreateFStopAttr(f_stop)
        cam.CreateFocusDistanceAttr(focus)
    return path


def test_thin_lens_parameters_from_usd_units(tmp_path):
    """focalLength 50 tenths of a unit (= 5 units), fStop 4: pupil radius 5 / 8."""
    shot = read_shot(_dof_shot(tmp_path / "dof.usda", f_stop=4.0, focus=6.0))
    sensor = sensor_dict(shot)
    assert sensor["type"] == "thinlens"
    assert sensor["aperture_radius"] == pytest.approx(5.0 / (2 * 4.0))
    assert sensor["focus_distance"] == pytest.approx(6.0)
    assert sensor["fov"] == pytest.approx(math.degrees(2 * math.atan(18.0 / 50.0)))
    assert "film" not in sensor and "sampler" not in sensor
    np.testing.assert_allclose(np.array(sensor["to_world"].matrix),
                               shot.camera.world_from_camera[0] @ MITSUBA_FROM_USD_CAMERA, atol=1e-6)
    # Static lens: only to_world is a per-frame value.
    assert set(camera_updates(shot, 2)) == {"sensor.to_world"}


def test_pinhole_without_fstop_and_focus_warning(tmp_path):
    assert sensor_dict(read_shot(tiny_shot(tmp_path / "pin.usda")))["type"] == "perspective"
    path = _dof_shot(tmp_path / "nofocus.usda", f_stop=2.0, focus=0.0)
    with pytest.warns(UserWarning, match=r"nofocus\.usda: /Cam: fStop is set but focusDistance is 0"):
        shot = read_shot(path)
    assert sensor_dict(shot)["type"] == "perspective"


def test_negative_fstop_is_an_error(tmp_path):
    with pytest.raises(ShotError, match=r"bad\.usda: /Cam: fStop = -1 at frame 1 must be 0"):
        read_shot(_dof_shot(tmp_path / "bad.usda", f_stop=-1.0))


def test_animated_lens_gives_per_frame_keys_that_mitsuba_knows(tmp_path):
    path = _dof_shot(tmp_path / "zoom.usda")
    with edit(path) as stage:
        cam = UsdGeom.Camera(stage.GetPrimAtPath("/Cam"))
        for f, focal in ((1, 50.0), (3, 100.0)):
            cam.GetFocalLengthAttr().Set(focal, f)
        for f, focus in ((1, 6.0), (3, 10.0)):
            cam.GetFocusDistanceAttr().Set(focus, f)
    shot = read_shot(path)
    first, last = camera_updates(shot, 0), camera_updates(shot, 2)
    assert set(last) == {"sensor.to_world", "sensor.x_fov", "sensor.focus_distance", "sensor.aperture_radius"}
    assert last["sensor.x_fov"] == pytest.approx(math.degrees(2 * math.atan(18.0 / 100.0)))
    assert last["sensor.focus_distance"] == pytest.approx(10.0)
    assert last["sensor.aperture_radius"] == pytest.approx(10.0 / 8.0)  # 100 tenths / (2 · 4)
    assert first["sensor.x_fov"] == pytest.approx(sensor_dict(shot)["fov"])
    # The key names are the ones mi.traverse gives in this Mitsuba release.
    mi = _mi()
    scene = mi.load_dict({"type": "scene", "sensor": dict(sensor_dict(shot), film={"type": "hdrfilm", "width": 8,
                                                                                    "height": 8})})
    assert set(last) <= set(mi.traverse(scene).keys())


def test_depth_of_field_blurs_an_out_of_focus_edge(tmp_path):
    """Focus at 6 units, the quad at 12: its edges spread over several pixels
    (blur disc ≈ 1.25 units ≈ 9 px at 64 px), a pinhole keeps them to ~1 px."""
    opts = dict(width=64, height=64, spp=16)
    (pinhole,) = _render(tiny_shot(tmp_path / "pin.usda"), tmp_path, "pin", **opts)
    (dof,) = _render(_dof_shot(tmp_path / "dof.usda", f_stop=4.0, focus=6.0), tmp_path, "dof", **opts)

    def partial(rgba):
        return int(np.count_nonzero((rgba[..., 3] > 0.05) & (rgba[..., 3] < 0.95)))

    assert partial(dof) > 3 * partial(pinhole), (partial(dof), partial(pinhole))
    # Blur moves coverage around, it does not remove it (10 %: 16 spp noise on a small quad).
    assert dof[..., 3].sum() == pytest.approx(pinhole[..., 3].sum(), rel=0.1)


# --- lights ---------------------------------------------------------------------------------------------------


def _light_stage(path):
    """tiny_shot with one light of every kind, transformed and sized."""
    tiny_shot(path)
    with edit(path) as stage:
        sun = UsdLux.DistantLight(stage.GetPrimAtPath("/Sun"))
        UsdGeom.Xformable(sun).AddRotateXOp().Set(-90.0)  # -Z onto -Y: shining straight down
        sphere = UsdLux.SphereLight.Define(stage, "/L/Sphere")
        sphere.CreateRadiusAttr(0.5)
        sphere.CreateIntensityAttr(3.0)
        UsdGeom.Xformable(sphere).AddTranslateOp().Set(Gf.Vec3d(1, 2, 3))
        point = UsdLux.SphereLight.Define(stage, "/L/Point")
        point.CreateRadiusAttr(0.5)
        point.CreateTreatAsPointAttr(True)
        UsdGeom.Xformable(point).AddTranslateOp().Set(Gf.Vec3d(-1, 2, 3))
        spot = UsdLux.SphereLight.Define(stage, "/L/Spot")
        spot.CreateRadiusAttr(0.5)
        shaping = UsdLux.ShapingAPI.Apply(spot.GetPrim())
        shaping.CreateShapingConeAngleAttr(30.0)
        shaping.CreateShapingConeSoftnessAttr(0.5)
        UsdGeom.Xformable(spot).AddTranslateOp().Set(Gf.Vec3d(0, 0, 5))
        rect = UsdLux.RectLight.Define(stage, "/L/Rect")
        rect.CreateWidthAttr(2.0)
        rect.CreateHeightAttr(4.0)
        rect.CreateColorAttr(Gf.Vec3f(1.0, 0.5, 0.25))
        xf = UsdGeom.Xformable(rect)
        xf.AddTranslateOp().Set(Gf.Vec3d(0, 0, 6))
        xf.AddScaleOp().Set(Gf.Vec3f(2, 2, 2))
        disk = UsdLux.DiskLight.Define(stage, "/L/Disk")
        disk.CreateRadiusAttr(0.5)
        disk.CreateNormalizeAttr(True)
        UsdGeom.Xformable(disk).AddTranslateOp().Set(Gf.Vec3d(3, 0, 4))
        cyl = UsdLux.CylinderLight.Define(stage, "/L/Tube")
        cyl.CreateRadiusAttr(0.25)
        cyl.CreateLengthAttr(3.0)
        UsdGeom.Xformable(cyl).AddTranslateOp().Set(Gf.Vec3d(0, 4, 0))
        UsdLux.DomeLight.Define(stage, "/L/Dome").CreateIntensityAttr(0.5)
    return path


def _by_path(shot):
    return {light.path: (light_key(i, light), light) for i, light in enumerate(shot.lights)}


def _matrix(d):
    return np.array(d["to_world"].matrix, dtype=np.float64)


def _apply(m, p):
    return (m @ np.append(p, 1.0))[:3]


def test_every_light_kind_becomes_the_right_emitter(tmp_path):
    shot = read_shot(_light_stage(tmp_path / "lights.usda"))
    emitters = emitter_dicts(shot)
    lights = _by_path(shot)
    kinds = {path: emitters[key]["type"] for path, (key, _) in lights.items()}
    assert kinds == {"/Sun": "directional", "/L/Sphere": "sphere", "/L/Point": "point", "/L/Spot": "spot",
                     "/L/Rect": "rectangle", "/L/Disk": "disk", "/L/Tube": "cylinder", "/L/Dome": "envmap"}

    def emitter(path):
        return emitters[lights[path][0]]

    # DistantLight rotated -90° about X shines down -Y; Mitsuba's travels along its local +Z.
    np.testing.assert_allclose(_apply(_matrix(emitter("/Sun")), [0, 0, 1]) - _apply(_matrix(emitter("/Sun")), [0, 0, 0]),
                               [0, -1, 0], atol=1e-6)
    # Sphere: centre and radius; radiance = colour · intensity.
    sphere = _matrix(emitter("/L/Sphere"))
    np.testing.assert_allclose(_apply(sphere, [0, 0, 0]), [1, 2, 3], atol=1e-6)
    np.testing.assert_allclose(np.linalg.norm(sphere[:3, 0]), 0.5, atol=1e-6)
    assert emitter("/L/Sphere")["emitter"]["radiance"]["value"] == pytest.approx([3, 3, 3])
    # treatAsPoint: a point with the sphere's power, intensity L · π r².
    assert emitter("/L/Point")["position"] == pytest.approx([-1, 2, 3])
    assert emitter("/L/Point")["intensity"]["value"] == pytest.approx([math.pi * 0.25] * 3)
    # Cone: a spot down -Z, cutoff = cone angle, beam = cone · (1 - softness).
    spot = emitter("/L/Spot")
    assert (spot["cutoff_angle"], spot["beam_width"]) == pytest.approx((30.0, 15.0))
    np.testing.assert_allclose(_matrix(spot)[:3, 2], [0, 0, -1], atol=1e-6)
    # Rect: 2 × 4 scaled by 2 -> corners at (±2, ±4), 6 up, emitting towards -Z.
    rect = _matrix(emitter("/L/Rect"))
    corners = sorted(tuple(np.round(_apply(rect, [x, y, 0]), 6)) for x in (-1, 1) for y in (-1, 1))
    assert corners == [(-2, -4, 6), (-2, 4, 6), (2, -4, 6), (2, 4, 6)]
    normal = rect[:3, :3] @ [0, 0, 1]
    assert normal[2] < 0  # Mitsuba's shape normal (+Z local) is the UsdLux emitting side (-Z)
    assert emitter("/L/Rect")["emitter"]["radiance"]["value"] == pytest.approx([1.0, 0.5, 0.25])
    # Cylinder: along X, centred, length 3, radius 0.25.
    tube = _matrix(emitter("/L/Tube"))
    np.testing.assert_allclose(_apply(tube, [0, 0, 0]), [-1.5, 4, 0], atol=1e-6)
    np.testing.assert_allclose(_apply(tube, [0, 0, 1]), [1.5, 4, 0], atol=1e-6)
    np.testing.assert_allclose(np.linalg.norm(tube[:3, 0]), 0.25, atol=1e-6)
    # Normalized disk: radiance divided by its area π r².
    assert emitter("/L/Disk")["emitter"]["radiance"]["value"] == pytest.approx([1 / (math.pi * 0.25)] * 3)
    # Mitsuba takes them all in one scene.
    mi = _mi()
    mi.load_dict({"type": "scene", **emitters})


def test_normalize_divides_by_the_world_space_area(tmp_path):
    """Turning inputs:normalize on divides radiance by the emitting area, the
    transform's scale included (the rect is 2×4 scaled by 2: 32 units²)."""
    path = _light_stage(tmp_path / "lights.usda")
    plain = _by_path(read_shot(path))
    with edit(path) as stage:
        for name in ("Rect", "Sphere", "Tube"):
            UsdLux.LightAPI(stage.GetPrimAtPath(f"/L/{name}")).CreateNormalizeAttr(True)
    normal = _by_path(read_shot(path))
    for name, area in (("Rect", 2 * 4 * 2 * 2), ("Sphere", 4 * math.pi * 0.5 ** 2), ("Tube", 2 * math.pi * 0.25 * 3)):
        light = normal[f"/L/{name}"][1]
        assert world_area(light) == pytest.approx(area)
        np.testing.assert_allclose(emitted_rgb(light) * area, emitted_rgb(plain[f"/L/{name}"][1]), rtol=1e-9)


def test_unsupported_light_controls_are_warned_naming_the_prim(tmp_path):
    path = tiny_shot(tmp_path / "odd.usda")
    with edit(path) as stage:
        UsdLux.DistantLight(stage.GetPrimAtPath("/Sun")).CreateAngleAttr(5.0)
        rect = UsdLux.RectLight.Define(stage, "/L/Rect")
        rect.CreateTextureFileAttr(Sdf.AssetPath("gobo.png"))
        rect.CreateDiffuseAttr(0.5)
        UsdLux.ShapingAPI.Apply(rect.GetPrim()).CreateShapingConeAngleAttr(20.0)
        UsdLux.PortalLight.Define(stage, "/L/Portal")
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        read_shot(path)
    text = "\n".join(str(w.message) for w in caught)
    assert "odd.usda: /Sun: inputs:angle = 5.0° is rendered as 0" in text
    assert "/L/Rect: RectLight texture 'gobo.png' is not supported" in text
    assert "/L/Rect: inputs:diffuse = 0.5" in text
    assert "/L/Rect: a ShapingAPI cone (20.0°) is only rendered on SphereLights" in text
    assert "/L/Portal: light type 'PortalLight' is not supported; skipped" in text


def test_every_per_frame_write_is_a_mitsuba_parameter(tmp_path):
    """Every light kind spinning and the lens zooming and refocusing: the
    update keys are mi.traverse keys, and frames 1 -> 3 render through
    SceneHandle.set_frame without a failed frame."""
    path = _light_stage(tmp_path / "spin.usda")
    with edit(path) as stage:
        for prim in stage.Traverse():
            if prim.HasAPI(UsdLux.LightAPI):
                op = UsdGeom.Xformable(prim).AddRotateYOp(opSuffix="spin")
                op.Set(0.0, 1)
                op.Set(30.0, 3)
        cam = UsdGeom.Camera(stage.GetPrimAtPath("/Cam"))
        cam.CreateFStopAttr(8.0)
        for f, focal, focus in ((1, 50.0, 12.0), (3, 70.0, 10.0)):
            cam.CreateFocalLengthAttr().Set(focal, f)
            cam.CreateFocusDistanceAttr().Set(focus, f)
    shot = _read(path)
    updates = light_updates(shot, 2)
    assert len(updates) == len(shot.lights) == 8
    mi = _mi()
    scene = mi.load_dict({"type": "scene", "sensor": dict(sensor_dict(shot), film={"type": "hdrfilm", "width": 8,
                                                                                    "height": 8}),
                          **emitter_dicts(shot)})
    assert set(updates) | set(camera_updates(shot, 2)) <= set(mi.traverse(scene).keys())
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        results = render_shot(path, tmp_path / "out", RenderOptions(frames=(1, 3), width=16, height=16, spp=1,
                                                                    progress=False, preview=False))
    assert [r.ok for r in results] == [True, True], [r.error for r in results]


def _moving_light_shot(path, treat_as_point, static_at=None):
    """The quad lit by one sphere light sweeping from x = -6 to x = +6 at z = 4
    (or standing at ``static_at``)."""
    tiny_shot(path, rise=0.0)
    with edit(path) as stage:
        _remove_sun(stage)
        light = UsdLux.SphereLight.Define(stage, "/Bulb")
        light.CreateRadiusAttr(0.5)
        light.CreateIntensityAttr(40.0)
        light.CreateTreatAsPointAttr(treat_as_point)
        op = UsdGeom.Xformable(light).AddTranslateOp()
        if static_at is None:
            for f, x in ((1, -6.0), (2, 0.0), (3, 6.0)):
                op.Set(Gf.Vec3d(x, 0, 4), f)
        else:
            op.Set(Gf.Vec3d(*static_at))
    return path


@pytest.mark.parametrize("treat_as_point,key", [(False, "to_world"), (True, "position")])
def test_animated_light_moves_through_traverse(tmp_path, treat_as_point, key):
    """Frame 3 of the sweep, reached by per-frame writes from frame 1, renders
    exactly like a shot whose light stands at the frame-3 place."""
    path = _moving_light_shot(tmp_path / "sweep.usda", treat_as_point)
    shot = _read(path)
    (bulb,) = shot.lights
    assert bulb.world_from_light.shape == (3, 4, 4) and bulb.animated
    updates = light_updates(shot, 2)
    assert list(updates) == [f"{light_key(0, bulb)}.{key}"]
    (value,) = updates.values()
    np.testing.assert_allclose(value if key == "position" else value[:3, 3], [6, 0, 4])
    assert light_updates(_read(tiny_shot(tmp_path / "still.usda")), 2) == {}

    opts = dict(width=32, height=24, spp=4)
    sweep = _render(path, tmp_path, "sweep", frames=(1, 3), **opts)
    still = _render(_moving_light_shot(tmp_path / "still3.usda", treat_as_point, (6, 0, 4)), tmp_path, "still",
                    frames=(3, 3), **opts)[0]
    assert abs(_lit(sweep[0]) - _lit(sweep[1])) > 0.1 * _lit(sweep[1])  # frames 1 and 3: the light did move
    np.testing.assert_allclose(sweep[1], still, atol=2e-3)  # half-float EXR rounding


# --- dome -----------------------------------------------------------------------------------------------------


def _latlong(path, bright):
    """A 64×32 latlong EXR, 4.0 where ``bright(direction)`` holds, 0.02 elsewhere,
    laid out by OpenEXR's convention (u = 0 at longitude +π, centre at +Z)."""
    h, w = 32, 64
    v, u = np.meshgrid((np.arange(h) + 0.5) / h, (np.arange(w) + 0.5) / w, indexing="ij")
    lat, lon = math.pi * (0.5 - v), math.pi * (1.0 - 2.0 * u)
    dirs = np.stack([np.cos(lat) * np.sin(lon), np.sin(lat), np.cos(lat) * np.cos(lon)], axis=-1)
    img = np.where(bright(dirs)[..., None], 4.0, 0.02) * np.ones(3)
    image_io.write_exr(path, np.concatenate([img, np.ones((h, w, 1))], axis=-1).astype(np.float32), {})
    return path


def _dome_shot(path, texture, rotate_y=0.0, fmt=None):
    tiny_shot(path)
    with edit(path) as stage:
        _remove_sun(stage)
        dome = UsdLux.DomeLight.Define(stage, "/Dome")
        if texture is not None:
            dome.CreateTextureFileAttr(Sdf.AssetPath(str(texture)))
        if fmt:
            dome.CreateTextureFormatAttr(fmt)
        if rotate_y:
            UsdGeom.Xformable(dome).AddRotateYOp().Set(rotate_y)
    return path


@pytest.mark.parametrize("hemisphere,rotate_y,lit", [
    ("+Z", 0.0, True),     # the image centre faces +Z: the quad's front
    ("+Z", 180.0, False),  # turned away
    ("+X", -90.0, True),   # local +X turned onto +Z (catches a mirrored longitude)
    ("+X", 90.0, False),   # local +X turned onto -Z
])
def test_dome_orientation_lights_the_expected_side(tmp_path, hemisphere, rotate_y, lit):
    axis = {"+Z": 2, "+X": 0}[hemisphere]
    tex = _latlong(tmp_path / "env.exr", lambda d: d[..., axis] > 0)
    (rgba,) = _render(_dome_shot(tmp_path / "dome.usda", tex, rotate_y), tmp_path, "dome", width=32, height=24,
                      spp=4)
    # Facing the bright half a diffuse quad gets ~4·albedo; facing away ~0.02·albedo + a thin rim.
    level = _lit(rgba)
    assert (level > 0.5) if lit else (level < 0.15), level


def test_dome_texture_errors_name_the_file_and_prim(tmp_path):
    with pytest.raises(ShotError, match=r"a\.usda: /Dome: inputs:texture:file 'nowhere\.exr' not found"):
        read_shot(_dome_shot(tmp_path / "a.usda", "nowhere.exr"))
    tex = _latlong(tmp_path / "env.exr", lambda d: d[..., 1] > 0)
    with pytest.raises(ShotError, match=r"b\.usda: /Dome: inputs:texture:format 'angular' is not supported "
                                        r"\(supported: automatic, latlong\)"):
        read_shot(_dome_shot(tmp_path / "b.usda", tex, fmt="angular"))
    square = tmp_path / "square.exr"
    image_io.write_exr(square, np.ones((16, 16, 4), np.float32), {})
    # found when the shot is read, before any frame (lookdev tests: NaN pixels, the other bad HDRIs)
    with pytest.raises(ShotError, match=r"c\.usda: /Dome: inputs:texture:file '.*square\.exr' is 16x16: "
                                        r"a latlong environment must be 2:1"):
        read_shot(_dome_shot(tmp_path / "c.usda", square))


def test_procedural_sky_without_a_texture(tmp_path):
    path = _dome_shot(tmp_path / "sky.usda", None)
    with edit(path) as stage:
        dome = UsdLux.DomeLight(stage.GetPrimAtPath("/Dome"))
        dome.CreateColorAttr(Gf.Vec3f(0.8, 0.9, 1.0))
        dome.CreateIntensityAttr(0.5)
    shot = _read(path)
    (key,) = emitter_dicts(shot)
    rgb = np.array([0.4, 0.45, 0.5])
    sky = procedural_sky(rgb)
    assert sky.shape == (32, 64, 3)
    column = sky[:, 0, 0]
    assert column[0] > column[15] > column[-1]  # zenith > horizon > ground
    weights = np.sin((np.arange(32) + 0.5) / 32 * math.pi)
    mean = (sky * weights[:, None, None]).sum(axis=(0, 1)) / (weights.sum() * 64)
    np.testing.assert_allclose(mean, rgb, rtol=1e-5)
    # As Mitsuba sees it: uniform directions average to the light's colour, +Y is the bright pole.
    mi = _mi()
    import drjit as dr

    env = mi.load_dict(emitter_dicts(shot)[key])
    n = 4096
    rng = np.random.default_rng(1)
    dirs = rng.normal(size=(n, 3))
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    si = dr.zeros(mi.SurfaceInteraction3f, n)
    si.wi = mi.Vector3f(-dirs.T)
    seen = np.array(env.eval(si))  # (3, n)
    np.testing.assert_allclose(seen.mean(axis=1), rgb, rtol=0.03)
    up, down = dirs[:, 1] > 0.9, dirs[:, 1] < -0.9
    assert seen[:, up].mean() > 2 * seen[:, down].mean()
    (rgba,) = _render(path, tmp_path, "sky", width=32, height=24, spp=4)
    assert _lit(rgba) > 0.05


# --- render products and settings ----------------------------------------------------------------------------


def _product_shot(path, name="renders/hero.####.exr", sources=("color", "N", "depth", "st", "foo")):
    tiny_shot(path)
    with edit(path) as stage:
        product = UsdRender.Product.Define(stage, "/Render/Hero")
        product.CreateProductNameAttr(name)
        vars_ = []
        for i, source in enumerate(sources):
            var = UsdRender.Var.Define(stage, f"/Render/Vars/v{i}")
            var.CreateSourceNameAttr(source)
            vars_.append(var.GetPath())
        product.CreateOrderedVarsRel().SetTargets(vars_)
        UsdRender.Settings(stage.GetPrimAtPath("/Render/Settings")).CreateProductsRel().SetTargets(
            [product.GetPath()])
    return path


def test_render_product_pattern_and_aovs(tmp_path):
    path = _product_shot(tmp_path / "prod.usda")
    with pytest.warns(UserWarning, match=r"prod\.usda: /Render/Vars/v4: render var 'foo' .* skipped"):
        shot = read_shot(path)
    assert shot.product_pattern == "renders/hero.####.exr"
    assert shot.aovs == ("N", "Z", "uv")  # the beauty is always written, 'foo' skipped
    assert format_product(shot.product_pattern, 7) == "renders/hero.0007.exr"


def test_render_var_with_the_wrong_data_type_is_warned(tmp_path):
    path = _product_shot(tmp_path / "dt.usda", sources=("N",))
    with edit(path) as stage:
        UsdRender.Var(stage.GetPrimAtPath("/Render/Vars/v0")).CreateDataTypeAttr("float")
    with pytest.warns(UserWarning, match=r"dt\.usda: /Render/Vars/v0: render var 'N' has dataType float, but N has 3"):
        assert read_shot(path).aovs == ("N",)


def test_no_product_gives_the_defaults(tmp_path):
    shot = read_shot(tiny_shot(tmp_path / "plain.usda"))
    assert shot.product_pattern is None and shot.aovs == DEFAULT_AOVS
    assert (shot.quality, shot.denoise) == ("preview", False)


@pytest.mark.parametrize("pattern,frame,expected", [
    ("a.####.exr", 7, "a.0007.exr"), ("a.#.exr", 12, "a.12.exr"), ("a.$F4.exr", 7, "a.0007.exr"),
    ("a.$F.exr", 7, "a.7.exr"), ("a_$F2/b.$F3.exr", 5, "a_05/b.005.exr"),
])
def test_format_product(pattern, frame, expected):
    assert format_product(pattern, frame) == expected


def test_product_without_frame_token_on_a_sequence_is_an_error(tmp_path):
    with pytest.raises(ShotError, match=r"p\.usda: /Render/Hero: productName 'hero\.exr' has no frame token"):
        read_shot(_product_shot(tmp_path / "p.usda", name="hero.exr", sources=()))


def test_product_overrides_resolution(tmp_path):
    path = _product_shot(tmp_path / "p.usda", sources=("Ci",))
    with edit(path) as stage:
        UsdRender.Product(stage.GetPrimAtPath("/Render/Hero")).CreateResolutionAttr(Gf.Vec2i(40, 20))
    shot = read_shot(path)
    assert (shot.width, shot.height, shot.aovs) == (40, 20, ())


def _setting(path, name, type_name, value):
    tiny_shot(path)
    with edit(path) as stage:
        stage.GetPrimAtPath("/Render/Settings").CreateAttribute(name, type_name).Set(value)
    return path


def test_quality_and_denoise_settings(tmp_path):
    shot = read_shot(_setting(tmp_path / "q.usda", "facerender:quality", Sdf.ValueTypeNames.Token, "final"))
    assert shot.quality == "final"
    shot = read_shot(_setting(tmp_path / "d.usda", "facerender:denoise", Sdf.ValueTypeNames.Bool, True))
    assert shot.denoise is True


@pytest.mark.parametrize("name,type_name,value,message", [
    ("facerender:quality", "Token", "fnial", r"facerender:quality = 'fnial' is not one of: preview, final"),
    ("facerender:quality", "String", "draft", r"facerender:quality = 'draft' is not one of: preview, final"),
    ("facerender:denoise", "Int", 1, r"facerender:denoise = 1 is not a bool"),
    ("facerender:maxDepth", "Float", 2.5, r"facerender:maxDepth = 2\.5 must be a whole number"),
    ("facerender:maxDepth", "Int", 0, r"facerender:maxDepth = 0 must be at least 1"),
    ("facerender:seed", "Int", -1, r"facerender:seed = -1 must be at least 0"),
    ("facerender:maxDepth", "Bool", True, r"facerender:maxDepth = True is not a number"),
])
def test_setting_errors_name_the_file_prim_and_value(tmp_path, name, type_name, value, message):
    path = _setting(tmp_path / "s.usda", name, getattr(Sdf.ValueTypeNames, type_name), value)
    with pytest.raises(ShotError, match=r"s\.usda: /Render/Settings: " + message):
        read_shot(path)
