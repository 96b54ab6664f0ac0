r"""Radiance along curved rays: the ``plain`` and the ``basic`` model.

``plain`` (the thesis's model) conserves radiance L along every ray.
``basic`` (the refractive radiative transfer equation; Ament et al. 2014,
Pediredla et al. 2020) conserves the basic radiance L/n² instead. That is
what étendue n² dA cosθ dω requires, and what Mitsuba's ``dielectric`` does
at its interfaces in radiance mode. An ``nlvrl_nonlinear`` medium names its
model in its ``radiance`` property; every integrator follows it.

Index along a path
------------------
ñ(x) is the field's index inside the medium and 1 outside. Under ``basic``,
L/n² is conserved along every ray, across the medium's null boundary too:
that boundary does not refract (the marcher lets rays through it
straight), and what an index step passes on is L/n², as at a refracting
interface. Only then is uniform L/n² an equilibrium (the second law): a
medium in vacuum inside an enclosure of radiance Le is seen with L = Le
(``scenes.furnace_in_vacuum``). Under ``plain``, L is conserved everywhere.

A path carries a weight w: it starts at ñ² of its first point or at 1, and
takes ñ²(after)/ñ²(before) at the surfaces it crosses, null boundaries or
BSDF surfaces (dielectrics), as :class:`IndexWeight` says. Scattering
vertices and index faces leave it alone. Inside one stretch of the medium
the ratios telescope: with every crossing counted, w(x)/ñ²(x) is the
product of (n_a/n_b)² over the path's stretches (a the end nearer the
path's start).

Which estimator carries what (derivation in ``docs/design.md`` §7)
------------------------------------------------------------------
- **Path tracing** (``nlvrl_volpath``, and the camera paths of VPM and
  VRL) multiplies throughputs by the standard RTE's kernel. That transports
  L/n² exactly where the path stays on one side of the boundary, and across
  a null boundary; at a dielectric, Mitsuba's BSDF scales by (n_i/n_t)² in
  radiance mode, which the crossing factor at BSDF surfaces undoes. So under
  ``basic`` the camera path starts at w = ñ²(camera), takes the factors at
  BSDF surfaces only, and light reaching it from an emitter at e gets
  w/ñ²(e).
- **Photons and VRLs** carry flux. Flux is conserved along rays, and the
  traced paths converge where n rises: a density estimate at x gives the
  radiance of ray optics, whose L/n² is conserved inside the medium and
  whose L is continuous across the null boundary (the rays pass it
  straight). Every estimate is divided by ñ² at the light's point, and:
  - under ``basic``, the light path's w starts at 1 and takes the factors at
    null boundaries only: that turns the continuous L there into continuous
    L/n². The camera path's weight multiplies the camera's estimates.
  - under ``plain``, the light path's w starts at ñ² of the emission point
    and takes every factor: it undoes the n² of ray optics.
  A straight VRL connection (:mod:`nlvrl.media.connections`) crosses the
  boundary as a null one: it needs no factor in either model.

In a medium of constant index every factor is exactly 1 (w/ñ² is 1 at
every point of every path), so none of this runs there.
"""
import dataclasses

import drjit as dr
import mitsuba as mi

RADIANCE_MODELS = ("basic", "plain")


def rescales(medium):
    """Whether paths in ``medium`` (a NonlinearMedium or None) need index weights at all."""
    return medium is not None and not medium.field.is_constant


@dataclasses.dataclass(frozen=True)
class IndexWeight:
    """Which weight w a path carries (module docstring)."""
    starts_at_index: bool   # w starts at ñ² of the path's first point (else at 1)
    at_bsdf_surfaces: bool  # w takes ñ²(after)/ñ²(before) where it crosses a BSDF surface
    at_null_boundaries: bool  # ... and where it crosses a null-BSDF boundary


def camera_weight(medium):
    """The camera path's IndexWeight, or None where it carries none (``plain``, constant index)."""
    if rescales(medium) and medium.radiance == "basic":
        return IndexWeight(starts_at_index=True, at_bsdf_surfaces=True, at_null_boundaries=False)
    return None


def light_weight(medium):
    """The light path's (photons', VRLs') IndexWeight, or None at constant index."""
    if not rescales(medium):
        return None
    if medium.radiance == "basic":
        return IndexWeight(starts_at_index=False, at_bsdf_surfaces=False, at_null_boundaries=True)
    return IndexWeight(starts_at_index=True, at_bsdf_surfaces=True, at_null_boundaries=True)


def initial_weight(weight, medium, p, inside):
    """w at a path's first point ``p`` for an IndexWeight (or None: 1)."""
    if weight is not None and weight.starts_at_index:
        return squared_index(medium, p, inside)
    return dr.ones(mi.Float, dr.width(p))


def squared_index(medium, p, inside):
    """ñ²: the field's n² at ``p`` where ``inside``, 1 elsewhere."""
    n = medium.field.index_at(mi.Point3f(p))
    return dr.select(inside, n * n, 1.0)


def crossing_factor(weight, medium, medium_ptr, event, next_direction):
    """ñ²(after)/ñ²(before) at the surface ending a marcher event, where the IndexWeight
    ``weight`` takes it (1 elsewhere, and for events without a surface). After it, the
    path goes along ``next_direction``: the event's own direction through a null
    boundary, the sampled one at a surface."""
    si = event.si
    # SURFACE and PASS events: the marcher gives the others no surface.
    null = mi.has_flag(si.bsdf().flags(), mi.BSDFFlags.Null)
    crosses = si.is_valid()
    if not weight.at_null_boundaries:
        crosses &= ~null
    if not weight.at_bsdf_surfaces:
        crosses &= null
    after = si.target_medium(next_direction) == medium_ptr
    n = medium.field.index_at(si.p)
    n2 = n * n
    ratio = dr.select(after, n2, 1.0) / dr.select(event.inside, n2, 1.0)
    return dr.select(crosses & (after != event.inside), ratio, 1.0)
