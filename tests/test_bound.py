"""The cluster bound of the light tree against brute force: the segment-to-box
distance, both bounds (tight and basic) above the exact contribution of every
cluster, and the numpy quadrature oracle (``tests/test_tree.py``) against scipy.
"""
import numpy as np
import pytest

import nlvrl  # noqa: F401  (variant and LLVM set-up)
import mitsuba as mi

from nlvrl.tree import build_tree, cluster_bound, segment_box_distance
from test_tree import dr_query, hg, membership, owned, random_unit, random_vrls, to_f32, vrl_contribution


def test_segment_box_distance_is_a_tight_lower_bound():
    """10⁵ segments against boxes (random, near-touching, parallel to faces, zero length):
    never above the float64 distance, and within float32 slack of it."""
    rng = np.random.default_rng(0)
    n = 100_000
    lo = rng.normal(size=(n, 3)) * 10
    hi = lo + rng.random((n, 3)) * np.where(rng.random((n, 1)) < 0.1, 0.0, 3.0)
    x = rng.normal(size=(n, 3)) * 10
    wc = random_unit(rng, n)
    kind = rng.integers(0, 4, n)
    axis = rng.integers(0, 3, n)
    wc[kind == 1] = 0
    wc[kind == 1, axis[kind == 1]] = 1          # parallel to two faces
    s = rng.random(n) * 20
    s[kind == 3] = 0                            # a point
    # near-touching: start next to a face point, run along the face at a tiny offset
    near = kind == 2
    target = lo + rng.random((n, 3)) * (hi - lo)
    target[near, axis[near]] = hi[near, axis[near]] + 10.0 ** rng.uniform(-5, -1, near.sum())
    wc[near, axis[near]] = 0
    wc[near] /= np.maximum(np.linalg.norm(wc[near], axis=1, keepdims=True), 1e-30)
    x[near] = target[near] - 0.5 * s[near, None] * wc[near]
    x, wc, s, lo, hi = to_f32(x, wc, s, lo, hi)
    wc /= np.maximum(np.linalg.norm(wc, axis=1, keepdims=True), 1e-30)
    wc = to_f32(wc)[0]
    ours = segment_box_distance(mi.Point3f(*x.T), mi.Vector3f(*wc.T), mi.Float(s), mi.Point3f(*lo.T),
                                mi.Point3f(*hi.T)).numpy().astype(np.float64)
    # Reference: golden-section search of the convex distance along the segment, float64.
    def dist(u):
        p = x + u[:, None] * wc
        return np.linalg.norm(p - np.clip(p, lo, hi), axis=1)
    a, b = np.zeros(n), s.copy()
    ratio = (np.sqrt(5) - 1) / 2
    for _ in range(90):
        c, d = b - ratio * (b - a), a + ratio * (b - a)
        left = dist(c) < dist(d)
        a, b = np.where(left, a, c), np.where(left, d, b)
    ref = np.minimum.reduce([dist(0.5 * (a + b)), dist(np.zeros(n)), dist(s)])
    assert np.all(ours <= ref), f"{np.sum(ours > ref)} segments above the true distance"
    scale = np.maximum(np.abs(x).max(1) + s, np.maximum(np.abs(lo).max(1), np.abs(hi).max(1)))
    assert np.all(ours >= ref - 1e-5 * (ref + scale))


def _bound_cases(rng, trials):
    """(VRL set, camera pieces) per trial: generic clusters, bundles parallel to the camera piece at
    small distances, tiny VRLs centred across the piece (the bound's worst case), collinear chains."""
    n, q = 16, 16
    kinds = ("random", "parallel", "worst", "collinear")
    for trial in range(trials):
        kind = kinds[trial % 4]
        c = rng.normal(size=3)
        if kind == "random":
            o, d, t, phi = random_vrls(rng, n, spread=0.3)
            o += c
            x = c + rng.normal(size=(q, 3))
            wc, s = random_unit(rng, q), rng.random(q) * 2
        else:
            axis = random_unit(rng, 1)[0]
            side = np.cross(axis, random_unit(rng, 1)[0])
            side /= np.linalg.norm(side)
            gap = 10.0 ** rng.uniform(-3, 0, (q, 1))
            x = c - axis * rng.random((q, 1)) + gap * side
            wc, s = np.tile(axis, (q, 1)), rng.random(q) * 2 + 0.01
            if kind == "parallel":
                o = c + 0.05 * rng.normal(size=(n, 3)) - 0.05 * side
                d, t = np.tile(axis, (n, 1)), rng.random(n) * 0.5
            elif kind == "worst":   # short VRLs next to the middle of the piece
                o = c + 1e-3 * rng.normal(size=(n, 3))
                d, t = random_unit(rng, n), rng.random(n) * 1e-3
                x = c - 0.5 * s[:, None] * wc + gap * side
            else:
                o = c + np.outer(np.arange(n) * 0.11, axis)
                d, t = np.tile(axis, (n, 1)), np.full(n, 0.1)
            phi = rng.random((n, 3))
        yield kind, (o, d, t, phi, x, wc, s)


_MEDIA = [(0.02, 0.0), (1.0, 0.0), (0.3, 0.7)]


@pytest.mark.parametrize("sigma_t, g, trials", [(*m, 40) for m in _MEDIA]
                         + [pytest.param(*m, 120, marks=pytest.mark.slow) for m in _MEDIA])
