r"""Virtual-ray-light kernels: sampling, pair estimates and the all-VRL sum.

A virtual ray light (VRL; Novák et al. 2012, "Virtual Ray Lights for Rendering
Scenes with Participating Media", ACM TOG 31(4)) is a straight piece of a
photon path: origin y, unit direction ωl (light travels along +ωl), length t
and power Φ (RGB flux at y). A camera piece is a straight piece of a camera
ray: origin x, unit direction ωc (away from the camera), length s. In a
homogeneous medium (σs, σt, Henyey–Greenstein g) the radiance one VRL sends
towards the camera through x is

    L = Φ ∫0^s ∫0^t σs² f(cos θv) f(cos θu) e^{−σt u} e^{−σt w} / w² dv du,

    U = x + u ωc,  V = y + v ωl,  w = |U − V|,  ω = (U − V)/w,
    cos θv = ωl·ω  (scattering at V),  cos θu = ω·(−ωc)  (scattering at U),

with f = :func:`nlvrl.media.phase.hg_eval`. Transmittance before x is the
caller's. A surface point X with normal n gets the one-dimensional version
Φ ∫0^t σs f(cos θv) e^{−σt w} |n·ωi| / w² dv (ωi = (V − X)/w, the caller
multiplies by the BSDF). Every estimate takes an optional ``connection(V, B,
active) -> Float``: the weight of the straight path from V to B = U or X. It
replaces e^{−σt w}, and adds visibility, the parts outside the medium and
the radiance model's index factor
(:func:`nlvrl.media.connections.straight_connection`). None means
e^{−σt w}: the connection lies in the medium, with nothing between.

There is no transmittance e^{−σt v} along the VRL: nlvrl's VRLs are the pieces
photon paths actually travelled, ending at sampled scattering points, so the
transmittance along them is already in their (random) lengths.

Sampling (Novák et al. 2012, §4)
--------------------------------
The inner integral ∫ du / w² over the whole camera line equals π / h(v), with
h(v) the distance of V(v) from that line, so v is drawn with pdf ∝ 1/h(v). With
a = sin(angle between the lines), h0 the line–line distance and β fixing where
along ωl the lines pass closest, h(v)² = (a v + β)² + h0², and

    ∫ dv / h(v) = asinh((a v + β)/h0) / a,

so the inverse CDF is closed form. Then u is drawn by equiangular sampling
about V (uniform in the angle subtended at V; Kulla & Fajardo 2012), which
cancels the 1/w² singularity. The surface kernel samples v equiangularly about
X. Each sampler is a sample/pdf pair in pbrt's style.

Numerics. h0 and the equiangular distance D are regularised, h0² + ε² and
D² + ε² with ε = 1e-5 × the configuration's size, so touching or crossing
lines give a finite, proper pdf; sample and pdf share the regularisation, and
the estimate divides the true integrand by that pdf, so it stays unbiased. The
asinh difference, the inverse CDF and the equiangular angle are written in
forms without cancellation, so near-parallel lines (a → 0, where the pdf tends
to uniform) and near-crossing lines stay accurate in float32. w² is floored at
(1e-7 × size)², below float32 resolution of the positions, so no estimate is
ever NaN or Inf; ``min_distance_clamp`` raises that floor on purpose (a biased
but bounded estimator).

The hot loop
------------
:func:`vrl_camera_sum` adds the one-sample estimates of every VRL of a
:class:`VRLSet` for a batch of camera pieces in one Dr.Jit loop over the VRL
index (gathers, no Python loop). Random numbers per pair come from an integer
hash of (per-lane seed, VRL index) — :func:`pair_samples` — so the loop carries
no sampler state and a caller can reproduce any pair's numbers. The estimator
shares the two samplers' work: the line frame's regularised distance of V is the
equiangular step's D, so their pdfs' D cancel and only asinh, sinh, atan2,
sincos and exp remain per pair (about 550 JIT operations, uniform: 230).

All routines take and return ``mi.Float``/``mi.Point3f``/``mi.Spectrum`` of the
variant that is set when they are called.
"""
import dataclasses
from typing import NamedTuple

import drjit as dr
import mitsuba as mi
import numpy as np

from nlvrl._device import opaque_count, owned
from nlvrl.luminance import luminance
from nlvrl.media.phase import hg_eval

