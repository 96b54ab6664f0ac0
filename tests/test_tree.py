"""Light tree: build invariants, and the deterministic and stochastic lightcuts against
the brute-force sum over all VRLs (the cluster bound: ``tests/test_bound.py``).

The oracle is an independent float64 numpy quadrature of the VRL double integral
(:func:`vrl_contribution`), checked against scipy's adaptive ``dblquad`` in
``tests/test_bound.py``.
"""
import numpy as np
import pytest

import nlvrl  # noqa: F401  (variant and LLVM set-up)
import drjit as dr
import mitsuba as mi

from nlvrl.media.phase import hg_eval, hg_max
from nlvrl.luminance import LUMINANCE
from nlvrl.tree import (DeviceLightTree, PolylineQuery, Query, TreeLightSampler, build_tree, split_segments,
                        lightcut_deterministic, lightcut_stochastic)
from nlvrl.tree.build import METHODS


# ---------------------------------------------------------------- numpy oracle

def hg(g, cos_theta):
    """Henyey–Greenstein in numpy, the convention of nlvrl.media.phase (checked in test_phase_convention)."""
    denom = 1 + g * g - 2 * g * cos_theta
    return (1 - g * g) / (4 * np.pi * denom * np.sqrt(denom))


def test_phase_convention():
    for g in (0.0, 0.3, -0.7):
        for c in (-1.0, -0.2, 0.5, 1.0):
            assert hg(g, np.array(c)) == pytest.approx(hg_eval(g, c), rel=1e-12)
        assert hg(g, np.linspace(-1, 1, 2001)).max() == pytest.approx(hg_max(g), rel=1e-9)


def segment_distance(x, wc, s, y, wl, t):
    """Closest distance between segments x + u wc (u ∈ [0, s]) and y + v wl (v ∈ [0, t])
    (Ericson 2005, §5.1.9), float64, vectorised over rows."""
    r = x - y
    b = np.einsum("ij,ij->i", wc, wl)
    c = np.einsum("ij,ij->i", wc, r)
    f = np.einsum("ij,ij->i", wl, r)
    den = 1 - b * b
    u = np.where(den > 1e-12, np.clip((b * f - c) / np.where(den > 1e-12, den, 1), 0, s), 0.0)
    v_c = np.clip(b * u + f, 0, t)
    u = np.where(b * u + f != v_c, np.clip(b * v_c - c, 0, s), u)
    v = np.clip(b * u + f, 0, t)
    return np.linalg.norm(x + u[:, None] * wc - y - v[:, None] * wl, axis=1)


def _dist_to_segment(p, y, wl, t):
    rel = p - y
    v = np.clip(np.einsum("...k,...k->...", rel, wl), 0, t)
    return np.linalg.norm(rel - v[..., None] * wl, axis=-1)


def _near_pairs(x, wc, s, y, wl, t, ss, st, g, nu, nv, panels):
    """Quadrature that resolves near-singular pairs.

    Outer (u): panels split where the geometry changes (closest approach of the lines, the
    feet of the VRL's end points), each half panel graded as u = b ± a·sinh(τ) towards its
    break b at the scale a = distance from U(b) to the VRL, Gauss–Legendre in τ.
    Inner (v): v = v0 + r·sinh(ψ) about the foot v0 of U on the VRL line (r its distance),
    which turns dv/w² into dψ/(r cosh ψ) and keeps e^{−σt (v + w)} smooth; Gauss–Legendre on equal ψ panels.
    """
    P = x.shape[0]
    ux, uw = np.polynomial.legendre.leggauss(nu)
    ux, uw = 0.5 * (ux + 1), 0.5 * uw
    # ψ spans ±ln(2 length / r): equal panels keep Gauss–Legendre clear of sech's poles at ±iπ/2.
    gx, gw = np.polynomial.legendre.leggauss(nv)
    gx = ((np.arange(panels)[:, None] * 2 + 1 + gx) / panels - 1).ravel()
    gw = np.tile(gw / panels, panels)
    b = np.einsum("ij,ij->i", wc, wl)
    w0 = x - y
    den = 1 - b * b
    uc = np.where(den > 1e-12, (b * np.einsum("ij,ij->i", wl, w0) - np.einsum("ij,ij->i", wc, w0))
                  / np.where(den > 1e-12, den, 1), 0.0)

    def foot(p):
        return np.clip(np.einsum("ij,ij->i", p - x, wc), 0, s)

    br = np.sort(np.stack([np.zeros_like(s), s, np.clip(uc, 0, s), foot(y), foot(y + t[:, None] * wl)], 1), 1)
    scale = np.maximum(_dist_to_segment(x[:, None] + br[:, :, None] * wc[:, None], y[:, None], wl[:, None],
                                        t[:, None]), 1e-9 * (s + t)[:, None])
    lo, hi = br[:, :-1], br[:, 1:]
    mid = 0.5 * (lo + hi)
    start = np.concatenate([lo, hi], 1)
    a = np.concatenate([scale[:, :-1], scale[:, 1:]], 1)
    half = np.concatenate([mid - lo, mid - hi], 1)
    T = np.arcsinh(np.abs(half) / a)
    tau = T[:, :, None] * ux
    u = (start[:, :, None] + np.sign(half)[:, :, None] * a[:, :, None] * np.sinh(tau)).reshape(P, -1)
    du = (T[:, :, None] * uw * a[:, :, None] * np.cosh(tau)).reshape(P, -1)
    rel = x[:, None] + u[:, :, None] * wc[:, None] - y[:, None]
    v0 = np.einsum("pmk,pk->pm", rel, wl)
    perp = rel - v0[:, :, None] * wl[:, None]
    r = np.maximum(np.linalg.norm(perp, axis=2), 1e-300)
    p1, p2 = np.arcsinh(-v0 / r), np.arcsinh((t[:, None] - v0) / r)
    psi = 0.5 * (p1 + p2)[:, :, None] + 0.5 * (p2 - p1)[:, :, None] * gx
    dpsi = 0.5 * (p2 - p1)[:, :, None] * gw
    ch, th = np.cosh(psi), np.tanh(psi)
    v = v0[:, :, None] + r[:, :, None] * np.sinh(psi)
    # (U − V)/w = n / cosh ψ − ω_l tanh ψ with n the unit perpendicular from the VRL line to U.
    cwn = np.einsum("pmk,pk->pm", perp / r[:, :, None], wc)
    cos_v = -th
    cos_u = -(cwn[:, :, None] / ch - b[:, None, None] * th)
    f = hg(g, cos_v) * hg(g, cos_u) * np.exp(-st * (u[:, :, None] + r[:, :, None] * ch)) / ch
    return ss * ss * (((f * dpsi).sum(2) / r) * du).sum(1)


