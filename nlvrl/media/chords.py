"""Adaptive chords: a curved path as few straight segments, within a tolerance tube.

The marcher (:mod:`nlvrl.media.marcher`) hands its callers one straight piece
per index cell or ray-equation step: hundreds per path in the shipped scenes,
where the curvature is tiny. :func:`advance` turns that stream of pieces into
chords on the fly, one lane per path, keeping nothing but a few numbers per
lane. A chord from S replaces the pieces after S for as long as every piece
end V seen so far lies within the tolerance ``tol(V)`` of the straight
segment from S to the current end, and it always ends where the path must
break: a scattering, a surface (also a null one, i.e. leaving the medium),
an escape, and a total internal reflection (a kink).

The tube test is exact for the pieces' ends, with no curvature estimate: a
vertex V at distance r from S is within tol(V) of the line S→E exactly when
the direction of E − S lies within the angle asin(tol(V)/r) of V − S. The
chord's allowed directions are the intersection of those spherical caps
(Williams' cone intersection, here in 3-D); it is kept as one cap inscribed
in the intersection, which only shrinks it, so the guarantee holds. A chord
closes when its new end's direction leaves the cap. Between two vertices a
piece is straight, so its distance to the chord is convex and at most that
of its ends; with a tolerance that grows linearly along the path (a camera's
pixel footprint) the bound holds along the whole piece. The total turning of
a chord is also capped at π/4, so the pieces run forward along it.

A chord keeps the arc length and the optical depth of the pieces it
replaces: a query along it integrates over the true path length with the
true transmittance, and free flights (sampled by the marcher along the exact
pieces) are untouched. A constant-index run is one chord; so is a straight run
across index faces at normal incidence.

:func:`pixel_footprint` gives the tolerance's scale: the width of one pixel at
distance d from a sensor, ``spatial + angular · d``.
"""
import dataclasses
import math

import numpy as np

import drjit as dr
import mitsuba as mi

from nlvrl._device import owned
from nlvrl.media import marcher

MAX_TURNING = math.pi / 4   # radians of total turning after which a chord closes regardless
DEFAULT_CHORD_TOLERANCE = 0.25  # fraction of a pixel footprint (measured choice: docs/design.md §5)


@dataclasses.dataclass
class Chord:
    """A closed chord per lane (``valid`` says which lanes closed one)."""
    origin: mi.Point3f          # start S
    direction: mi.Vector3f      # unit direction of the segment from S to the chord's end
    length: mi.Float            # arc length of the pieces it replaces
    optical_depth: mi.Float     # optical depth along the path before S
    valid: mi.Bool


@dataclasses.dataclass
class ChordState:
    """The open chord of each lane: its start and the cap of allowed directions."""
    origin: mi.Point3f          # start S
    end: mi.Point3f             # end of its last piece
    length: mi.Float            # arc length so far
    optical_depth: mi.Float     # optical depth before S
    turning: mi.Float           # total turning of its pieces
    last_direction: mi.Vector3f  # direction of its last piece
    cap_axis: mi.Vector3f       # allowed chord directions: within cap_radius of cap_axis
    cap_radius: mi.Float
    open: mi.Bool

    @staticmethod
    def empty(width):
        return ChordState(origin=dr.zeros(mi.Point3f, width), end=dr.zeros(mi.Point3f, width),
                          length=dr.zeros(mi.Float, width), optical_depth=dr.zeros(mi.Float, width),
                          turning=dr.zeros(mi.Float, width),
                          last_direction=dr.zeros(mi.Vector3f, width), cap_axis=dr.zeros(mi.Vector3f, width),
                          cap_radius=dr.full(mi.Float, math.pi, width), open=dr.zeros(mi.Bool, width))


def angle_between(a, b):
    """Angle between unit vectors, accurate for tiny angles (atan2 of |a×b| and a·b)."""
    return dr.atan2(dr.norm(dr.cross(a, b)), dr.dot(a, b))