SAMPLING_MODES = ("importance", "uniform")

_REGULARISATION = 1e-5  # ε of the sampling pdfs, relative to the configuration's size
_RESOLUTION = 1e-7      # distances below this fraction of the size are float32 noise
_SMALLEST = 1e-18       # absolute floor of ε (its square is still a normal float32)
_SIN_FLOOR = 1e-12      # keeps 1/sin finite for exactly parallel lines
_PARALLEL_SIN2 = 1e-6   # sin² below which the lines' common normal is too noisy to use


def _check_sampling(sampling):
    if sampling not in SAMPLING_MODES:
        raise ValueError(f"sampling: expected one of {SAMPLING_MODES}, got {sampling!r}")


def _regularisation2(size2):
    """ε² for a configuration of squared size ``size2`` (no square root needed)."""
    return dr.maximum(_REGULARISATION * _REGULARISATION * size2, _SMALLEST * _SMALLEST)


# ---------------------------------------------------------------------------
# v on the VRL with pdf ∝ 1 / distance to the camera line
# ---------------------------------------------------------------------------

class _LineFrame(NamedTuple):
    """The VRL seen from the camera line: h(v)² = (a v + β)² + h0e²."""
    a: object        # sine of the angle between the lines (floored)
    inv_a: object
    β: object        # V(v) − x has component a v + β along ωl's part ⊥ ωc
    h0e2: object     # squared line–line distance, regularised
    inv_h0e: object
    q0: object       # sinh A0 = β / h0e, where A0 is the CDF's asinh at v = 0
    r0: object       # cosh A0 = √(1 + q0²)
    Δ: object        # asinh((a t + β)/h0e) − A0 = a ∫0^t dv / h(v)


def _line_frame(d, ωc, ωl, t):
    """_LineFrame for a VRL starting at d = y − x (relative to the camera origin)."""
    n = dr.cross(ωc, ωl)
    a2 = dr.squared_norm(n)
    a2_floored = dr.maximum(a2, _SIN_FLOOR * _SIN_FLOOR)
    inv_a = dr.rsqrt(a2_floored)
    a = a2_floored * inv_a
    d_along, d2 = dr.dot(d, ωc), dr.squared_norm(d)
    β = (dr.dot(d, ωl) - dr.dot(ωl, ωc) * d_along) * inv_a  # d·(ωl − (ωl·ωc) ωc)/a
    # h0 = d·n/a is exact while n's direction is; for (near-)parallel lines, where
    # it is rounding noise, Pythagoras in the plane ⊥ ωc keeps h0² + β² = |d⊥|².
    h0_along_n = dr.dot(d, n) * inv_a
    h02 = dr.select(a2 > _PARALLEL_SIN2, h0_along_n * h0_along_n,
                    dr.maximum(d2 - d_along * d_along - β * β, 0.0))
    h0e2 = h02 + _regularisation2(t * t + d2)
    inv_h0e = dr.rsqrt(h0e2)
    q0, q1 = β * inv_h0e, (a * t + β) * inv_h0e
    r0, r1 = dr.sqrt(1.0 + q0 * q0), dr.sqrt(1.0 + q1 * q1)
    # asinh(q1) − asinh(q0) = asinh(q1 r0 − q0 r1), rationalised when q0, q1
    # share a sign (the only case where the two terms cancel).
    same_sign = q0 * q1 > 0
    arg = dr.select(same_sign, a * t * inv_h0e * (q1 + q0) / (q1 * r0 + q0 * r1), q1 * r0 - q0 * r1)
    return _LineFrame(a, inv_a, β, h0e2, inv_h0e, q0, r0, dr.asinh(arg))


def _sample_line_frame(frame, t, sample):
    """v ∈ [0, t] with pdf a / (Δ h(v)), and h(v)²."""
    # Inverse CDF: (a v + β)/h0e = sinh(A0 + ξΔ), written as
    # v = 2 h0e sinh(ξΔ/2) cosh(A0 + ξΔ/2) / a, which neither a → 0 nor large |β|
    # makes cancel. e^{A0} is taken on the stable side of 0, e^{ξΔ/2} from the
    # sinh (ξΔ/2 ≥ 0, so S + √(1 + S²) does not cancel either).
    S = dr.sinh(sample * frame.Δ * 0.5)
    exp_a0 = dr.select(frame.q0 >= 0, frame.q0 + frame.r0, 1.0 / (frame.r0 - frame.q0))
    e_mid = exp_a0 * (S + dr.sqrt(1.0 + S * S))
    v = S * (e_mid + 1.0 / e_mid) * frame.h0e2 * frame.inv_h0e * frame.inv_a
    v = dr.clip(v, 0.0, t)
    av = frame.a * v + frame.β
    return v, av * av + frame.h0e2


