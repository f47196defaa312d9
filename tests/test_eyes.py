"""The eyes: the procedural iris and sclera maps, the caustic-free cornea, and renders of the
ICT character's eye lit by one small light in front of it: the pupil grows with
PupilDilate (a dark-disc measurement), the cornea shows the light's catch-light at both
qualities, and at final the light reaches the iris through the refracting cornea."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from pxr import Gf, Sdf, Usd, UsdGeom, UsdLux

from pipeline.render.frame_loop import RenderOptions, ShotRenderer
from shading.eye_maps import eye_polar, iris_albedo, sclera_albedo
from shading.material_reading import MaterialError, read_materials

REPO = Path(__file__).resolve().parents[1]
EYES_SHOT = REPO / "scenes" / "eyes.usda"
LUMA = np.array([0.2126, 0.7152, 0.0722])
IRIS = (0.16, 0.08, 0.035)
SIZE = 96  # pixels per side of the eye renders
CAMERA_DISTANCE_CM = 10.0  # in front of the cornea
FOCAL_MM, APERTURE_MM = 100.0, 36.0
PX_PER_CM = SIZE / (2.0 * CAMERA_DISTANCE_CM * APERTURE_MM / 2.0 / FOCAL_MM)
IRIS_PX = PX_PER_CM * 1.5 * np.sin(np.radians(20.0))  # the limbus's radius (the iris at 1.5 cm from the centre)


# --------------------------------------------------------------------------- maps


def _ring(rho, n=2048, limbus=20.0, pupil=6.0, seed=3):
    phi = np.linspace(-np.pi, np.pi, n, endpoint=False)
    return iris_albedo(np.full(n, rho * limbus), phi, IRIS, limbus, pupil, seed=seed) @ LUMA


def test_iris_map_has_pupil_collarette_fibres_crypts_and_a_limbal_ring():
    pupil, ruff, pupillary, ciliary, limbal = (_ring(r) for r in (0.1, 0.32, 0.42, 0.7, 0.97))
    assert pupil.max() < 0.015  # the pupil is near black
    assert ruff.mean() < pupillary.mean()  # a dark ruff at the pupil's margin
    assert pupillary.mean() > 1.2 * ciliary.mean()  # the zone inside the collarette is lighter
    assert limbal.mean() < 0.6 * ciliary.mean()  # the darker limbal ring
    # radial fibres: the tone varies strongly around a circle, slowly along a radius
    around = np.abs(np.diff(ciliary)).mean()
    along = np.abs(_ring(0.7) - _ring(0.71)).mean()
    assert around > 0.02 * ciliary.mean() and along < around
    assert ciliary.min() < 0.6 * np.median(ciliary)  # crypts: dark lacunae in the ciliary zone
    outside = iris_albedo(np.array([27.0]), np.array([0.0]), IRIS, 20.0, 6.0)[0]
    np.testing.assert_allclose(outside, (0.78, 0.74, 0.70), atol=0.02)  # sclera colour past the limbus
    interior = iris_albedo(np.array([120.0]), np.array([0.0]), IRIS, 20.0, 6.0)[0]
    assert interior.max() < 0.02  # the eye's dark interior, seen through a dilated pupil


def test_sclera_map_warms_towards_the_corners_and_has_faint_veins():
    base = np.array([0.78, 0.74, 0.70])
    theta = np.full(4096, 65.0)
    corner = sclera_albedo(theta, np.full(4096, np.pi / 2) + np.linspace(-0.2, 0.2, 4096), base, seed=1)
    top = sclera_albedo(theta, np.linspace(-0.2, 0.2, 4096), base, seed=1)
    ratio = lambda c: np.median(c[:, 0] / c[:, 2])  # noqa: E731  (red over blue: yellowed, reddened)
    assert ratio(corner) > ratio(top) + 0.04
    red = (corner[:, 0] - corner[:, 1]) - np.median(corner[:, 0] - corner[:, 1])
    assert 0.001 < (red > 0.05).mean() < 0.25  # veins: thin, not a wash
    near_cornea = sclera_albedo(np.full(512, 21.0), np.linspace(-np.pi, np.pi, 512), base, seed=1)
    assert np.abs(near_cornea - base).max() < 0.02  # the veins fade before the limbus


def test_eye_polar_measures_from_the_axis_and_up():
    theta, phi = eye_polar(np.array([[0, 0, 1.0], [0, 1.0, 0], [1.0, 0, 0]]), (0, 0, 0), (0, 0, 2.0))
    np.testing.assert_allclose(theta, [0, 90, 90], atol=1e-9)
    np.testing.assert_allclose(phi[1:], [0, np.pi / 2], atol=1e-9)  # up, then +X


def test_the_asset_carries_an_eye_map_per_iris_and_sclera(ict_asset):
    materials = read_materials(ict_asset, Usd.Stage.Open(str(ict_asset)))
    for name, kind in (("M_IrisLeft", "iris"), ("M_IrisRight", "iris"), ("M_ScleraLeft", "sclera")):
        spec = materials[f"/ICTFace/Looks/{name}"].eye_map
        assert spec is not None and spec.kind == kind, name
        assert np.linalg.norm(spec.axis) == pytest.approx(1.0, abs=1e-5) and spec.axis[2] > 0.9  # looks ahead
    left = materials["/ICTFace/Looks/M_IrisLeft"].eye_map
    assert left.center[0] > 0 > materials["/ICTFace/Looks/M_IrisRight"].eye_map.center[0]
    assert materials["/ICTFace/Looks/M_Face"].eye_map is None


@pytest.mark.parametrize("attr, value, message", [
    ("facerender:eyeMap", "cornea", "facerender:eyeMap = 'cornea'; choose one of iris, sclera"),
    ("facerender:eyeMap:pupilDeg", 25.0, "pupilDeg = 25 is not smaller than facerender:eyeMap:limbusDeg = 20"),
    ("facerender:eyeMap:resolution", 4, "facerender:eyeMap:resolution = 4 is not 16..8192 texels"),
    ("facerender:eyeMap:axis", (0.0, 0.0, 0.0), "facerender:eyeMap:axis = (0.0, 0.0, 0.0) is not a non-zero"),
])
def test_a_bad_eye_map_value_is_an_error_naming_file_prim_and_value(tmp_path, ict_asset, attr, value, message):
    shot = tmp_path / "bad_eye.usda"
    stage = Usd.Stage.CreateNew(str(shot))
    stage.GetRootLayer().subLayerPaths.append(str(ict_asset))
    prim = stage.OverridePrim("/ICTFace/Looks/M_IrisLeft")
    types = {str: Sdf.ValueTypeNames.Token, float: Sdf.ValueTypeNames.Float, int: Sdf.ValueTypeNames.Int,
             tuple: Sdf.ValueTypeNames.Vector3f}
    prim.CreateAttribute(attr, types[type(value)]).Set(Gf.Vec3f(*value) if isinstance(value, tuple) else value)
    stage.GetRootLayer().Save()
    with pytest.raises(MaterialError) as err:
        read_materials(shot, Usd.Stage.Open(str(shot)))
    assert str(shot) in str(err.value) and "/ICTFace/Looks/M_IrisLeft" in str(err.value)
    assert message in str(err.value)


# --------------------------------------------------------------------------- the cornea's BSDF


def _covered_floor(cover: dict | None, integrator: str) -> float:
    """Brightness of a diffuse floor under a directional light from above, seen from above
    through ``cover`` (a plane 0.1 above it), or bare (None)."""
    import mitsuba as mi

    from rig import backend

    mi.set_variant(backend.MITSUBA_VARIANT)
    d = {"type": "scene", "integrator": {"type": integrator},
         "sensor": {"type": "perspective", "fov": 20,
                    "to_world": mi.ScalarTransform4f.look_at(origin=[0, 0, 5], target=[0, 0, 0], up=[0, 1, 0]),
                    "film": {"type": "hdrfilm", "width": 8, "height": 8, "rfilter": {"type": "box"}}},
         "floor": {"type": "rectangle", "bsdf": {"type": "diffuse", "reflectance": {"type": "rgb", "value": 0.5}}},
         "light": {"type": "directional", "direction": [0, 0, -1], "irradiance": {"type": "rgb", "value": 1.0}}}
    if cover is not None:
        d["cover"] = {"type": "rectangle", "to_world": mi.ScalarTransform4f.translate([0, 0, 0.1]).scale(3),
                      "bsdf": cover}
    return float(np.array(mi.render(mi.load_dict(d), spp=16))[..., 0].mean())


def test_light_reaches_through_the_caustic_free_cornea_but_not_a_dielectric():
    from shading.cornea import cornea_dict
    from shading.materials import FINAL_INTEGRATOR

    bare = _covered_floor(None, FINAL_INTEGRATOR)
    through = _covered_floor(cornea_dict(1.376), FINAL_INTEGRATOR)
    assert _covered_floor({"type": "dielectric", "int_ior": 1.376}, FINAL_INTEGRATOR) == 0.0  # the problem
    f0 = ((1.376 - 1) / (1.376 + 1)) ** 2  # Fresnel at normal incidence, in and out
    assert through == pytest.approx(bare * (1 - f0) ** 2, rel=0.01)


def test_the_cornea_refracts_what_comes_from_outside_and_passes_what_comes_from_inside():
    import drjit as dr
    import mitsuba as mi

    from shading.cornea import cornea_dict

    bsdf = mi.load_dict(cornea_dict(1.376))
    si = dr.zeros(mi.SurfaceInteraction3f)
    si.sh_frame = mi.Frame3f(mi.Vector3f(0, 0, 1))
    s, c = float(np.sin(np.radians(40.0))), float(np.cos(np.radians(40.0)))
    si.wi = mi.Vector3f(s, 0, c)
    ctx = mi.BSDFContext()
    bs, weight = bsdf.sample(ctx, si, mi.Float(0.99), mi.Point2f(0.5, 0.5))  # 0.99 > F: refraction
    wo = np.array(bs.wo).ravel()
    assert wo[2] < 0 and -wo[0] == pytest.approx(s / 1.376, rel=1e-5)  # Snell's law
    assert np.array(weight).ravel()[0] == pytest.approx(1.0)  # no η² radiance scaling (module docstring)
    bs, weight = bsdf.sample(ctx, si, mi.Float(0.001), mi.Point2f(0.5, 0.5))  # < F: the catch-light
    np.testing.assert_allclose(np.array(bs.wo).ravel(), [-s, 0, c], atol=1e-6)
    si.wi = mi.Vector3f(s, 0, -c)  # from inside: straight on, as an index-matched surface
    bs, weight = bsdf.sample(ctx, si, mi.Float(0.001), mi.Point2f(0.5, 0.5))
    np.testing.assert_allclose(np.array(bs.wo).ravel(), [-s, 0, c], atol=1e-6)
    assert int(np.array(bs.sampled_type).ravel()[0]) == int(mi.BSDFFlags.Null)
    t = float(np.array(bsdf.eval_null_transmission(si)).ravel()[0])
    assert np.array(weight).ravel()[0] == pytest.approx(t) and 0.9 < t < 1.0


# --------------------------------------------------------------------------- renders of the eye


def _eye_shot(tmp_path: Path, ict_asset) -> tuple[Path, tuple[float, float]]:
    """scenes/eyes.usda (frame 1: pupils at rest, 2: dilated) seen by a 100 mm camera in front
    of the left eye, lit by a small sphere light beside the camera and the dome; with the
    pupil's pixel (x, y)."""
    spec = read_materials(ict_asset, Usd.Stage.Open(str(ict_asset)))["/ICTFace/Looks/M_IrisLeft"].eye_map
    centre, axis = np.asarray(spec.center), np.asarray(spec.axis)
    eye = centre + 1.6 * axis  # about the cornea's apex
    cam_pos = eye + CAMERA_DISTANCE_CM * np.array([0.0, 0.0, 1.0])
    path = tmp_path / "eye_front_light.usda"
    stage = Usd.Stage.CreateNew(str(path))
    stage.GetRootLayer().subLayerPaths.append(str(EYES_SHOT))
    stage.SetStartTimeCode(1)
    stage.SetEndTimeCode(2)
    cam = UsdGeom.Camera(stage.OverridePrim("/Shot/Camera"))
    cam.CreateFocalLengthAttr(FOCAL_MM)
    cam.CreateHorizontalApertureAttr(APERTURE_MM)
    cam.CreateVerticalApertureAttr(APERTURE_MM)
    cam.CreateFStopAttr(0.0)  # a pinhole: the measurement must not depend on the focus
    stage.OverridePrim("/Shot/Camera").GetAttribute("xformOp:translate").Set(Gf.Vec3d(*cam_pos))
    for light in ("Key", "Fill", "Rim"):  # (the dim dome stays)
        stage.OverridePrim(f"/Shot/Lights/{light}").SetActive(False)
    front = UsdLux.SphereLight.Define(stage, "/Shot/Lights/Front")  # 1.5 cm up and left of the lens
    UsdGeom.Xformable(front).AddTranslateOp().Set(Gf.Vec3d(*(cam_pos + np.array([-1.5, 1.5, 0.0]))))
    front.CreateRadiusAttr(1.5)  # its image in the cornea (a convex mirror) is a few pixels wide
    front.CreateIntensityAttr(40.0)
    stage.GetRootLayer().Save()
    # the pupil's pixel: the eye point through the pinhole (USD camera: -Z forward, +X right)
    d = eye - cam_pos
    scale = FOCAL_MM / (-d[2]) / (APERTURE_MM / 2.0)
    return path, (SIZE / 2 * (1 + d[0] * scale), SIZE / 2 * (1 - d[1] * scale))


