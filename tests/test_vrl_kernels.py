"""VRL kernels: chi² tests of every sampler, pdf normalisation and inverse-CDF
checks by graded Gauss–Legendre quadrature, estimators against a float64
quadrature of the double integral (z-tests), and the all-VRL loop against the
per-pair estimates it sums."""
import math

import drjit as dr
import numpy as np
import pytest

import nlvrl  # noqa: F401  (variant and LLVM set-up before mitsuba)
import mitsuba as mi
from mitsuba.chi2 import ChiSquareTest

from nlvrl.integrators import vrl_kernels as K


# ---------------------------------------------------------------------------
# float64 oracles
# ---------------------------------------------------------------------------

def unit(v):
    v = np.asarray(v, dtype=np.float64)
    return v / np.linalg.norm(v)


def hg_np(g, cos_theta):
    return (1 - g * g) / (4 * math.pi * (1 + g * g - 2 * g * cos_theta) ** 1.5)


def graded_gauss(lo, hi, centre, width, order=24, growth=2.0):
    """Composite Gauss–Legendre rule on [lo, hi] whose panels grow geometrically
    away from ``centre``: exact to float64 for peaks of width ``width`` there."""
    c = min(max(centre, lo), hi)
    step = max(width, 1e-10 * (hi - lo))
    edges = [lo, hi, c]
    while c - step > lo or c + step < hi:
        edges += [c - step, c + step]
        step *= growth
    edges = np.unique(np.clip(edges, lo, hi))
    x, w = np.polynomial.legendre.leggauss(order)
    a, b = edges[:-1, None], edges[1:, None]
    return (0.5 * (b - a) * x + 0.5 * (a + b)).ravel(), (0.5 * (b - a) * w).ravel()


def closest_on_vrl(x, ωc, y, ωl):
    """(v0, width): where the VRL line passes closest to the camera line, and the
    width h0 / sin of the 1/h(v) peak there (inf for parallel lines)."""
    n = np.cross(ωc, ωl)
    sin = np.linalg.norm(n)
    if sin < 1e-12:
        return 0.0, math.inf
    d = y - x
    h0 = abs(d @ n) / sin
    # V(v0) − x ⊥ (ωl's part perpendicular to ωc)
    e = ωl - (ωl @ ωc) * ωc
    v0 = -(d @ e) / (ωl @ e)
    return v0, h0 / sin


def projection(o, ω, p):
    """(Δp, D): the point p projects to o + Δp ω at distance D."""
    d = np.asarray(p, dtype=np.float64) - o
    return d @ ω, np.linalg.norm(np.cross(d, ω))


def camera_integrand(c, u, v):
    U = c["x"] + u[:, None] * c["ωc"]
    V = c["y"] + v * c["ωl"]
    diff = U - V
    w = np.linalg.norm(diff, axis=1)
    ω = diff / w[:, None]
    f = hg_np(c["g"], ω @ c["ωl"]) * hg_np(c["g"], -(ω @ c["ωc"]))
    return c["σs"] ** 2 * f * np.exp(-c["σt"] * (u + w)) / w ** 2


def reference_camera(c):
    """Φ ∫∫ ... dv du by nested graded quadrature (float64), one value per channel."""
    v0, width = closest_on_vrl(c["x"], c["ωc"], c["y"], c["ωl"])
    total = 0.0
    for v, wv in zip(*graded_gauss(0.0, c["t"], v0, min(width, c["t"]))):
        Δp, D = projection(c["x"], c["ωc"], c["y"] + v * c["ωl"])
        u, wu = graded_gauss(0.0, c["s"], Δp, D)
        total += wv * (wu @ camera_integrand(c, u, v))
    return np.asarray(c["Φ"]) * total


