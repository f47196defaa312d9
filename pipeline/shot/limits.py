"""What one frame may ask for: bounds on resolution and samples, and the memory it needs.

A frame too big for the machine used to end in a segfault (past ``ulimit -v``)
or in an internal Dr.Jit error; :func:`check_frame` refuses it first, with the
estimate and the limit it was compared against in the message.

**Memory model** (peak of one frame, calibrated on Mitsuba 3.9.1 ``llvm_ad_rgb``
with ``/usr/bin/time -v`` and ``/proc/self/status`` VmHWM/VmPeak, renders of
the tiny test shot from 64² to 4096²): a fixed part (Python, pxr, Mitsuba,
libLLVM) plus bytes per *pixel*. Samples per pixel do not count: on LLVM the
path tracer runs as one symbolic kernel over the width × height × spp
wavefront, and only the image blocks are stored (1024² used 0.79 GB at 1, 4,
16 and 64 spp alike), so splitting samples into passes would save nothing
(and Mitsuba 3.9 deprecates ``samples_per_pass``). Per pixel: the beauty pass
and its copies ~100 B, the PNG preview ~90 B, the albedo/N guide pass ~150 B,
the data pass ~95 B plus ~21 B per data layer after the first, OIDN ~650 B.
Summed, it errs high by up to ~30 % when every layer is written (the passes'
peaks overlap less than that), and is within ~5 % for the others. Address space
(what ``RLIMIT_AS`` counts) is ~1.1× the resident bytes per pixel over a
larger fixed part (thread stacks and malloc arenas: ~1.9 GB with 2 threads).
"""

from __future__ import annotations

import resource

from pipeline.shot.data import Shot, ShotError

INT32_MAX = 2**31 - 1
MAX_SEED = 2**32 - 1  # Mitsuba's render seed is a uint32
# Dr.Jit indexes an LLVM array with 32 bits: the beauty's wavefront of
# width × height × spp lanes must fit (Mitsuba 3.9 would split it into passes,
# silently dropping samples when spp does not divide evenly).
MAX_LANES = 2**32 - 1
# ... and so must an image block of pixels × channels: the widest is the data
# pass's (7 AOV channels + RGBA + weight), 16 with room to spare.
MAX_BLOCK_CHANNELS = 16
MAX_PIXELS = 2**32 // MAX_BLOCK_CHANNELS

BASE_RESIDENT = 340 * 2**20
BASE_ADDRESS = 1900 * 2**20
ADDRESS_PER_RESIDENT = 1.1
BYTES_PER_PIXEL = {"beauty": 100, "preview": 90, "guides": 150, "data": 95, "data_layer": 21, "denoise": 650,
                   "cryptomatte": 400, "cryptomatte_type": 100, "motion": 80}
GUIDE_LAYERS = ("albedo", "N")
# Cryptomatte types (pipeline.scene.cryptomatte.TYPES; not imported: the scene comes after the shot).
# Their id pass is estimated, not calibrated as the figures above: 16 samples' hit ids
# (4 B in Dr.Jit, 8 + 4 B in NumPy) and the ranking's chunked work, then 6 float RGBA
# ranks (96 B) per type, held until the EXR is written.
CRYPTOMATTE_LAYERS = ("CryptoObject", "CryptoMaterial")
# A motion-blurred frame (pipeline.scene.motion_blur) also holds float64 sums of the beauty (32 B)
# and the guides (48 B) across its passes: estimated, like the Cryptomatte figures.


def bytes_per_pixel(aovs, *, preview: bool = True, denoise: bool = False, motion: bool = False) -> int:
    """Resident bytes per pixel of one frame writing ``aovs`` (see the module docstring);
    ``motion``: the frame is motion blurred (sub-frame passes summed)."""
    cost = BYTES_PER_PIXEL
    total = cost["beauty"] + (cost["preview"] if preview else 0) + (cost["motion"] if motion else 0)
    if denoise or any(a in GUIDE_LAYERS for a in aovs):
        total += cost["guides"]
    crypto = [a for a in aovs if a in CRYPTOMATTE_LAYERS]
    if crypto:
        total += cost["cryptomatte"] + cost["cryptomatte_type"] * len(crypto)
    data = [a for a in aovs if a not in GUIDE_LAYERS and a not in CRYPTOMATTE_LAYERS]
    if data:
        total += cost["data"] + cost["data_layer"] * (len(data) - 1)
    if denoise:
        total += cost["denoise"]
    return total


def frame_memory(width: int, height: int, aovs, *, preview: bool = True, denoise: bool = False,
                 motion: bool = False) -> tuple[int, int]:
    """(resident, address space) bytes one frame is estimated to need, the process included."""
    per_pixel = bytes_per_pixel(aovs, preview=preview, denoise=denoise, motion=motion) * width * height
    return BASE_RESIDENT + per_pixel, max(BASE_ADDRESS, _status_bytes("VmSize")) + int(ADDRESS_PER_RESIDENT * per_pixel)