def sample_vrl_point_importance(x, ωc, y, ωl, t, sample):
    """Sample v ∈ [0, t] on the VRL y + v ωl with pdf ∝ 1 / (distance of the
    point to the camera LINE through x along ωc), Novák et al. 2012 §4.

    Parallel lines give the uniform pdf 1/t (as a limit, not a special case);
    crossing lines give a finite pdf (regularised distance, see the module).
    Returns ``(v, pdf)``.
    """
    frame = _line_frame(y - x, ωc, ωl, t)
    v, h2 = _sample_line_frame(frame, t, sample)
    return v, frame.a * dr.rsqrt(h2) / frame.Δ


def pdf_vrl_point_importance(x, ωc, y, ωl, t, v):
    """Density of :func:`sample_vrl_point_importance` at v (0 outside [0, t])."""
    frame = _line_frame(y - x, ωc, ωl, t)
    av = frame.a * v + frame.β
    pdf = frame.a * dr.rsqrt(av * av + frame.h0e2) / frame.Δ
    return dr.select((v >= 0) & (v <= t), pdf, 0.0)


# ---------------------------------------------------------------------------
# Equiangular sampling of a segment about a point
# ---------------------------------------------------------------------------

def _equiangular_frame(o, ω, length, point):
    """(Δp, De²): the point projects to o + Δp ω, at distance De (regularised)."""
    d = point - o
    De2 = dr.squared_norm(dr.cross(d, ω)) + _regularisation2(length * length + dr.squared_norm(d))
    return dr.dot(d, ω), De2


def _subtended_angle(Δp, De, De2, length):
    """Angle the segment [0, length] subtends at the point: atan((length − Δp)/De)
    + atan(Δp/De) in one atan2, free of cancellation near ±π/2."""
    return dr.atan2(length * De, De2 + Δp * (Δp - length))


def _sample_equiangular(Δp, De2, length, sample):
    """(u, Δθ, De): u ∈ [0, length] with pdf De / (Δθ (De² + (u − Δp)²))."""
    De = dr.sqrt(De2)
    Δθ = _subtended_angle(Δp, De, De2, length)
    # u = Δp + De tan(θa + φ) rewritten from the segment start: the tangent of a
    # far-away point's near-π/2 angle never appears.
    sin_φ, cos_φ = dr.sincos(sample * Δθ)
    denom = De * cos_φ + Δp * sin_φ
    u = dr.select(denom > 0, sin_φ * (De2 + Δp * Δp) / denom, length)
    return dr.clip(u, 0.0, length), Δθ, De


def sample_camera_point_equiangular(x, ωc, s, point, sample):
    """Sample u ∈ [0, s] on the segment x + u ωc equiangularly about ``point``:
    pdf(u) = D / (Δθ (D² + (u − Δp)²)), uniform in the angle seen from the point.

    Works for any segment (the surface kernel samples the VRL about X with it).
    A point on the line gets a regularised D > 0, never NaN. Returns ``(u, pdf)``.
    """
    Δp, De2 = _equiangular_frame(x, ωc, s, point)
    u, Δθ, De = _sample_equiangular(Δp, De2, s, sample)
    du = u - Δp
    return u, De / (Δθ * (De2 + du * du))


def pdf_camera_point_equiangular(x, ωc, s, point, u):
    """Density of :func:`sample_camera_point_equiangular` at u (0 outside [0, s])."""
    Δp, De2 = _equiangular_frame(x, ωc, s, point)
    De = dr.sqrt(De2)
    du = u - Δp
    pdf = De / (_subtended_angle(Δp, De, De2, s) * (De2 + du * du))
    return dr.select((u >= 0) & (u <= s), pdf, 0.0)