def _far_pairs(x, wc, s, y, wl, t, ss, st, g, n):
    """Tensor Gauss–Legendre with n nodes per dimension."""
    gx, gw = np.polynomial.legendre.leggauss(n)
    gx, gw = 0.5 * (gx + 1), 0.5 * gw
    u, v = s[:, None, None] * gx[:, None], t[:, None, None] * gx[None, :]
    D = (x[:, None, None] + u[..., None] * wc[:, None, None]) - (y[:, None, None] + v[..., None] * wl[:, None, None])
    w = np.linalg.norm(D, axis=-1)
    cos_v = np.einsum("pabk,pk->pab", D, wl) / w
    cos_u = -np.einsum("pabk,pk->pab", D, wc) / w
    F = hg(g, cos_v) * hg(g, cos_u) * np.exp(-st * (u + w)) / w ** 2
    return ss * ss * s * t * np.einsum("pab,a,b->p", F, gw, gw)


def vrl_contribution(x, wc, s, y, wl, t, sigma_s, sigma_t, g, nu=12, nv=12, panels=4, chunk=256):
    """L_i / Φ_i = ∫0^s ∫0^t σs² f(cos θ_v) f(cos θ_u) e^{−σt (u + w)} / w² dv du per row, float64
    (no transmittance along the VRL: its sampled length holds it).

    cos θ_v = ω_l · (U − V)/w (light leaving the VRL towards U), cos θ_u = −ω_c · (U − V)/w
    (light turning towards the camera), f the HG phase of nlvrl.media.phase.
    """
    x, wc, s, y, wl, t = (np.asarray(a, np.float64) for a in (x, wc, s, y, wl, t))
    out = np.empty(x.shape[0])
    # Tensor Gauss–Legendre where the segments are apart (its error falls like ρ^{−2n}, ρ ≈ 1 + 2·gap/length),
    # the graded scheme where they nearly touch.
    gap = segment_distance(x, wc, s, y, wl, t) / np.maximum(s, t)
    tiers = ((gap >= 1, _far_pairs, dict(n=10)), ((gap >= 0.2) & (gap < 1), _far_pairs, dict(n=24)),
             (gap < 0.2, _near_pairs, dict(nu=nu, nv=nv, panels=panels)))
    for mask, fn, kw in tiers:
        idx = np.flatnonzero(mask)
        for k in range(0, idx.size, chunk):
            i = idx[k:k + chunk]
            out[i] = fn(x[i], wc[i], s[i], y[i], wl[i], t[i], sigma_s, sigma_t, g, **kw)
    return out


def to_f32(*arrays):
    """The values the float32 tree and bound see, back in float64 for the oracle."""
    return tuple(np.asarray(a, np.float32).astype(np.float64) for a in arrays)


def random_unit(rng, n):
    d = rng.normal(size=(n, 3))
    return d / np.linalg.norm(d, axis=1, keepdims=True)


def owned(dtype, array):
    """A Dr.Jit array that owns a float32 copy of ``array`` ((n,) or (n, 3)): arrays that alias numpy
    memory defeat the kernel cache (docs/design.md §3), which made every call here compile afresh."""
    a = np.asarray(array, np.float32)
    value = (dtype(*a.T) if a.ndim == 2 else dtype(a)) + dr.opaque(dtype, 0)
    dr.eval(value)
    return value


def dr_query(x, wc, s):
    return Query(owned(mi.Point3f, x), owned(mi.Vector3f, wc), owned(mi.Float, s))


def membership(tree):
    """M[node, vrl] = 1 when the VRL lies under the node (walking each leaf up to the root)."""
    M = np.zeros((tree.n_nodes, tree.n_vrls))
    node = tree.leaf_node.astype(np.int64).copy()
    vrl = np.arange(tree.n_vrls)
    while (node >= 0).any():
        live = node >= 0
        M[node[live], vrl[live]] = 1
        node[live] = tree.parent[node[live]]
    return M