def reference_surface(c):
    Δp, D = projection(c["y"], c["ωl"], c["X"])
    v, wv = graded_gauss(0.0, c["t"], Δp, D)
    V = c["y"] + v[:, None] * c["ωl"]
    diff = V - c["X"]
    w = np.linalg.norm(diff, axis=1)
    ωi = diff / w[:, None]
    f = c["σs"] * hg_np(c["g"], -(ωi @ c["ωl"])) * np.exp(-c["σt"] * w) * np.abs(ωi @ c["n"]) / w ** 2
    return np.asarray(c["Φ"]) * (wv @ f)


def mi_args(c, *keys):
    kinds = {"x": mi.Point3f, "y": mi.Point3f, "X": mi.Point3f, "ωc": mi.Vector3f, "ωl": mi.Vector3f,
             "n": mi.Vector3f, "Φ": mi.Color3f}
    return [kinds[k](c[k]) if k in kinds else c[k] for k in keys]


# ---------------------------------------------------------------------------
# Configurations
# ---------------------------------------------------------------------------

ORIGIN, Z = np.zeros(3), np.array([0.0, 0.0, 1.0])

VRL_LINES = {  # camera line x = 0, ωc = +z; (y, ωl, t) of a VRL
    "skew": (np.array([-1.0, 0.3, 0.5]), unit([1, 0.1, 0.2]), 2.0),
    "closest_before_start": (np.array([0.5, 0.2, 0.5]), unit([1, 0, 0.1]), 1.5),
    "near_parallel": (np.array([0.3, 0.0, -0.2]), unit([1e-3, 0, 1]), 2.0),
    "parallel": (np.array([0.3, 0.1, -0.2]), Z, 2.0),
    "near_intersecting": (np.array([-0.7, 1e-4, 0.4]), unit([1, 0, 0.5]), 2.0),
    "intersecting": (np.array([-0.7, 0.0, 0.4]), unit([1, 0, 0.5]), 2.0),
}

POINTS = {  # camera piece x = 0, ωc = +z, s = 1; the point sampled about
    "off_segment": np.array([0.3, 0.0, 0.4]),
    "near_line": np.array([1e-3, 0.0, 0.6]),
    "beyond_end": np.array([0.05, 0.0, 3.0]),
    "on_line_at_start": np.array([0.0, 0.0, 0.0]),
    "on_segment": np.array([0.0, 0.0, 0.3]),
}


def vrl_peak(name):
    y, ωl, t = VRL_LINES[name]
    v0, width = closest_on_vrl(ORIGIN, Z, y, ωl)
    # crossing lines: the pdf's own regularised width (1e-5 × size) sets the peak
    return min(max(v0, 0.0), t), min(max(width, 1e-5), t)


def point_peak(name, s=1.0):
    Δp, D = projection(ORIGIN, Z, POINTS[name])
    return min(max(Δp, 0.0), s), min(max(D, 1e-5), s)


# ---------------------------------------------------------------------------
# chi² tests
# ---------------------------------------------------------------------------

class SinhDomain:
    """[0, length] seen through v = c + W sinh(p), so histogram bins resolve a
    peak of width ~W at c (the sampler's own peak width is only a guide)."""

    def __init__(self, length, centre, width):
        self.c, self.W = float(centre), float(width)
        lo, hi = math.asinh(-centre / width), math.asinh((length - centre) / width)
        self._bounds = mi.ScalarBoundingBox2f([lo, -0.5], [hi, 0.5])

    def bounds(self):
        return self._bounds

    def aspect(self):
        return None

    def map_forward(self, p):
        return self.c + self.W * dr.sinh(p.x)

    def map_backward(self, v):
        return mi.Vector2f(dr.asinh((v - self.c) / self.W), 0.0)

    def jacobian(self, v):
        """dv/dp, turning a density in v into one in p."""
        return dr.sqrt(self.W * self.W + (v - self.c) * (v - self.c))


def run_chi2(length, centre, width, sample, pdf):
    domain = SinhDomain(length, centre, width)
    test = ChiSquareTest(domain, lambda ξ: sample(ξ.x)[0], lambda v: pdf(v) * domain.jacobian(v),
                         sample_dim=1, sample_count=400_000, res=101, ires=8)
    assert test.run(0.01, quiet=True), test.messages  # quiet: no chi2_data.py dump


