"""Upper bounds of a VRL cluster's contribution to a camera piece (Dr.Jit, vectorised over lanes).

The contribution of VRL i (origin y_i, direction ω_i, length t_i, flux Φ_i)
to a straight camera piece (origin x, direction ω_c, length s) in a
homogeneous medium (σs, σt, Henyey–Greenstein g) is

    L_i = Φ_i ∫0^s ∫0^t_i σs² f(cos θ_v) f(cos θ_u) e^{−σt u} e^{−σt w} / w² dv du,

U = x + u ω_c, V = y_i + v ω_i, w = |U − V| (visibility ignored; there is
no transmittance along the VRL, whose sampled length already holds it). Let h be
the distance between the camera piece and the cluster's box. Two bounds:

``basic`` (docs/design.md §6, after Vibert et al. 2019): every point V of the
cluster is at least h away from the piece, so ∫0^s du / w² ≤ (2/h) atan(s / 2h),
the value for V at distance h opposite the piece's middle. (Proof by
rearrangement: for such V the set {u : w(u) < ρ} is an interval of length at
most 2√(ρ² − h²), also when V's foot lies beyond the piece's end, so 1/w² is
dominated in distribution by the centred case.) With f ≤ f_max and the
transmittances ≤ e^{−σt h},

    B_basic = σs² f_max² e^{−σt h} (2/h) atan(s / 2h) Σ Φ_i t_i.

``tight`` (default) sharpens two factors, each provably:

- transmittance: u + w = |x − U| + |U − V| ≥ |x − V| ≥ d_x, the distance from
  the piece's origin to the box, so e^{−σt (u + w)} ≤ e^{−σt max(h, d_x)};
- geometry: the same lemma with the roles of the two segments swapped gives
  ∫0^t_i dv / w² ≤ (2/h) atan(t_i / 2h) ≤ (2/h) atan(t_max / 2h) for every U,
  so the cluster's geometric factor is also at most s (2/h) atan(t_max / 2h) Σ Φ_i;
  the bound takes the smaller of the two (per colour channel), which is far
  smaller for short camera pieces (curved camera rays) and long VRLs.

    B_tight = σs² f_max² e^{−σt max(h, d_x)} (2/h)
              · min(atan(s/2h) Σ Φ t, s atan(t_max/2h) Σ Φ).

h → 0 gives +inf ("refine"); a cluster without intensity gets 0. The
distance h is the exact segment–box distance lowered by a float32 rounding
margin (:func:`segment_box_distance`; tested never to exceed the float64
distance), so rounding cannot lift the bound's distance above the truth.
The camera-side transmittance from the sensor to the piece's start is the
caller's factor.

Everything here takes Dr.Jit arrays of the current Mitsuba variant (types
are derived from the inputs), so ``tests/test_tree.py`` evaluates this one
implementation against an independent numpy quadrature.
"""
import dataclasses

import drjit as dr
import mitsuba as mi

from ..luminance import luminance
from ..media.phase import hg_max

#: Relative and scene-scale slack that keeps float32 rounding from pushing
#: the computed distance above the true one (2^-24 is float32's epsilon).
_SLACK = 16.0 * 2.0 ** -24


@dataclasses.dataclass
class Query:
    """A straight camera piece per lane: origin x, unit direction ω_c and length s.

    The lightcut traversals ask a query two things about a cluster, so that
    other query shapes (:class:`PolylineQuery`) can stand in for it.
    """
    origin: mi.Point3f
    direction: mi.Vector3f
    length: mi.Float

    @property
    def width(self):
        return dr.width(self.origin)

    def cluster_bound(self, bmin, bmax, power, intensity, length_max, sigma_s, sigma_t, g, active=True, tight=True):
        """:func:`cluster_bound` for this piece."""
        return cluster_bound(self, bmin, bmax, power, intensity, length_max, sigma_s, sigma_t, g, tight)

    def importance(self, bmin, bmax, power, intensity, length_max, active=True):
        """(geometric importance of a cluster, the distance its transmittance would use).

        The geometric factor of the bound with the distance floored at the
        box's half-diagonal, so that a cluster the piece passes through keeps a
        finite weight (Lin & Yuksel 2020); the transmittance is left to the
        caller, which takes it relative to a sibling's.
        """
        h = segment_box_distance(self.origin, self.direction, self.length, bmin, bmax)
        reach = dr.maximum(h, point_box_distance(self.origin, bmin, bmax))
        floor = 0.5 * dr.norm(bmax - bmin)
        geo = geometric_bound(dr.maximum(h, floor), self.length, intensity, power, length_max)
        return luminance(geo), reach