def luminance(rgb):
    return np.asarray(rgb) @ LUMINANCE


# ---------------------------------------------------------------- VRL sets

def random_vrls(rng, n, spread=1.0, max_length=0.5):
    o = rng.normal(size=(n, 3)) * spread
    return o, random_unit(rng, n), rng.random(n) * max_length, rng.random((n, 3))


def photon_paths(rng, n, box=1.0, sigma_t=1.0, albedo=0.7):
    """VRLs like a photon tracer's: random walks in [0, box]³ with exponential free flights."""
    o, d, t, phi = [], [], [], []
    while len(o) < n:
        p = rng.random(3) * box
        power = rng.random(3) + 0.2
        for _ in range(6):
            w = random_unit(rng, 1)[0]
            with np.errstate(divide="ignore"):
                exits = np.where(w > 0, (box - p) / w, np.where(w < 0, -p / w, np.inf))
            step = min(rng.exponential(1 / sigma_t), exits.min())
            o.append(p.copy()); d.append(w); t.append(step); phi.append(power.copy())
            p = p + step * w
            power = power * albedo
            if step >= exits.min() - 1e-12 or len(o) == n:
                break
    return np.array(o), np.array(d), np.array(t), np.array(phi)


def camera_pieces(rng, q, box=1.0):
    """Straight camera pieces across the box: from a random point of it along a random direction to its wall."""
    x = rng.random((q, 3)) * box
    wc = random_unit(rng, q)
    with np.errstate(divide="ignore"):
        exits = np.where(wc > 0, (box - x) / wc, np.where(wc < 0, -x / wc, np.inf))
    return x, wc, exits.min(axis=1)


# ---------------------------------------------------------------- build

@pytest.mark.parametrize("bad, word", [
    (dict(origin=np.zeros((0, 3))), "origin"),
    (dict(direction=np.zeros((4, 2))), "direction"),
    (dict(length=np.ones(3)), "length"),
    (dict(power=np.full((4, 3), np.nan)), "power"),
    (dict(origin=np.full((4, 3), np.inf)), "origin"),
    (dict(length=-np.ones(4)), "length"),
    (dict(direction=np.ones((4, 3))), "direction"),
    (dict(method="greedy"), "method"),
])
def test_build_rejects_bad_input(bad, word):
    args = dict(origin=np.zeros((4, 3)), direction=np.tile([0.0, 0, 1], (4, 1)), length=np.ones(4),
                power=np.ones((4, 3)))
    args.update(bad)
    with pytest.raises(ValueError, match=word):
        build_tree(**args)


def _degenerate_sets():
    rng = np.random.default_rng(11)
    z = np.tile([0.0, 0.0, 1.0], (64, 1))
    yield "random-1000", random_vrls(rng, 1000)
    yield "photon-paths-300", photon_paths(rng, 300)
    yield "identical-64", (np.zeros((64, 3)), z, np.ones(64), np.ones((64, 3)))
    yield "collinear-64", (np.outer(np.arange(64.0), [0, 0, 1]), z, np.full(64, 0.5), rng.random((64, 3)))
    yield "zero-power-and-length-33", (rng.random((33, 3)), random_unit(rng, 33), np.where(np.arange(33) % 3, 0.3, 0),
                                       np.where(np.arange(33)[:, None] % 2, rng.random((33, 3)), 0))
    for n in (1, 2, 3, 7, 100):
        yield f"random-{n}", random_vrls(rng, n)


@pytest.mark.parametrize("method", METHODS)
@pytest.mark.parametrize("name, vrls", list(_degenerate_sets()), ids=lambda v: v if isinstance(v, str) else "")
def test_tree_invariants(name, vrls, method):
    o, d, t, phi = vrls
    tree = build_tree(o, d, t, phi, method=method)
    n = o.shape[0]
    assert tree.n_nodes == 2 * n - 1 and tree.n_vrls == n
    leaf = tree.is_leaf
    # Every VRL sits in exactly one leaf, and leaf_node points at it.
    assert np.array_equal(np.sort(tree.vrl[leaf]), np.arange(n))
    assert np.array_equal(tree.vrl[tree.leaf_node], np.arange(n))
    assert np.all(tree.vrl[~leaf] == -1)
    # Binary structure: each non-root node has exactly one parent, whose child it is; depths count edges.
    inner = np.flatnonzero(~leaf)
    children = np.concatenate([tree.left[inner], tree.right[inner]])
    assert np.array_equal(np.sort(children), np.arange(1, tree.n_nodes))
    assert tree.parent[0] == -1 and tree.depth[0] == 0
    assert np.all(tree.parent[tree.left[inner]] == inner) and np.all(tree.parent[tree.right[inner]] == inner)
    assert np.all(tree.depth[children] == tree.depth[tree.parent[children]] + 1)
    # Boxes contain the children's boxes and every segment below them (float32 boxes rounded outwards).
    for child in (tree.left[inner], tree.right[inner]):
        assert np.all(tree.bbox_min[inner] <= tree.bbox_min[child])
        assert np.all(tree.bbox_max[inner] >= tree.bbox_max[child])
    M = membership(tree)
    end = o + d * t[:, None]
    for k in range(3):
        lo = np.where(M > 0, np.minimum(o[:, k], end[:, k])[None], np.inf).min(axis=1)
        hi = np.where(M > 0, np.maximum(o[:, k], end[:, k])[None], -np.inf).max(axis=1)
        assert np.all(tree.bbox_min[:, k] <= lo) and np.all(tree.bbox_max[:, k] >= hi)
    # Sums of Φ and Φ·t are exact up to float32 rounding of the float64 sums; longest length too.
    np.testing.assert_allclose(tree.power, M @ phi, rtol=1e-6, atol=1e-30)
    np.testing.assert_allclose(tree.intensity, M @ (phi * t[:, None]), rtol=1e-6, atol=1e-30)
    np.testing.assert_allclose(tree.length_max, np.where(M > 0, t[None], 0).max(axis=1), rtol=1e-6)
    # The representative is a descendant leaf's VRL.
    assert np.all(M[np.arange(tree.n_nodes), tree.rep] == 1)
    assert tree.nbytes == sum(a.nbytes for a in (tree.left, tree.right, tree.parent, tree.vrl, tree.bbox_min,
                                                 tree.bbox_max, tree.power, tree.intensity, tree.length_max,
                                                 tree.rep, tree.depth, tree.leaf_node))
    if n >= 64:   # both builders are balanced enough for O(log n) traversals on these sets
        assert tree.max_depth <= 4 * np.log2(n)