@pytest.mark.parametrize("name", VRL_LINES)
def test_chi2_vrl_importance(name):
    y, ωl, t = VRL_LINES[name]
    args = (mi.Point3f(ORIGIN), mi.Vector3f(Z), mi.Point3f(y), mi.Vector3f(ωl), t)
    run_chi2(t, *vrl_peak(name), lambda ξ: K.sample_vrl_point_importance(*args, ξ),
             lambda v: K.pdf_vrl_point_importance(*args, v))


@pytest.mark.parametrize("name", POINTS)
def test_chi2_camera_equiangular(name):
    args = (mi.Point3f(ORIGIN), mi.Vector3f(Z), 1.0, mi.Point3f(POINTS[name]))
    run_chi2(1.0, *point_peak(name), lambda ξ: K.sample_camera_point_equiangular(*args, ξ),
             lambda u: K.pdf_camera_point_equiangular(*args, u))


@pytest.mark.parametrize("length", [0.3, 2.5])
def test_chi2_uniform(length):
    run_chi2(length, 0.5 * length, length, lambda ξ: K.sample_point_uniform(length, ξ),
             lambda v: K.pdf_point_uniform(length, v))


# ---------------------------------------------------------------------------
# Normalisation, inverse CDF, sample ↔ pdf
# ---------------------------------------------------------------------------

def check_pdf_pair(length, centre, width, sample, pdf):
    """∫ pdf = 1; ∫0^{sample(ξ)} pdf = ξ; the returned pdf is pdf(sample).

    The pdf is evaluated at float32 nodes, rounded by ~1e-8 × max(centre, 1);
    a peak of width W turns that into a relative error of up to ~1e-8/W."""
    tolerance = 2e-4 + 1e-8 * max(centre, 1.0) / width
    nodes, weights = graded_gauss(0.0, length, centre, width)
    density = pdf(mi.Float(nodes)).numpy()
    assert abs(weights @ density - 1.0) < tolerance
    ξ = np.array([0.0, 0.05, 0.3, 0.5, 0.77, 0.999, 1.0])
    drawn, drawn_pdf = sample(mi.Float(ξ))
    drawn = drawn.numpy()
    for xi, v in zip(ξ, drawn):
        nodes, weights = graded_gauss(0.0, float(v), centre, width)
        cdf = weights @ pdf(mi.Float(nodes)).numpy() if v > 0 else 0.0
        assert abs(cdf - xi) < tolerance, (xi, v, cdf)
    np.testing.assert_allclose(drawn_pdf.numpy(), pdf(mi.Float(drawn)).numpy(), rtol=1e-5)
    assert np.all(np.isfinite(drawn)) and np.all(np.isfinite(drawn_pdf.numpy()))


@pytest.mark.parametrize("name", VRL_LINES)
def test_vrl_importance_pdf(name):
    y, ωl, t = VRL_LINES[name]
    args = (mi.Point3f(ORIGIN), mi.Vector3f(Z), mi.Point3f(y), mi.Vector3f(ωl), t)
    check_pdf_pair(t, *vrl_peak(name), lambda ξ: K.sample_vrl_point_importance(*args, ξ),
                   lambda v: K.pdf_vrl_point_importance(*args, v))


@pytest.mark.parametrize("name", POINTS)
def test_camera_equiangular_pdf(name):
    args = (mi.Point3f(ORIGIN), mi.Vector3f(Z), 1.0, mi.Point3f(POINTS[name]))
    check_pdf_pair(1.0, *point_peak(name), lambda ξ: K.sample_camera_point_equiangular(*args, ξ),
                   lambda u: K.pdf_camera_point_equiangular(*args, u))


def test_uniform_pdf():
    check_pdf_pair(1.7, 0.85, 1.7, lambda ξ: K.sample_point_uniform(1.7, ξ),
                   lambda v: K.pdf_point_uniform(1.7, v))


