"""The shot's UsdLux lights as Mitsuba emitters, and their per-frame transforms.

:func:`emitter_dicts` builds every emitter once (at the shot's first frame);
:func:`light_updates` gives the ``mi.traverse`` values that move the animated
ones to another frame. What the shot asks for that has no Mitsuba counterpart
is warned about when the shot is read (:mod:`pipeline.shot.lights`), not here.

Mapping (UsdLux -> Mitsuba 3.9.1 plugin):

=================  ===========================================================
DistantLight       ``directional``; ``rgb`` is the irradiance whether or not
                   ``inputs:normalize`` is on (UsdLux's normalized meaning: the
                   unnormalized one, radiance of a disc ``inputs:angle`` wide,
                   means nothing at the 0° that is rendered).
SphereLight        ``sphere`` + ``area``; ``treatAsPoint`` (or radius 0) ->
                   ``point`` with the sphere's power: intensity
                   ``L π r²`` (``L / 4`` when normalized); a ShapingAPI cone
                   under 90° -> ``spot`` with the same on-axis intensity,
                   ``cutoff_angle`` = cone angle, ``beam_width`` = cone
                   angle × (1 - softness).
RectLight          ``rectangle`` + ``area``, width × height in local XY.
DiskLight          ``disk`` + ``area``, radius in local XY.
CylinderLight      ``cylinder`` + ``area``, along local X, centred, no caps
                   (UsdLux's cylinder does not emit from its caps either).
DomeLight(_1)      ``envmap``: the latlong texture × ``rgb``, or without a
                   texture the procedural sky (:func:`procedural_sky`).
=================  ===========================================================

Frames: UsdLux lights emit along their local -Z, Mitsuba's area shapes,
spot and directional lights along +Z: a half turn about X (:data:`FLIP_Z`)
maps one onto the other.

Dome orientation. UsdLux's DomeLight follows the OpenEXR latlong convention
(its schema doc quotes OpenEXR: the left edge is longitude +π, the right -π;
longitude 0 is +Z, π/2 is +X; the top row +Y): so the image centre faces +Z,
a quarter in from the left +X, the left edge -Z. Mitsuba 3's ``envmap``
(``direction_to_uv``: u = atan2(x, -z) / 2π, v = acos(y) / π) maps the same
way, so the envmap's ``to_world`` is the dome's world rotation alone
(DomeLight_1 with a +Z pole adds a quarter turn about +X, +Y onto +Z); an
animated DomeLight xform moves it per frame (:func:`light_updates`).
``tests/test_lookdev.py`` renders a chrome ball to check that a 90° turn of
the prim turns the brightest reflected direction by 90°.

Importance sampling: ``envmap`` samples directions from a ``Hierarchical2D``
warp built over the texture's luminance × sin θ (``rebuild_distribution`` in
Mitsuba's ``envmap.cpp``; rebuilt only when the ``data`` parameter changes,
not when ``to_world`` does), so a small sun or softbox in an HDRI is found by
light samples rather than by chance.

``inputs:normalize`` divides radiance by the *world-space* emitting area
(the transform's scale included), as UsdLux defines it: rect ``w h``, disk
``π r²``, sphere ``4 π r²``, cylinder ``2 π r l``.

Radiance units are UsdLux's (``colour × intensity × 2^exposure``, linear
Rec.709), handed to Mitsuba unchanged.

Mitsuba 3.9.1 parameter keys (from ``mi.traverse``), under the emitter's key
(:func:`light_key`): ``<key>.to_world`` (shapes, ``directional``, ``spot``,
``envmap``), ``<key>.position`` (``point``). Every kind above can be moved
through them in 3.9.1 (tests/test_shot_import.py writes each one per frame).
"""

from __future__ import annotations

import math
import re

import numpy as np

from pipeline.shot.data import Light, Shot
from pipeline.shot.environment import read_latlong
from rig import backend

# Half turn about X: a Mitsuba +Z emitter onto UsdLux's -Z.
FLIP_Z = np.diag([1.0, -1.0, -1.0, 1.0])

# Mitsuba's cylinder runs along local +Z from 0 to 1; UsdLux's along X, centred.
_CYLINDER_FROM_UNIT = np.array([
    [0.0, 0.0, 1.0, -0.5],
    [1.0, 0.0, 0.0, 0.0],
    [0.0, 1.0, 0.0, 0.0],
    [0.0, 0.0, 0.0, 1.0],
])

# Quarter turn about +X (+Y onto +Z): DomeLight_1 with a +Z pole.
_POLE_Z = np.array([[1.0, 0, 0, 0], [0, 0, -1, 0], [0, 1, 0, 0], [0, 0, 0, 1]])