def test_representatives_follow_intensity():
    """The root's representative is VRL i with probability lum(Φ_i t_i) / lum(Σ Φ t) (Walter 2005):
    over many seeds, the frequencies match (χ²-like tolerance of 5 binomial standard deviations)."""
    rng = np.random.default_rng(5)
    o, d, t, phi = random_vrls(rng, 6)
    w = luminance(phi * t[:, None])
    p = w / w.sum()
    seeds = 1500
    counts = np.bincount([build_tree(o, d, t, phi, seed=k).rep[0] for k in range(seeds)], minlength=6)
    assert np.all(np.abs(counts - seeds * p) <= 5 * np.sqrt(seeds * p * (1 - p)) + 1)
    same = build_tree(o, d, t, phi, seed=7), build_tree(o, d, t, phi, seed=7)
    assert np.array_equal(same[0].rep, same[1].rep)


def test_the_device_tree_owns_its_memory_and_keeps_every_field():
    rng = np.random.default_rng(2)
    tree = build_tree(*random_vrls(rng, 10))
    device = DeviceLightTree.from_tree(tree)
    nodes = dr.arange(mi.UInt32, tree.n_nodes)
    before = [a.numpy().copy() for a in device.cluster(nodes)]
    for got, want in zip(before, (tree.bbox_min, tree.bbox_max, tree.power, tree.intensity, tree.length_max)):
        np.testing.assert_array_equal(got.T, want)
    np.testing.assert_array_equal(device.rep_intensity(nodes).numpy().T, tree.intensity[tree.leaf_node[tree.rep]])
    left, right, leaf = device.children(nodes)
    np.testing.assert_array_equal(leaf.numpy(), tree.is_leaf)
    np.testing.assert_array_equal(np.where(tree.is_leaf, -1, left.numpy().astype(np.int64)), tree.left)
    np.testing.assert_array_equal(np.where(tree.is_leaf, -1, right.numpy().astype(np.int64)), tree.right)
    np.testing.assert_array_equal(device.parent(nodes).numpy(), np.maximum(tree.parent, 0))
    np.testing.assert_array_equal(device.rep(nodes).numpy(), tree.rep)
    view = device.node(tree.n_nodes - 1 - nodes)   # the packet loads, at lanes in another order than the nodes'
    reverse = slice(None, None, -1)
    for got, want in zip(view.cluster, (tree.bbox_min, tree.bbox_max, tree.power, tree.intensity, tree.length_max)):
        np.testing.assert_array_equal(got.numpy().T, want[reverse])
    np.testing.assert_array_equal(view.parent.numpy(), np.maximum(tree.parent, 0)[reverse])
    np.testing.assert_array_equal(view.rep.numpy(), tree.rep[reverse])
    tree.intensity[...] = -1.0   # the frozen dataclass still holds mutable arrays
    np.testing.assert_array_equal(device.cluster(nodes)[3].numpy(), before[3])
    assert device.n_nodes == tree.n_nodes and device.max_depth == tree.max_depth