def test_vrl_importance_pdf_is_inverse_distance():
    """Away from crossings pdf(v) · dist(V(v), camera line) is constant."""
    y, ωl, t = VRL_LINES["skew"]
    v = np.linspace(0, t, 9)
    pdf = K.pdf_vrl_point_importance(mi.Point3f(ORIGIN), mi.Vector3f(Z), mi.Point3f(y), mi.Vector3f(ωl), t,
                                     mi.Float(v)).numpy()
    dist = np.linalg.norm((y + v[:, None] * ωl)[:, :2], axis=1)
    np.testing.assert_allclose(pdf * dist, (pdf * dist)[0], rtol=1e-5)


# ---------------------------------------------------------------------------
# Estimators against quadrature
# ---------------------------------------------------------------------------

N_SAMPLES = 1 << 20


def segment_distance(c):
    u = np.linspace(0, c["s"], 201)[:, None, None]
    v = np.linspace(0, c["t"], 201)[None, :, None]
    return np.linalg.norm(c["x"] + u * c["ωc"] - c["y"] - v * c["ωl"], axis=-1).min()


def random_camera_config(rng):
    """A random camera piece and VRL at least 0.15 apart (so that the uniform
    estimator's variance, ∝ ∫∫ w⁻⁴, is well estimated by the sample variance)."""
    while True:
        σt = rng.uniform(0.2, 1.0)
        c = dict(x=rng.uniform(-1, 1, 3), ωc=unit(rng.normal(size=3)), s=rng.uniform(0.5, 2.0),
                 y=rng.uniform(-1, 1, 3), ωl=unit(rng.normal(size=3)), t=rng.uniform(0.5, 2.0),
                 Φ=rng.uniform(0.5, 2.0, 3), σs=rng.uniform(0.3, 0.9) * σt, σt=σt, g=rng.uniform(-0.6, 0.6))
        if segment_distance(c) > 0.15:
            return c


CLOSE_CONFIG = dict(x=np.array([0.0, 0.0, 0.0]), ωc=Z, s=1.5, y=np.array([-0.8, 0.01, 0.7]),
                    ωl=unit([1, 0.05, 0.2]), t=1.6, Φ=np.array([1.0, 2.0, 0.5]), σs=0.3, σt=0.5, g=0.0)


def camera_estimates(c, mode, seed=1):
    ξ = np.random.default_rng(seed).random((2, N_SAMPLES), dtype=np.float32)
    estimate, _, _ = K.vrl_camera_estimate(*mi_args(c, "x", "ωc", "s", "y", "ωl", "t", "Φ", "σs", "σt", "g"),
                                           mi.Point2f(ξ), sampling=mode)
    return estimate.numpy().astype(np.float64)  # (3, N)


def z_check(estimates, reference):
    assert np.all(np.isfinite(estimates))
    mean, σ = estimates.mean(axis=1), estimates.std(axis=1)
    bound = 4 * σ / math.sqrt(estimates.shape[1]) + 1e-5 * np.abs(reference)
    assert np.all(np.abs(mean - reference) < bound), (mean, reference, bound)
    return σ ** 2


@pytest.mark.parametrize("seed", range(4))
def test_camera_estimators_match_quadrature(seed):
    c = random_camera_config(np.random.default_rng(100 + seed))
    ref = reference_camera(c)
    var_importance = z_check(camera_estimates(c, "importance"), ref)
    var_uniform = z_check(camera_estimates(c, "uniform"), ref)
    print(f"config {seed}: L = {ref}, variance importance/uniform = {var_importance / var_uniform}")


HARD_CONFIGS = {  # camera piece x = 0, ωc = +z, s = 1.5 (crossing lines would make L infinite)
    "parallel": dict(y=np.array([0.3, 0.0, -0.4]), ωl=Z, t=1.2),
    "near_parallel": dict(y=np.array([0.0, 0.2, 0.1]), ωl=unit([1e-3, 0, 1]), t=1.0),
    "near_intersecting": dict(y=np.array([-0.6, 1e-3, 0.3]), ωl=unit([1, 0, 0.4]), t=1.3),
    "passes_near_the_piece_start": dict(y=np.array([-0.6, 2e-3, 0.02]), ωl=unit([1, 0, 0.01]), t=1.2),
}


