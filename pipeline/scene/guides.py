"""Denoiser guides that look through the see-through layers, for ``final``'s denoiser.

Mitsuba's ``albedo`` and ``sh_normal`` AOVs are the camera ray's first hit. Over an eye
that is the eye occlusion, eye blend, tear film or cornea: the albedo guide shows a layer's
own colour (a dark blob) where the beauty shows the iris and the pupil, so OIDN has no edge
to keep there and smooths the pupils away. These guides let a camera ray go on where a
see-through layer's BSDF lets it (its null or delta-reflection lobe: straight on; delta
transmission, the cornea: refracted, so the iris lands where the beauty shows it) and take
the albedo and shading normal of the first surface it stops at. Measured (``facerender
bench denoise --clean-reference``, final, 128², against a 6144-spp reference): at 64 spp,
with ``cleanAux`` and no prefiltering (prefiltering smooths a one-pixel pupil out of the
guide), the pupils come back and FLIP is a little lower on each seed.

The rays go in passes of at most :data:`PASS_LANES` (a 512² frame's 64 spp in four), so
memory does not grow with spp; each pass's samples are summed per pixel in a fixed order,
so a frame's guides are the same bits every run; the seed is opaque, so a new frame's seed
compiles no new kernel.
"""

from __future__ import annotations

import numpy as np

LOOK_THROUGH_LAYERS = 8  # see-through layers a guide ray passes at most (eye: occlusion, tear film, cornea, …)
LOOK_THROUGH_SPP = 64  # at most: at 16 the unfiltered guides were noisier than the prefiltered first-hit ones
PASS_LANES = 1 << 22  # rays a pass at most: its six evaluated channels hold 24 B a ray (~100 MB)


def see_through_shapes(handle) -> np.ndarray:
    """(max registry id + 1,) uint32: 1 for the shapes whose material is a see-through layer
    (opacity below opaque, an opacity primvar or map: masks and the cornea/tear-film blends);
    the skin (whose final boundary is index-matched, not see-through) and opaque parts 0."""
    from shading.materials import OPAQUE_ABOVE

    table = np.zeros(max(handle._shape_ids.values(), default=0) + 1, np.uint32)
    for part in handle.parts:
        material = handle.shot.materials.get(part.material)
        if material is None or part.skin is not None:
            continue
        if material.opacity < OPAQUE_ABOVE or material.opacity_primvar or "opacity" in material.textures:
            table[handle._shape_ids[part.key]] = 1
    return table