# ---------------------------------------------------------------------------
# Uniform sampling of a segment
# ---------------------------------------------------------------------------

def sample_point_uniform(length, sample):
    """Sample a distance uniformly on [0, length]. Returns ``(distance, pdf)``."""
    distance = sample * length
    return distance, dr.rcp(length + dr.zeros(mi.Float, dr.width(distance)))


def pdf_point_uniform(length, value):
    """Density of :func:`sample_point_uniform` at ``value``."""
    return dr.select((value >= 0) & (value <= length), 1.0 / length, 0.0)


# ---------------------------------------------------------------------------
# One-sample estimates
# ---------------------------------------------------------------------------

def _distance_floor2(size2, min_distance_clamp):
    """Smallest w² an estimate divides by: the float32 resolution or the clamp."""
    floor2 = dr.maximum(_RESOLUTION * _RESOLUTION * size2, _SMALLEST * _SMALLEST)
    return dr.maximum(floor2, min_distance_clamp * min_distance_clamp)


def _connection_weight(connection, V, B, σt, distance, active):
    """e^{−σt w} (connection None) or the connection's weight, for lanes ``active``."""
    if connection is None:
        return dr.exp(-σt * distance)
    return connection(V, B, active)


def _camera_pair(x, ωc, s, y, ωl, t, σs, σt, g, sample, sampling, min_distance_clamp, connection=None, active=True):
    """Scalar part of the camera estimate (multiply by Φ) and the points U, V."""
    d = y - x
    if sampling == "importance":
        frame = _line_frame(d, ωc, ωl, t)
        v, De2 = _sample_line_frame(frame, t, sample.x)
        # Equiangular about V with the line frame's own (regularised) distance of V
        # from the camera line: the two pdfs' De then cancel in their product,
        # Δ √De² / a · Δθ (De² + du²) / √De².
        Δp = dr.dot(d, ωc) + v * dr.dot(ωl, ωc)
        u, Δθ, _ = _sample_equiangular(Δp, De2, s, sample.y)
        du = u - Δp
        inv_pdf = frame.Δ * frame.inv_a * Δθ * (De2 + du * du)
    else:
        v, u = sample.x * t, sample.y * s
        inv_pdf = s * t
    U, V = x + u * ωc, y + v * ωl
    diff = U - V
    w2 = dr.maximum(dr.squared_norm(diff), _distance_floor2(s * s + t * t + dr.squared_norm(d), min_distance_clamp))
    inv_w = dr.rsqrt(w2)
    ω = diff * inv_w
    f = hg_eval(g, dr.dot(ωl, ω)) * hg_eval(g, -dr.dot(ω, ωc))
    weight = σs * σs * f * dr.exp(-σt * u) * (inv_w * inv_w) * inv_pdf
    weight *= _connection_weight(connection, V, U, σt, w2 * inv_w, mi.Bool(active) & (weight > 0))
    return weight, U, V


def vrl_camera_estimate(x, ωc, s, y, ωl, t, Φ, σs, σt, g, sample_2d, sampling="importance",
                        active=True, min_distance_clamp=0.0, connection=None):
    """One-sample estimate of the radiance L one VRL sends along a camera piece.

    ==================  ===============  =========================================
    Parameter           Type             Meaning
    ==================  ===============  =========================================
    x, ωc, s            Point3f,         camera piece: origin, unit direction away
                        Vector3f, Float  from the camera, length
    y, ωl, t, Φ         Point3f, ...,    VRL: origin, unit direction of light
                        Spectrum         travel, length, RGB flux at y
    σs, σt, g           float/Float      homogeneous medium, HG asymmetry
    sample_2d           Point2f          uniform numbers: .x for v, .y for u
    sampling            str              'importance' (v ∝ 1/h, u equiangular,
                                         Novák 2012) or 'uniform'
    active              Bool             lanes to evaluate (others return 0)
    min_distance_clamp  float            w² ≥ clamp² (0 = off; biased when on,
                                         bounds the 1/w² spikes)
    connection          callable/None    weight of the path V → U (module
                                         docstring); None: e^{−σt w}
    ==================  ===============  =========================================

    Returns ``(estimate, U, V)``: a Spectrum whose expectation is L (without
    transmittance before x) and the sampled points U = x + u ωc, V = y + v ωl.
    """
    _check_sampling(sampling)
    weight, U, V = _camera_pair(mi.Point3f(x), mi.Vector3f(ωc), mi.Float(s), mi.Point3f(y),
                                mi.Vector3f(ωl), mi.Float(t), σs, σt, g, mi.Point2f(sample_2d),
                                sampling, min_distance_clamp, connection, active)
    return dr.select(active, mi.Spectrum(Φ) * weight, 0.0), U, V


