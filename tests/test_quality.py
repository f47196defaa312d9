"""The ``final`` quality preset, tested by rendering: final against preview on the
default shot, the skin calibration table against a fresh measurement, the BSDFs each
preset builds, and the process-lifetime media cache of pipeline/scene/build.py.

Renders are tiny (≤ 64×64, few spp, skin textures 64²): the file runs in 6-10 s
on two cores. Every comparison is of pixels or numbers; nothing is mocked.
"""

from __future__ import annotations

import json
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

from pipeline.output import image_io
from pipeline.render.frame_loop import RenderOptions, render_shot
from shading.materials import (SKIN_BOUNDARY_RESPONSE, SKIN_CLEARCOAT, SUBSURFACE_WEIGHT, Material, bsdf_for,
                               calibrated_albedo, final_albedo_gain, skin_bsdf, skin_medium)

REPO = Path(__file__).resolve().parents[1]
DEFAULT_SHOT = REPO / "scenes" / "default.usda"
needs_default_shot = pytest.mark.skipif(not DEFAULT_SHOT.is_file(), reason="scenes/default.usda not authored yet")

# How far final's mean skin colour may stray from preview's (per channel, relative): the
# calibration (SKIN_BOUNDARY_RESPONSE) exists to make the two agree in tone; what is left is
# the lighting the calibration does not model (area lights instead of a uniform sky) and noise.
TONE_TOLERANCE = 0.15
# A wide guard that must hold today: final is neither black nor blown out next to preview.
TONE_GUARD = 0.40
# measure_response at 1024 spp against the 4096 spp table: its noise is ~1 % (seeds 0 and 3
# gave 0.3-1.7 % apart from the table); 5 % still fails a table that no longer matches the code.
TABLE_TOLERANCE = 0.05


def _face_mean(rgba: np.ndarray, covered: np.ndarray) -> np.ndarray:
    return rgba[..., :3][covered].astype(np.float64).mean(axis=0)


@pytest.fixture(scope="module")
def preview_and_final(tmp_path_factory):
    """Frame 1 of the default shot at both presets: {quality: (rgba, spec)}. 64×64, 16 spp."""
    if not DEFAULT_SHOT.is_file():
        pytest.skip("scenes/default.usda not authored yet")
    out = {}
    for quality in ("preview", "final"):
        folder = tmp_path_factory.mktemp(quality)
        (r,) = render_shot(DEFAULT_SHOT, folder, RenderOptions(frames=(1,), width=64, height=64, spp=16,
                                                               texture_resolution=64, quality=quality, aovs=(),
                                                               preview=False, progress=False))
        assert r.ok and not r.skipped
        rgba, _, spec = image_io.read_exr_layers(r.path)
        out[quality] = rgba, spec
    return out


@needs_default_shot
def test_final_renders_another_picture_and_says_so(preview_and_final):
    (pre, pre_spec), (fin, fin_spec) = preview_and_final["preview"], preview_and_final["final"]
    assert fin_spec.getattribute("facerender:quality") == "final"
    assert pre_spec.getattribute("facerender:quality") == "preview"
    assert json.loads(fin_spec.getattribute("facerender:settings"))["quality"] == "final"
    covered = (pre[..., 3] > 0.99) & (fin[..., 3] > 0.99)
    assert covered.sum() > 0.25 * covered.size, "the face should fill a good part of the frame"
    # Another integrator and another skin: not the preview's picture with a new header.
    assert np.abs(fin[..., :3] - pre[..., :3])[covered].mean() > 0.005
    # The same framing: coverage is geometry, which the preset does not change.
    assert np.mean((pre[..., 3] > 0.5) != (fin[..., 3] > 0.5)) < 0.02
    ratio = _face_mean(fin, covered) / _face_mean(pre, covered)
    print(f"final / preview mean face colour: {ratio.round(3)}")
    assert np.all(np.abs(ratio - 1.0) < TONE_GUARD), ratio


@needs_default_shot
def test_final_skin_keeps_the_preview_tone(preview_and_final):
    """The calibration's purpose (shading/materials.py): final and preview agree in tone."""
    pre, fin = preview_and_final["preview"][0], preview_and_final["final"][0]
    covered = (pre[..., 3] > 0.99) & (fin[..., 3] > 0.99)
    ratio = _face_mean(fin, covered) / _face_mean(pre, covered)
    assert np.all(np.abs(ratio - 1.0) < TONE_TOLERANCE), f"final / preview mean face colour {ratio.round(3)}"


