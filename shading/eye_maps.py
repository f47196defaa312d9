"""The eyes' procedural albedo maps: an iris and a sclera, baked once per scene build into
the eye meshes' own UV layouts (:class:`shading.uv_layout.UVLayout`).

Every texel is coloured by where its point lies on the eyeball at rest, in polar
coordinates about the eye's optical axis (:func:`eye_polar`): ``θ``, the angle from the
axis at the eye's centre (degrees), and ``φ``, the azimuth about the axis (radians; 0 is
the mesh's +Y, up, π/2 its +X). The recipe (:class:`shading.materials.EyeMapSpec`) gives
the centre, the axis and the angles of the limbus and pupil at rest.

Because the pattern is painted on the rest surface and carried by the UVs, it moves with
the mesh: ICT's ``PupilDilate_L/R`` shapes push the inner iris outwards, so the pupil
(and the fibres around it) stretch with them, and the eye joints' rotations carry the
whole map with the eyeball.

Iris (``kind = "iris"``), outward from the axis, as ``ρ = θ / limbus``:
pupil (near black) → a dark pupillary ruff → the pupillary zone, lighter and warmer →
the collarette, an irregular lighter ridge at about ρ 0.5 → the ciliary zone with radial
fibres and dark crypts → a darker limbal ring → (under the sclera's clear cornea) the
sclera's colour → from 34° on, the eye's dark interior (seen only through a dilated pupil).
Sclera (``kind = "sclera"``): its material colour, warmer and a little yellow and red
towards the corners (φ near ±90°), with faint branching veins that thin towards the limbus.

Colours are linear Rec.709 albedos; the iris and sclera tone is the material's
``diffuseColor``.
"""

from __future__ import annotations

import numpy as np

from shading.uv_layout import UVLayout

#: The pupil's albedo: the retina seen through a small pupil reflects almost nothing.
PUPIL_ALBEDO = (0.012, 0.010, 0.009)
#: The eye's interior (choroid), what a dilated pupil shows of the iris mesh's far side.
INTERIOR_ALBEDO = (0.008, 0.006, 0.005)
#: ρ of the collarette and its wander (share of ρ), the limbal ring's start (ρ).
COLLARETTE_RHO, COLLARETTE_WANDER = 0.5, 0.05
LIMBAL_RING_RHO = 0.84
#: Where the iris mesh turns to sclera colour (ρ), and to the dark interior (degrees).
IRIS_EDGE_RHO = (1.0, 1.12)
INTERIOR_DEG = (30.0, 38.0)
#: Sclera: the angle (degrees) from which the corners warm, the veins' range (degrees).
SCLERA_CORNER_DEG = (28.0, 75.0)
VEIN_DEG = (24.0, 80.0)
#: Linear RGB the sclera moves towards at its corners: yellowed (old tissue) and reddened.
SCLERA_CORNER_TINT = (0.80, 0.62, 0.50)
VEIN_COLOUR = (0.45, 0.10, 0.08)


def eye_polar(points: np.ndarray, center, axis, up=(0.0, 1.0, 0.0)) -> tuple[np.ndarray, np.ndarray]:
    """(θ degrees, φ radians) of ``points`` (…, 3), mesh rest space, cm, about the eye at
    ``center`` looking along ``axis``: θ from the axis, φ about it, from ``up`` (projected
    off the axis) towards ``up × axis`` (the mesh's +X for an eye looking down +Z).
    Both (…,) float64."""
    a = np.asarray(axis, np.float64)
    a = a / np.linalg.norm(a)
    u = np.asarray(up, np.float64) - a * float(np.dot(up, a))
    u /= np.linalg.norm(u)
    x = np.cross(u, a)  # +X for a = +Z, u = +Y
    d = np.asarray(points, np.float64) - np.asarray(center, np.float64)
    r = np.maximum(np.linalg.norm(d, axis=-1), 1e-12)
    theta = np.degrees(np.arccos(np.clip(d @ a / r, -1.0, 1.0)))
    phi = np.arctan2(d @ x, d @ u)
    return theta, phi


