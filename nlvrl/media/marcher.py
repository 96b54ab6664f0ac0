"""The curved-ray marcher: the one traversal every nlvrl integrator uses.

:func:`march` advances a batch of rays through the scene. Outside the medium a
ray is straight until it hits a surface. Inside, the refractive-index field
(:mod:`nlvrl.media.fields`) says how far the ray goes straight and how it bends
afterwards (Snell's law or total internal reflection at cell faces, or a step
of the ray equation); each straight piece that may meet a surface is
intersected with the scene (most pieces of a finely layered medium provably
meet none and cost no scene query: :mod:`nlvrl.media.surface_culling`), and
free-flight distances are sampled along the curved path by carrying the
remaining optical depth from piece to piece (the exponential is memoryless, so
this is the same as sampling along the whole path).

Every straight piece ends in one event, handed to the caller's callback:

========  ==================================================================
SCATTER   a sampled medium interaction at the piece's end (medium only)
SURFACE   a surface with a non-null BSDF (mirror, wall, dielectric, light)
PASS      a null-BSDF surface, e.g. the medium's boundary: the ray goes on
FACE      an index change (the marcher refracts or reflects by itself);
          reported only to callers that ask (``report_faces``)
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

from nlvrl._device import medium_pointer
from nlvrl.media import surface_culling

SCATTER, SURFACE, PASS, FACE, ESCAPE = 0, 1, 2, 3, 4
EVENT_NAMES = ("scatter", "surface", "pass", "face", "escape")
MAX_PIECES = 100_000   # march()'s default bound on straight pieces per path


class PathsCut:
    """The lanes that :func:`march` ended at ``max_pieces`` (cut, not finished), counted on
    the device over every march made while it is active::

        with PathsCut() as cut:
            ...                        # photon pass, camera pass
        cut.count()                    # the record's paths_cut
    """
    _active = None

    def __enter__(self):
        self.lanes = dr.zeros(mi.UInt32, 1)
        self._outer, PathsCut._active = PathsCut._active, self
        return self

    def __exit__(self, *exc_info):
        PathsCut._active = self._outer

    def count(self):
        dr.eval(self.lanes)
        return int(self.lanes[0])


@dataclasses.dataclass
class MarchEvent:
    """One straight piece of a path and the event that ends it."""
    kind: mi.UInt32             # SCATTER, SURFACE, PASS, FACE or ESCAPE
    origin: mi.Point3f          # start of the piece
    direction: mi.Vector3f      # its direction
    length: mi.Float            # its length (inf for ESCAPE)
    inside: mi.Bool             # whether the piece lies in the medium
    optical_depth: mi.Float     # σt × medium length travelled before the piece
    optical_depth_end: mi.Float  # the same at the piece's end (+ σt × length inside)
    si: mi.SurfaceInteraction3f  # the surface ending the piece (SURFACE, PASS); invalid otherwise
    depth: mi.UInt32            # SCATTER and SURFACE events before this piece
    ior: mi.Float               # refractive index along the piece (1 outside)
    reflects: mi.Bool           # FACE only: the path turns back by total internal reflection
    face_axis: mi.Int32         # FACE only: the axis normal to the face (its plane), -1 where the
                                # piece ends at no planar face (a step of the ray equation)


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
    cut: mi.Bool                # ended at max_pieces
    free: mi.Float              # path length from p that surely meets no surface


def _sample_optical_depth(sampler, active):
    return dr.select(active, -dr.log(1.0 - sampler.next_1d(active)), dr.inf)


def march(scene, medium, origin, direction, inside, sampler, on_event, user_state,
          sample_scattering=True, follow_field=True, report_faces=False, max_pieces=MAX_PIECES, active=True,
          mode=None):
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
    follow_field : bool
        If False, rays ignore the index field and go straight (the thesis's
        "linear camera rays"); surfaces and free flights are unchanged.
    report_faces : bool
        If True, the callback sees FACE events too (callers that follow every
        piece: chords, polylines). Otherwise the marcher refracts at index
        faces without calling it, and its state is left as it was there.
    max_pieces : int
        Safety bound on straight pieces per ray (e.g. endless TIR in σt = 0). A lane
        that reaches it is cut: ``state.cut``, counted by an active :class:`PathsCut`.
    mode : None, 'symbolic' or 'evaluated'
        Dr.Jit loop mode; 'evaluated' helps debugging.

    Inside the medium a piece is intersected with the scene only when
    :class:`~nlvrl.media.surface_culling.SurfaceCulling` says it may meet a
    surface. The events are exactly those of intersecting every piece
    (tested); FACE and SCATTER events carry an invalid ``si``, ESCAPE events
    the miss of a real query.

    Returns ``(user_state, state)`` with the final :class:`MarchState`.
    """
    width = dr.width(origin)
    field = medium.field if medium is not None else None
    sigma_t = float(medium.sigma_t) if medium is not None else 0.0
    medium_ptr = medium_pointer(medium) if medium is not None else None
    scatter_here = bool(sample_scattering) and sigma_t > 0.0
    curved = field is not None and not field.is_constant and bool(follow_field)
    culling = surface_culling.SurfaceCulling.of_scene(scene) if medium is not None else None
    # Without a curved field there are no FACE events to hold back.
    hold_faces = curved and not report_faces

    alive = dr.full(mi.Bool, True, width) & active
    inside = mi.Bool(inside) & alive if medium is not None else dr.zeros(mi.Bool, width)
    direction = mi.Vector3f(direction)
    state = MarchState(
        p=mi.Point3f(origin), d=direction,
        cell=field.locate(mi.Point3f(origin), direction) if field is not None else dr.zeros(mi.Vector3i, width),
        inside=inside,
        tau=_sample_optical_depth(sampler, alive) if scatter_here else dr.full(mi.Float, dr.inf, width),
        optical_depth=dr.zeros(mi.Float, width), depth=dr.zeros(mi.UInt32, width),
        pieces=dr.zeros(mi.UInt32, width), alive=alive, cut=dr.zeros(mi.Bool, width),
        free=dr.zeros(mi.Float, width))

    def intersect(ray, cast):
        si = scene.ray_intersect(ray, ray_flags=mi.RayFlags.All, coherent=False, active=cast)
        return si, mi.has_flag(si.bsdf().flags(), mi.BSDFFlags.Null)

    def no_intersection(ray, cast):
        si = dr.zeros(mi.SurfaceInteraction3f, dr.width(ray.o))
        si.t = dr.inf
        si.wi = -ray.d
        return si, dr.zeros(mi.Bool, dr.width(ray.o))

    def cross_surface(p, d, cell, inside, si):
        p = mi.Point3f(si.spawn_ray(d).o)
        if medium_ptr is not None:
            inside = si.target_medium(d) == medium_ptr
            if field is not None:
                cell = field.locate(p, d)
        return p, cell, inside

    def stay(p, d, cell, inside, si):
        return p, cell, inside

    def step(state, user_state, sampler):
        s = state
        lanes = dr.width(s.p)
        # The straight piece the field allows (inside) or an unbounded ray (outside).
        if curved:
            piece = field.piece(s.p, s.d, s.cell)
            piece_dir = dr.select(s.inside, piece.direction, s.d)
            t_field = dr.select(s.inside, piece.length, dr.inf)
            ior = dr.select(s.inside, piece.ior, 1.0)
            reflects = s.inside & piece.total_internal_reflection
            face_axis = piece.face_axis
        else:
            piece = None
            piece_dir, t_field = s.d, dr.full(mi.Float, dr.inf, lanes)
            # One piece per surface here: the index lookup costs little.
            ior = dr.select(s.inside, field.index_at(s.p), 1.0) if field is not None else dr.ones(mi.Float, lanes)
            reflects = dr.zeros(mi.Bool, lanes)
            face_axis = dr.full(mi.Int32, -1, lanes)

        # Free flight along the piece.
        if scatter_here:
            t_scatter = dr.select(s.inside, s.tau / sigma_t, dr.inf)
        else:
            t_scatter = dr.full(mi.Float, dr.inf, lanes)
        t_reach = dr.minimum(t_field, t_scatter)

        # Surfaces on the piece, looked for only where one may be met.
        cast = mi.Bool(s.alive)
        if culling is not None:
            may_hit, s.free = culling.may_hit(s.p, piece_dir, t_reach, s.free, s.alive & s.inside, mode=mode)
            cast &= ~s.inside | may_hit
        ray = mi.Ray3f(s.p, piece_dir)
        ray.maxt = dr.select(dr.isfinite(t_reach), t_reach, dr.largest(mi.Float))
        si, null_bsdf = dr.if_stmt((ray, cast), cast, intersect, no_intersection, mode=mode)
        hit = s.alive & si.is_valid()
        t_piece = dr.select(hit, si.t, t_field)
        scatter = s.alive & s.inside & (t_scatter < t_piece) if scatter_here else dr.zeros(mi.Bool, lanes)
        length = dr.select(scatter, t_scatter, t_piece)
        null_surface = hit & null_bsdf
        kind = dr.select(scatter, SCATTER,
                         dr.select(hit, dr.select(null_surface, PASS, SURFACE),
                                   dr.select(dr.isfinite(t_field), FACE, ESCAPE)))
        kind = mi.UInt32(kind)
        travelled = dr.select(dr.isfinite(length), length, 0.0)
        optical_depth_end = (dr.select(s.inside, s.optical_depth + sigma_t * travelled, s.optical_depth)
                             if sigma_t > 0 else mi.Float(s.optical_depth))
        event = MarchEvent(kind=kind, origin=mi.Point3f(s.p), direction=mi.Vector3f(piece_dir), length=length,
                           inside=mi.Bool(s.inside), optical_depth=mi.Float(s.optical_depth),
                           optical_depth_end=optical_depth_end, si=si, depth=mi.UInt32(s.depth), ior=ior,
                           reflects=mi.Bool(reflects & (kind == FACE)),
                           face_axis=dr.select(kind == FACE, face_axis, -1))
        if hold_faces:
            def report(event, user_state, sampler):
                user_state, next_d, keep = on_event(event, user_state, sampler)
                return user_state, mi.Vector3f(next_d), mi.Bool(keep), sampler

            def refract(event, user_state, sampler):
                return user_state, mi.Vector3f(event.direction), dr.ones(mi.Bool, dr.width(event.kind)), sampler

            # The sampler is returned so that its state leaves the branch.
            user_state, next_d, keep, sampler = dr.if_stmt((event, user_state, sampler), kind != FACE,
                                                           report, refract, mode=mode)
        else:
            user_state, next_d, keep = on_event(event, user_state, sampler)

        # Advance every lane by its event.
        if sigma_t > 0:
            s.optical_depth = optical_depth_end
            if scatter_here:
                s.tau = dr.select(s.inside, s.tau - sigma_t * travelled, s.tau)
        is_face = s.alive & (kind == FACE)
        is_scatter = s.alive & (kind == SCATTER)
        is_surface = s.alive & (kind == SURFACE)
        crosses_surface = is_surface | (s.alive & (kind == PASS))
        s.p = dr.fma(piece_dir, travelled, s.p)
        if piece is not None:
            s.d = dr.select(is_face, piece.next_direction, piece_dir)
            s.cell = dr.select(is_face, piece.next_cell, s.cell)
        s.d = mi.Vector3f(dr.select(is_scatter | is_surface, dr.normalize(next_d), s.d))
        s.p, s.cell, s.inside = dr.if_stmt((s.p, s.d, s.cell, s.inside, si), crosses_surface,
                                           cross_surface, stay, mode=mode)
        if culling is not None:
            s.free = culling.advance(s.free, travelled, crosses_surface)
        if scatter_here:
            s.tau = dr.select(is_scatter, _sample_optical_depth(sampler, is_scatter), s.tau)
        s.depth = dr.select(is_scatter | is_surface, s.depth + 1, s.depth)
        s.pieces += 1
        going = s.alive & keep & (kind != ESCAPE)
        s.cut = going & (s.pieces >= max_pieces)
        s.alive = going & ~s.cut
        return s, user_state, sampler

    state, user_state, sampler = dr.while_loop(
        (state, user_state, sampler),
        lambda state, user_state, sampler: state.alive,
        step, mode=mode, labels=("march_state", "user_state", "sampler"))
    if PathsCut._active is not None:
        dr.scatter_add(PathsCut._active.lanes, mi.UInt32(1), mi.UInt32(0), state.cut)
    return user_state, state
