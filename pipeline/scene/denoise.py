"""Denoising a rendered frame with Intel Open Image Denoise (OIDN), on the CPU.

OIDN comes from the ``mitsuba-oidn`` package (Mitsuba's own binding; it runs
on Dr.Jit's thread pool, so it does not start a second pool beside the
renderer's). The RT filter is run in HDR mode because our beauty is linear
radiance without an upper bound.

Inputs, all (H, W, 3) float, one pixel grid:

========  =====================================================================
beauty    linear working-space radiance, >= 0, finite (the noisy render)
albedo    first-hit diffuse reflectance in [0, 1] (Mitsuba's ``albedo`` AOV)
normal    first-hit shading normal in [-1, 1] (Mitsuba's ``sh_normal`` AOV,
          world space). OIDN uses normals only to find edges, so world or
          camera space both work as long as one image uses one space; they
          need not be exactly unit length.
========  =====================================================================

The auxiliary images help the filter keep texture and geometric edges. OIDN
accepts a normal only together with an albedo. Guides rendered at a few spp
still carry noise: either OIDN is told so (``cleanAux`` off), or, with
``prefilter=True`` (the frame loop's way for a motion-blurred ``final`` frame; a sharp one
has guides past the eyes' see-through layers, :mod:`pipeline.scene.guides`, clean enough at
64 spp for ``cleanAux`` as they are), OIDN filters them first and
the beauty is denoised with them as clean ones (``cleanAux`` on), OIDN's
recommended mode for noisy guides and the better one measured here
(``facerender bench denoise``).
"""

from __future__ import annotations

import numpy as np

import rig.backend  # noqa: F401  (mitsuba_oidn loads drjit: libLLVM must be chosen first)

INSTALL_HINT = "pip install mitsuba-oidn==0.1.2 (pinned in requirements.txt)"


class DenoiserUnavailable(ImportError):
    """The OIDN binding is not installed; the message says what to install."""


def _oidn():
    try:
        import mitsuba_oidn
    except ImportError as exc:
        raise DenoiserUnavailable(f"denoising needs Intel Open Image Denoise from the 'mitsuba-oidn' "
                                  f"package, which is not importable ({exc}); install it with: "
                                  f"{INSTALL_HINT}") from exc
    return mitsuba_oidn


def _image(name: str, image, shape: tuple[int, ...] | None) -> np.ndarray:
    """A private float32 copy of an (H, W, 3) image, checked.

    The copy matters: the binding binds NumPy memory directly (no copy), and
    its filter cache keeps the last images bound, so the caller's arrays must
    never be what OIDN holds on to.
    """
    image = np.array(image, dtype=np.float32, copy=True, order="C")
    if image.ndim != 3 or image.shape[2] != 3:
        raise ValueError(f"denoise: {name} must be (H, W, 3), got shape {image.shape}")
    if shape is not None and image.shape != shape:
        raise ValueError(f"denoise: {name} has shape {image.shape} but beauty has {shape}; "
                         "the auxiliary images must be rendered on the beauty's pixel grid")
    bad = ~np.isfinite(image)
    if bad.any():
        raise ValueError(f"denoise: {name} has {int(bad.sum())} non-finite values")
    return image


