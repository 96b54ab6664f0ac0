r"""Radiance along curved rays: the ``plain`` and the ``basic`` model.

``plain`` (the thesis's model) conserves radiance L along every ray.
``basic`` (the refractive radiative transfer equation; Ament et al. 2014,
Pediredla et al. 2020) conserves the basic radiance L/n² instead. That is
what étendue n² dA cosθ dω requires, and what Mitsuba's ``dielectric`` does
at its interfaces in radiance mode. An ``nlvrl_nonlinear`` medium names its
model in its ``radiance`` property; every integrator follows it.

Index along a path
------------------
ñ(x) is the field's index inside the medium and 1 outside. The medium's
null boundary does not refract (the marcher lets rays through it
straight), so radiance is continuous across it.

Along a path, keep a weight w. It starts at ñ² of the path's first point.
At every surface the path crosses, it takes the factor
ñ²(after)/ñ²(before). Scattering vertices and index faces leave it alone.
Then the product of (n_a/n_b)² over the path's stretches in the medium (a
the end nearer the path's start) is w(x)/ñ²(x) at any point x. This holds
because, inside one stretch, the ratios telescope.

Which estimator carries what (derivation in ``docs/design.md`` §7)
------------------------------------------------------------------
- **Path tracing** (``nlvrl_volpath``) follows plain radiance by
  construction. Under ``basic``, light reaching the camera from an emitter
  at e is multiplied by w_camera(e)/ñ²(e).
- **Photons and VRLs** carry flux. Flux is conserved along rays, and the
  traced paths converge where n rises. So a density estimate at x gives the
  physical radiance, which is basic radiance times ñ²(x), relative to the
  light's path.
  - In both models, every estimate is divided by ñ² at the light's point:
    the stored photon powers, and each VRL pair at its VRL point.
  - Under ``plain``, the light path's weight w multiplies the photon and
    VRL powers. This undoes the physical n² of the light's path.
  - Under ``basic``, the camera path's weight w multiplies the camera's
    estimates instead. A straight VRL connection that crosses the medium's
    boundary also takes that crossing's ñ²(before)/ñ²(after)
    (:mod:`nlvrl.media.connections`).

In a medium of constant index every factor is exactly 1 (w/ñ² is 1 at
every point of every path), so none of this runs there.
"""
import drjit as dr
import mitsuba as mi

RADIANCE_MODELS = ("basic", "plain")


def rescales(medium):
    """Whether paths in ``medium`` (a NonlinearMedium or None) need index weights at all."""
    return medium is not None and not medium.field.is_constant


def camera_carries_index(medium):
    """Camera paths carry w (``basic``)."""
    return rescales(medium) and medium.radiance == "basic"


def light_carries_index(medium):
    """Light paths (photons, VRLs) carry w (``plain``)."""
    return rescales(medium) and medium.radiance == "plain"


def squared_index(medium, p, inside):
    """ñ²: the field's n² at ``p`` where ``inside``, 1 elsewhere."""
    n = medium.field.index_at(mi.Point3f(p))
    return dr.select(inside, n * n, 1.0)


def crossing_factor(medium, medium_ptr, event, next_direction):
    """ñ²(after)/ñ²(before) at the surface ending a marcher event (1 for events
    without one). After it, the path goes along ``next_direction``: the event's own
    direction through a null boundary, the sampled one at a surface."""
    si = event.si
    crosses = si.is_valid()   # SURFACE and PASS events: the marcher gives the others no surface
    after = si.target_medium(next_direction) == medium_ptr
    n = medium.field.index_at(si.p)
    n2 = n * n
    ratio = dr.select(after, n2, 1.0) / dr.select(event.inside, n2, 1.0)
    return dr.select(crosses & (after != event.inside), ratio, 1.0)