def _render(shot: Path, frames, quality: str, spp) -> list[np.ndarray]:
    """Luminance (SIZE, SIZE) of each of ``frames`` at ``quality``, ``spp[i]`` samples for frame i."""
    r = ShotRenderer(shot, RenderOptions(width=SIZE, height=SIZE, quality=quality, denoise=False,
                                         texture_resolution=64, aovs=()))
    r._ensure_scene(frames)
    out = []
    for frame, samples in zip(frames, spp):
        geometry = r.evaluate([frame])
        r._handle.set_frame(geometry, 0, frame - r.shot.frame_start)
        out.append(r._handle.render_beauty(r.shot.seed + frame, samples)[..., :3] @ LUMA)
    return out


def _window(img, centre, radius):
    y, x = np.mgrid[0:img.shape[0], 0:img.shape[1]]
    return np.hypot(x + 0.5 - centre[0], y + 0.5 - centre[1]) < radius


@pytest.fixture(scope="module")
def eye_renders(tmp_path_factory, ict_asset):
    shot, pupil = _eye_shot(tmp_path_factory.mktemp("eyes"), ict_asset)
    # a catch-light is a delta reflection, chosen by a sample with probability F (~3 %): the
    # frames it is looked for in get 32 samples per pixel, so that its few pixels are found
    return {"pupil": pupil, "preview": _render(shot, (1,), "preview", (32,)),
            "final": _render(shot, (1, 2), "final", (32, 8))}


