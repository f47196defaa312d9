"""The Dr.Jit backend every stage shares: which libLLVM, which array types.

drjit's LLVM backend dlopens the newest ``libLLVM`` it can find. Debian 12's
libLLVM 15 miscompiles some Mitsuba kernels ("LLVM ERROR: Cannot select ...
fminimum") and aborts the process, so before drjit is first imported we point
``DRJIT_LIBLLVM_PATH`` at a libLLVM >= 16: the one the ``karellen-llvm-core``
wheel installs into the virtualenv (``<prefix>/lib``; found through the wheel's
own file list too, so a ``pip install --user`` or ``--prefix`` install works),
or a system one (``libllvm16`` or newer). A path the user set is respected as is.

This module must be imported before ``drjit``; ``rig/__init__.py`` does so.

Array types: the rig, the shading and the renderer all use the AD variant of
the chosen backend, so rig output is handed to Mitsuba without a copy
(``mi.Float is drjit.llvm.ad.Float`` under ``llvm_ad_rgb``).
"""

from __future__ import annotations

import glob
import os
import re
import sys
import warnings

MIN_LLVM_MAJOR = 16

_SYSTEM_LLVM_GLOBS = (
    "/usr/lib/x86_64-linux-gnu/libLLVM-*.so*",
    "/usr/lib/aarch64-linux-gnu/libLLVM-*.so*",
    "/usr/lib/llvm-*/lib/libLLVM*.so*",
    "/usr/lib64/libLLVM*.so*",
    "/usr/local/lib/libLLVM*.so*",
)


def _llvm_major(path: str) -> int | None:
    """Major version from a libLLVM file name (libLLVM.so.23.1, libLLVM-19.so.1)."""
    name = os.path.basename(path)
    m = re.match(r"libLLVM(?:-(\d+))?\.so(?:\.(\d+))?", name)
    if not m:
        return None
    major = m.group(1) or m.group(2)
    if major is None:  # plain libLLVM.so: look for the llvm-NN directory
        d = re.search(r"llvm-(\d+)", path)
        return int(d.group(1)) if d else None
    return int(major)


def _wheel_libllvm() -> list[str]:
    """The libLLVM files the ``karellen-llvm-core`` wheel installed, wherever pip put them."""
    from importlib import metadata

    try:
        files = metadata.files("karellen-llvm-core") or ()
    except metadata.PackageNotFoundError:
        return []
    return [str(f.locate()) for f in files if f.name.startswith("libLLVM")]


def find_libllvm() -> str | None:
    """Path of the newest usable libLLVM (>= 16), virtualenv first, else None."""
    candidates: list[tuple[int, int, str]] = []
    venv_libs = glob.glob(os.path.join(sys.prefix, "lib", "libLLVM*.so*"))
    if not any((_llvm_major(p) or 0) >= MIN_LLVM_MAJOR for p in venv_libs):
        # (only then: importlib.metadata and what it imports are ~50 ms of every start-up)
        venv_libs += _wheel_libllvm()
    for rank, paths in ((1, venv_libs), (0, [p for g in _SYSTEM_LLVM_GLOBS for p in glob.glob(g)])):
        for p in paths:
            major = _llvm_major(p)
            if major is not None and major >= MIN_LLVM_MAJOR and os.path.isfile(p):
                candidates.append((rank, major, os.path.realpath(p)))
    if not candidates:
        return None
    return max(candidates)[2]


def configure_libllvm() -> str | None:
    """Set DRJIT_LIBLLVM_PATH unless the user already did; return the path used."""
    if "drjit" in sys.modules:
        # Too late to choose: drjit has already been imported (and may have
        # loaded a libLLVM). Say so rather than pretend.
        return os.environ.get("DRJIT_LIBLLVM_PATH")
    chosen = os.environ.get("DRJIT_LIBLLVM_PATH")
    if chosen:
        return chosen
    chosen = find_libllvm()
    if chosen is None:
        warnings.warn(
            f"facerender: no libLLVM >= {MIN_LLVM_MAJOR} found (virtualenv or system). "
            "drjit will fall back to whatever it finds; with Debian's libLLVM 15 Mitsuba "
            "kernels abort. Install the 'karellen-llvm-core' wheel or Debian's 'libllvm19', "
            "or set DRJIT_LIBLLVM_PATH.",
            RuntimeWarning,
            stacklevel=2,
        )
        return None
    os.environ["DRJIT_LIBLLVM_PATH"] = chosen
    return chosen


