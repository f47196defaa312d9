"""Set-up check: render a tiny Mitsuba scene on the chosen backend.

Run by ``make`` once after installing; a libLLVM that miscompiles Mitsuba's
kernels aborts the process here, with a message, instead of mid-shot.
"""

from __future__ import annotations

import sys

from rig import backend


def main() -> int:
    import mitsuba as mi

    mi.set_variant(backend.MITSUBA_VARIANT)
    scene = mi.load_dict({
        "type": "scene",
        "integrator": {"type": "path", "max_depth": 3},
        "sensor": {"type": "perspective", "film": {"type": "hdrfilm", "width": 8, "height": 8}},
        "light": {"type": "constant"},
        "ball": {"type": "sphere", "center": [0, 0, 3], "radius": 1.0,
                 "bsdf": {"type": "principled", "roughness": 0.4}},
    })
    img = mi.render(scene, spp=2)
    ok = bool(mi.TensorXf(img).numpy().max() > 0)
    where = "CUDA" if backend.USE_CUDA else f"LLVM ({backend.LIBLLVM_PATH or 'drjit default'})"
    print(f"facerender: Mitsuba {mi.__version__} renders on {where}: {'ok' if ok else 'FAILED'}")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