@dataclasses.dataclass
class PolylineQuery:
    """A camera path as chords with weights (atomic queries): the sum over its chords.

    ``polyline`` has ``count`` (per lane) and ``read(k, active)`` returning a
    chord with ``origin``, ``direction``, ``length`` and ``weight`` (the camera
    weight at its start, RGB). A cluster's bound is Σ_k weight_k ⊙ bound_k,
    valid for the whole polyline because each term bounds its chord; its
    importance is the same sum of the chords' importances with their
    transmittances.
    """
    polyline: object
    sigma_t: float

    @property
    def width(self):
        return dr.width(self.polyline.count)

    def _sum(self, term, active):
        polyline = self.polyline
        active = mi.Bool(active) & dr.full(mi.Bool, True, self.width)

        def body(index, total):
            more = active & (index < polyline.count)
            chord = polyline.read(index, more)
            piece = Query(chord.origin, chord.direction, chord.length)
            total += dr.select(more, term(piece, chord.weight, more), 0.0)
            return index + 1, total

        return dr.while_loop((dr.zeros(mi.UInt32, self.width), dr.zeros(mi.Color3f, self.width)),
                             lambda index, total: active & (index < polyline.count), body,
                             labels=("chord", "total"))[1]

    def cluster_bound(self, bmin, bmax, power, intensity, length_max, sigma_s, sigma_t, g, active=True, tight=True):
        def term(piece, weight, mask):
            return weight * piece.cluster_bound(bmin, bmax, power, intensity, length_max, sigma_s, sigma_t, g,
                                                mask, tight)
        return self._sum(term, active)

    def importance(self, bmin, bmax, power, intensity, length_max, active=True):
        def term(piece, weight, mask):
            geo, reach = piece.importance(bmin, bmax, power, intensity, length_max, mask)
            return mi.Color3f(luminance(weight) * geo * dr.exp(-self.sigma_t * reach))
        return self._sum(term, active)[0], dr.zeros(mi.Float, self.width)


def point_box_distance(p, bmin, bmax):
    """Euclidean distance from points ``p`` to boxes [bmin, bmax] (0 inside)."""
    return dr.norm(p - dr.clip(p, bmin, bmax))


def segment_box_distance(origin, direction, length, bmin, bmax):
    """A lower bound, tight up to float rounding, of the distance between segments and boxes.

    The squared distance f(u) from x + u ω to the box is convex and piecewise
    quadratic in u, with breaks where a coordinate enters or leaves the box's
    slab, so f' is monotone and piecewise linear. Evaluating f' at the six
    breaks and both ends brackets its root between two neighbouring breaks,
    where f' is linear: one interpolation gives the exact minimiser. The
    result is lowered by a few float32 ulps of the scene scale so that rounding
    never lifts it above the true distance.
    """
    Float = dr.value_t(origin)

    def slope(u):   # f'(u) / 2
        p = origin + u * direction
        return dr.dot(direction, p - dr.clip(p, bmin, bmax))

    zero = dr.zeros(Float, max(dr.width(a) for a in (origin, direction, length, bmin, bmax)))
    g0, gs = slope(zero), slope(length)
    u_lo, g_lo, u_hi, g_hi = zero, g0, length + zero, gs
    safe_d = dr.select(direction == 0, 1, direction)
    for corner in (bmin, bmax):
        breaks = dr.select(direction == 0, 0, (corner - origin) / safe_d)
        for axis in range(3):
            u = dr.clip(breaks[axis], 0, length)
            g = slope(u)
            lower, upper = (g <= 0) & (u > u_lo), (g >= 0) & (u < u_hi)
            u_lo, g_lo = dr.select(lower, u, u_lo), dr.select(lower, g, g_lo)
            u_hi, g_hi = dr.select(upper, u, u_hi), dr.select(upper, g, g_hi)
    span = g_hi - g_lo
    inner = dr.select(span > 0, u_lo - g_lo * (u_hi - u_lo) / dr.select(span > 0, span, 1), u_lo)
    u_min = dr.select(g0 >= 0, 0, dr.select(gs <= 0, length, inner))
    return _lowered(point_box_distance(origin + u_min * direction, bmin, bmax),
                    dr.max(dr.abs(origin)) + length, bmin, bmax)


def _lowered(distance, reach, bmin, bmax):
    """``distance`` minus its float32 rounding error bound (relative, and relative to the scene scale)."""
    scale = dr.maximum(reach, dr.maximum(dr.max(dr.abs(bmin)), dr.max(dr.abs(bmax))))
    return dr.maximum(distance * (1 - _SLACK) - _SLACK * scale, 0)


def _atan_factor(h, x):
    """(2/h) atan(x / 2h): the bound of ∫ dl / w² along a segment of length x at distance ≥ h."""
    return 2 * dr.atan(x / (2 * h)) / h


def geometric_bound(h, s, intensity, power, length_max, tight=True):
    """Bound (RGB) of Σ_i Φ_i ∫∫ dv du / w², cluster at distance ≥ h from a piece of length s.

    ``tight=False`` drops the second geometric term. +inf where h = 0 (and the cluster has intensity), 0 for a cluster without intensity.
    """
    h_pos = dr.select(h > 0, h, 1)
    if tight:
        geo = dr.minimum(intensity * _atan_factor(h_pos, s),
                         power * (s * _atan_factor(h_pos, length_max)))
    else:
        geo = intensity * _atan_factor(h_pos, s)
    geo = dr.select(h > 0, geo, dr.inf)
    return dr.select(intensity > 0, geo, 0)


def cluster_bound(query, bmin, bmax, power, intensity, length_max, sigma_s, sigma_t, g, tight=True):
    """Upper bound (RGB) of a cluster's contribution to ``query`` (see the module docstring).

    ``bmin``/``bmax`` (Point3f), ``power`` Σ Φ and ``intensity`` Σ Φ t (Spectrum) and
    ``length_max`` (Float) describe the cluster per lane; σs, σt and g are the
    homogeneous medium's scalars. ``tight=False`` gives the basic bound.
    """
    h = segment_box_distance(query.origin, query.direction, query.length, bmin, bmax)
    if tight:
        d_x = _lowered(point_box_distance(query.origin, bmin, bmax), dr.max(dr.abs(query.origin)), bmin, bmax)
        reach = dr.maximum(h, d_x)
    else:
        reach = h
    scale = sigma_s * sigma_s * hg_max(g) ** 2 * dr.exp(-sigma_t * reach)
    return geometric_bound(h, query.length, intensity, power, length_max, tight) * scale