def test_split_segments_cuts_each_vrl_into_pieces_that_add_up_to_it():
    """Pieces chain from the VRL's origin to its end, none longer than the limit, fewest
    possible; by quadrature their contributions to a camera piece add up to the VRL's."""
    rng = np.random.default_rng(5)
    o, d, t, phi = random_vrls(rng, 40, max_length=2.0)
    t[:3] = (0.0, 0.3, 0.6)   # empty, exactly the limit, twice the limit
    po, pd, pt, pphi, source = split_segments(o, d, t, phi, 0.3)
    assert np.all(pt <= 0.3 * (1 + 1e-12))
    np.testing.assert_array_equal(np.bincount(source, minlength=40), np.maximum(np.ceil(t / 0.3), 1))
    np.testing.assert_allclose(np.bincount(source, pt, 40), t, rtol=1e-12)
    first = np.r_[True, source[1:] != source[:-1]]
    np.testing.assert_allclose(po[first], o, atol=1e-12)
    last = np.r_[first[1:], True]
    np.testing.assert_allclose((po + pd * pt[:, None])[last], o + d * t[:, None], atol=1e-12)
    np.testing.assert_array_equal(pd, d[source])
    np.testing.assert_array_equal(pphi, phi[source])
    x, wc, s_ = np.array([0.1, -0.2, 0.3]), np.array([0.0, 0.0, 1.0]), 1.5
    whole = vrl_contribution(np.tile(x, (40, 1)), np.tile(wc, (40, 1)), np.full(40, s_), o, d, t, 0.5, 0.8, 0.3)
    pieces = vrl_contribution(np.tile(x, (len(pt), 1)), np.tile(wc, (len(pt), 1)), np.full(len(pt), s_),
                              po, pd, pt, 0.5, 0.8, 0.3)
    np.testing.assert_allclose(np.bincount(source, pieces, 40), whole, rtol=1e-6)
    kept = split_segments(o, d, t, phi, 0.0)
    np.testing.assert_array_equal(kept[2], t)


# ---------------------------------------------------------------- lightcuts

def _table_estimate(table):
    """A deterministic leaf_estimate: the exact values K[q, i]·Φ_i, gathered per lane."""
    q, n, _ = table.shape
    flat = owned(mi.Float, table.ravel())
    lane = dr.arange(mi.UInt32, q)

    def leaf_estimate(vrl, active):
        return dr.gather(mi.Color3f, flat, lane * n + vrl, active)
    return leaf_estimate


@pytest.fixture(scope="module")
def scene():
    """256 photon-path VRLs in a unit box, 192 camera pieces across it, exact contributions per pair."""
    rng = np.random.default_rng(42)
    sigma_s, sigma_t, g = 0.7, 1.0, 0.3
    o, d, t, phi = to_f32(*photon_paths(rng, 256, sigma_t=sigma_t))
    x, wc, s = to_f32(*camera_pieces(rng, 192))
    n, q = len(t), len(s)
    K = vrl_contribution(np.repeat(x, n, 0), np.repeat(wc, n, 0), np.repeat(s, n), np.tile(o, (q, 1)),
                         np.tile(d, (q, 1)), np.tile(t, q), sigma_s, sigma_t, g).reshape(q, n)
    table = K[:, :, None] * phi[None]
    return dict(vrls=(o, d, t, phi), query=(x, wc, s), table=table, medium=(sigma_s, sigma_t, g))


@pytest.mark.parametrize("method", METHODS)
@pytest.mark.parametrize("eps", [0.02, 0.1])
def test_deterministic_lightcut_meets_its_error_promise(scene, method, eps):
    """Per query, with the exact value as leaf estimate:

    - the guarantee: every approximated cut node has bound < ε·lum(estimate), and truth and clamped
      estimate of a node both lie in [0, bound], so |lum(estimate) − lum(brute force)| < cut size · ε ·
      lum(estimate) for every query whose cut stopped below max_cut;
    - the promise users read (Walter et al. 2005): the relative luminance error is below ε — for the
      90th percentile of queries, and the median is well below it.
    Each split costs one leaf evaluation: evaluations = cut size.
    """
    o, d, t, phi = scene["vrls"]
    tree = DeviceLightTree.from_tree(build_tree(o, d, t, phi, method=method))
    result = lightcut_deterministic(tree, dr_query(*scene["query"]), *scene["medium"],
                                    _table_estimate(scene["table"]), error_threshold=eps, max_cut=256)
    estimate, cut = luminance(result.estimate.numpy().T), result.cut_size.numpy()
    truth = luminance(scene["table"].sum(axis=1))
    err = np.abs(estimate - truth)
    stopped = cut < 256
    assert np.all(err[stopped] <= cut[stopped] * eps * estimate[stopped] * (1 + 1e-4) + 1e-6 * truth[stopped])
    relative = err / truth
    print(f"\n{method} ε={eps}: relative error median {np.median(relative):.2e}, "
          f"90% {np.quantile(relative, 0.9):.2e}, max {relative.max():.2e}; "
          f"cut size median {np.median(cut):.0f} of {len(t)}, max {cut.max()}")
    assert np.quantile(relative, 0.9) < eps and np.median(relative) < eps / 4
    assert np.array_equal(result.leaf_evaluations.numpy(), cut)


def gauss_estimate(vrls, query, sigma_s, sigma_t, g, nodes=3):
    """A cheap deterministic leaf estimate in Dr.Jit: tensor Gauss–Legendre over (u, v)."""
    o, d, t, phi = (owned(mi.Float, np.ravel(a)) for a in vrls)
    gx, gw = np.polynomial.legendre.leggauss(nodes)
    gx, gw = 0.5 * (gx + 1), 0.5 * gw

    def leaf_estimate(vrl, active):
        y, wl = dr.gather(mi.Point3f, o, vrl, active), dr.gather(mi.Vector3f, d, vrl, active)
        length = dr.gather(mi.Float, t, vrl, active)
        total = dr.zeros(mi.Float, dr.width(vrl))
        for a in range(nodes):
            u = query.length * float(gx[a])
            for b in range(nodes):
                v = length * float(gx[b])
                D = query.origin + u * query.direction - y - v * wl
                w = dr.norm(D)
                phase = hg_eval(g, dr.dot(wl, D) / w) * hg_eval(g, -dr.dot(query.direction, D) / w)
                total += float(gw[a] * gw[b]) * phase * dr.exp(-sigma_t * (u + v + w)) / dr.squared_norm(D)
        return dr.gather(mi.Color3f, phi, vrl, active) * (total * sigma_s ** 2 * query.length * length)
    return leaf_estimate