def test_calibration_table_matches_a_fresh_measurement():
    """SKIN_BOUNDARY_RESPONSE is what the code renders today (two rows, 1024 spp: ~1.5 s)."""
    from shading.skin_calibration import measure_response

    table = dict(SKIN_BOUNDARY_RESPONSE)
    measured = measure_response([0.5, 0.8], spp=1024)
    for row, a in zip(measured, (0.5, 0.8)):
        expected = np.array(table[a])
        np.testing.assert_allclose(row, expected, rtol=TABLE_TOLERANCE, err_msg=f"grey albedo {a}")
    # The response is real: darker than the input (light is lost in the volume), and monotone.
    assert np.all(measured[0] < 0.5) and np.all(measured[1] < 0.8) and np.all(measured[1] > measured[0])


@pytest.mark.parametrize("target", [(0.56, 0.36, 0.27), (0.2, 0.45, 0.7), (0.05, 0.5, 0.85)])
def test_calibrated_albedo_inverts_the_table(target):
    grid = np.array([g for g, _ in SKIN_BOUNDARY_RESPONSE])
    resp = np.array([r for _, r in SKIN_BOUNDARY_RESPONSE])
    a = calibrated_albedo(target)
    assert np.all(a > np.asarray(target)), "the volume must be set up brighter than it renders"
    back = np.array([np.interp(a[c], grid, resp[:, c]) for c in range(3)])
    np.testing.assert_allclose(back, target, rtol=1e-6, atol=1e-9)
    np.testing.assert_allclose(final_albedo_gain(target), a / np.asarray(target), rtol=1e-12)
    # skin_medium is set up for the calibrated albedo, not the target.
    from shading.materials import skin_medium_raw

    assert skin_medium(target) == skin_medium_raw(a)


def _load(d: dict):
    import mitsuba as mi

    from rig import backend

    mi.set_variant(backend.MITSUBA_VARIANT)
    return mi.load_dict(d)


def _types(d) -> list[str]:
    """Every plugin type in a nested dict, depth first."""
    if not isinstance(d, dict):
        return []
    out = [d["type"]] if "type" in d else []
    for v in d.values():
        out += _types(v)
    return out


CORNEA = Material("/cornea", diffuse_color=(0.9, 0.9, 0.9), opacity=0.1, ior=1.376, ior_authored=True)
CARD = Material("/card", opacity=0.3)  # translucent, the spec's fallback ior 1.5
LASHES = Material("/lashes", diffuse_color=(0.03, 0.02, 0.015), opacity=0.5, ior=1.0)
OPAQUE = Material("/skin", diffuse_color=(0.5, 0.4, 0.3), ior=1.4)


def test_translucent_material_with_an_ior_refracts_only_at_final_and_reflects_at_both():
    final = bsdf_for(CORNEA, (), "final")
    assert final["type"] == "blendbsdf" and final["weight"] == pytest.approx(0.1)
    assert final["bsdf_0"] == {"type": "facerender_caustic_free_cornea", "int_ior": pytest.approx(1.376)}
    assert final["bsdf_1"]["type"] == "principled"
    preview = bsdf_for(CORNEA, (), "preview")  # reflects (catch-lights) but does not bend rays
    assert preview["type"] == "blendbsdf" and preview["weight"] == pytest.approx(0.1)
    assert preview["bsdf_0"] == {"type": "thindielectric", "int_ior": pytest.approx(1.376), "ext_ior": 1.0}
    assert "dielectric" not in _types(preview) and "facerender_caustic_free_cornea" not in _types(preview)
    # Without an authored ior: a see-through mask at preview (a card's clear alpha), refracting at final.
    assert bsdf_for(CARD, (), "preview")["type"] == "mask"
    assert bsdf_for(CARD, (), "final")["bsdf_0"]["type"] == "facerender_caustic_free_cornea"
    # An opacity primvar at final: the blend weight reads it.
    driven = bsdf_for(Material("/tear", opacity_primvar="opacity", ior=1.336), ("opacity",), "final")
    assert driven["type"] == "blendbsdf" and driven["weight"] == {"type": "mesh_attribute",
                                                                  "name": "vertex_opacity"}
    for d in (final, preview):
        _load(d)  # Mitsuba accepts every parameter


def test_translucent_material_without_an_ior_stays_a_mask_and_opaque_stays_principled():
    for quality in ("preview", "final"):
        mask = bsdf_for(LASHES, (), quality)
        assert mask["type"] == "mask" and "dielectric" not in _types(mask), quality
        assert mask["material"]["type"] == "twosided"
        assert bsdf_for(OPAQUE, (), quality)["type"] == "principled"
        assert bsdf_for(None, (), quality)["type"] == "diffuse"
        _load(mask)
    assert bsdf_for(LASHES, (), "final") == bsdf_for(LASHES, (), "preview")