def _surface_pair(X, n, y, ωl, t, σs, σt, g, sample, sampling, min_distance_clamp, connection=None, active=True):
    """Scalar part of the surface estimate (multiply by Φ), ωi and V."""
    if sampling == "importance":
        Δp, De2 = _equiangular_frame(y, ωl, t, X)
        v, Δθ, De = _sample_equiangular(Δp, De2, t, sample)
        dv = v - Δp
        inv_pdf = Δθ * (De2 + dv * dv) / De
    else:
        v, inv_pdf = sample * t, t
    V = y + v * ωl
    diff = V - X
    w2 = dr.maximum(dr.squared_norm(diff), _distance_floor2(t * t + dr.squared_norm(y - X), min_distance_clamp))
    inv_w = dr.rsqrt(w2)
    ωi = diff * inv_w
    weight = σs * hg_eval(g, -dr.dot(ωl, ωi)) * dr.abs(dr.dot(n, ωi)) * (inv_w * inv_w) * inv_pdf
    weight *= _connection_weight(connection, V, X, σt, w2 * inv_w, mi.Bool(active) & (weight > 0))
    return weight, ωi, V


def vrl_surface_estimate(X, n, y, ωl, t, Φ, σs, σt, g, sample_1d, sampling="importance",
                         active=True, min_distance_clamp=0.0, connection=None):
    """One-sample estimate of the VRL light reaching a surface point X (normal n).

    Estimates Φ ∫0^t σs f(cos θv) e^{−σt w} |n·ωi| / w² dv, the
    incident-radiance weight; 'importance' samples v equiangularly about X on
    the VRL, 'uniform' uniformly. Other parameters as :func:`vrl_camera_estimate`.

    Returns ``(weight, ωi, V)``: a Spectrum, the unit direction from X towards
    V (evaluate the BSDF for it) and V.
    """
    _check_sampling(sampling)
    weight, ωi, V = _surface_pair(mi.Point3f(X), mi.Vector3f(n), mi.Point3f(y), mi.Vector3f(ωl),
                                  mi.Float(t), σs, σt, g, mi.Float(sample_1d), sampling, min_distance_clamp,
                                  connection, active)
    return dr.select(active, mi.Spectrum(Φ) * weight, 0.0), ωi, V


# ---------------------------------------------------------------------------
# One VRL and a whole camera path (atomic queries)
# ---------------------------------------------------------------------------

def _chord_importance(origin, direction, length, weight_luminance, y, ωl, t):
    """How much a VRL may light one chord: the camera weight times ∫ du / w² along
    the chord for the VRL's midpoint ((2/h) atan(s/2h), h its distance to the chord)."""
    mid = dr.fma(ωl, 0.5 * t, y)
    along = dr.clip(dr.dot(mid - origin, direction), 0.0, length)
    h = dr.norm(dr.fma(direction, along, origin) - mid)
    h = dr.maximum(h, 1e-3 * (length + t))   # crossing lines keep a finite weight
    return weight_luminance * 2.0 * dr.atan(length / (2.0 * h)) / h


def _polyline_slot(polyline, index, active, y, ωl, t):
    """Chord ``index`` of the polyline and its importance for the VRL (0 where inactive)."""
    chord = polyline.read(index, active)
    importance = _chord_importance(chord.origin, chord.direction, chord.length, luminance(chord.weight), y, ωl, t)
    return chord, dr.select(active, importance, 0.0)