def look_through_guides(handle, seed: int, spp: int) -> dict[str, np.ndarray]:
    """{"albedo", "N"} (H, W, 3) float32 like :meth:`SceneHandle.render_guides`, but past the
    see-through layers (module docstring), up to :data:`LOOK_THROUGH_LAYERS` of them; the
    albedo (``eval_diffuse_reflectance``) and the world-space shading normal of the first
    surface the layer's BSDF sample does not pass, averaged over ``spp`` camera rays a pixel
    drawn as the beauty's (box filter, the lens). The rays go in passes of at most
    :data:`PASS_LANES` (each pass's samples summed per pixel in a fixed order: the same
    frame gives the same bits), every pass with a seed of its own."""
    w, h = (int(v) for v in handle.scene.sensors()[0].film().crop_size())
    per_pass = max(1, min(spp, PASS_LANES // (w * h)))
    sums = {"albedo": np.zeros((h, w, 3)), "N": np.zeros((h, w, 3))}
    done, k = 0, 0
    while done < spp:
        n = min(per_pass, spp - done)
        for name, value in _guide_pass(handle, (seed * 0x9E3779B1 + k) & 0xFFFFFFFF, n, w, h).items():
            sums[name] += value * n
        done, k = done + n, k + 1
    return {name: (total / spp).astype(np.float32) for name, total in sums.items()}


def _guide_pass(handle, seed: int, spp: int, w: int, h: int) -> dict[str, np.ndarray]:
    """One pass of :func:`look_through_guides`: the per-pixel means of ``spp`` rays. Every ray
    meets its first surface; only those that pass a see-through layer there (the eyes' and
    lashes' few) go on, gathered into a narrower wavefront, so the later layers cost little."""
    import drjit as dr
    import mitsuba as mi

    sensor = handle.scene.sensors()[0]
    n = w * h * spp
    sampler = sensor.sampler().clone()
    sampler.set_sample_count(spp)
    sampler.set_samples_per_wavefront(spp)
    sampler.seed(dr.opaque(mi.UInt32, seed), n)  # opaque: the frame's seed is data, not a new kernel
    pixel = dr.arange(mi.UInt32, n) // spp
    pos = mi.Vector2f(mi.Float(pixel % w), mi.Float(pixel // w)) + sampler.next_2d()
    ray, _ = sensor.sample_ray(sensor.shutter_open(), 0.5, pos / mi.ScalarVector2f(w, h), sampler.next_2d())
    table = mi.UInt32(see_through_shapes(handle))
    albedo, normal, ray, going = _layer_step(handle.scene, table, sampler, ray, mi.Bool(True),
                                             mi.Color3f(0.0), mi.Vector3f(0.0))
    dr.eval(albedo, normal, ray, going)
    lanes = dr.compress(going)  # the rays still walking
    if dr.width(lanes):
        deeper = mi.load_dict({"type": "independent"})
        deeper.seed(dr.opaque(mi.UInt32, seed ^ 0x5BD1E995), dr.width(lanes))
        sub_ray, active = dr.gather(mi.Ray3f, ray, lanes), mi.Bool(True)
        sub_albedo, sub_normal = dr.gather(mi.Color3f, albedo, lanes), dr.gather(mi.Vector3f, normal, lanes)
        for _ in range(LOOK_THROUGH_LAYERS):
            sub_albedo, sub_normal, sub_ray, active = _layer_step(handle.scene, table, deeper, sub_ray, active,
                                                                  sub_albedo, sub_normal)
        dr.scatter(albedo, sub_albedo, lanes)
        dr.scatter(normal, sub_normal, lanes)
    # Evaluated block sums: a fixed order (atomic scatters would round differently run to run).
    means = [dr.block_sum(v, spp, mode="evaluated") / spp for v in (*albedo, *normal)]
    dr.eval(*means)
    arr = np.stack([np.array(m, np.float64) for m in means], axis=-1).reshape(h, w, 6)
    return {"albedo": arr[..., :3], "N": arr[..., 3:]}


def _layer_step(scene, table, sampler, ray, active, albedo, normal):
    """One surface along the guide rays: (albedo, normal, the ray on, still walking). A ray
    that stops takes the surface's albedo and shading normal; one that meets a see-through
    layer whose BSDF sample passes it (null, delta reflection: straight on; delta
    transmission: refracted) goes on."""
    import drjit as dr
    import mitsuba as mi

    passing = mi.UInt32(+(mi.BSDFFlags.Null | mi.BSDFFlags.DeltaReflection | mi.BSDFFlags.DeltaTransmission))
    si = scene.ray_intersect(ray, active)
    active = active & si.is_valid()
    shape = dr.reinterpret_array(mi.UInt32, si.shape)
    layer = active & (dr.gather(mi.UInt32, table, shape, active & (shape < dr.width(table))) == 1)
    bsdf = si.bsdf(ray)
    bs, _ = bsdf.sample(mi.BSDFContext(), si, sampler.next_1d(), sampler.next_2d(), layer)
    passes = layer & ((bs.sampled_type & passing) != 0)
    stop = active & ~passes
    albedo = dr.select(stop, bsdf.eval_diffuse_reflectance(si, stop), albedo)
    normal = dr.select(stop, si.sh_frame.n, normal)
    refract = passes & ((bs.sampled_type & mi.UInt32(+mi.BSDFFlags.DeltaTransmission)) != 0)
    ray = si.spawn_ray(dr.select(refract, si.to_world(bs.wo), ray.d))
    return albedo, normal, ray, passes
