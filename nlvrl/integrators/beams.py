r"""Photon beams from the VRL set: the beam × camera-ray estimate with a 1-D blur.

A VRL segment (origin y, unit direction ωb, length t, power Φ) is also a
photon beam: the light that travelled along it. Its light, scattered once on
a camera chord (origin x, unit direction ωc, length s), is estimated with the
"beam × beam (1D)" blur of Jarosz et al. 2011 ("A comprehensive theory of
volumetric radiance estimation using photon points and beams", §5.2). The
beam is widened into a ribbon of half-width r along n = ωc × ωb / |ωc × ωb|,
the direction in which the two lines are closest, with the box kernel
k(w) = 1/(2r) on |w| < r. The camera line crosses the ribbon once. There the
ribbon's flux per area is Φ k(w), and the crossing takes 1/sin θ of path
length per unit of the ribbon's thickness. So

    L = Φ σs f(cos θs) e^{−σt t_c} k(u) / sin θ,

- θ is the angle between the lines (sin θ = |ωc × ωb|);
- u is their signed distance, along n;
- t_c and t_b are the parameters of their closest points, on the camera
  line and on the beam;
- cos θs = ωb·(−ωc) is the scattering angle towards the camera.

The estimate counts only where 0 ≤ t_c ≤ s and 0 ≤ t_b ≤ t.

The beam side needs no transmittance e^{−σt t_b}: a VRL ends where its photon
path was stopped (:mod:`nlvrl.integrators.photons`), so the transmittance
along it is in its sampled length. Transmittance before x, and the
camera weight, are the caller's.

Bias and consistency: the blur smooths the beams' fluence across n, a bias of
O(r²) where the fluence is smooth. Each camera chord is met by about N·r of N
beams, so the variance is ∝ 1/(N r). With r ∝ N^{−1/5} (the default of
``nlvrl_vrl``'s ``beam_radius``) both vanish as N grows. For lines closer to
parallel than sin θ < 1e-6 the estimate is taken as 0; that set has measure
zero in the limit and is far below float32 resolution of t_c and t_b.
"""
import dataclasses

import drjit as dr
import mitsuba as mi
import numpy as np

from nlvrl.integrators.vrl_kernels import VRLSet
from nlvrl.media.phase import hg_eval
from nlvrl.tree import build_tree
from nlvrl.tree.ranges import RangeResult, RangeTree, segment_range_sum

_PARALLEL_SIN2 = 1e-12   # sin² θ below which the crossing is lost in float32


def beam_camera_estimate(x, ωc, s, y, ωb, t, Φ, radius, σs, σt, g, active=True):
    """One beam's light scattered once on one camera chord (module docstring).

    Returns ``(radiance, point)``: ``point`` is the beam's point nearest the
    camera line, where the caller applies the radiance model's 1/ñ².
    """
    # ωc × ωb = ωc × (ωb ∓ ωc): the difference is small, and exact, for (anti)parallel
    # lines, so n keeps its relative precision as sin θ → 0.
    n = dr.cross(ωc, ωb - dr.select(dr.dot(ωb, ωc) >= 0, 1.0, -1.0) * ωc)
    sin2 = dr.squared_norm(n)
    crossing = mi.Bool(active) & (sin2 > _PARALLEL_SIN2)
    inv_sin2 = 1.0 / dr.maximum(sin2, _PARALLEL_SIN2)
    inv_sin = dr.sqrt(inv_sin2)
    d = y - x
    # Closest points from cross products: no 1 − cos² cancellation for near-parallel lines.
    t_c = dr.dot(dr.cross(d, ωb), n) * inv_sin2
    t_b = dr.dot(dr.cross(d, ωc), n) * inv_sin2
    u = dr.dot(d, n) * inv_sin
    crossing &= (dr.abs(u) < radius) & (t_c >= 0) & (t_c <= s) & (t_b >= 0) & (t_b <= t)
    value = Φ * (σs * hg_eval(g, -dr.dot(ωb, ωc)) * dr.exp(-σt * t_c) * inv_sin / (2.0 * radius))
    return dr.select(crossing, value, 0.0), dr.fma(ωb, t_b, y)