def _meminfo_bytes(key: str, file: str = "/proc/meminfo") -> int | None:
    try:
        with open(file) as fh:
            for line in fh:
                if line.startswith(key + ":"):
                    return int(line.split()[1]) * 1024  # kB
    except (OSError, ValueError, IndexError):
        pass
    return None


def _status_bytes(key: str) -> int:
    return _meminfo_bytes(key, "/proc/self/status") or 0


def memory_limits() -> list[tuple[str, int, bool]]:
    """What this process may use: (name, bytes, counts address space rather than
    resident memory), for MemAvailable (plus what this process already holds) and
    RLIMIT_AS / RLIMIT_DATA where they are set."""
    out = []
    available = _meminfo_bytes("MemAvailable")
    if available is not None:
        out.append(("MemAvailable", available + _status_bytes("VmRSS"), False))
    for name in ("RLIMIT_AS", "RLIMIT_DATA"):
        soft, _ = resource.getrlimit(getattr(resource, name))
        if soft != resource.RLIM_INFINITY:
            out.append((name, soft, True))
    return out


def _gib(n: float) -> str:
    return f"{n / 2**30:.1f} GiB"


def check_bounds(width, height, spp, origin: dict[str, str]) -> None:
    """Width, height and spp whole numbers in 1..2**31-1, and a frame Dr.Jit can
    index. ``origin`` names where each value was set (``--width``, ``file: prim:
    resolution``) for the message."""
    origin = {k: origin.get(k, k) for k in ("width", "height", "spp")}
    for name, value in (("width", width), ("height", height), ("spp", spp)):
        # an option reads "--spp 0 ...", an attribute "file: prim: resolution: width 0 ..."
        what = f"{origin[name]} {value!r}" if origin[name].startswith("--") else f"{origin[name]}: {name} {value!r}"
        if isinstance(value, bool) or not isinstance(value, int):
            raise ShotError(f"{what} is not a whole number")
        if value < 1:
            raise ShotError(f"{what} must be at least 1")
        if value > INT32_MAX:
            raise ShotError(f"{what} must be at most {INT32_MAX} (a 32-bit integer)")
    where = " and ".join(dict.fromkeys((origin["width"], origin["height"])))
    if width * height > MAX_PIXELS:
        raise ShotError(f"{where}: {width}×{height} = {width * height} pixels is more than Dr.Jit can index "
                        f"in one image ({MAX_PIXELS}, e.g. 16384×16384)")
    if width * height * spp > MAX_LANES:
        both = " and ".join(dict.fromkeys((where, origin["spp"])))
        raise ShotError(f"{both}: {width}×{height} pixels × {spp} spp = {width * height * spp} samples is more "
                        f"than one Dr.Jit wavefront can index ({MAX_LANES}); lower the samples or the resolution")


def check_frame(shot: Shot, origin: dict[str, str], *, preview: bool = True) -> None:
    """Refuse a frame of ``shot`` (with its overrides applied) that is out of
    bounds or will not fit in memory (:func:`frame_memory` vs :func:`memory_limits`)."""
    origin = {k: origin.get(k, f"{shot.path}: {k}") for k in ("width", "height", "spp")}
    check_bounds(shot.width, shot.height, shot.spp, origin)
    motion = shot.motion is not None
    resident, address = frame_memory(shot.width, shot.height, shot.aovs, preview=preview, denoise=shot.denoise,
                                     motion=motion)
    per_pixel = bytes_per_pixel(shot.aovs, preview=preview, denoise=shot.denoise, motion=motion)
    over = [(limit, name, counts_address) for name, limit, counts_address in memory_limits()
            if (address if counts_address else resident) > limit]
    if not over:
        return
    limit, name, counts_address = min(over)  # the tightest limit is the one to report
    need = address if counts_address else resident
    base = need - (int(ADDRESS_PER_RESIDENT * per_pixel) if counts_address else per_pixel) * shot.width * shot.height
    where = " and ".join(dict.fromkeys((origin["width"], origin["height"])))
    layers = f"{len(shot.aovs)} AOV layer(s)" + (", denoised" if shot.denoise else "")
    raise ShotError(
        f"{where}: a {shot.width}×{shot.height} frame with {layers} needs about {_gib(need)} of "
        f"{'address space' if counts_address else 'memory'} (estimate: {_gib(base)} + "
        f"{per_pixel * (ADDRESS_PER_RESIDENT if counts_address else 1):.0f} bytes per pixel), more than the "
        f"{_gib(limit)} this process may use ({name}); lower --width/--height, write fewer layers (--aovs) "
        "or render on a bigger machine")


__all__ = ["MAX_SEED", "check_frame", "check_bounds", "frame_memory", "bytes_per_pixel", "memory_limits", "INT32_MAX",
           "MAX_LANES", "MAX_PIXELS", "BYTES_PER_PIXEL"]
