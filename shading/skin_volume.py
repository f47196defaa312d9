"""The skin's scattering volume at ``final`` quality, coloured by the skin maps.

Mitsuba's own textured medium (``heterogeneous``) takes a 3-D grid whose placement
is not a scene parameter, and it tracks extinction by its scalar maximum: with
skin's extinction 5x apart between red and blue most of red's collisions are null
ones: in a trial it rendered slower and darker in red than ``homogeneous``, and its
calibration did not repeat. Only the colour needs to vary, so this medium keeps a homogeneous,
per-channel extinction (sampled analytically, as ``homogeneous`` is) and looks its
single-scattering albedo up in a world-space grid that moves with the head:

* :class:`SkinVolume` (plugin ``facerender_skin_volume``): the medium. Its
  parameters ``albedo_grid`` (R, R, R, 3), ``bbox_min`` and ``inv_size`` are
  ``mi.traverse`` parameters, written every frame with the rest of the scene.
* :class:`SkinVolumeGrid`: builds those three every frame from the skin groups'
  vertices (world space, as the rig moved them) and their blended albedo maps
  (blush and wrinkle included). Each vertex turns its map colour into the
  albedo the medium needs to render that colour (the boundary's calibration and
  van de Hulst's inversion, :mod:`shading.materials`, as one lookup table).
  Every voxel within :data:`SPLAT_RADIUS` voxels of a vertex takes the nearest
  vertex's value; deeper voxels take it from coarser grids (:data:`LEVELS`), so
  a walk keeps the colour of the skin around it centimetres deep, as the
  entry-point albedo of production renderers' random walks does.

The extinction stays the tone's: the maps change the colour of the skin, not how
far light travels in it (skin's mean free paths). With a constant map the medium
renders as ``homogeneous`` does with the same values (a test holds this), so the
calibration table applies unchanged.
"""

from __future__ import annotations

import itertools
from functools import reduce

import numpy as np

from rig.backend import Float, TensorXf, UInt32, dr
from shading.materials import calibrated_albedo, single_scattering_albedo, skin_scattering

PLUGIN = "facerender_skin_volume"
# Voxels per side of the cube around the skin (ICT's head and neck: 3.1 mm voxels).
GRID_RESOLUTION = 112
# How far (in voxels) a vertex colours the volume around it. Coarser grids (LEVELS: their
# voxel sizes, in fine voxels), splatted the same way, colour the deeper voxels: red
# light's walks reach centimetres deep, and a walk that deep should still take the
# colour of the skin it entered through, as production renderers' random walks do.
# Beyond the coarsest level's reach (12 cm on the ICT head: all of it), the tone's own albedo.
SPLAT_RADIUS = 2
LEVELS = (1, 4, 16)
# Entries per channel of the colour -> single-scattering albedo table.
LUT_SIZE = 1024

_VERTEX_BITS = 20  # of a packed (distance, vertex) key; the distance takes the other 12
_EMPTY = 0xFFFFFFFF
_registered: set[str] = set()


def scattering_lut() -> np.ndarray:
    """(LUT_SIZE, 3) float32: the single-scattering albedo that renders as colour
    ``i / (LUT_SIZE - 1)`` behind the final skin boundary, per channel."""
    c = np.linspace(0.0, 1.0, LUT_SIZE)[:, None].repeat(3, axis=1)
    return single_scattering_albedo(calibrated_albedo(c)).astype(np.float32)


def register() -> None:
    """Make ``facerender_skin_volume`` known to Mitsuba's current variant (idempotent)."""
    import mitsuba as mi

    if mi.variant() in _registered:
        return
    mi.register_medium(PLUGIN, lambda props: _medium_class()(props))
    _registered.add(mi.variant())


def skin_volume_dict(albedo, meters_per_unit: float = 0.01, resolution: int = GRID_RESOLUTION) -> dict:
    """The medium of a skin tone (linear diffuse colour ``albedo``), in stage units: the
    extinction of :func:`shading.materials.skin_medium` and, until the first frame is
    written, its albedo everywhere."""
    import mitsuba as mi

    single, sigma_t = skin_scattering(calibrated_albedo(albedo), meters_per_unit)
    return {"type": PLUGIN, "sigma_t": mi.ScalarColor3f(sigma_t), "albedo": mi.ScalarColor3f(single),
            "resolution": int(resolution), "phase": {"type": "isotropic"}}


_class_cache: dict = {}