@dataclasses.dataclass(frozen=True)
class BeamCounters:
    """Device counters of one camera pass: chord queries (all beam sets at once), nodes entered, beams
    estimated."""
    queries: mi.UInt32
    entered: mi.UInt32
    leaves: mi.UInt32

    @classmethod
    def zeros(cls):
        return cls(*(dr.zeros(mi.UInt32, 1) for _ in range(3)))

    def add(self, result, active):
        """Count one chord query of every lane in ``active`` and its :class:`RangeResult`
        (once per loop body: two scatters to one counter there are refused)."""
        dr.scatter_add(self.queries, mi.UInt32(1), mi.UInt32(0), active)
        dr.scatter_add(self.entered, result.entered, mi.UInt32(0), active)
        dr.scatter_add(self.leaves, result.leaves, mi.UInt32(0), active)

    def summary(self):
        dr.eval(self.queries, self.entered, self.leaves)
        queries, entered, leaves = (int(c[0]) for c in (self.queries, self.entered, self.leaves))
        return {"beam_queries": queries,
                "beam_nodes_per_query": entered / queries if queries else 0.0,
                "beams_per_query": leaves / queries if queries else 0.0}


class PhotonBeams:
    """A subset of the VRLs as photon beams, with the light tree they are searched by.

    ``records`` is a :class:`~nlvrl.integrators.photons.VRLRecords` (already the
    subset to use); ``radius`` is in scene units. ``squared_index(point)``, if
    given, divides each estimate by ñ² at the beam point (the radiance model).
    ``pieces(origin, direction, length, power)``, if given, cuts the beams into the
    tree's leaves (:func:`~nlvrl.tree.split_segments`, ``(origin, direction, length,
    power)`` back): the estimate is a sum over the beam's points nearest each camera
    line, so pieces add up to their beam exactly, and their smaller boxes let the
    range walk enter fewer nodes and estimate fewer beams that miss the chord.
    """

    def __init__(self, records, radius, tree_method="ploc", seed=0, pieces=None):
        if not (np.isfinite(radius) and radius > 0):
            raise ValueError(f"beam_radius: must be finite and > 0, got {radius}")
        self.radius = float(radius)
        self._radius = dr.opaque(mi.Float, self.radius, 1)   # renders at other radii reuse the kernels
        self.count = records.count
        self.pieces = 0
        self.beams = self.tree = None
        self.nbytes = 0
        if self.count:
            leaves = (records.origin, records.direction, records.length, records.power)
            if pieces is not None:
                leaves = pieces(*leaves)
            self.pieces = len(leaves[2])
            self.beams = VRLSet.from_numpy(*leaves)
            self.tree = RangeTree.from_tree(build_tree(*leaves, method=tree_method, seed=seed))
            self.nbytes = self.tree.nbytes + self.beams.nbytes

    def chord(self, origin, direction, length, σs, σt, g, squared_index=None, active=True):
        """The beams' light scattered once on each lane's camera chord, as a :class:`RangeResult`."""
        if self.tree is None:
            width = max(dr.width(origin), dr.width(length))
            return RangeResult(dr.zeros(mi.Spectrum, width), dr.zeros(mi.UInt32, width),
                               dr.zeros(mi.UInt32, width))

        def leaf_estimate(beam, mask):
            y, ωb, t, Φ = self.beams.gather(beam, mask)
            value, point = beam_camera_estimate(origin, direction, length, y, ωb, t, Φ, self._radius, σs, σt, g,
                                                mask)
            if squared_index is not None:
                value /= squared_index(point)
            return value

        return segment_range_sum(self.tree, origin, direction, length, self._radius, leaf_estimate, active)