@pytest.mark.parametrize("quality", ["draft", "Final", ""])
def test_unknown_quality_is_an_error(quality):
    with pytest.raises(ValueError, match="choose one of preview, final"):
        bsdf_for(OPAQUE, (), quality)
    with pytest.raises(ValueError, match="choose one of preview, final"):
        skin_bsdf(OPAQUE, None, None, None, quality)


def _maps(res: int = 4, albedo=0.5, normal=(0.0, 0.0, 1.0)):
    import mitsuba as mi

    from rig import backend

    mi.set_variant(backend.MITSUBA_VARIANT)
    n = np.asarray(normal, np.float32) / np.linalg.norm(normal)
    # New tensors per BSDF: a loaded bitmap takes its tensor's data over.
    return (mi.TensorXf(np.full((res, res, 3), albedo, np.float32)),
            mi.TensorXf(np.full((res, res, 1), 0.5, np.float32)),
            mi.TensorXf(np.tile(0.5 * n + 0.5, (res, res, 1)).astype(np.float32)))


def test_final_skin_bsdf_has_the_null_boundary_and_a_two_sided_surface():
    final = skin_bsdf(OPAQUE, *_maps(), "final")
    assert final["type"] == "blendbsdf" and final["weight"] == SUBSURFACE_WEIGHT
    assert final["bsdf_1"] == {"type": "null"}
    # the normal map wraps the surface layer only, inside the two-sided wrapper
    layer = final["bsdf_0"]
    assert layer["type"] == "twosided" and layer["material"]["type"] == "normalmap"
    assert layer["material"]["bsdf"]["type"] == "principled"
    assert layer["material"]["bsdf"]["clearcoat"] == SKIN_CLEARCOAT
    preview = skin_bsdf(OPAQUE, *_maps(), "preview")
    assert preview["type"] == "normalmap" and preview["bsdf"]["type"] == "principled"
    assert "null" not in _types(preview) and "clearcoat" not in preview["bsdf"]
    _load(final)
    _load(preview)


def _calibration_sphere(bsdf: dict, medium, spp: int = 256) -> np.ndarray:
    """Mean RGB of the calibration sphere (shading/skin_calibration.py's set-up) with ``bsdf``."""
    import mitsuba as mi

    from shading.materials import FINAL_INTEGRATOR, FINAL_MAX_DEPTH
    from shading.skin_calibration import SPHERE_RADIUS_CM

    scene = _load({
        "type": "scene", "integrator": {"type": FINAL_INTEGRATOR, "max_depth": FINAL_MAX_DEPTH},
        "sphere": {"type": "sphere", "radius": SPHERE_RADIUS_CM, "bsdf": bsdf, "interior": medium},
        "sky": {"type": "constant", "radiance": {"type": "rgb", "value": 1.0}},
        "sensor": {"type": "perspective", "fov": 5,
                   "to_world": mi.ScalarTransform4f.look_at(origin=[0, 0, 60], target=[0, 0, 0], up=[0, 1, 0]),
                   "film": {"type": "hdrfilm", "width": 8, "height": 8, "rfilter": {"type": "box"}}}})
    return np.array(mi.render(scene, spp=spp, seed=0))[..., :3].reshape(-1, 3).mean(axis=0)


def test_a_flat_normal_map_leaves_the_final_skin_unchanged():
    """A flat tangent-space normal map (0, 0, 1) is the identity: the final skin as skin_bsdf
    builds it must render like the same skin without the normal map, under the
    calibration's uniform sky (a normalmap around the whole blend once halved the light
    leaving through its null part)."""
    import mitsuba as mi

    A = (0.56, 0.36, 0.27)  # the default shot's M_Face
    medium = mi.load_dict(skin_medium(A))
    wrapped = skin_bsdf(OPAQUE, *_maps(albedo=0.6), "final")
    assert wrapped["type"] == "blendbsdf" and wrapped["bsdf_0"]["material"]["type"] == "normalmap"
    with_map = _calibration_sphere(wrapped, medium)
    fresh = skin_bsdf(OPAQUE, *_maps(albedo=0.6), "final")  # new tensors: a loaded bitmap takes its data over
    bare = dict(fresh, bsdf_0={"type": "twosided", "material": fresh["bsdf_0"]["material"]["bsdf"]})
    without = _calibration_sphere(bare, medium)
    print(f"final skin on the calibration sphere: without normal map {without.round(4)}, "
          f"flat normal map {with_map.round(4)}")
    # 256 spp over 64 pixels: ~1 % noise; 5 % is a broken wrapper, not noise.
    np.testing.assert_allclose(with_map, without, rtol=0.05)