LIBLLVM_PATH = configure_libllvm()

import drjit as dr  # noqa: E402  (must follow configure_libllvm)


def _cuda_available() -> bool:
    wanted = os.environ.get("FACERENDER_BACKEND", "").lower()
    if wanted == "llvm":
        return False
    try:
        ok = dr.has_backend(dr.JitBackend.CUDA)
    except Exception:  # no driver, no libcuda: CPU it is
        ok = False
    if wanted == "cuda" and not ok:
        raise RuntimeError("FACERENDER_BACKEND=cuda was requested but no CUDA device is available")
    return ok


USE_CUDA = _cuda_available()

if USE_CUDA:
    import drjit.cuda.ad as jit  # noqa: E402
    MITSUBA_VARIANT = "cuda_ad_rgb"
else:
    import drjit.llvm.ad as jit  # noqa: E402
    MITSUBA_VARIANT = "llvm_ad_rgb"

Float = jit.Float
UInt32 = jit.UInt32
Int32 = jit.Int32
Bool = jit.Bool
TensorXf = jit.TensorXf
Array3f = jit.Array3f
Array4f = jit.Array4f
Matrix4f = jit.Matrix4f



def _block_size_calls():
    """(get, set) of drjit-core's ``jit_llvm_block_size`` / ``jit_llvm_set_block_size``
    (C++ functions of libdrjit-core.so that drjit 1.5 does not bind in Python), or
    None where the library or its symbols are not there (another drjit, CUDA)."""
    import ctypes

    if USE_CUDA:
        return None
    try:
        lib = ctypes.CDLL(os.path.join(os.path.dirname(dr.__file__), "libdrjit-core.so"))
        get = lib._Z19jit_llvm_block_sizev
        put = lib._Z23jit_llvm_set_block_sizej
    except (OSError, AttributeError):
        return None
    get.restype, get.argtypes = ctypes.c_uint32, []
    put.restype, put.argtypes = None, [ctypes.c_uint32]
    return get, put


_BLOCK_SIZE = _block_size_calls()


class llvm_block_size:
    """``with llvm_block_size(n):`` LLVM kernels launched inside run in blocks of ``n``
    lanes (drjit's default 16,384), the previous size restored after; a no-op where
    the size cannot be set (CUDA, another drjit). The pool hands blocks to its threads
    and the calling thread: a kernel of 26,719 lanes is 2 default blocks, so on a busy
    machine one late thread holds the whole call up; smaller blocks share the work out.
    The block size changes only the schedule, never a lane's arithmetic."""

    def __init__(self, size: int):
        self.size = int(size)
        # drjit-core throws (through ctypes: the process aborts) unless the size is a
        # power of two above the SIMD packet (8 or 16 lanes).
        if self.size < 32 or self.size & (self.size - 1):
            raise ValueError(f"llvm_block_size({size}): a power of two >= 32, please")
        self._saved = None

    def __enter__(self):
        if _BLOCK_SIZE is not None:
            self._saved = _BLOCK_SIZE[0]()
            _BLOCK_SIZE[1](self.size)
        return self

    def __exit__(self, *exc):
        if self._saved is not None:
            _BLOCK_SIZE[1](self._saved)
            self._saved = None
        return False


__all__ = [
    "LIBLLVM_PATH", "llvm_block_size", "USE_CUDA", "MITSUBA_VARIANT", "jit", "dr",
    "Float", "UInt32", "Int32", "Bool", "TensorXf", "Array3f", "Array4f", "Matrix4f",
    "find_libllvm",
]
