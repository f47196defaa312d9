"""Solid (3-D) procedural noise in Dr.Jit: hashed value noise, fractal sums and Worley cells.

Evaluated at the skin's **rest positions** (cm, the mesh's rest space) rather than in UV,
so a pore or a freckle has the same size wherever the UV map stretches, and the result
does not depend on the map's resolution. Deterministic: every lattice value comes from
an integer hash of the cell and the ``seed`` (no random state). One lane per texel; the
caller evaluates.
"""

from __future__ import annotations

from rig.backend import Float, UInt32, dr


def _mix(h: UInt32) -> UInt32:
    """A 32-bit integer finaliser (the avalanche steps of MurmurHash3's fmix32)."""
    h = h ^ (h >> 16)
    h = h * 0x85EBCA6B
    h = h ^ (h >> 13)
    h = h * 0xC2B2AE35
    return h ^ (h >> 16)


def cell_hash(ix, iy, iz, seed: int) -> UInt32:
    """Hash of an integer lattice cell (Int32 coordinates, any sign) and a seed."""
    h = _mix(UInt32(ix) * 0x8DA6B343 ^ UInt32(seed & 0xFFFFFFFF))
    h = _mix(h ^ (UInt32(iy) * 0xD8163841))
    return _mix(h ^ (UInt32(iz) * 0xCB1AB31F))


def unit_float(h: UInt32) -> Float:
    """[0, 1) from the top 24 bits of a hash."""
    return Float(h >> 8) * (1.0 / (1 << 24))


def value_noise(p, cell_cm: float, seed: int) -> Float:
    """Smooth noise in [-1, 1] at points ``p`` (Array3f, cm): a lattice of ``cell_cm`` cells,
    random values at its corners, smoothstep-trilinear between them."""
    from rig.backend import Array3f

    q = Array3f(p) * (1.0 / cell_cm)
    base = dr.floor(q)
    f = q - base
    f = f * f * (3.0 - 2.0 * f)
    i = [dr.int32_array_t(Float)(base[k]) for k in range(3)]
    out = Float(0.0)
    for dx in (0, 1):
        wx = f.x if dx else 1.0 - f.x
        for dy in (0, 1):
            wy = f.y if dy else 1.0 - f.y
            for dz in (0, 1):
                wz = f.z if dz else 1.0 - f.z
                v = unit_float(cell_hash(i[0] + dx, i[1] + dy, i[2] + dz, seed)) * 2.0 - 1.0
                out = dr.fma(wx * wy * wz, v, out)
    return out


def fractal_noise(p, cell_cm: float, octaves: int, seed: int, gain: float = 0.5) -> Float:
    """Sum of ``octaves`` of :func:`value_noise`, each half the cell size and ``gain`` the
    amplitude of the last, normalised so the amplitudes sum to 1."""
    out, amp, total = Float(0.0), 1.0, 0.0
    for o in range(octaves):
        out += amp * value_noise(p, cell_cm / 2 ** o, seed + 7919 * o)
        total += amp
        amp *= gain
    return out * (1.0 / total)


def worley(p, cell_cm: float, seed: int, occupancy: float = 1.0):
    """Nearest feature point of a jittered lattice (Worley 1996, "A cellular texture basis
    function"): one point per ``cell_cm`` cell, present with probability ``occupancy``.

    Returns (distance Float, cm, to the nearest present point — 1e3 where none is within
    the 27 neighbouring cells; its cell's hash UInt32, for per-feature random sizes)."""
    from rig.backend import Array3f

    q = Array3f(p) * (1.0 / cell_cm)
    base = dr.floor(q)
    i = [dr.int32_array_t(Float)(base[k]) for k in range(3)]
    best = Float(1e3)
    best_hash = UInt32(0)
    for dx in (-1, 0, 1):
        for dy in (-1, 0, 1):
            for dz in (-1, 0, 1):
                h = cell_hash(i[0] + dx, i[1] + dy, i[2] + dz, seed)
                jitter = Array3f(unit_float(_mix(h ^ 0x68E31DA4)), unit_float(_mix(h ^ 0xB5297A4D)),
                                 unit_float(_mix(h ^ 0x1B56C4E9)))
                present = unit_float(h) < occupancy
                d = dr.norm(base + Array3f(dx, dy, dz) + jitter - q) * cell_cm
                closer = present & (d < best)
                best = dr.select(closer, d, best)
                best_hash = dr.select(closer, h, best_hash)
    return best, best_hash


__all__ = ["cell_hash", "unit_float", "value_noise", "fractal_noise", "worley"]
