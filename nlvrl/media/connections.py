"""Straight connections through the scene as it is: the one function behind
every VRL–camera and VRL–surface connection.

A connection runs from a point V in the medium (on a VRL) to a point B (a
camera point, or just off a surface). Its weight is the product of three
things:
- **visibility**: 0 when a surface with a BSDF lies between;
- **transmittance** exp(−σt ℓ), where ℓ is the length of the connection
  inside the medium. A connection may leave the medium (a floor below a
  hanging cube, two boxes of one medium) and come back;
- **the radiance model's index factor** (:mod:`nlvrl.media.radiance`),
  in a medium whose index varies. In both models it includes 1/n²(V): the
  light at V is flux (a VRL's power), and the connection carries radiance
  from V to B as the model says, straight.
  In both models the connection needs nothing more: under ``plain``
  radiance is conserved along it, and under ``basic`` basic radiance L/n²
  is, inside the medium and across the null boundary alike. The camera
  side's weight w holds the rest (``docs/design.md`` §7).

Null-BSDF surfaces (the medium's boundary) are transparent. Each of them
ends one straight segment, and the side the connection leaves it on
(Mitsuba's ``target_medium``) says whether the next segment lies in the
medium. A connection that would cross more than :data:`MAX_CROSSINGS` null
surfaces counts as blocked. Tests cover the floor and the two-box cases
against Mitsuba's ``volpath``.

The same walk serves a connection from any point A, in the medium or not (the
light tracer's from a photon vertex to the pinhole, ``nlvrl_lighttrace``):
``inside`` says on which side of the boundary the segment starts, and
``index_factor=False`` leaves the 1/n²(V) to the caller.
"""
import drjit as dr
import mitsuba as mi

from nlvrl._device import medium_pointer
from nlvrl.media import radiance

MAX_CROSSINGS = 16
_END_MARGIN = 1e-4   # the segment stops this fraction short of B (B may lie on a surface)
_STEP_OVER = 1e-5    # past a null surface, relative to the scene's extent


def straight_connection(scene, medium, see_scene=True, index_factor=True):
    """``connection(V, B, active, inside=True) -> Float``: the weight of the straight path
    from V to B; see the module docstring. ``inside`` (a Bool per lane) says whether the
    path starts in ``medium``; V is in it by default.

    ``see_scene=False`` assumes that the path lies in the medium with nothing between:
    e^{−σt |B − V|} and 1/n²(V). Where that is plain e^{−σt |B − V|} (the kernels' own
    default), it returns None. ``index_factor=False`` leaves out the 1/n²(V): the weight
    is then visibility × transmittance alone.
    """
    sigma_t = float(medium.sigma_t)
    rescales = radiance.rescales(medium) and index_factor
    if not see_scene:
        if not rescales:
            return None

        def assumed_inside(V, B, active):
            return dr.exp(-sigma_t * dr.norm(mi.Point3f(B) - mi.Point3f(V))) / radiance.squared_index(medium, V, True)
        return assumed_inside
    medium_ptr = medium_pointer(medium)
    box = scene.bbox()
    step_over = _STEP_OVER * max(float(dr.max(dr.abs(box.min))), float(dr.max(dr.abs(box.max))), 1.0)

    def connection(V, B, active, inside=True):
        V, B = mi.Point3f(V), mi.Point3f(B)
        diff = B - V
        distance = dr.norm(diff)
        direction = diff / dr.maximum(distance, 1e-30)
        width = dr.width(distance)
        connecting = mi.Bool(active) & (distance > 0) & dr.full(mi.Bool, True, width)
        reach = distance * (1.0 - _END_MARGIN)
        # Most connections meet no surface at all (one shadow query, as before the walk);
        # only those that do walk from surface to surface.
        ray = mi.Ray3f(V, direction)
        ray.maxt = reach
        walking = connecting & scene.ray_test(ray, connecting)
        starts_inside = dr.full(mi.Bool, True, width) & inside
        # A path that meets no surface lies on its starting side all the way.
        state = (mi.Point3f(V), reach, starts_inside,
                 dr.select(walking | ~starts_inside, 0.0, reach), mi.Bool(connecting), mi.Bool(walking),
                 dr.zeros(mi.UInt32, width))

        def step(origin, remaining, inside, inside_length, visible, walking, crossings):
            ray = mi.Ray3f(origin, direction)
            ray.maxt = dr.maximum(remaining, 0.0)
            si = scene.ray_intersect(ray, mi.RayFlags.Minimal, False, walking)
            hit = walking & si.is_valid()
            travelled = dr.select(hit, si.t, remaining)
            inside_length += dr.select(walking & inside, travelled, 0.0)
            null = hit & mi.has_flag(si.bsdf().flags(), mi.BSDFFlags.Null)
            visible &= ~(hit & ~null)
            after = si.target_medium(direction) == medium_ptr
            inside_length += dr.select(null & after, step_over, 0.0)   # the step over the surface
            inside = dr.select(null, after, inside)
            crossings = dr.select(null, crossings + 1, crossings)
            visible &= crossings <= MAX_CROSSINGS
            walking = null & (crossings <= MAX_CROSSINGS) & (remaining - travelled > step_over)
            origin = dr.select(null, dr.fma(direction, step_over, si.p), origin)
            remaining = remaining - travelled - step_over
            return origin, remaining, inside, inside_length, visible, walking, crossings

        _, _, inside, inside_length, visible, _, _ = dr.while_loop(
            state, lambda origin, remaining, inside, inside_length, visible, walking, crossings: walking, step,
            labels=("origin", "remaining", "inside", "inside_length", "visible", "walking", "crossings"))
        inside_length += dr.select(inside, distance * _END_MARGIN, 0.0)
        weight = dr.exp(-sigma_t * inside_length)
        if rescales:
            weight /= radiance.squared_index(medium, V, True)
        return dr.select(visible, weight, 0.0)

    return connection