def denoise(beauty_rgb: np.ndarray, albedo: np.ndarray | None = None, normal: np.ndarray | None = None, *,
            clean_aux: bool = False, prefilter: bool = False, hdr: bool = True, srgb: bool = False,
            input_scale: float | None = None) -> np.ndarray:
    """Denoise a linear HDR render with OIDN's RT filter on the CPU.

    beauty_rgb: (H, W, 3) float, linear working space, radiance >= 0.
    albedo: optional (H, W, 3) float in [0, 1], first-hit albedo.
    normal: optional (H, W, 3) float in [-1, 1], first-hit shading normal,
        world space (camera space works too); needs ``albedo``.
    clean_aux: True when albedo and normal are noise-free (e.g. rendered at
        high spp separately, or prefiltered: :func:`prefilter_guides`); False for
        AOVs from a noisy render.
    prefilter: filter noisy guides with OIDN first (:func:`prefilter_guides`) and
        then denoise with them as clean: OIDN's two-pass mode. At final, 96², 64 spp
        with 16-spp guides (``facerender bench denoise --seeds 3``) it gave FLIP 0.0373
        and RMSE 0.0556 against 0.0387 and 0.0586 for noisy guides, better on every seed
        (the frame loop denoised this way at ``final`` until :mod:`pipeline.scene.guides`; a
        motion-blurred final frame still does; at ``preview`` the three slower
        passes cost more than they give: +3.8 s a 512² frame on the 2-core machine).
    hdr, srgb: OIDN's modes; the default is linear HDR. ``hdr=False`` wants
        values in [0, 1], sRGB-encoded with ``srgb=True`` (bench denoise compares).
    input_scale: OIDN's ``inputScale``, the factor the filter multiplies the beauty by
        before its network (and divides out after); None (the default) lets OIDN pick it
        from the image's mean log luminance (its auto-exposure), > 0 and finite otherwise.
    Returns a new (H, W, 3) float32 array, linear working space; the inputs
    are never modified. The same inputs give a bit-identical result.
    Raises ValueError on bad shapes or values, DenoiserUnavailable when
    mitsuba-oidn is not installed.
    """
    color = _image("beauty", beauty_rgb, None)
    if (color < 0).any():
        raise ValueError(f"denoise: beauty has {int((color < 0).sum())} negative values; OIDN's HDR mode "
                         "expects radiance >= 0 (clamp a filter's negative lobes first)")
    if not hdr and (color > 1.0).any():
        raise ValueError(f"denoise: OIDN's LDR mode takes values in [0, 1]; beauty has {int((color > 1.0).sum())} "
                         "above 1 (denoise linear radiance with hdr=True)")
    if input_scale is not None and not (np.isfinite(input_scale) and input_scale > 0):
        raise ValueError(f"denoise: input_scale must be a finite number > 0 (or None: OIDN's "
                         f"auto-exposure), got {input_scale!r}")
    if normal is not None and albedo is None:
        raise ValueError("denoise: OIDN uses a normal image only together with an albedo image; pass both")
    aux_albedo = _image("albedo", albedo, color.shape) if albedo is not None else None
    aux_normal = _image("normal", normal, color.shape) if normal is not None else None
    if prefilter and aux_albedo is not None:
        aux_albedo, aux_normal = prefilter_guides(aux_albedo, aux_normal)
        clean_aux = True
    oidn = _oidn()
    # Pin the CPU device: the binding would otherwise pick the fastest device,
    # a GPU where one is present, and frames would denoise differently per host.
    device = _cpu_device(oidn)
    out = oidn.denoise(color, aux_albedo, aux_normal, hdr=hdr, srgb=srgb and not hdr, clean_aux=clean_aux,
                       input_scale=None if input_scale is None else float(input_scale), device=device)
    # A copy that owns its memory, not a view of the binding's output buffer.
    return np.array(out, dtype=np.float32, copy=True)


def prefilter_guides(albedo: np.ndarray, normal: np.ndarray | None) -> tuple[np.ndarray, np.ndarray | None]:
    """(albedo, normal), each (H, W, 3) float32, denoised by OIDN's RT filter on its own:
    OIDN's two-pass mode (prefilter the auxiliary images, then denoise the beauty with
    ``clean_aux=True``), for guides that still carry noise. Inputs as :func:`denoise`'s;
    ``normal`` may be None (and stays None)."""
    aux_albedo = _image("albedo", albedo, None)
    aux_normal = _image("normal", normal, aux_albedo.shape) if normal is not None else None
    device = _cpu_device(_oidn())
    out = [None, None]
    for k, (name, image) in enumerate((("albedo", aux_albedo), ("normal", aux_normal))):
        if image is None:
            continue
        flt = device.new_filter("RT")
        flt.set_image(name, image)
        result = np.empty_like(image)
        flt.set_image("output", result)
        flt.commit()
        flt.execute()
        out[k] = result
    return out[0], out[1]


_CPU_DEVICE = None


def _cpu_device(oidn):
    # One device per process: creating one loads OIDN's kernels, and the
    # binding caches filters per device.
    global _CPU_DEVICE
    if _CPU_DEVICE is None:
        _CPU_DEVICE = oidn.Device(oidn.DeviceType.CPU)
    return _CPU_DEVICE