def _intersect_caps(axis_a, radius_a, axis_b, radius_b):
    """A cap inside the intersection of two caps whose axes lie in each other
    (the largest one when neither contains the other)."""
    θ = angle_between(axis_a, axis_b)
    a_in_b = θ + radius_a <= radius_b
    b_in_a = θ + radius_b <= radius_a
    # The lens spans the great circle from a at angle θ − radius_b to radius_a.
    φ = 0.5 * (θ - radius_b + radius_a)
    across = axis_b - dr.dot(axis_a, axis_b) * axis_a
    across_norm = dr.norm(across)
    across = dr.select(across_norm > 0, across / dr.maximum(across_norm, 1e-30), 0.0)
    sin_φ, cos_φ = dr.sincos(φ)
    lens_axis = dr.normalize(axis_a * cos_φ + across * sin_φ)
    lens_radius = dr.maximum(0.5 * (radius_a + radius_b - θ), 0.0)
    axis = dr.select(a_in_b, axis_a, dr.select(b_in_a, axis_b, lens_axis))
    radius = dr.select(a_in_b, radius_a, dr.select(b_in_a, radius_b, lens_radius))
    return axis, radius


def _vertex_cap(origin, vertex, tolerance):
    """Directions from ``origin`` whose line passes within ``tolerance`` of ``vertex``."""
    offset = vertex - origin
    r = dr.norm(offset)
    axis = offset / dr.maximum(r, 1e-30)
    radius = dr.select(r > tolerance, dr.asin(dr.minimum(tolerance / dr.maximum(r, 1e-30), 1.0)), math.pi)
    return axis, radius


def _chord_direction(origin, end, last_direction, turning):
    offset = end - origin
    length = dr.norm(offset)
    # One piece (or collinear pieces): its own direction, exactly.
    return dr.select((turning > 0) & (length > 0), offset / dr.maximum(length, 1e-30), last_direction)


def advance(state, event, tolerance, distance=0.0):
    """Feed one marcher event to each lane's open chord.

    ================  ========================  =========================================
    Parameter         Type                      Meaning
    ================  ========================  =========================================
    ``state``         ChordState                the open chords (updated and returned)
    ``event``         marcher.MarchEvent        the piece just marched
    ``tolerance``     callable                  ``tolerance(vertex, path_distance) ->
                                                Float``: the tube radius allowed at a piece
                                                end (path_distance: ``distance`` plus the
                                                piece's length)
    ``distance``      Float                     the caller's path distance at the event's
                                                origin (e.g. travelled from the camera)
    ================  ========================  =========================================

    Returns ``(state, before, at, opened)``: ``before`` is the chord that this
    piece could not join (it ends at the piece's start), ``at`` the chord
    that this event ends (it includes the piece), ``opened`` the lanes where a
    chord starts at the event's origin. Pieces outside the medium, and
    unbounded ones, join no chord and end the open one.
    """
    in_medium = event.inside & dr.isfinite(event.length) & (event.length >= 0)
    length = dr.select(in_medium, event.length, 0.0)
    end = dr.fma(event.direction, length, event.origin)

    # Does the piece fit the open chord: its end within the cap, turning within bounds?
    # (A chord's pieces are contiguous, so the path distance at the piece's end is one
    # number whichever chord it joins.)
    end_tolerance = tolerance(end, distance + length)
    turn = angle_between(state.last_direction, event.direction)
    vertex_axis, vertex_radius = _vertex_cap(state.origin, end, end_tolerance)
    fits = ((angle_between(vertex_axis, state.cap_axis) <= state.cap_radius)
            & (state.turning + turn <= MAX_TURNING))
    close_before = state.open & ~(in_medium & fits)
    before = Chord(origin=mi.Point3f(state.origin),
                   direction=_chord_direction(state.origin, state.end, state.last_direction, state.turning),
                   length=mi.Float(state.length), optical_depth=mi.Float(state.optical_depth),
                   valid=close_before & (state.length > 0))

    # Start a chord at this piece where none is open now.
    opened = in_medium & (~state.open | close_before)
    first_axis, first_radius = _vertex_cap(event.origin, end, end_tolerance)
    state.origin = dr.select(opened, event.origin, state.origin)
    state.optical_depth = dr.select(opened, event.optical_depth, state.optical_depth)
    state.turning = dr.select(opened, 0.0, dr.select(in_medium, state.turning + turn, state.turning))
    state.length = dr.select(opened, length, dr.select(in_medium, state.length + length, state.length))
    joined_axis, joined_radius = _intersect_caps(state.cap_axis, state.cap_radius, vertex_axis, vertex_radius)
    state.cap_axis = dr.select(opened, first_axis, dr.select(in_medium, joined_axis, state.cap_axis))
    state.cap_radius = dr.select(opened, first_radius, dr.select(in_medium, joined_radius, state.cap_radius))
    state.last_direction = dr.select(in_medium, event.direction, state.last_direction)
    state.end = dr.select(in_medium, end, state.end)
    state.open = (state.open & ~close_before) | opened

    # Events that end a chord with the piece: all but a refracting face.
    ends_here = in_medium & ((event.kind != marcher.FACE) | event.reflects)
    at = Chord(origin=mi.Point3f(state.origin),
               direction=_chord_direction(state.origin, state.end, state.last_direction, state.turning),
               length=mi.Float(state.length), optical_depth=mi.Float(state.optical_depth),
               valid=ends_here & (state.length > 0))
    state.open &= ~ends_here
    return state, before, at, opened