# --- several scenes in one process (a farm worker renders shot after shot) ----------------------

# Run in a fresh interpreter: renders scenes named on the command line one after the other,
# each a closed mesh (like build_scene's skin groups: a mi.Mesh with the final skin surface
# and an interior medium), and prints their pixels as JSON. Between two scenes the first is
# dropped and collected, as a farm worker drops a shot for the next.
_SCENES_SCRIPT = textwrap.dedent("""
    import gc, json, sys
    import rig.backend
    import numpy as np
    import mitsuba as mi
    mi.set_variant(rig.backend.MITSUBA_VARIANT)
    from shading.materials import FINAL_INTEGRATOR, FINAL_MAX_DEPTH, skin_final_surface, skin_medium

    def sphere_mesh(radius=8.0, n=12):
        th, ph = np.linspace(0, np.pi, n + 1), np.linspace(0, 2 * np.pi, 2 * n, endpoint=False)
        pts = np.array([[radius * np.sin(t) * np.cos(p), radius * np.cos(t), radius * np.sin(t) * np.sin(p)]
                        for t in th for p in ph], np.float32)
        m, tris = 2 * n, []
        for i in range(n):
            for j in range(m):
                a, b, c, d = i * m + j, i * m + (j + 1) % m, (i + 1) * m + j, (i + 1) * m + (j + 1) % m
                tris += [[a, b, c], [b, d, c]]  # counter-clockwise seen from outside: normals out
        return pts, np.array(tris, np.uint32)

    def render(albedo):
        pts, tris = sphere_mesh()
        props = mi.Properties()
        props["bsdf"] = mi.load_dict(skin_final_surface(
            {"type": "principled", "base_color": {"type": "rgb", "value": list(albedo)}, "roughness": 0.5}))
        props["interior"] = mi.load_dict(skin_medium(albedo))
        mesh = mi.Mesh("skin", len(pts), len(tris), props)
        p = mi.traverse(mesh)
        p["vertex_positions"] = mi.Float(pts.ravel())
        p["faces"] = mi.UInt32(tris.ravel())
        p.update()
        sc = mi.load_dict({
            "type": "scene", "integrator": {"type": FINAL_INTEGRATOR, "max_depth": FINAL_MAX_DEPTH},
            "skin": mesh, "sky": {"type": "constant", "radiance": {"type": "rgb", "value": 1.0}},
            "sensor": {"type": "perspective", "fov": 20,
                       "to_world": mi.ScalarTransform4f.look_at(origin=[0, 0, 40], target=[0, 0, 0], up=[0, 1, 0]),
                       "film": {"type": "hdrfilm", "width": 8, "height": 8, "rfilter": {"type": "box"}}}})
        return np.array(mi.render(sc, spp=64, seed=3))[..., :3]

    out = []
    for albedo in json.loads(sys.argv[1]):
        out.append(render(albedo).tolist())
        gc.collect()
    print(json.dumps({"images": out}))
""")


def _render_in_fresh_process(albedos) -> dict:
    proc = subprocess.run([sys.executable, "-c", _SCENES_SCRIPT, json.dumps(albedos)], cwd=REPO,
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr[-3000:]
    return json.loads(proc.stdout.strip().splitlines()[-1])


def test_a_second_scene_with_a_medium_renders_as_it_does_alone():
    """A scene with a medium renders the same after other scenes (with other media) were built,
    rendered and freed in the process as it does in a fresh one."""
    pale, dark = (0.75, 0.55, 0.45), (0.35, 0.2, 0.12)
    both = _render_in_fresh_process([pale, dark, pale])
    alone = _render_in_fresh_process([dark])
    first, second, third = (np.array(i) for i in both["images"])
    np.testing.assert_array_equal(third, first)  # the same scene again renders bit for bit as before
    reference = np.array(alone["images"][0])
    # The two scenes really differ (the comparison below would be empty otherwise) ...
    assert np.all(first.mean(axis=(0, 1)) > 1.3 * second.mean(axis=(0, 1)))
    assert reference.mean() > 0.05, "the skin sphere should be lit"
    # ... and the second renders as it does alone: same seed, same scene, same process state.
    np.testing.assert_allclose(second, reference, rtol=1e-4, atol=1e-6)
