"""The curved-ray marcher: the one traversal every nlvrl integrator uses.

:func:`march` advances a batch of rays through the scene. Outside the medium a
ray is straight until it hits a surface. Inside, the refractive-index field
(:mod:`nlvrl.media.fields`) says how far the ray goes straight and how it bends
afterwards (Snell's law or total internal reflection at cell faces, or a step
of the ray equation); each straight piece that may meet a surface is
intersected with the scene (see :func:`surface_boxes`: most pieces of a finely
layered medium provably meet none and cost no scene query), and free-flight distances are sampled along the curved path by carrying the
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
import numpy as np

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
    si: mi.SurfaceInteraction3f  # the surface ending the piece (SURFACE, PASS); invalid otherwise
    depth: mi.UInt32            # SCATTER and SURFACE events before this piece
    ior: mi.Float               # refractive index along the piece (1 outside)
    reflects: mi.Bool           # FACE only: the path turns back by total internal reflection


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
    free: mi.Float              # path length from p that surely meets no surface


MAX_SURFACE_BOXES = 32


def surface_boxes(scene, max_boxes=MAX_SURFACE_BOXES):
    """Axis-aligned boxes that together contain every surface of ``scene``.

    Used to skip scene intersections: a path that stays closer to its start
    than the nearest box cannot meet a surface. Triangles of a mesh that lie
    in one axis-aligned plane share a flat box (the faces of a cube, the
    walls of a Cornell box), the other triangles of a mesh share one box, and
    other shapes contribute their bounding box. Mesh boxes are computed from
    the vertices (a merged mesh's ``bbox()`` can be stale). Returns a numpy
    array ``[count, 2, 3]``, or None when there are more than ``max_boxes``
    (the test would then cost more than it saves).
    """
    boxes = []
    for shape in scene.shapes():
        params = mi.traverse(shape) if shape.is_mesh() else None
        if params is None or "vertex_positions" not in params or "faces" not in params:
            bbox = shape.bbox()
            if not bbox.valid():
                return None
            boxes.append((np.array(bbox.min, float), np.array(bbox.max, float)))
            continue
        vertices = np.array(params["vertex_positions"], float).reshape(-1, 3)
        faces = np.array(params["faces"], np.int64).reshape(-1, 3)
        triangles = vertices[faces]
        lo, hi = triangles.min(axis=1), triangles.max(axis=1)
        tolerance = 1e-6 * max(float(np.abs(vertices).max(initial=0.0)), 1.0)
        flat = hi - lo <= tolerance
        # Group key: the flat axis and the plane's coordinate, or -1 for the rest.
        axis = np.where(flat.any(axis=1), flat.argmax(axis=1), -1)
        plane = np.where(axis >= 0, np.round(np.take_along_axis(lo, np.maximum(axis, 0)[:, None], 1)[:, 0]
                                             / tolerance), 0)
        keys, group = np.unique(np.stack([axis, plane], axis=1), axis=0, return_inverse=True)
        if len(boxes) + len(keys) > max_boxes:
            return None
        group_lo = np.full((len(keys), 3), np.inf)
        group_hi = np.full((len(keys), 3), -np.inf)
        np.minimum.at(group_lo, group.ravel(), lo)
        np.maximum.at(group_hi, group.ravel(), hi)
        boxes.extend(zip(group_lo, group_hi))
    return np.array(boxes).reshape(-1, 2, 3)


def _distance_to_boxes(p, boxes):
    """Distance from ``p`` to the nearest of ``boxes`` (0 inside one)."""
    nearest_sq = dr.full(mi.Float, dr.inf, dr.width(p))
    for lo, hi in boxes:
        gap_sq = mi.Float(0.0)
        for a in range(3):
            gap = dr.maximum(dr.maximum(float(lo[a]) - p[a], p[a] - float(hi[a])), 0.0)
            gap_sq = dr.fma(gap, gap, gap_sq)
        nearest_sq = dr.minimum(nearest_sq, gap_sq)
    return dr.sqrt(nearest_sq)


def _segment_touches_boxes(p, d, t, boxes, margin):
    """Whether the bounding box of the segment p + [0, t]·d, grown by ``margin``, overlaps a box."""
    q = dr.fma(d, dr.minimum(t, dr.largest(mi.Float)), p)
    seg_lo, seg_hi = dr.minimum(p, q) - margin, dr.maximum(p, q) + margin
    touches = ~dr.isfinite(t)
    for lo, hi in boxes:
        overlap = mi.Bool(True)
        for a in range(3):
            overlap &= (seg_lo[a] <= float(hi[a])) & (seg_hi[a] >= float(lo[a]))
        touches |= overlap
    return touches


def _sample_optical_depth(sampler, active):
    return dr.select(active, -dr.log(1.0 - sampler.next_1d(active)), dr.inf)


def march(scene, medium, origin, direction, inside, sampler, on_event, user_state,
          sample_scattering=True, follow_field=True, max_pieces=100_000, active=True, mode=None):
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
    max_pieces : int
        Safety bound on straight pieces per ray (e.g. endless TIR in σt = 0).
    mode : None, 'symbolic' or 'evaluated'
        Dr.Jit loop mode; 'evaluated' helps debugging.

    Inside the medium a piece is intersected with the scene only when it may
    meet a surface: not while the path stays within a ball, around an
    earlier point, that holds none of the boxes of :func:`surface_boxes`, nor
    when the piece's bounding box meets none of them. The events are exactly
    those of intersecting every piece (tested); FACE and SCATTER events carry
    an invalid ``si``, ESCAPE events the miss of a real query.

    Returns ``(user_state, state)`` with the final :class:`MarchState`.
    """
    width = dr.width(origin)
    field = medium.field if medium is not None else None
    sigma_t = float(medium.sigma_t) if medium is not None else 0.0
    medium_ptr = mi.MediumPtr(medium) if medium is not None else None
    scatter_here = bool(sample_scattering) and sigma_t > 0.0
    curved = field is not None and not field.is_constant and bool(follow_field)
    boxes = surface_boxes(scene) if medium is not None else None
    if boxes is not None:
        scene_box = scene.bbox()
        extent = max(float(dr.max(dr.abs(scene_box.min))), float(dr.max(dr.abs(scene_box.max))), 1.0)
        free_margin = 1e-4 * extent  # covers round-off in positions and in the intersector

    alive = dr.full(mi.Bool, True, width) & active
    inside = mi.Bool(inside) & alive if medium is not None else dr.zeros(mi.Bool, width)
    direction = mi.Vector3f(direction)
    state = MarchState(
        p=mi.Point3f(origin), d=direction,
        cell=field.locate(mi.Point3f(origin), direction) if field is not None else dr.zeros(mi.Vector3i, width),
        inside=inside,
        tau=_sample_optical_depth(sampler, alive) if scatter_here else dr.full(mi.Float, dr.inf, width),
        optical_depth=dr.zeros(mi.Float, width), depth=dr.zeros(mi.UInt32, width),
        pieces=dr.zeros(mi.UInt32, width), alive=alive, free=dr.zeros(mi.Float, width))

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
        else:
            piece = None
            piece_dir, t_field = s.d, dr.full(mi.Float, dr.inf, lanes)
            # One piece per surface here: the index lookup costs little.
            ior = dr.select(s.inside, field.index_at(s.p), 1.0) if field is not None else dr.ones(mi.Float, lanes)
            reflects = dr.zeros(mi.Bool, lanes)

        # Free flight along the piece.
        if scatter_here:
            t_scatter = dr.select(s.inside, s.tau / sigma_t, dr.inf)
        else:
            t_scatter = dr.full(mi.Float, dr.inf, lanes)
        t_reach = dr.minimum(t_field, t_scatter)

        # Surfaces on the piece, looked for only where one may be met: not
        # while the path stays in a ball around an earlier point that holds
        # no surface, nor where the piece's bounding box meets no surface box.
        cast = mi.Bool(s.alive)
        if boxes is not None:
            def renew_ball(p, d, t, free):
                touches = _segment_touches_boxes(p, d, t, boxes, free_margin)
                return _distance_to_boxes(p, boxes) - free_margin, touches

            def keep_ball(p, d, t, free):
                return free, dr.zeros(mi.Bool, dr.width(free))

            renew = s.alive & s.inside & (t_reach > s.free)
            s.free, touches = dr.if_stmt((s.p, piece_dir, t_reach, s.free), renew, renew_ball, keep_ball, mode=mode)
            cast &= ~s.inside | touches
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
        event = MarchEvent(kind=kind, origin=mi.Point3f(s.p), direction=mi.Vector3f(piece_dir), length=length,
                           inside=mi.Bool(s.inside), optical_depth=mi.Float(s.optical_depth), si=si,
                           depth=mi.UInt32(s.depth), ior=ior, reflects=mi.Bool(reflects & (kind == FACE)))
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
        s.p = dr.fma(piece_dir, travelled, s.p)
        if piece is not None:
            s.d = dr.select(is_face, piece.next_direction, piece_dir)
            s.cell = dr.select(is_face, piece.next_cell, s.cell)
        s.d = mi.Vector3f(dr.select(is_scatter | is_surface, dr.normalize(next_d), s.d))
        s.p, s.cell, s.inside = dr.if_stmt((s.p, s.d, s.cell, s.inside, si), crosses_surface,
                                           cross_surface, stay, mode=mode)
        if boxes is not None:
            s.free = dr.select(crosses_surface, 0.0, s.free - travelled)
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