def _medium_class():
    """The medium class of the current variant (Mitsuba's base classes are per variant)."""
    import mitsuba as mi

    cls = _class_cache.get(mi.variant())
    if cls is not None:
        return cls

    class SkinVolume(mi.Medium):
        """Homogeneous per-channel extinction, single-scattering albedo from a grid
        over a world-space cube (module docstring)."""

        def __init__(self, props):
            super().__init__(props)  # the phase function, sample_emitters
            self.m_is_homogeneous = True  # distances sampled analytically from sigma_t
            self.m_has_spectral_extinction = True
            self.sigma_t = mi.Color3f(props["sigma_t"])
            R = int(props.get("resolution", GRID_RESOLUTION))
            fallback = np.asarray(props["albedo"], np.float32)
            self.albedo_grid = TensorXf(Float(np.tile(fallback, R ** 3)), (R, R, R, 3))
            self.bbox_min = mi.Point3f(-1e6)  # huge until the first frame: the fallback everywhere
            self.inv_size = Float(5e-7)
            dr.make_opaque(self.sigma_t, self.bbox_min, self.inv_size)
            self._texture = mi.Texture3f(self.albedo_grid, use_accel=False, filter_mode=dr.FilterMode.Linear,
                                         wrap_mode=dr.WrapMode.Clamp)

        def get_majorant(self, mei, active=True):
            return mi.UnpolarizedSpectrum(self.sigma_t)

        def intersect_aabb(self, ray):
            # unbounded: the medium is the inside of the skin's shapes
            return mi.Bool(True), mi.Float(0.0), mi.Float(dr.inf)

        def get_scattering_coefficients(self, mei, active=True):
            uvw = (mei.p - self.bbox_min) * self.inv_size
            albedo = mi.Color3f(self._texture.eval(uvw, active))
            sigma_t = mi.UnpolarizedSpectrum(self.sigma_t)
            return sigma_t * albedo, mi.UnpolarizedSpectrum(0.0), sigma_t

        def traverse(self, callback):
            flags = mi.ParamFlags.NonDifferentiable
            callback.put("albedo_grid", self.albedo_grid, flags)
            callback.put("bbox_min", self.bbox_min, flags)
            callback.put("inv_size", self.inv_size, flags)

        def parameters_changed(self, keys=()):
            self._texture.set_tensor(self.albedo_grid)

        def to_string(self):
            return f"SkinVolume[grid={self.albedo_grid.shape}, sigma_t={self.sigma_t}]"

    _class_cache[mi.variant()] = SkinVolume
    return SkinVolume