def sample_polyline_chord(polyline, y, ωl, t, u, active=True):
    """Pick one chord of a camera polyline for a VRL, with probability ∝ :func:`_chord_importance`.

    Weighted reservoir sampling over the chords with the single uniform
    number ``u``, rescaled after each decision (so it stays uniform given the
    decisions made). Every chord has importance > 0, so every chord has a
    probability > 0. Returns ``(index, chord, probability)``;
    :func:`polyline_chord_pmf` gives the same probability for any index.
    """
    width = _width(y, ωl, t, polyline.count)
    active = mi.Bool(active) & dr.full(mi.Bool, True, width)
    first = polyline.read(dr.zeros(mi.UInt32, width), active)

    def body(index, u, total, chosen_index, chosen, chosen_importance):
        more = active & (index < polyline.count)
        chord, importance = _polyline_slot(polyline, index, more, y, ωl, t)
        total_next = total + importance
        share = importance / dr.maximum(total_next, 1e-30)
        take = more & (u < share)
        u = dr.select(take, u / dr.maximum(share, 1e-30), (u - share) / dr.maximum(1.0 - share, 1e-30))
        u = dr.clip(u, 0.0, dr.one_minus_epsilon(mi.Float))
        chosen_index = dr.select(take, index, chosen_index)
        chosen = dr.select(take, chord, chosen)
        chosen_importance = dr.select(take, importance, chosen_importance)
        return index + 1, u, dr.select(more, total_next, total), chosen_index, chosen, chosen_importance

    state = (dr.zeros(mi.UInt32, width), mi.Float(u) + dr.zeros(mi.Float, width), dr.zeros(mi.Float, width),
             dr.zeros(mi.UInt32, width), first, dr.zeros(mi.Float, width))
    _, _, total, index, chosen, chosen_importance = dr.while_loop(
        state, lambda index, *rest: active & (index < polyline.count), body,
        labels=("chord", "u", "total", "chosen_index", "chosen", "chosen_importance"))
    probability = dr.select(total > 0, chosen_importance / dr.maximum(total, 1e-30), 0.0)
    return index, chosen, probability


def polyline_chord_pmf(polyline, y, ωl, t, index, active=True):
    """Probability that :func:`sample_polyline_chord` picks chord ``index`` (0 beyond the polyline)."""
    width = _width(y, ωl, t, polyline.count)
    active = mi.Bool(active) & dr.full(mi.Bool, True, width)
    index = mi.UInt32(index)

    def body(k, total, mine):
        more = active & (k < polyline.count)
        _, importance = _polyline_slot(polyline, k, more, y, ωl, t)
        return k + 1, total + importance, dr.select(k == index, importance, mine)

    _, total, mine = dr.while_loop((dr.zeros(mi.UInt32, width), dr.zeros(mi.Float, width), dr.zeros(mi.Float, width)),
                                   lambda k, total, mine: active & (k < polyline.count), body,
                                   labels=("chord", "total", "mine"))
    return dr.select(total > 0, mine / dr.maximum(total, 1e-30), 0.0)


def vrl_polyline_estimate(polyline, y, ωl, t, σs, σt, g, sample_3d, sampling="importance", connection=None,
                          active=True, min_distance_clamp=0.0):
    """One-sample estimate of Σ_k weight_k L_k: the light one VRL sends along every
    chord of a camera path, each with its camera weight (multiply by Φ).

    A chord k is drawn by :func:`sample_polyline_chord` with ``sample_3d.z``
    (p_k ∝ camera weight × ∫ du / w² for the VRL's midpoint, > 0 for every
    chord), then the pair estimate of :func:`vrl_camera_estimate` runs on it
    with ``sample_3d.xy`` and is divided by p_k. The expectation over k of
    weight_k L_k / p_k is Σ_k weight_k L_k, so the estimate is unbiased for the
    sum over chords. ``polyline`` is a
    :class:`~nlvrl.integrators.camera_path.CameraPolyline`; ``connection`` as
    in :func:`vrl_camera_estimate`. Returns a Spectrum.
    """
    _check_sampling(sampling)
    _, chosen, probability = sample_polyline_chord(polyline, y, ωl, t, sample_3d.z, active)
    picked = mi.Bool(active) & (probability > 0)
    weight, _, _ = _camera_pair(chosen.origin, chosen.direction, chosen.length, y, ωl, t, σs, σt, g,
                                mi.Point2f(sample_3d.x, sample_3d.y), sampling, min_distance_clamp, connection,
                                picked & dr.any(chosen.weight > 0))
    estimate = chosen.weight * (weight / dr.select(picked, probability, 1.0))
    return dr.select(picked, estimate, 0.0)


