"""The cornea at ``final`` quality: a caustic-free refracting interface (Mitsuba BSDF plugin
``facerender_caustic_free_cornea``).

Why a plugin: a real cornea focuses the light that reaches the iris, a caustic. Mitsuba's
volume path tracer reaches lights by shadow rays, and a ``dielectric`` stops every shadow
ray (its null transmission is 0), so behind a refracting cornea the iris is lit only by
paths that happen to refract onto a light: black or fireflies at any sample count.

The treatment, by name: **one-way refraction** (the "transparent shadows, no caustics"
trick of production renderers):

* A ray arriving from **outside** (the camera, a bounce off the skin) meets a smooth
  dielectric of ior ``int_ior``: Fresnel reflection (the catch-lights, a delta lobe) or
  refraction by Snell's law (the iris seen magnified and shifted, as through a real
  cornea). The refracted weight is ``1 − F`` without the ``η²`` radiance scaling of a
  real interface: light entered the eye unbent (below), so it must leave unscaled or the
  iris would render ``1/η²`` (0.53 for 1.376) too dark.
* A ray from **inside** (the iris's own bounces) and every shadow ray pass straight through,
  weighted by the Fresnel transmittance ``1 − F`` at their angle: the cornea is an
  index-matched (``Null``) interface for light travelling towards the iris. A null event
  is not a path vertex, so a bounce off the iris that escapes and hits a light is weighed
  by multiple importance sampling against the shadow ray to that light: one estimate, not
  two; no caustic is formed and none is double-counted.

It is not reciprocal (light and view see different optics); that is the approximation.
"""

from __future__ import annotations

PLUGIN = "facerender_caustic_free_cornea"
_registered: set[str] = set()
_class_cache: dict = {}


def register() -> None:
    """Make :data:`PLUGIN` known to Mitsuba's current variant (idempotent; with none set
    yet, the renderer's, :data:`rig.backend.MITSUBA_VARIANT`)."""
    import mitsuba as mi

    if mi.variant() is None:
        from rig import backend

        mi.set_variant(backend.MITSUBA_VARIANT)
    if mi.variant() in _registered:
        return
    mi.register_bsdf(PLUGIN, lambda props: _bsdf_class()(props))
    _registered.add(mi.variant())


def cornea_dict(ior: float) -> dict:
    """The plugin's dict for a cornea (or tear film) of index ``ior`` in air; registers it."""
    register()
    return {"type": PLUGIN, "int_ior": float(ior)}


def _bsdf_class():
    """The BSDF class of the current variant (Mitsuba's base classes are per variant)."""
    import drjit as dr
    import mitsuba as mi

    cls = _class_cache.get(mi.variant())
    if cls is not None:
        return cls

    class CausticFreeCornea(mi.BSDF):
        """Refracts what comes from outside; index-matched for what goes in (module docstring)."""

        def __init__(self, props):
            super().__init__(props)
            self.eta = float(props.get("int_ior", 1.376)) / float(props.get("ext_ior", 1.0))
            if self.eta <= 1.0:
                raise ValueError(f"{PLUGIN}: int_ior / ext_ior must be > 1, got {self.eta}")
            side = mi.BSDFFlags.FrontSide | mi.BSDFFlags.BackSide
            reflect = mi.BSDFFlags.DeltaReflection | side
            refract = mi.BSDFFlags.DeltaTransmission | mi.BSDFFlags.FrontSide
            through = mi.BSDFFlags.Null | mi.BSDFFlags.BackSide
            self.m_components = [reflect, refract, through]
            self.m_flags = reflect | refract | through

        def _transmittance(self, cos_theta):
            f, _, _, _ = mi.fresnel(dr.abs(cos_theta), self.eta)
            return 1.0 - f

        def sample(self, ctx, si, sample1, sample2, active=True):
            cos_i = mi.Frame3f.cos_theta(si.wi)
            outside = cos_i > 0.0
            f, cos_t, _, eta_ti = mi.fresnel(dr.abs(cos_i), self.eta)
            want_r = ctx.is_enabled(mi.BSDFFlags.DeltaReflection, 0)
            want_t = ctx.is_enabled(mi.BSDFFlags.DeltaTransmission, 1)
            want_n = ctx.is_enabled(mi.BSDFFlags.Null, 2)
            # from outside: reflect with probability F, else refract; from inside: pass through
            p_reflect = dr.select(want_r & want_t, f, dr.select(want_r, 1.0, 0.0))
            reflect = outside & (sample1 < p_reflect)
            bs = dr.zeros(mi.BSDFSample3f)
            refracted = mi.Vector3f(-si.wi.x * eta_ti, -si.wi.y * eta_ti, -dr.abs(cos_t))
            bs.wo = dr.select(reflect, mi.reflect(si.wi), dr.select(outside, refracted, -si.wi))
            # a delta lobe's pdf is the probability of having chosen it (integrators drop pdf 0)
            p_outside = dr.select(reflect, p_reflect, 1.0 - p_reflect)
            bs.pdf = dr.select(outside, p_outside, 1.0)
            bs.eta = 1.0  # the ray's medium is unchanged for Russian roulette (no η² scaling either)
            bs.sampled_component = dr.select(reflect, 0, dr.select(outside, 1, 2))
            bs.sampled_type = dr.select(reflect, mi.UInt32(+mi.BSDFFlags.DeltaReflection),
                                        dr.select(outside, mi.UInt32(+mi.BSDFFlags.DeltaTransmission),
                                                  mi.UInt32(+mi.BSDFFlags.Null)))
            # weight / probability: reflection F/F, refraction (1-F)/(1-F) when both are on
            weight_outside = dr.select(reflect, dr.select(want_t, 1.0, f), dr.select(want_r, 1.0, 1.0 - f))
            weight = dr.select(outside, weight_outside, 1.0 - f)
            ok = active & dr.select(outside, want_r | want_t, want_n)
            return bs, dr.select(ok, mi.Color3f(weight), 0.0)

        def eval(self, ctx, si, wo, active=True):
            return mi.Color3f(0.0)  # delta and null lobes only

        def pdf(self, ctx, si, wo, active=True):
            return mi.Float(0.0)

        def eval_pdf(self, ctx, si, wo, active=True):
            return mi.Color3f(0.0), mi.Float(0.0)

        def eval_null_transmission(self, si, active=True):
            return mi.Color3f(self._transmittance(mi.Frame3f.cos_theta(si.wi)))

        def traverse(self, callback):
            pass  # nothing animates: no mi.traverse keys

        def to_string(self):
            return f"CausticFreeCornea[eta={self.eta:.4f}]"

    _class_cache[mi.variant()] = CausticFreeCornea
    return CausticFreeCornea


__all__ = ["PLUGIN", "cornea_dict", "register"]