# Procedural sky (a dome without a texture): radiance relative to the light's
# colour at the zenith, horizon and nadir, linear in sin(elevation) between
# them, then scaled so its mean over the sphere is the light's rgb. A soft
# overhead key and a darker ground, as an overcast day gives a face.
SKY_ZENITH, SKY_HORIZON, SKY_GROUND = 1.3, 1.0, 0.5
SKY_HEIGHT = 32  # latlong rows (width 2×): the gradient is smooth, more is wasted

KEY_TO_WORLD = "to_world"
KEY_POSITION = "position"

_FORMS = {"DistantLight": "directional", "RectLight": "rectangle", "DiskLight": "disk",
          "CylinderLight": "cylinder", "DomeLight": "envmap", "DomeLight_1": "envmap"}


def _mitsuba():
    """mitsuba, with the project's variant if none is set yet (so these dicts
    can be built and checked outside :func:`pipeline.scene.build.build_scene`)."""
    import mitsuba as mi

    if mi.variant() is None:
        mi.set_variant(backend.MITSUBA_VARIANT)
    return mi


def light_key(index: int, light: Light) -> str:
    """The scene-dict key of ``shot.lights[index]`` (and the prefix of its traverse keys)."""
    return f"light_{index}_" + re.sub(r"[^A-Za-z0-9_]", "_", light.path).strip("_")


def mitsuba_form(light: Light) -> str:
    """The Mitsuba plugin a light becomes (see the module table)."""
    if light.kind == "SphereLight":
        if "cone_angle" in light.params:
            return "spot"
        if light.params["treat_as_point"] or light.params["radius"] <= 0:
            return "point"
        return "sphere"
    return _FORMS[light.kind]


def _scales(m: np.ndarray) -> np.ndarray:
    """(3,) lengths of the local axes in world space."""
    return np.linalg.norm(m[:3, :3], axis=0)


def _rotation(m: np.ndarray) -> np.ndarray:
    """(4, 4) the rotation of ``m`` alone (nearest orthonormal matrix, no translation)."""
    u, _, vt = np.linalg.svd(m[:3, :3])
    out = np.eye(4)
    out[:3, :3] = u @ vt
    return out


def _rigid(m: np.ndarray) -> np.ndarray:
    out = _rotation(m)
    out[:3, 3] = m[:3, 3]
    return out


def world_area(light: Light, frame_index: int = 0) -> float:
    """World-space emitting area of an area light (scene units²), the
    transform's scale included; 0 for lights without an area."""
    p = light.params
    s = _scales(light.world_from_light[frame_index])
    form = mitsuba_form(light)
    if form == "rectangle":
        return p["width"] * p["height"] * s[0] * s[1]
    if form == "disk":
        return math.pi * p["radius"] ** 2 * s[0] * s[1]
    if form in ("sphere", "point", "spot"):
        return 4.0 * math.pi * (p["radius"] * float(np.cbrt(np.prod(s)))) ** 2
    if form == "cylinder":
        return 2.0 * math.pi * p["radius"] * math.sqrt(s[1] * s[2]) * p["length"] * s[0]
    return 0.0


def emitted_rgb(light: Light) -> np.ndarray:
    """(3,) what the Mitsuba emitter is given: radiance (area lights, dome
    scale), irradiance (directional) or radiant intensity (point, spot), with
    ``inputs:normalize`` applied."""
    rgb = np.asarray(light.rgb, dtype=np.float64)
    form = mitsuba_form(light)
    normalize = light.params.get("normalize", False)
    if form in ("point", "spot"):
        # A sphere of radiance L radiates L·πr² per steradian in every direction.
        area = world_area(light)
        return rgb / 4.0 if normalize else rgb * area / 4.0
    if normalize and form in ("rectangle", "disk", "sphere", "cylinder"):
        area = world_area(light)
        return rgb / area if area > 0 else np.zeros(3)
    return rgb


def _placement(light: Light, m: np.ndarray) -> tuple[str, np.ndarray]:
    """(traverse key suffix, value) placing ``light`` at world matrix ``m``:
    a (4, 4) ``to_world`` or, for a point light, a (3,) ``position``."""
    p = light.params
    form = mitsuba_form(light)
    if form == "point":
        return KEY_POSITION, m[:3, 3].copy()
    if form == "directional":
        return KEY_TO_WORLD, _rotation(m) @ FLIP_Z
    if form == "spot":
        return KEY_TO_WORLD, _rigid(m) @ FLIP_Z
    if form == "envmap":
        pole = _POLE_Z if p.get("pole_axis") == "Z" else np.eye(4)
        return KEY_TO_WORLD, _rotation(m) @ pole
    if form == "sphere":
        return KEY_TO_WORLD, m @ np.diag([p["radius"]] * 3 + [1.0])
    if form == "rectangle":
        return KEY_TO_WORLD, m @ np.diag([p["width"] / 2, p["height"] / 2, 1.0, 1.0]) @ FLIP_Z
    if form == "disk":
        return KEY_TO_WORLD, m @ np.diag([p["radius"], p["radius"], 1.0, 1.0]) @ FLIP_Z
    if form == "cylinder":
        return KEY_TO_WORLD, m @ np.diag([p["length"], p["radius"], p["radius"], 1.0]) @ _CYLINDER_FROM_UNIT
    raise AssertionError(form)


