"""The curved-ray marcher: the one traversal every nlvrl integrator uses.

:func:`march` advances a batch of rays through the scene. Outside the medium a
ray is straight until it hits a surface. Inside, the refractive-index field
(:mod:`nlvrl.media.fields`) says how far the ray goes straight and how it bends
afterwards (Snell's law or total internal reflection at cell faces, or a step
of the ray equation); each straight piece is intersected with the scene, and
free-flight distances are sampled along the curved path by carrying the
remaining optical depth from piece to piece (the exponential is memoryless, so
this is the same as sampling along the whole path).

Every straight piece ends in one event, handed to the caller's callback:

========  ==================================================================
SCATTER   a sampled medium interaction at the piece's end (medium only)
SURFACE   a surface with a non-null BSDF (mirror, wall, dielectric, light)
PASS      a null-BSDF surface, e.g. the medium's boundary: the ray goes on
FACE      an index change (the marcher refracts or reflects by itself)
ESCAPE    the ray left the scene
========  ==================================================================

The callback ``on_event(event, user_state, sampler)`` returns
``(user_state, next_direction, keep_going)``; ``next_direction`` is used after
SCATTER and SURFACE events and ignored otherwise. ``user_state`` is any
Dr.Jit PyTree (dataclasses work); it joins the loop state, as does the
sampler, so it must hold every value the callback changes.

Which medium a ray is in follows Mitsuba's convention: after each surface the
ray is in the nonlinear medium exactly when ``si.target_medium(d)`` is it, so
walls and objects inside the medium must name it as their exterior.
"""
import dataclasses

import drjit as dr
import mitsuba as mi

SCATTER, SURFACE, PASS, FACE, ESCAPE = 0, 1, 2, 3, 4
EVENT_NAMES = ("scatter", "surface", "pass", "face", "escape")


@dataclasses.dataclass
class MarchEvent:
    """One straight piece of a path and the event that ends it."""
    kind: mi.UInt32             # SCATTER, SURFACE, PASS, FACE or ESCAPE
    origin: mi.Point3f          # start of the piece
    direction: mi.Vector3f      # its direction
    length: mi.Float            # its length (inf for ESCAPE)
    inside: mi.Bool             # whether the piece lies in the medium
    optical_depth: mi.Float     # σt × medium length travelled before the piece
    si: mi.SurfaceInteraction3f  # the surface ending the piece (SURFACE, PASS)
    depth: mi.UInt32            # SCATTER and SURFACE events before this piece
    ior: mi.Float               # refractive index along the piece (1 outside)


@dataclasses.dataclass
class MarchState:
    """The marcher's own loop state (one lane per ray)."""
    p: mi.Point3f
    d: mi.Vector3f
    cell: mi.Vector3i
    inside: mi.Bool
    tau: mi.Float               # optical depth left until the next scattering
    optical_depth: mi.Float
    depth: mi.UInt32
    pieces: mi.UInt32
    alive: mi.Bool


def _sample_optical_depth(sampler, active):
    return dr.select(active, -dr.log(1.0 - sampler.next_1d(active)), dr.inf)