def test_bound_is_above_brute_force(sigma_t, g, trials):
    """Both bounds ≥ the exact contribution (numpy quadrature) of every cluster of 16-VRL trees for
    16 camera pieces each: trials × 31 clusters × 16 pieces, 20k (query, cluster) pairs per medium
    in the quick run, 6·10⁴ more per medium (other draws) in the slow one. The quadrature's error is
    ≤ 10⁻⁵ for isotropic media and ≤ 10⁻³ for g = 0.7 (test_oracle_matches_scipy, and the
    product rule of the middle tier), below the smallest slack found: 1.5·10⁻⁴ (σt = 0.02, tiny VRLs
    centred across the piece, where the bound is nearly exact), 0.5 % (σt = 1), ×2 (g = 0.7)."""
    rng = np.random.default_rng(int(100 * sigma_t + 10 * g) + trials)
    sigma_s = 0.8
    # Per kind, the (query, cluster) pairs of all its trials, bounded in one launch.
    batches = {}
    for kind, case in _bound_cases(rng, trials):
        o, d, t, phi, x, wc, s = to_f32(*case)
        tree = build_tree(o, d, t, phi)
        n, q, k = len(t), len(s), tree.n_nodes
        K = vrl_contribution(np.repeat(x, n, 0), np.repeat(wc, n, 0), np.repeat(s, n), np.tile(o, (q, 1)),
                             np.tile(d, (q, 1)), np.tile(t, q), sigma_s, sigma_t, g).reshape(q, n)
        exact = np.einsum("qv,vc,kv->qkc", K, phi, membership(tree))
        qi, ki = np.repeat(np.arange(q), k), np.tile(np.arange(k), q)
        batches.setdefault(kind, []).append((x[qi], wc[qi], s[qi], tree.bbox_min[ki], tree.bbox_max[ki],
                                             tree.power[ki], tree.intensity[ki], tree.length_max[ki],
                                             exact.reshape(q * k, 3)))
    ratios = {}   # (kind, tight) → bound/exact over (query, cluster, channel) with exact > 0
    pairs = 0
    for kind, rows in batches.items():
        x, wc, s, lo, hi, power, intensity, length_max, exact = (np.concatenate(column) for column in zip(*rows))
        query = dr_query(x, wc, s)
        cluster = (owned(mi.Point3f, lo), owned(mi.Point3f, hi), owned(mi.Color3f, power),
                   owned(mi.Color3f, intensity), owned(mi.Float, length_max))
        pairs += len(s)
        bounds = {}
        for tight in (True, False):
            bounds[tight] = cluster_bound(query, *cluster, sigma_s, sigma_t, g, tight=tight).numpy().T
            assert np.all(bounds[tight] >= exact), f"{kind}, tight={tight}: {np.sum(bounds[tight] < exact)} below"
            ratios[kind, tight] = bounds[tight][exact > 0] / exact[exact > 0]
        assert np.all(bounds[True] <= bounds[False] * (1 + 1e-6))
    report = []
    for kind in ("random", "parallel", "worst", "collinear"):
        tight, basic = ratios[kind, True], ratios[kind, False]
        finite = np.isfinite(tight)
        report.append(f"{kind}: median tight {np.median(tight[finite]):.3g} basic {np.median(basic[finite]):.3g} "
                      f"min {tight.min():.6g} refine {np.mean(~finite):.0%}")
    print(f"\nσt={sigma_t} g={g}, {pairs} (query, cluster) pairs, bound/exact: " + "; ".join(report))


@pytest.mark.slow
def test_oracle_matches_scipy():
    """The quadrature against scipy's adaptive dblquad on far, near-touching, parallel and crossing pairs."""
    from scipy.integrate import dblquad
    rng = np.random.default_rng(3)
    cases = []
    for k in range(6):
        x, y = rng.normal(size=3), rng.normal(size=3)
        wc, wl = random_unit(rng, 2)
        if k == 3:   # parallel, 10⁻³ apart
            wl = wc.copy()
            side = np.cross(wc, [0, 0, 1]); side /= np.linalg.norm(side)
            y = x + 1e-3 * side + 0.3 * wc
        if k >= 4:   # skew, passing 10⁻³ and 10⁻⁴ apart
            normal = np.cross(wc, wl); normal /= np.linalg.norm(normal)
            y = x + 0.5 * wc + 10.0 ** -(k - 1) * normal - 0.4 * wl
        cases.append((x, wc, 1.0 + rng.random(), y, wl, 0.5 + rng.random()))
    for g in (0.0, 0.6):
        ours = vrl_contribution(*(np.array(c) for c in zip(*cases)), 0.8, 0.5, g)
        for (x, wc, s, y, wl, t), value in zip(cases, ours):
            def integrand(v, u):
                D = x + u * wc - y - v * wl
                w = np.linalg.norm(D)
                return 0.64 * hg(g, wl @ D / w) * hg(g, -wc @ D / w) * np.exp(-0.5 * (u + w)) / w ** 2
            reference = dblquad(integrand, 0, s, 0, t, epsabs=0, epsrel=1e-7)[0]   # 1e-7 ≪ the 1e-4 asserted
            assert value == pytest.approx(reference, rel=1e-4)