# ---------------------------------------------------------------------------
# The set of VRLs and the loop over it
# ---------------------------------------------------------------------------

@dataclasses.dataclass(frozen=True)
class VRLSet:
    """All VRLs of a pass, structure of arrays (one entry per VRL)."""
    origin: mi.Point3f
    """y: where the VRL starts."""
    direction: mi.Vector3f
    """ωl: unit direction in which the light travels."""
    length: mi.Float
    """t: length of the straight piece."""
    power: mi.Spectrum
    """Φ: RGB flux at the origin."""
    count: int
    """Number of VRLs."""
    loop_count: mi.UInt32
    """The count as an opaque variable: loops over the VRLs compile once for every count."""

    @classmethod
    def from_numpy(cls, origin, direction, length, power):
        """Upload arrays of shapes (n, 3), (n, 3), (n,), (n, 3) as owned copies."""
        origin, direction, power = (np.asarray(a, dtype=np.float32) for a in (origin, direction, power))
        length = np.asarray(length, dtype=np.float32)
        count = len(length)
        for name, array in (("origin", origin), ("direction", direction), ("power", power)):
            if array.shape != (count, 3):
                raise ValueError(f"{name}: expected shape ({count}, 3), got {array.shape}")
        return cls(owned(mi.Point3f, origin.T), owned(mi.Vector3f, direction.T), owned(mi.Float, length),
                   owned(mi.Spectrum, power.T), count, opaque_count(mi.UInt32, count))

    @property
    def nbytes(self):
        """Device bytes of the list: 10 float32 per VRL (origin, direction, length, Φ)."""
        return 4 * 10 * self.count

    def gather(self, index, active=True):
        """(y, ωl, t, Φ) of the VRLs at ``index``."""
        return (dr.gather(mi.Point3f, self.origin, index, active),
                dr.gather(mi.Vector3f, self.direction, index, active),
                dr.gather(mi.Float, self.length, index, active),
                dr.gather(mi.Spectrum, self.power, index, active))


def _mix32(h):
    """A 32-bit integer permutation with full avalanche ("lowbias32", C. Wellons)."""
    h = (h ^ (h >> 16)) * 0x7FEB352D
    h = (h ^ (h >> 15)) * 0x846CA68B
    return h ^ (h >> 16)


def pair_samples(seed, index):
    """Two uniform numbers in [0, 1) for the pair (lane ``seed``, VRL ``index``).

    A stateless hash (three integer mixes, a quarter of 6-round TEA's cost; 4
    rounds of TEA correlate consecutive indices), so the loop in
    :func:`vrl_camera_sum` carries no sampler and any pair's numbers can be
    reproduced.
    """
    h1 = _mix32(mi.UInt32(seed) ^ _mix32(mi.UInt32(index) * 0x9E3779B9))
    h2 = _mix32(h1 ^ 0x68E31DA4)
    return mi.Point2f(_unit(h1), _unit(h2))


def _unit(h):
    return mi.Float(h >> 8) * 2.0 ** -24  # 24 bits: exactly representable, strictly below 1


def pair_samples_3d(seed, index):
    """:func:`pair_samples` and a third number (the atomic query's chord choice)."""
    xy = pair_samples(seed, index)
    h3 = _mix32(mi.UInt32(seed) ^ _mix32(mi.UInt32(index) * 0x85EBCA6B + 0x27D4EB2F))
    return mi.Point3f(xy.x, xy.y, _unit(h3))


def lane_seeds(seed, width):
    """Per-lane seeds (UInt32) from an int, a UInt32 array or a ``mi.Sampler``
    (one ``next_1d()`` per lane, its bits as the seed)."""
    if isinstance(seed, mi.Sampler):
        return dr.reinterpret_array(mi.UInt32, seed.next_1d())
    if isinstance(seed, int):
        return _mix32(dr.arange(mi.UInt32, width) + _mix32(mi.UInt32(seed & 0xFFFFFFFF)))
    return dr.zeros(mi.UInt32, width) + mi.UInt32(seed)