def test_cut_fraction_falls_with_vrl_count():
    """Lightcuts pay off as n grows: the median cut, as a fraction of the VRLs, falls from 256 to 4096
    photon-path VRLs (ε = 0.02, isotropic medium); 'ploc' trees give smaller cuts than 'lbvh' ones
    (the reason it is the default)."""
    rng = np.random.default_rng(8)
    query = dr_query(*camera_pieces(rng, 128))
    medium = (0.7, 1.0, 0.0)
    fractions = {}
    for n in (256, 1024, 4096):
        vrls = photon_paths(rng, n, sigma_t=medium[1])
        leaf = gauss_estimate(vrls, query, *medium)
        for method in METHODS:
            tree = DeviceLightTree.from_tree(build_tree(*vrls, method=method))
            result = lightcut_deterministic(tree, query, *medium, leaf, max_cut=2048)
            fractions[n, method] = np.median(result.cut_size.numpy()) / n
    print("\nmedian cut / n: " + ", ".join(f"{n} {m}: {f:.3f}" for (n, m), f in fractions.items()))
    for method in METHODS:
        assert fractions[256, method] > fractions[1024, method] > fractions[4096, method]
    assert all(fractions[n, "ploc"] < fractions[n, "lbvh"] for n in (1024, 4096))


def test_a_cut_reuses_its_slots_and_flags_the_limits(scene, monkeypatch):
    """ε = 0 splits every node, so the cut ends as all 256 leaves and its estimate is the brute
    force sum, however few slots it has while it splits: a split into two leaves frees its
    parent's slot and the next split into two internal nodes takes it. With 255 internal nodes
    in the tree, 128 slots suffice for any order (a frontier of internal nodes holds at most
    half the leaves), so no cut is limited; 16 slots stop cuts early, flagged ``limited``, and a
    cut of at most 40 nodes is limited by ``max_cut``."""
    from nlvrl.tree import lightcuts
    o, d, t, phi = scene["vrls"]
    tree = DeviceLightTree.from_tree(build_tree(o, d, t, phi))
    query = dr_query(*scene["query"])
    truth = scene["table"].sum(axis=1)
    monkeypatch.setattr(lightcuts, "CUT_SLOTS", 128)
    full = lightcut_deterministic(tree, query, *scene["medium"], _table_estimate(scene["table"]),
                                  error_threshold=0.0, max_cut=4096)
    np.testing.assert_allclose(full.estimate.numpy().T, truth, rtol=1e-4, atol=1e-7)
    assert np.all(full.cut_size.numpy() == len(t)) and not np.any(full.limited.numpy())
    monkeypatch.setattr(lightcuts, "CUT_SLOTS", 16)
    few = lightcut_deterministic(tree, query, *scene["medium"], _table_estimate(scene["table"]),
                                 error_threshold=0.0, max_cut=4096)
    assert np.all(few.limited.numpy()) and np.all(few.cut_size.numpy() < len(t))
    short = lightcut_deterministic(tree, query, *scene["medium"], _table_estimate(scene["table"]),
                                   error_threshold=0.0, max_cut=40)
    assert np.all(short.limited.numpy()) and np.all(short.cut_size.numpy() <= 40)


def test_lightcut_modes_agree_and_inactive_lanes_are_zero(scene):
    o, d, t, phi = scene["vrls"]
    tree = DeviceLightTree.from_tree(build_tree(o, d, t, phi))
    x, wc, s = (a[:32] for a in scene["query"])
    active = mi.Bool(np.arange(32) % 5 != 0)
    leaf = _table_estimate(scene["table"][:32])
    runs = [lightcut_deterministic(tree, dr_query(x, wc, s), *scene["medium"], leaf, max_cut=64, active=active,
                                   mode=mode) for mode in ("symbolic", "evaluated")]
    np.testing.assert_allclose(runs[0].estimate.numpy(), runs[1].estimate.numpy(), rtol=1e-6)
    assert np.array_equal(runs[0].cut_size.numpy(), runs[1].cut_size.numpy())
    assert np.all(runs[0].estimate.numpy()[:, ::5] == 0) and np.all(runs[0].leaf_evaluations.numpy()[::5] == 0)
    assert np.all(runs[0].cut_size.numpy()[::5] == 0)
    small = lightcut_deterministic(tree, dr_query(x, wc, s), *scene["medium"], leaf, max_cut=8)
    assert np.all(small.cut_size.numpy() <= 8)
    with pytest.raises(ValueError, match="max_cut"):
        lightcut_deterministic(tree, dr_query(x, wc, s), *scene["medium"], leaf, max_cut=0)
    with pytest.raises(ValueError, match="mode"):
        lightcut_deterministic(tree, dr_query(x, wc, s), *scene["medium"], leaf, mode="scalar")