@pytest.mark.parametrize("name", HARD_CONFIGS)
def test_importance_estimator_hard_geometry(name):
    c = dict(CLOSE_CONFIG, **HARD_CONFIGS[name], g=0.2)
    ref = reference_camera(c)
    var_importance = z_check(camera_estimates(c, "importance"), ref)
    uniform = camera_estimates(c, "uniform")
    print(f"{name}: L = {ref}, variance importance/uniform = {var_importance / uniform.var(axis=1)}")


def test_importance_beats_uniform_near_the_camera_piece():
    ref = reference_camera(CLOSE_CONFIG)
    var_importance = z_check(camera_estimates(CLOSE_CONFIG, "importance"), ref)
    uniform = camera_estimates(CLOSE_CONFIG, "uniform")  # heavy-tailed: no z-test
    ratio = var_importance / uniform.var(axis=1)
    print(f"VRL 0.01 from the camera piece: variance importance/uniform = {ratio}")
    assert np.all(ratio < 0.02)


def test_surface_estimators_match_quadrature():
    c = dict(X=np.array([0.1, -0.2, 0.3]), n=unit([0.2, 1, 0]), y=np.array([-0.9, 0.1, 0.2]),
             ωl=unit([1, 0.1, 0.1]), t=1.8, Φ=np.array([1.0, 0.5, 2.0]), σs=0.4, σt=0.6, g=-0.4)
    ref = reference_surface(c)
    ξ = mi.Float(np.random.default_rng(3).random(N_SAMPLES, dtype=np.float32))
    args = mi_args(c, "X", "n", "y", "ωl", "t", "Φ", "σs", "σt", "g")
    variance = {}
    for mode in K.SAMPLING_MODES:
        weight, ωi, V = K.vrl_surface_estimate(*args, ξ, sampling=mode)
        variance[mode] = z_check(weight.numpy().astype(np.float64), ref)
        np.testing.assert_allclose(dr.norm(ωi).numpy(), 1.0, rtol=1e-5)
    assert np.all(variance["importance"] < variance["uniform"])


def test_min_distance_clamp_bounds_the_estimate():
    """Clamping w² only lowers an estimate, and only where w < clamp."""
    c, clamp = CLOSE_CONFIG, 0.1
    ξ = mi.Point2f(np.random.default_rng(5).random((2, 1 << 16), dtype=np.float32))
    args = mi_args(c, "x", "ωc", "s", "y", "ωl", "t", "Φ", "σs", "σt", "g")
    free, U, V = K.vrl_camera_estimate(*args, ξ, sampling="uniform")
    clamped, _, _ = K.vrl_camera_estimate(*args, ξ, sampling="uniform", min_distance_clamp=clamp)
    free, clamped, w = free.numpy(), clamped.numpy(), dr.norm(U - V).numpy()
    assert np.all(clamped <= free * (1 + 1e-6))
    np.testing.assert_allclose(clamped[:, w > clamp], free[:, w > clamp], rtol=1e-6)
    assert np.any(clamped[:, w < clamp] < free[:, w < clamp])
    bound = np.asarray(c["Φ"])[:, None] * c["σs"] ** 2 * hg_np(c["g"], 1.0) ** 2 * c["s"] * c["t"] / clamp ** 2
    assert np.all(clamped <= bound)


def test_the_sampling_strategy_is_validated():
    with pytest.raises(ValueError, match="sampling"):
        K.vrl_camera_estimate(mi.Point3f(0), mi.Vector3f(Z), 1.0, mi.Point3f(1), mi.Vector3f(Z), 1.0,
                              mi.Color3f(1), 0.1, 0.1, 0.0, mi.Point2f(0.5), sampling="equiangular")