class SkinVolumeGrid:
    """The per-frame parameters of one :class:`SkinVolume` from the skin groups inside it.

    groups: one (texcoords (V, 2) Mitsuba texcoords of the group's vertices, map
    resolution R, albedo gain (3,) the group's maps carry at final quality) per skin
    group, in the order :meth:`frame` receives them. albedo: the skin tone's linear
    diffuse colour (what unreached voxels scatter as)."""

    def __init__(self, groups, albedo, resolution: int = GRID_RESOLUTION, radius: int = SPLAT_RADIUS):
        self.resolution = R = int(resolution)
        self.radius = int(radius)
        self._texel3 = []  # per group: (3V,) UInt32 flat index of each vertex's texel channel
        self._ungain = []  # per group: Float (3V,) undoing the final gain (the maps' own colour)
        total = 0
        for texcoords, map_res, gain in groups:
            uv = np.asarray(texcoords, np.float64).reshape(-1, 2)
            x = np.clip(np.floor(uv[:, 0] * map_res), 0, map_res - 1).astype(np.int64)
            y = np.clip(np.floor(uv[:, 1] * map_res), 0, map_res - 1).astype(np.int64)
            texel = (y * map_res + x)[:, None] * 3 + np.arange(3)
            self._texel3.append(UInt32(texel.ravel().astype(np.uint32)))
            g = 1.0 / np.maximum(np.asarray(gain, np.float64).reshape(3), 1e-6)
            self._ungain.append(Float(np.tile(g, len(uv)).astype(np.float32)))
            total += len(uv)
        if R % LEVELS[-1]:
            raise ValueError(f"a skin volume's resolution must be a multiple of {LEVELS[-1]}, not {R}")
        if total >= 1 << _VERTEX_BITS:
            raise ValueError(f"a skin volume holds at most {(1 << _VERTEX_BITS) - 1} vertices, not {total}")
        self.num_vertices = total
        self._lut = Float(scattering_lut().ravel())
        self._fallback = [float(v) for v in single_scattering_albedo(calibrated_albedo(albedo)).reshape(3)]
        offsets = np.array(list(itertools.product(range(-radius, radius + 1), repeat=3)), np.int32)
        self._stencil = [UInt32((offsets[:, k] + radius).astype(np.uint32)) for k in range(3)]  # shifted >= 0
        self._stencil_size = len(offsets)

    def _splat(self, keys, at, R: int, first: int) -> None:
        """Every voxel of the (R^3,) ``keys`` within the radius of a vertex keeps the least
        (distance, vertex) key; ``at``: the vertices in voxel units, numbered from ``first``."""
        import mitsuba as mi

        r, S = self.radius, self._stencil_size
        lane = dr.arange(UInt32, dr.width(at) * S)
        v, s = lane // S, lane % S
        q = dr.gather(mi.Point3f, at, v)
        cell = mi.Vector3i(dr.floor(q)) + mi.Vector3i(*(mi.Int32(dr.gather(UInt32, self._stencil[k], s)) - r
                                                       for k in range(3)))
        d = dr.norm(mi.Vector3f(cell) + 0.5 - q)
        near = dr.all((cell >= 0) & (cell < R)) & (d <= r + 0.5)
        key = (UInt32(dr.minimum(d / (r + 0.5), 1.0) * 4095.0) << _VERTEX_BITS) | (v + first)
        dr.scatter_reduce(dr.ReduceOp.Min, keys, key, UInt32((cell.z * R + cell.y) * R + cell.x), near)

    def vertex_albedo(self, albedo_maps, group: int):
        """(3V,) Float: the single-scattering albedo at each vertex of ``group``, from its
        (R, R, 3) albedo map (linear, with the final gain)."""
        colour = dr.gather(Float, albedo_maps.array, self._texel3[group]) * self._ungain[group]
        channel = dr.arange(UInt32, dr.width(colour)) % 3
        x = dr.clip(colour, 0.0, 1.0) * (LUT_SIZE - 1)
        i = dr.minimum(UInt32(x), LUT_SIZE - 2)
        t = x - Float(i)
        lo = dr.gather(Float, self._lut, i * 3 + channel)
        hi = dr.gather(Float, self._lut, (i + 1) * 3 + channel)
        return dr.lerp(lo, hi, t)

    def frame(self, positions, albedo_maps):
        """The medium's (albedo_grid TensorXf (R, R, R, 3), bbox_min (1 point), inv_size
        (1,)) for one frame. positions: per group, (3V,) Float world-space vertex
        positions (xyz interleaved); albedo_maps: per group, its (R, R, 3) TensorXf."""
        import mitsuba as mi

        R = self.resolution
        points = [dr.unravel(mi.Point3f, p) for p in positions]
        lo = [reduce(dr.minimum, [dr.min(p[k]) for p in points]) for k in range(3)]  # (1,) each
        hi = [reduce(dr.maximum, [dr.max(p[k]) for p in points]) for k in range(3)]
        # A cube around the skin, a voxel to spare at its faces (outside it there is no skin).
        side = reduce(dr.maximum, [h - l for l, h in zip(lo, hi)]) * (R / (R - 2.0))
        bbox_min = mi.Point3f(*(0.5 * (l + h) - 0.5 * side for l, h in zip(lo, hi)))
        inv_size = dr.rcp(side)

        alphas = dr.zeros(Float, 3 * self.num_vertices)
        keys = [dr.full(UInt32, _EMPTY, (R // level) ** 3) for level in LEVELS]
        first = 0
        for g, (p, maps) in enumerate(zip(points, albedo_maps)):
            V = dr.width(p)
            dr.scatter(alphas, self.vertex_albedo(maps, g), dr.arange(UInt32, 3 * V) + 3 * first)
            at = (p - bbox_min) * (inv_size * R)  # in fine voxels
            for level, level_keys in zip(LEVELS, keys):
                self._splat(level_keys, at * (1.0 / level), R // level, first)
            first += V

        # each fine voxel: the nearest vertex of the finest level that reached it, else the tone
        i = dr.arange(UInt32, R ** 3)
        x, y, z = i % R, (i // R) % R, i // (R * R)
        key = dr.full(UInt32, _EMPTY, R ** 3)
        for level, level_keys in reversed(list(zip(LEVELS, keys))):
            n = R // level
            k = dr.gather(UInt32, level_keys, ((z // level) * n + y // level) * n + x // level)
            key = dr.select(k != _EMPTY, k, key)
        has = key != _EMPTY
        vertex = key & ((1 << _VERTEX_BITS) - 1)
        albedo = mi.Color3f(*(dr.select(has, dr.gather(Float, alphas, vertex * 3 + c, has), self._fallback[c])
                              for c in range(3)))
        grid = TensorXf(dr.ravel(albedo), (R, R, R, 3))
        dr.eval(grid, bbox_min, inv_size)
        return grid, bbox_min, inv_size


__all__ = ["PLUGIN", "GRID_RESOLUTION", "SPLAT_RADIUS", "SkinVolumeGrid", "register", "scattering_lut",
           "skin_volume_dict"]