@dataclasses.dataclass(frozen=True)
class FootprintTolerance:
    """A chord tolerance of ``fraction`` pixel footprints: ``fraction · (spatial + angular · d)``.

    ``follows_path`` (camera paths): d is the path length from the camera, the
    distance at which the path is seen, also through mirrors. Otherwise
    (photon paths: VRLs) d is the straight distance from ``eye``, the camera's
    position, which is never longer, so the tube is never wider than that of
    a camera path through the same point.
    """
    fraction: float
    spatial: float
    angular: float
    eye: tuple = (0.0, 0.0, 0.0)
    follows_path: bool = True

    @classmethod
    def _of_sensor(cls, sensor, fraction, follows_path):
        spatial, angular, eye = pixel_footprint(sensor)
        return cls(float(fraction), spatial, angular, eye, follows_path)

    @classmethod
    def along_path(cls, sensor, fraction):
        """The tolerance of camera paths of ``sensor``."""
        return cls._of_sensor(sensor, fraction, True)

    @classmethod
    def around(cls, sensor, fraction):
        """The tolerance of photon paths seen by ``sensor``."""
        return cls._of_sensor(sensor, fraction, False)

    def __call__(self, vertex, path_distance):
        # Opaque: the footprint changes with the resolution, the kernels need not.
        if self.follows_path:
            distance = path_distance
        else:
            distance = dr.norm(vertex - dr.opaque(mi.Point3f, self.eye, 1))
        return (dr.opaque(mi.Float, self.fraction * self.spatial, 1)
                + dr.opaque(mi.Float, self.fraction * self.angular, 1) * distance)


def pixel_footprint(sensor):
    """``(spatial, angular, eye)``: one pixel of ``sensor`` is ``spatial + angular · d`` wide at
    distance d; ``eye`` is where the image centre's ray starts.

    Measured from rays through neighbouring pixel centres, at the image's
    centre and corner (a perspective pixel subtends the smallest angle at the
    corner); the smaller of the two is taken, so a tolerance built on it holds
    over the whole image. Works for any sensor that generates rays
    (perspective: spatial = 0; orthographic: angular = 0).
    """
    width, height = (int(v) for v in sensor.film().crop_size())
    spatial, angular, eye = math.inf, math.inf, None
    for px, py in ((width / 2, height / 2), (0.5, 0.5)):
        # From numpy, not Python floats: the positions reach the kernel as data.
        xs = owned(mi.Float, np.array([px, px + 1, px], np.float32) / np.float32(width))
        ys = owned(mi.Float, np.array([py, py, py + 1], np.float32) / np.float32(height))
        rays, _ = sensor.sample_ray(0.0, 0.5, mi.Point2f(xs, ys), mi.Point2f(0.5, 0.5))
        o = [mi.ScalarPoint3f(*(float(rays.o[a][k]) for a in range(3))) for k in range(3)]
        d = [mi.ScalarVector3f(*(float(rays.d[a][k]) for a in range(3))) for k in range(3)]
        eye = eye or tuple(float(v) for v in o[0])
        for k in (1, 2):
            spatial = min(spatial, float(dr.norm(o[k] - o[0])))
            angular = min(angular, float(dr.atan2(dr.norm(dr.cross(d[k], d[0])), dr.dot(d[k], d[0]))))
    return spatial, angular, eye