# ---------------------------------------------------------------------------
# The loop over all VRLs
# ---------------------------------------------------------------------------

def degenerate_scene_arrays(rng, n_pieces=24, n_vrls=29):
    """Camera pieces and VRLs with the hard cases in: a VRL crossing piece 0
    mid-way, one collinear with piece 1, one parallel to piece 2, one starting at
    piece 3's origin, one of length 0."""
    x = rng.uniform(-1, 1, (n_pieces, 3))
    ωc = np.array([unit(d) for d in rng.normal(size=(n_pieces, 3))])
    s = rng.uniform(0.5, 2, n_pieces)
    y = rng.uniform(-1, 1, (n_vrls, 3))
    ωl = np.array([unit(d) for d in rng.normal(size=(n_vrls, 3))])
    t = rng.uniform(0.5, 2, n_vrls)
    crossing = unit(np.cross(ωc[0], [0.3, 1, 0]))
    y[0], ωl[0], t[0] = x[0] + 0.5 * s[0] * ωc[0] - 0.4 * crossing, crossing, 1.0
    y[1], ωl[1] = x[1] + 0.2 * ωc[1], ωc[1]
    y[2], ωl[2] = x[2] + 0.1 * unit(np.cross(ωc[2], [1, 0, 0])), ωc[2]
    y[3] = x[3]
    t[4] = 0.0
    Φ = rng.uniform(0.1, 1, (n_vrls, 3))
    return (x, ωc, s), (y, ωl, t, Φ)


def per_pair_sum(pieces, vrl, seed, mode, mask=None):
    """Σ_i vrl_camera_estimate over a flattened (piece, VRL) grid, with the
    numbers pair_samples gives the loop."""
    (x, ωc, s), (y, ωl, t, Φ) = pieces, vrl
    n, m = len(s), len(t)
    lane, index = np.repeat(np.arange(n), m), np.tile(np.arange(m), n)
    ξ = K.pair_samples(dr.gather(mi.UInt32, K.lane_seeds(seed, n), mi.UInt32(lane)), mi.UInt32(index))
    estimate, U, V = K.vrl_camera_estimate(mi.Point3f(x[lane].T), mi.Vector3f(ωc[lane].T), mi.Float(s[lane]),
                                           mi.Point3f(y[index].T), mi.Vector3f(ωl[index].T), mi.Float(t[index]),
                                           mi.Color3f(Φ[index].T), 0.4, 0.7, 0.2, ξ, sampling=mode)
    if mask is not None:
        estimate = dr.select(mask(U, V, True), estimate, 0.0)
    return estimate.numpy().reshape(3, n, m).sum(axis=2)


@pytest.mark.parametrize("mode", K.SAMPLING_MODES)
def test_camera_sum_equals_per_pair_estimates(mode):
    pieces, vrl = degenerate_scene_arrays(np.random.default_rng(7))
    vrls = K.VRLSet.from_numpy(*vrl)
    args = (mi.Point3f(pieces[0].T), mi.Vector3f(pieces[1].T), mi.Float(pieces[2]), vrls, 0.4, 0.7, 0.2, 11)
    total = K.vrl_camera_sum(*args, sampling=mode).numpy()
    assert np.all(np.isfinite(total))
    np.testing.assert_allclose(total, per_pair_sum(pieces, vrl, 11, mode), rtol=1e-4)
    np.testing.assert_allclose(K.vrl_camera_sum(*args, sampling=mode, loop_mode="evaluated").numpy(), total, rtol=1e-5)


def as_connection(visible, σt=0.7):
    """A connection (V, U, active) -> Float: e^{−σt w}, as the kernel's default, where
    ``visible(U, V, active)`` and 0 elsewhere."""
    return lambda V, U, active: dr.select(visible(U, V, active), dr.exp(-σt * dr.norm(U - V)), 0.0)