def _smooth(t, lo, hi):
    """Smoothstep of ``t`` from ``lo`` (0) to ``hi`` (1)."""
    s = np.clip((np.asarray(t, np.float64) - lo) / (hi - lo), 0.0, 1.0)
    return s * s * (3.0 - 2.0 * s)


def periodic_noise(phi: np.ndarray, s: np.ndarray, cells_phi: int, cells_s: float, seed: int) -> np.ndarray:
    """Smooth value noise in [0, 1], periodic in ``phi`` (radians) with ``cells_phi`` lattice
    cells around the circle and ``cells_s`` cells per unit of ``s``; one lattice per ``seed``."""
    rng = np.random.default_rng(seed)
    rows = int(np.ceil(np.max(np.abs(s)) * cells_s)) + 3 if np.size(s) else 3
    lattice = rng.random((2 * rows + 1, cells_phi))
    x = (np.asarray(phi, np.float64) / (2.0 * np.pi)) % 1.0 * cells_phi
    y = np.asarray(s, np.float64) * cells_s + rows
    x0, y0 = np.floor(x).astype(np.int64), np.floor(y).astype(np.int64)
    fx, fy = _smooth(x - x0, 0.0, 1.0), _smooth(y - y0, 0.0, 1.0)
    x1 = (x0 + 1) % cells_phi
    x0 %= cells_phi
    y0 = np.clip(y0, 0, 2 * rows - 1)
    top = lattice[y0, x0] + fx * (lattice[y0, x1] - lattice[y0, x0])
    bottom = lattice[y0 + 1, x0] + fx * (lattice[y0 + 1, x1] - lattice[y0 + 1, x0])
    return top + fy * (bottom - top)


def _fbm(phi, s, cells_phi, cells_s, seed, octaves=3):
    """Sum of ``octaves`` noises, each twice the frequency and half the weight; [0, 1]."""
    total, weight, norm = 0.0, 1.0, 0.0
    for o in range(octaves):
        total = total + weight * periodic_noise(phi, s, cells_phi * 2 ** o, cells_s * 2 ** o, seed + 7919 * o)
        norm += weight
        weight *= 0.5
    return total / norm


def iris_albedo(theta: np.ndarray, phi: np.ndarray, base, limbus_deg: float, pupil_deg: float,
                sclera=(0.78, 0.74, 0.70), seed: int = 0) -> np.ndarray:
    """(…, 3) linear albedo of the iris at (θ degrees, φ radians) (module docstring).
    base: the iris's mean tone; sclera: the colour it turns to beyond the limbus."""
    rho = np.asarray(theta, np.float64) / limbus_deg
    rho_p = pupil_deg / limbus_deg
    base = np.asarray(base, np.float64)
    # radial fibres: fine around the circle, long along the radius
    fibres = _fbm(phi, rho, 160, 1.5, seed + 1, octaves=3)
    strands = 0.45 + 1.1 * fibres
    # the pupillary zone is lighter and warmer; the ciliary zone the base tone
    collarette = COLLARETTE_RHO + COLLARETTE_WANDER * (2.0 * periodic_noise(phi, 0.0 * rho, 12, 1.0, seed + 2) - 1.0)
    inner = _smooth(rho, collarette + 0.03, collarette - 0.03)  # 1 inside the collarette
    warm = np.array([1.55, 1.45, 1.05])
    tone = base * (1.0 + inner[..., None] * (warm - 1.0))
    ridge = np.exp(-((rho - collarette) / 0.025) ** 2)
    tone = tone * (1.0 + 0.45 * ridge[..., None]) * strands[..., None]
    # crypts: dark lacunae, radially elongated, either side of the collarette
    crypt_field = periodic_noise(phi, rho, 44, 7.0, seed + 3)
    crypts = _smooth(crypt_field, 0.7, 0.82) * _smooth(rho, 0.4, 0.47) * _smooth(rho, 0.85, 0.7)
    tone = tone * (1.0 - 0.45 * crypts[..., None])
    # the pupillary ruff and the limbal ring, darker
    ruff = _smooth(rho, rho_p + 0.05, rho_p)
    limbal = _smooth(rho, LIMBAL_RING_RHO, 1.0)
    tone = tone * (1.0 - 0.55 * ruff[..., None]) * (1.0 - 0.7 * limbal[..., None])
    pupil = _smooth(rho, rho_p, rho_p - 0.015)
    tone = tone + pupil[..., None] * (np.asarray(PUPIL_ALBEDO) - tone)
    out_iris = _smooth(rho, *IRIS_EDGE_RHO)
    tone = tone + out_iris[..., None] * (np.asarray(sclera, np.float64) - tone)
    interior = _smooth(theta, *INTERIOR_DEG)
    tone = tone + interior[..., None] * (np.asarray(INTERIOR_ALBEDO) - tone)
    return np.clip(tone, 0.0, 1.0).astype(np.float32)