def placement(light: Light, frame_index: int = 0) -> tuple[str, np.ndarray]:
    """(traverse key suffix, value) placing ``light`` at frame ``frame_index`` as its Mitsuba
    emitter holds it (an ``envmap``'s ``to_world``: the dome's world rotation)."""
    return _placement(light, light.world_from_light[frame_index])


def procedural_sky(rgb, height: int = SKY_HEIGHT) -> np.ndarray:
    """(height, 2·height, 3) float32 latlong radiance (row 0 = zenith), the
    gradient of SKY_ZENITH / SKY_HORIZON / SKY_GROUND × ``rgb``, scaled so its
    solid-angle mean is exactly ``rgb``."""
    theta = (np.arange(height) + 0.5) / height * math.pi  # polar angle of each row's centre
    t = np.cos(theta)  # sin(elevation)
    rel = np.where(t >= 0, SKY_HORIZON + (SKY_ZENITH - SKY_HORIZON) * t, SKY_HORIZON + (SKY_HORIZON - SKY_GROUND) * t)
    weights = np.sin(theta)  # solid angle of a latlong row
    rel = rel / (np.sum(rel * weights) / np.sum(weights))
    rows = rel[:, None] * np.asarray(rgb, dtype=np.float64)[None, :]
    return np.repeat(rows[:, None, :], 2 * height, axis=1).astype(np.float32)


def dome_pixels(shot: Shot, light: Light) -> np.ndarray:
    """(H, W, 3) float32 linear radiance of a dome: its texture (negatives clamped,
    :func:`pipeline.shot.environment.read_latlong`) × rgb, or the sky."""
    texture = light.params.get("texture")
    if not texture:
        return procedural_sky(light.rgb)
    return read_latlong(shot.path, light.path, texture) * np.asarray(light.rgb, dtype=np.float32)


def _emitter(shot: Shot, light: Light) -> dict:
    mi = _mitsuba()
    form = mitsuba_form(light)
    _, value = _placement(light, light.world_from_light[0])
    rgb = {"type": "rgb", "value": emitted_rgb(light).tolist()}
    if form == "point":
        return {"type": "point", "position": value.tolist(), "intensity": rgb}
    to_world = mi.ScalarTransform4f(value)
    if form == "directional":
        return {"type": "directional", "to_world": to_world, "irradiance": rgb}
    if form == "spot":
        cone = light.params["cone_angle"]
        # Softness 1 would make a zero-width beam: keep it positive.
        beam = max(cone * (1.0 - light.params["cone_softness"]), 1e-3)
        return {"type": "spot", "to_world": to_world, "intensity": rgb, "cutoff_angle": cone, "beam_width": beam}
    if form == "envmap":
        return {"type": "envmap", "bitmap": mi.Bitmap(dome_pixels(shot, light)), "to_world": to_world}
    return {"type": form, "to_world": to_world, "emitter": {"type": "area", "radiance": rgb}}


def emitter_dicts(shot: Shot, weights: dict[str, float] | None = None) -> dict[str, dict]:
    """Mitsuba dicts of every light of the shot at its first frame, by
    :func:`light_key`. Raises ShotError for a dome texture that cannot be used.
    weights: each light's ``sampling_weight`` by key (:func:`selection_weights`); None:
    Mitsuba's default, 1 each (light samples choose uniformly)."""
    out = {}
    for i, light in enumerate(shot.lights):
        key = light_key(i, light)
        out[key] = _emitter(shot, light)
        if weights is not None:
            target = out[key]["emitter"] if "emitter" in out[key] else out[key]  # an area light's emitter
            target["sampling_weight"] = float(weights[key])
    return out


# Share of the light samples spread evenly over the lights whatever their weights: a light
# that sends little towards the subject as a whole may still light a part of it alone (a rim
# on the jaw line), and a light sample chosen with probability p costs variance ∝ 1/p there.
UNIFORM_SHARE = 0.25
_LUMINANCE = np.array([0.2126, 0.7152, 0.0722])  # Rec.709


def _toward_camera(omega: np.ndarray, camera_dir: np.ndarray) -> np.ndarray:
    """Mean of max(0, n·ω) over normals n on the hemisphere facing the camera, for unit
    directions ω (…, 3) towards a light: 1/2 facing the camera, 1/4 side-on, 0 from behind
    (linear in ω·c between them): how much a light can reach of what the camera sees."""
    return (1.0 + np.clip(omega @ camera_dir, -1.0, 1.0)) / 4.0