def test_camera_sum_visibility_callback():
    pieces, vrl = degenerate_scene_arrays(np.random.default_rng(8))
    vrls = K.VRLSet.from_numpy(*vrl)
    visible = lambda U, V, active: V.y < 0.2  # noqa: E731  (a stand-in for a scene)
    total = K.vrl_camera_sum(mi.Point3f(pieces[0].T), mi.Vector3f(pieces[1].T), mi.Float(pieces[2]), vrls,
                             0.4, 0.7, 0.2, 3, connection=as_connection(visible)).numpy()
    np.testing.assert_allclose(total, per_pair_sum(pieces, vrl, 3, "importance", visible), rtol=1e-4)


def test_camera_sum_scene_ray_test_inside_the_loop():
    scene = mi.load_dict({"type": "scene", "wall": {"type": "rectangle", "to_world": mi.ScalarTransform4f()
                                                      .translate([0, 0, 0.1]).scale(0.6)}})

    def visible(U, V, active):
        d = V - U
        dist = dr.norm(d)
        return ~scene.ray_test(mi.Ray3f(U, d / dist, dist * (1 - 1e-4), 0.0, []), active)

    pieces, vrl = degenerate_scene_arrays(np.random.default_rng(9))
    vrls = K.VRLSet.from_numpy(*vrl)
    total = K.vrl_camera_sum(mi.Point3f(pieces[0].T), mi.Vector3f(pieces[1].T), mi.Float(pieces[2]), vrls,
                             0.4, 0.7, 0.2, 5, connection=as_connection(visible)).numpy()
    unoccluded = per_pair_sum(pieces, vrl, 5, "importance")
    np.testing.assert_allclose(total, per_pair_sum(pieces, vrl, 5, "importance", visible), rtol=1e-4)
    assert np.all(total <= unoccluded * (1 + 1e-5)) and np.any(total < 0.99 * unoccluded)


def test_surface_sum_equals_per_pair_estimates():
    rng = np.random.default_rng(10)
    _, vrl = degenerate_scene_arrays(rng)
    y, ωl, t, Φ = vrl
    X, n = rng.uniform(-1, 1, (16, 3)), np.array([unit(d) for d in rng.normal(size=(16, 3))])
    X[0] = y[0] + 0.3 * ωl[0]  # a surface point on a VRL
    response = lambda ωi, V, active: mi.Spectrum(dr.maximum(ωi.z, 0.0))  # noqa: E731  (a BSDF stand-in)
    total = K.vrl_surface_sum(mi.Point3f(X.T), mi.Vector3f(n.T), K.VRLSet.from_numpy(*vrl), 0.4, 0.7, 0.2, 9,
                              response=response).numpy()
    lane, index = np.repeat(np.arange(16), len(t)), np.tile(np.arange(len(t)), 16)
    ξ = K.pair_samples(dr.gather(mi.UInt32, K.lane_seeds(9, 16), mi.UInt32(lane)), mi.UInt32(index)).x
    weight, ωi, V = K.vrl_surface_estimate(mi.Point3f(X[lane].T), mi.Vector3f(n[lane].T), mi.Point3f(y[index].T),
                                           mi.Vector3f(ωl[index].T), mi.Float(t[index]), mi.Color3f(Φ[index].T),
                                           0.4, 0.7, 0.2, ξ)
    expected = (weight * response(ωi, V, True)).numpy().reshape(3, 16, len(t)).sum(axis=2)
    assert np.all(np.isfinite(total))
    np.testing.assert_allclose(total, expected, rtol=1e-4)


def test_pair_samples_are_uniform_and_distinct():
    ξ = K.pair_samples(K.lane_seeds(1, 1 << 16), mi.UInt32(3)).numpy()
    assert ξ.min() >= 0 and ξ.max() < 1
    np.testing.assert_allclose(ξ.mean(axis=1), 0.5, atol=4 * math.sqrt(1 / 12 / (1 << 16)))
    assert abs(np.corrcoef(ξ)[0, 1]) < 0.02
    other = K.pair_samples(K.lane_seeds(1, 1 << 16), mi.UInt32(4)).numpy()
    assert abs(np.corrcoef(ξ[0], other[0])[0, 1]) < 0.02
    sampler = mi.load_dict({"type": "independent"})
    sampler.seed(0, 1 << 10)
    assert len(np.unique(K.lane_seeds(sampler, 1 << 10).numpy())) > 1000