def march(scene, medium, origin, direction, inside, sampler, on_event, user_state,
          sample_scattering=True, max_pieces=100_000, active=True, mode=None):
    """Trace rays from ``origin`` along ``direction`` until the callback stops them.

    Parameters
    ----------
    scene : mi.Scene
    medium : NonlinearMedium or None
        The scene's ``nlvrl_nonlinear`` medium (None: no medium at all).
    origin, direction : mi.Point3f, mi.Vector3f
        Ray starts and unit directions (one lane per ray).
    inside : mi.Bool
        Whether each ray starts inside the medium.
    sampler : mi.Sampler
        Random numbers for free flights (and for the callback).
    on_event : callable
        ``on_event(event, user_state, sampler) -> (user_state, next_direction, keep_going)``.
    user_state : PyTree
        The callback's state, carried through the loop.
    sample_scattering : bool
        If False, rays are never scattered by the medium (camera rays of
        estimators that gather along them); transmittance is then theirs to apply.
    max_pieces : int
        Safety bound on straight pieces per ray (e.g. endless TIR in σt = 0).
    mode : None, 'symbolic' or 'evaluated'
        Dr.Jit loop mode; 'evaluated' helps debugging.

    Returns ``(user_state, state)`` with the final :class:`MarchState`.
    """
    width = dr.width(origin)
    field = medium.field if medium is not None else None
    sigma_t = float(medium.sigma_t) if medium is not None else 0.0
    medium_ptr = mi.MediumPtr(medium) if medium is not None else None
    scatter_here = bool(sample_scattering) and sigma_t > 0.0

    alive = dr.full(mi.Bool, True, width) & active
    inside = mi.Bool(inside) & alive if medium is not None else dr.zeros(mi.Bool, width)
    direction = mi.Vector3f(direction)
    state = MarchState(
        p=mi.Point3f(origin), d=direction,
        cell=field.locate(mi.Point3f(origin), direction) if field is not None else dr.zeros(mi.Vector3i, width),
        inside=inside,
        tau=_sample_optical_depth(sampler, alive) if scatter_here else dr.full(mi.Float, dr.inf, width),
        optical_depth=dr.zeros(mi.Float, width), depth=dr.zeros(mi.UInt32, width),
        pieces=dr.zeros(mi.UInt32, width), alive=alive)

    def step(state, user_state, sampler):
        s = state
        # The straight piece the field allows (inside) or an unbounded ray (outside).
        if field is not None and not field.is_constant:
            piece = field.piece(s.p, s.d, s.cell)
            piece_dir = dr.select(s.inside, piece.direction, s.d)
            t_field = dr.select(s.inside, piece.length, dr.inf)
        else:
            piece = None
            piece_dir, t_field = s.d, dr.full(mi.Float, dr.inf, dr.width(s.p))

        # Surfaces on the piece.
        ray = mi.Ray3f(s.p, piece_dir)
        ray.maxt = dr.select(dr.isfinite(t_field), t_field, dr.largest(mi.Float))
        si = scene.ray_intersect(ray, ray_flags=mi.RayFlags.All, coherent=False, active=s.alive)
        hit = s.alive & si.is_valid()
        t_piece = dr.select(hit, si.t, t_field)

        # Free flight along the piece.
        if scatter_here:
            t_scatter = dr.select(s.inside, s.tau / sigma_t, dr.inf)
            scatter = s.alive & s.inside & (t_scatter < t_piece)
        else:
            t_scatter = dr.full(mi.Float, dr.inf, dr.width(s.p))
            scatter = dr.zeros(mi.Bool, dr.width(s.p))
        length = dr.select(scatter, t_scatter, t_piece)
        null_surface = hit & mi.has_flag(si.bsdf().flags(), mi.BSDFFlags.Null)
        kind = dr.select(scatter, SCATTER,
                         dr.select(hit, dr.select(null_surface, PASS, SURFACE),
                                   dr.select(dr.isfinite(t_field), FACE, ESCAPE)))
        kind = mi.UInt32(kind)
        ior = field.index_at(s.p) if field is not None else dr.ones(mi.Float, dr.width(s.p))
        event = MarchEvent(kind=kind, origin=mi.Point3f(s.p), direction=mi.Vector3f(piece_dir), length=length,
                           inside=mi.Bool(s.inside), optical_depth=mi.Float(s.optical_depth), si=si,
                           depth=mi.UInt32(s.depth), ior=dr.select(s.inside, ior, 1.0))
        user_state, next_d, keep = on_event(event, user_state, sampler)

        # Advance every lane by its event.
        travelled = dr.select(dr.isfinite(length), length, 0.0)
        if sigma_t > 0:
            s.optical_depth = dr.select(s.inside, s.optical_depth + sigma_t * travelled, s.optical_depth)
            if scatter_here:
                s.tau = dr.select(s.inside, s.tau - sigma_t * travelled, s.tau)
        is_face = s.alive & (kind == FACE)
        is_scatter = s.alive & (kind == SCATTER)
        is_surface = s.alive & (kind == SURFACE)
        crosses_surface = is_surface | (s.alive & (kind == PASS))
        end_point = s.p + piece_dir * travelled
        if piece is not None:
            s.d = dr.select(is_face, piece.next_direction, s.d)
            s.cell = dr.select(is_face, piece.next_cell, s.cell)
        s.d = mi.Vector3f(dr.select(is_scatter | is_surface, dr.normalize(next_d), dr.select(is_face, s.d, piece_dir)))
        spawned = si.spawn_ray(s.d)
        s.p = mi.Point3f(dr.select(crosses_surface, spawned.o, end_point))
        if medium_ptr is not None:
            s.inside = dr.select(crosses_surface, si.target_medium(s.d) == medium_ptr, s.inside)
            if field is not None:
                s.cell = dr.select(crosses_surface, field.locate(s.p, s.d), s.cell)
        if scatter_here:
            s.tau = dr.select(is_scatter, _sample_optical_depth(sampler, is_scatter), s.tau)
        s.depth = dr.select(is_scatter | is_surface, s.depth + 1, s.depth)
        s.pieces += 1
        s.alive &= keep & (kind != ESCAPE) & (s.pieces < max_pieces)
        return s, user_state, sampler

    state, user_state, sampler = dr.while_loop(
        (state, user_state, sampler),
        lambda state, user_state, sampler: state.alive,
        step, mode=mode, labels=("march_state", "user_state", "sampler"))
    return user_state, state