def _dome_reach(shot: Shot, light: Light, camera_dir: np.ndarray) -> float:
    """∫ luminance L(ω) · :func:`_toward_camera` dω over the dome's latlong (sr-weighted)."""
    pixels = dome_pixels(shot, light)
    h, w = pixels.shape[:2]
    theta = (np.arange(h) + 0.5) / h * math.pi  # Mitsuba's envmap: v = θ / π, u = atan2(x, −z) / 2π
    phi = (np.arange(w) + 0.5) / w * 2.0 * math.pi
    st, ct = np.sin(theta)[:, None], np.cos(theta)[:, None]
    local = np.stack(np.broadcast_arrays(st * np.sin(phi)[None, :], ct, -st * np.cos(phi)[None, :]), axis=-1)
    _, to_world = _placement(light, light.world_from_light[0])
    omega = local @ to_world[:3, :3].T
    d_omega = (math.pi / h) * (2.0 * math.pi / w) * st  # solid angle of a texel
    return float(np.sum((pixels @ _LUMINANCE) * _toward_camera(omega, camera_dir) * d_omega))


def _reach(shot: Shot, light: Light, subject: np.ndarray, camera_dir: np.ndarray) -> float:
    """Luminance a light sends to a point at ``subject`` (world, stage units) on the side
    the camera sees: solid angle × radiance for shapes (projected area / d²), intensity / d²
    for points and spots, irradiance for a distant light, the dome's integral."""
    form = mitsuba_form(light)
    if form == "envmap":
        return _dome_reach(shot, light, camera_dir)
    m = light.world_from_light[0]
    lum = float(emitted_rgb(light) @ _LUMINANCE)
    if form == "directional":
        omega = m[:3, 2] / max(np.linalg.norm(m[:3, 2]), 1e-12)  # UsdLux's light travels along −Z
        return lum * float(_toward_camera(omega, camera_dir))
    offset = m[:3, 3] - subject
    d2 = max(float(offset @ offset), 1e-12)
    omega = offset / math.sqrt(d2)
    if form in ("point", "spot"):
        return lum / d2 * float(_toward_camera(omega, camera_dir))
    area = world_area(light)
    if form in ("rectangle", "disk"):  # one-sided, facing its −Z
        facing = -m[:3, 2] / max(np.linalg.norm(m[:3, 2]), 1e-12)
        projected = area * max(float(-omega @ facing), 0.0)
    else:  # sphere: a disc of a quarter of its area; cylinder: about its length × diameter
        projected = area / 4.0 if form == "sphere" else area / math.pi
    solid_angle = min(projected / d2, 2.0 * math.pi)
    return lum * solid_angle * float(_toward_camera(omega, camera_dir))


def selection_weights(shot: Shot, subject) -> dict[str, float]:
    """Each light's ``sampling_weight`` by :func:`light_key`: its share of what the lights
    send towards ``subject`` ((3,) world point, stage units: the characters' centre) on the
    side the camera sees (:func:`_reach`), mixed with :data:`UNIFORM_SHARE` of an even share,
    scaled to a mean of 1 (Mitsuba's default weight, which emissive surfaces keep)."""
    if not shot.lights:
        return {}
    subject = np.asarray(subject, np.float64)
    camera = np.asarray(shot.camera.world_from_camera[0], np.float64)[:3, 3]
    to_camera = camera - subject
    camera_dir = to_camera / max(float(np.linalg.norm(to_camera)), 1e-12)
    reach = np.array([max(_reach(shot, light, subject, camera_dir), 0.0) for light in shot.lights])
    n = len(reach)
    share = reach / reach.sum() if reach.sum() > 0 else np.full(n, 1.0 / n)
    weights = n * ((1.0 - UNIFORM_SHARE) * share + UNIFORM_SHARE / n)
    return {light_key(i, light): float(w) for i, (light, w) in enumerate(zip(shot.lights, weights))}


def light_updates(shot: Shot, frame_index: int) -> dict[str, np.ndarray]:
    """``mi.traverse`` values placing every *animated* light at frame
    ``frame_index`` (0 = the shot's first frame): ``<key>.to_world`` (4, 4)
    float64 or ``<key>.position`` (3,) float64. Static lights are left out."""
    out = {}
    for i, light in enumerate(shot.lights):
        if light.animated:
            suffix, value = _placement(light, light.world_from_light[frame_index])
            out[f"{light_key(i, light)}.{suffix}"] = value
    return out


__all__ = ["emitter_dicts", "selection_weights", "UNIFORM_SHARE", "placement", "dome_pixels", "light_updates", "light_key", "mitsuba_form", "world_area", "emitted_rgb",
           "procedural_sky", "FLIP_Z"]