def sum_over_vrls(width, vrls, seed, pair_fn, samples=pair_samples, active=True, loop_mode="symbolic"):
    """Σ_i Φ_i · pair_fn(y_i, ωl_i, t_i, samples(lane seed, i), active), one loop over i.

    ``samples`` draws a pair's numbers (:func:`pair_samples` or
    :func:`pair_samples_3d`); ``seed`` as :func:`lane_seeds`.
    """
    seeds = lane_seeds(seed, width)
    index = dr.zeros(mi.UInt32, width)  # VRL index (full width: docs/design.md, local-array pitfall)
    total = dr.zeros(mi.Spectrum, width)  # running sum over VRLs
    # Inactive lanes (e.g. marcher events outside the medium) skip the loop.
    active = mi.Bool(active) | dr.zeros(mi.Bool, width)

    def body(index, total):
        y, ωl, t, Φ = vrls.gather(index)
        total += Φ * pair_fn(y, ωl, t, samples(seeds, index), active)
        return index + 1, total

    return dr.while_loop((index, total), lambda index, total: active & (index < vrls.loop_count), body,
                         labels=("index", "total"), label="vrl_sum", mode=loop_mode)[1]


def _width(*values):
    return max(dr.width(v) for v in values)


def vrl_camera_sum(x, ωc, s, vrls, σs, σt, g, seed, sampling="importance", connection=None,
                   active=True, min_distance_clamp=0.0, loop_mode="symbolic"):
    """Σ over all VRLs of :func:`vrl_camera_estimate`, for a batch of camera pieces.

    =================  ========================  ==================================
    Parameter          Type                      Meaning
    =================  ========================  ==================================
    x, ωc, s           Point3f, Vector3f, Float  camera pieces (one per lane)
    vrls               VRLSet                    the VRLs
    σs, σt, g          float/Float               medium
    seed               int, UInt32, mi.Sampler   per-lane seed of the pair numbers
                                                 (see :func:`lane_seeds`); pair i of
                                                 a lane uses ``pair_samples(seed, i)``
    sampling           str                       'importance' or 'uniform'
    connection         callable or None          ``connection(V, U, active) -> Float``
                                                 per pair inside the loop (see
                                                 :func:`vrl_camera_estimate`)
    active             Bool                      lanes to evaluate
    min_distance_clamp float                     see :func:`vrl_camera_estimate`
    loop_mode          str                       'symbolic' or 'evaluated' (debug)
    =================  ========================  ==================================

    Returns the summed radiance estimate (Spectrum per lane). Python floats for
    σs, σt, g are compiled into the kernel; pass ``dr.opaque(mi.Float, σ)`` to
    reuse one kernel across media.
    """
    _check_sampling(sampling)
    x, ωc, s = mi.Point3f(x), mi.Vector3f(ωc), mi.Float(s)
    active = mi.Bool(active)

    def pair(y, ωl, t, sample, active):
        weight, _, _ = _camera_pair(x, ωc, s, y, ωl, t, σs, σt, g, sample, sampling, min_distance_clamp,
                                    connection, active)
        return dr.select(active, weight, 0.0)

    return sum_over_vrls(_width(x, ωc, s), vrls, seed, pair, active=active, loop_mode=loop_mode)


def vrl_surface_sum(X, n, vrls, σs, σt, g, seed, sampling="importance", response=None,
                    active=True, min_distance_clamp=0.0, loop_mode="symbolic", connection=None):
    """Σ over all VRLs of :func:`vrl_surface_estimate`, for a batch of surface points.

    ``response(ωi, V, active) -> Spectrum`` is evaluated per pair inside the
    loop and multiplies the weight: the BSDF value for ωi, say. None returns
    the bare incident weight. ``connection(V, X, active) -> Float`` weighs the
    path from V to X (:func:`vrl_camera_estimate`). Pair i of a lane uses
    ``pair_samples(seed, i).x``. Other parameters as :func:`vrl_camera_sum`.
    """
    _check_sampling(sampling)
    X, n = mi.Point3f(X), mi.Vector3f(n)
    active = mi.Bool(active)

    def pair(y, ωl, t, sample, active):
        weight, ωi, V = _surface_pair(X, n, y, ωl, t, σs, σt, g, sample.x, sampling, min_distance_clamp,
                                      connection, active)
        weight = dr.select(active, weight, 0.0)
        return weight if response is None else weight * response(ωi, V, active & (weight > 0))

    return sum_over_vrls(_width(X, n), vrls, seed, pair, active=active, loop_mode=loop_mode)