@pytest.mark.parametrize("n", [1, 2, 3])
def test_tiny_trees_are_exact(n):
    """With 1–3 VRLs the deterministic cut ends at the leaves (ε = 0) and sums them exactly; a
    stochastic estimate with max_leaves ≥ n does too; pmf(sample) holds at the root-leaf tree."""
    rng = np.random.default_rng(n)
    o, d, t, phi = random_vrls(rng, n)
    tree = DeviceLightTree.from_tree(build_tree(o, d, t, phi))
    x, wc, s = random_vrls(rng, 8)[:3]
    table = rng.random((8, n, 3))
    leaf = _table_estimate(table)
    query = dr_query(x, wc, s)
    exact = table.sum(axis=1)
    cut = lightcut_deterministic(tree, query, 0.5, 0.5, 0.0, leaf, error_threshold=0.0)
    np.testing.assert_allclose(cut.estimate.numpy().T, exact, rtol=1e-5)
    assert np.all(cut.cut_size.numpy() == n) and np.all(cut.leaf_evaluations.numpy() == n)
    sampler = mi.load_dict({"type": "independent"})
    sampler.seed(0, 8)
    stochastic = lightcut_stochastic(tree, query, 0.5, 0.5, 0.0, leaf, sampler, max_leaves=4)
    np.testing.assert_allclose(stochastic.estimate.numpy().T, exact, rtol=1e-5)
    lights = TreeLightSampler(tree, 0.5)
    vrl, p = lights.sample(query, mi.Float(rng.random(8)))
    np.testing.assert_allclose(lights.pmf(query, vrl).numpy(), p.numpy(), rtol=1e-6)
    if n == 1:
        assert np.all(p.numpy() == 1) and np.all(vrl.numpy() == 0)


@pytest.mark.parametrize("importance", ["bound", "intensity"])
def test_sample_and_pmf_agree_and_sum_to_one(scene, importance):
    """pbrt-style checks: pmf(sample(u)) equals the sample's probability, Σ_i pmf(i) = 1 per query,
    and every VRL with a non-zero contribution has a non-zero probability (so 1/pmf weighting is
    unbiased exactly, not only in the Z-test below)."""
    o, d, t, phi = scene["vrls"]
    tree = DeviceLightTree.from_tree(build_tree(o, d, t, phi))
    x, wc, s = scene["query"]
    q, n = len(s), len(t)
    sampler = TreeLightSampler(tree, scene["medium"][1], importance)
    rng = np.random.default_rng(9)
    vrl, p = sampler.sample(dr_query(x, wc, s), mi.Float(rng.random(q).astype(np.float32)))
    np.testing.assert_allclose(sampler.pmf(dr_query(x, wc, s), vrl).numpy(), p.numpy(), rtol=1e-5)
    qi = np.repeat(np.arange(q), n)
    every = sampler.pmf(dr_query(x[qi], wc[qi], s[qi]), mi.UInt32(np.tile(np.arange(n), q))).numpy().reshape(q, n)
    np.testing.assert_allclose(every.sum(axis=1), 1, rtol=1e-4)
    assert np.all(every[luminance(scene["table"]) > 0] > 0)


def _stochastic_samples(scene, max_leaves, importance, spp, queries=slice(0, 48)):
    o, d, t, phi = scene["vrls"]
    tree = DeviceLightTree.from_tree(build_tree(o, d, t, phi))
    x, wc, s = (a[queries] for a in scene["query"])
    table = scene["table"][queries]
    q = len(s)
    lanes = np.repeat(np.arange(q), spp)
    sampler = mi.load_dict({"type": "independent"})
    sampler.seed(max_leaves, q * spp)
    result = lightcut_stochastic(tree, dr_query(x[lanes], wc[lanes], s[lanes]), *scene["medium"],
                                 _table_estimate(table[lanes]), sampler, max_leaves=max_leaves, importance=importance)
    return luminance(result.estimate.numpy().T).reshape(q, spp), luminance(table.sum(axis=1)), result


@pytest.mark.parametrize("max_leaves", [1, 4])
def test_stochastic_lightcut_is_unbiased(scene, max_leaves):
    """Z-test per query: the mean of 2048 independent estimates against the brute-force sum, |Z| below
    the two-sided Šidák threshold for 48 queries at α = 10⁻³ (≈ 4.3). Leaf evaluations = cut size
    ≤ max_leaves."""
    spp = 2048
    samples, truth, result = _stochastic_samples(scene, max_leaves, "bound", spp)
    mean, sd = samples.mean(axis=1), samples.std(axis=1, ddof=1)
    z = (mean - truth) / (sd / np.sqrt(spp))
    from scipy.stats import norm
    threshold = norm.isf(0.5 * (1 - (1 - 1e-3) ** (1 / len(truth))))
    assert np.all(np.abs(z) < threshold), f"max |Z| {np.abs(z).max():.2f} ≥ {threshold:.2f}"
    assert np.all(result.cut_size.numpy() <= max_leaves)
    assert np.array_equal(result.leaf_evaluations.numpy(), result.cut_size.numpy())