def first_surface(scene):
    """``first(A, B, active) -> SurfaceInteraction3f``: the first surface with a non-null BSDF
    on the straight segment from A to B, walking through null surfaces as
    :func:`straight_connection` does (invalid where there is none, or past
    :data:`MAX_CROSSINGS` null ones). The light tracer's legs toward a mirror
    (:mod:`nlvrl.media.mirrors`) ask which surface they meet first."""
    box = scene.bbox()
    step_over = _STEP_OVER * max(float(dr.max(dr.abs(box.min))), float(dr.max(dr.abs(box.max))), 1.0)

    def first(A, B, active):
        A, B = mi.Point3f(A), mi.Point3f(B)
        diff = B - A
        distance = dr.norm(diff)
        direction = diff / dr.maximum(distance, 1e-30)
        walking = mi.Bool(active) & (distance > 0)
        state = (mi.Point3f(A), distance, walking, dr.zeros(mi.UInt32, dr.width(distance)))

        def step(origin, remaining, walking, crossings):
            ray = mi.Ray3f(origin, direction)
            ray.maxt = dr.maximum(remaining, 0.0)
            si = scene.ray_intersect(ray, mi.RayFlags.Minimal, False, walking)
            null = walking & si.is_valid() & mi.has_flag(si.bsdf().flags(), mi.BSDFFlags.Null)
            crossings = dr.select(null, crossings + 1, crossings)
            origin = dr.select(null, dr.fma(direction, step_over, si.p), origin)
            remaining = dr.select(null, remaining - si.t - step_over, remaining)
            walking = null & (crossings <= MAX_CROSSINGS) & (remaining > 0)
            return origin, remaining, walking, crossings

        origin, remaining, _, crossings = dr.while_loop(
            state, lambda origin, remaining, walking, crossings: walking, step,
            labels=("origin", "remaining", "walking", "crossings"))
        ray = mi.Ray3f(origin, direction)
        ray.maxt = dr.maximum(remaining, 0.0)
        return scene.ray_intersect(ray, mi.Bool(active) & (crossings <= MAX_CROSSINGS) & (remaining > 0))

    return first