def sclera_albedo(theta: np.ndarray, phi: np.ndarray, base, seed: int = 0) -> np.ndarray:
    """(…, 3) linear albedo of the sclera at (θ degrees, φ radians) (module docstring)."""
    theta = np.asarray(theta, np.float64)
    base = np.asarray(base, np.float64)
    corner = np.abs(np.sin(phi)) ** 2 * _smooth(theta, *SCLERA_CORNER_DEG)
    tone = base + 0.35 * corner[..., None] * (np.asarray(SCLERA_CORNER_TINT) * base / base.max() - base)
    # veins: the thin zero-crossings of a noise, stretched along the meridians (they run
    # towards the limbus), denser in the corners and fading towards the cornea
    s = np.log(np.maximum(theta, 1.0))
    field = _fbm(phi, s, 64, 1.2, seed + 11, octaves=3)
    line = np.exp(-((field - 0.5) / 0.012) ** 2)
    reach = _smooth(theta, VEIN_DEG[0], VEIN_DEG[0] + 14.0) * _smooth(theta, VEIN_DEG[1] + 20.0, VEIN_DEG[1])
    veins = line * reach * (0.15 + 0.85 * np.abs(np.sin(phi)) ** 2)
    tone = tone + 0.5 * veins[..., None] * (np.asarray(VEIN_COLOUR) - tone)
    return np.clip(tone, 0.0, 1.0).astype(np.float32)


def bake_eye_map(mesh, faces: np.ndarray, spec, base, sclera_colour=(0.78, 0.74, 0.70)) -> np.ndarray:
    """(R, R, 3) float32 linear albedo of the eye map ``spec``
    (:class:`shading.materials.EyeMapSpec`) over the UV layout of ``faces`` of ``mesh``
    (a :class:`rig.character.MeshTopology`; R = ``spec.resolution``; row 0 at v = 1), from
    each texel's rest point (:meth:`UVLayout.interpolate_np`). base: the material's
    ``diffuseColor``; sclera_colour: what an iris turns to beyond its limbus."""
    layout = UVLayout.build(mesh, spec.resolution, faces=np.asarray(faces, np.int64))
    points = layout.interpolate_np(np.asarray(mesh.rest_points, np.float64))
    theta, phi = eye_polar(points, spec.center, spec.axis)
    if spec.kind == "iris":
        return iris_albedo(theta, phi, base, spec.limbus_deg, spec.pupil_deg, sclera_colour, spec.seed)
    return sclera_albedo(theta, phi, base, spec.seed)


__all__ = ["PUPIL_ALBEDO", "bake_eye_map", "eye_polar", "iris_albedo", "periodic_noise", "sclera_albedo"]