def test_vrl_set_owns_its_memory():
    origin = np.zeros((3, 3), dtype=np.float32)
    vrls = K.VRLSet.from_numpy(origin, np.tile(Z, (3, 1)), np.ones(3), np.ones((3, 3)))
    origin[:] = 7.0
    assert vrls.count == 3 and np.all(vrls.origin.numpy() == 0.0)
    with pytest.raises(ValueError, match="direction"):
        K.VRLSet.from_numpy(origin, np.ones((2, 3)), np.ones(3), np.ones((3, 3)))


# ---------------------------------------------------------------------------
# The atomic query's chord choice (a discrete sampler over a camera polyline)
# ---------------------------------------------------------------------------

def _camera_polyline(rng, lanes, chords):
    """A real CameraPolyline: ``chords`` random chords per lane with random weights."""
    from nlvrl.integrators.camera_path import CameraPolyline
    from nlvrl.media.chords import Chord
    polyline = CameraPolyline.empty(lanes)
    for _ in range(chords):
        direction = rng.normal(size=(lanes, 3))
        direction /= np.linalg.norm(direction, axis=1)[:, None]
        chord = Chord(origin=mi.Point3f(*rng.uniform(-1, 1, (3, lanes)).astype(np.float32)),
                      direction=mi.Vector3f(*direction.T.astype(np.float32)),
                      length=mi.Float(rng.uniform(0.05, 1.0, lanes).astype(np.float32)),
                      optical_depth=dr.zeros(mi.Float, lanes), valid=dr.full(mi.Bool, True, lanes))
        polyline.append(chord, mi.Spectrum(*rng.uniform(0.05, 1.0, (3, lanes)).astype(np.float32)))
    return polyline


def test_polyline_chord_choice_matches_its_pmf():
    """Per lane (a VRL and a polyline of five chords), 4000 draws of sample_polyline_chord against
    polyline_chord_pmf: the sample's own probability is the pmf, the pmf sums to one and is > 0
    for every chord, and the frequencies pass a χ² test per lane (Šidák over 32 lanes, 1%)."""
    from scipy import stats
    rng = np.random.default_rng(21)
    lanes, chords, draws = 32, 5, 4000
    polyline = _camera_polyline(rng, lanes, chords)
    y = mi.Point3f(*rng.uniform(-1, 1, (3, lanes)).astype(np.float32))
    direction = rng.normal(size=(lanes, 3))
    ωl = mi.Vector3f(*(direction / np.linalg.norm(direction, axis=1)[:, None]).T.astype(np.float32))
    t = mi.Float(rng.uniform(0.1, 2.0, lanes).astype(np.float32))
    pmf = np.array([K.polyline_chord_pmf(polyline, y, ωl, t, mi.UInt32(k)).numpy() for k in range(chords)],
                   np.float64).T
    np.testing.assert_allclose(pmf.sum(axis=1), 1, rtol=1e-5)
    assert np.all(pmf > 0)
    counts = np.zeros((lanes, chords))
    for draw in range(draws):
        index, _, probability = K.sample_polyline_chord(polyline, y, ωl, t,
                                                        mi.Float(rng.random(lanes).astype(np.float32)))
        index = index.numpy()
        np.testing.assert_allclose(probability.numpy(), pmf[np.arange(lanes), index], rtol=1e-5)
        counts[np.arange(lanes), index] += 1
    p_values = stats.chisquare(counts, draws * pmf / pmf.sum(axis=1, keepdims=True), axis=1).pvalue
    assert p_values.min() > 1 - (1 - 0.01) ** (1 / lanes), p_values.min()