def test_stochastic_noise_falls_with_leaves_and_bound_importance_wins(scene):
    """Mean relative variance over 48 queries (256 samples each) decreases from 1 to 4 to 16 leaves,
    and the bound-based importance (Lin & Yuksel 2020) beats luminance-of-intensity (the thesis's)."""
    spp = 256

    def rel_variance(max_leaves, importance):
        samples, truth, _ = _stochastic_samples(scene, max_leaves, importance, spp)
        return np.mean(samples.var(axis=1) / truth ** 2)
    v = [rel_variance(k, "bound") for k in (1, 4, 16)]
    v_intensity = rel_variance(1, "intensity")
    print(f"\nrelative variance, bound importance: 1 leaf {v[0]:.3g}, 4 leaves {v[1]:.3g}, 16 leaves {v[2]:.3g}; "
          f"intensity importance, 1 leaf {v_intensity:.3g}")
    assert v[0] > v[1] > v[2]
    assert v[0] < v_intensity


# ---------------------------------------------------------------- polyline queries (atomic queries)

class _Chord:
    def __init__(self, origin, direction, length, weight):
        self.origin, self.direction, self.length, self.weight = origin, direction, length, weight


class _Polyline:
    """A stand-in for a camera polyline: ``chords`` camera pieces per lane with RGB weights,
    in global arrays (the integrator keeps them in local memory)."""

    def __init__(self, x, wc, s, weight, chords):
        self.chords, self.lanes = chords, len(s) // chords
        self.arrays = (owned(mi.Point3f, x), owned(mi.Vector3f, wc), owned(mi.Float, s), owned(mi.Color3f, weight))
        self.count = dr.full(mi.UInt32, chords, self.lanes)

    def read(self, index, active=True):
        slot = dr.arange(mi.UInt32, self.lanes) * self.chords + mi.UInt32(index)
        x, wc, s, weight = self.arrays
        return _Chord(dr.gather(mi.Point3f, x, slot, active), dr.gather(mi.Vector3f, wc, slot, active),
                      dr.gather(mi.Float, s, slot, active), dr.gather(mi.Color3f, weight, slot, active))


def _polyline(scene, chords=3, seed=11):
    x, wc, s = scene["query"]
    weight = np.random.default_rng(seed).uniform(0.1, 1.0, (len(s), 3)).astype(np.float32)
    return _Polyline(x, wc, s, weight, chords), weight


def test_polyline_bound_is_the_weighted_sum_of_its_chords_bounds(scene):
    """The atomic query's cluster bound: Σ_k weight_k ⊙ (each chord's bound), for every node and
    three chords per path; so it is above the path's weighted brute-force contribution."""
    o, d, t, phi = scene["vrls"]
    host = build_tree(o, d, t, phi)
    tree = DeviceLightTree.from_tree(host)
    polyline, weight = _polyline(scene)
    x, wc, s = scene["query"]
    σs, σt, g = scene["medium"]
    query = PolylineQuery(polyline, σt)
    lanes, chords = polyline.lanes, polyline.chords
    node = mi.UInt32(np.arange(lanes) % host.n_nodes)
    bound = query.cluster_bound(*tree.cluster(node), σs, σt, g).numpy().T
    rows = np.arange(lanes * chords)
    per_chord = tree.bound(dr_query(x[rows], wc[rows], s[rows]), mi.UInt32(np.repeat(node.numpy(), chords)),
                           σs, σt, g).numpy().T
    expected = (weight * per_chord).reshape(lanes, chords, 3).sum(axis=1)
    np.testing.assert_allclose(bound, expected, rtol=2e-5)
    # Above the truth: the weighted contributions of the node's VRLs over the path's chords.
    under = membership(host)[node.numpy()]                              # (lanes, vrls)
    truth = np.einsum("lkvc,lkc,lv->lc", scene["table"].reshape(lanes, chords, -1, 3),
                      weight.reshape(lanes, chords, 3), under)
    assert np.all(bound >= truth * (1 - 1e-4))


def test_polyline_sample_and_pmf_agree_and_sum_to_one(scene):
    """TreeLightSampler with a polyline query: pmf(sample(u)) is the sample's probability, and
    Σ_i pmf(i) = 1 per path (16 paths of three chords, every VRL's pmf in one launch)."""
    o, d, t, phi = scene["vrls"]
    tree = DeviceLightTree.from_tree(build_tree(o, d, t, phi))
    polyline, weight = _polyline(scene)
    σt = scene["medium"][1]
    sampler = TreeLightSampler(tree, σt, "bound")
    query = PolylineQuery(polyline, σt)
    rng = np.random.default_rng(12)
    vrl, p = sampler.sample(query, mi.Float(rng.random(polyline.lanes).astype(np.float32)))
    np.testing.assert_allclose(sampler.pmf(query, vrl).numpy(), p.numpy(), rtol=1e-5)
    paths, chords, n = 16, polyline.chords, len(t)
    x, wc, s = scene["query"]
    rows = (np.repeat(np.arange(paths), n)[:, None] * chords + np.arange(chords)[None]).ravel()
    tiled = _Polyline(x[rows], wc[rows], s[rows], weight[rows], chords)
    every = sampler.pmf(PolylineQuery(tiled, σt), mi.UInt32(np.tile(np.arange(n), paths)))
    np.testing.assert_allclose(every.numpy().reshape(paths, n).sum(axis=1), 1, rtol=1e-4)