def _iris_ring(img, pupil):
    """The ciliary zone's pixels: between 0.8 and 0.95 of the limbus from the pupil."""
    return _window(img, pupil, 0.95 * IRIS_PX) & ~_window(img, pupil, 0.8 * IRIS_PX)


@pytest.mark.slow
def test_the_pupil_grows_with_pupil_dilate(eye_renders):
    """The dark disc: pixels within 0.8 of the limbus darker than a third of the resting
    iris's ciliary zone (its median, frame 1), at PupilDilate 0 (frame 1) and 1 (frame 2)."""
    rest, dilated = eye_renders["final"]  # (final: lit by shadow rays through the eye's layers, clean)
    pupil = eye_renders["pupil"]
    threshold = np.median(rest[_iris_ring(rest, pupil)]) / 3.0
    inside = _window(rest, pupil, 0.8 * IRIS_PX)
    areas = [int(((img < threshold) & inside).sum()) for img in (rest, dilated)]
    # at rest a pupil of about 6 degrees (a few pixels across); dilated, several times its area
    assert 4 < areas[0] < 0.3 * inside.sum(), areas
    assert areas[1] > 2.5 * areas[0], areas


@pytest.mark.slow
@pytest.mark.parametrize("quality", ["preview", "final"])
def test_a_light_in_front_leaves_a_catch_light_on_the_cornea(eye_renders, quality):
    img = eye_renders[quality][0]
    iris = _window(img, eye_renders["pupil"], IRIS_PX)
    peak = img[iris].max()
    assert peak > 5.0 * np.median(img[iris]) and peak > 0.5, (peak, np.median(img[iris]))
    # the catch-light sits towards the light (up and camera-left of the pupil), within the cornea
    y, x = np.unravel_index(np.argmax(np.where(iris, img, -1.0)), img.shape)
    assert x + 0.5 < eye_renders["pupil"][0] and y + 0.5 < eye_renders["pupil"][1], (x, y, eye_renders["pupil"])


@pytest.mark.slow
def test_at_final_light_reaches_the_iris_through_the_refracting_cornea(eye_renders):
    img = eye_renders["final"][0]
    iris = np.median(img[_iris_ring(img, eye_renders["pupil"])])
    skin = np.median(img[~_window(img, eye_renders["pupil"], 2.5 * IRIS_PX)])
    assert iris > 0.1 * skin and iris > 0.005, (iris, skin)
