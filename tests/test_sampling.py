"""Sampling routines by chi² tests: the Henyey–Greenstein phase function, and
free flights along curved paths (exponential in path length across faces)."""
import dataclasses
import math

import numpy as np
import pytest
import scipy.stats

from recording import box_scene

import nlvrl  # noqa: F401
import drjit as dr
import mitsuba as mi
from mitsuba.chi2 import ChiSquareTest, LineDomain, SphericalDomain

from nlvrl.media import marcher
from nlvrl.media.nonlinear import scene_medium
from nlvrl.media.phase import hg_eval, hg_max, hg_sample

AXIS = [float(v) for v in np.array([0.3, -0.5, 0.8]) / np.linalg.norm([0.3, -0.5, 0.8])]


@pytest.mark.parametrize("g", [0.0, 0.3, 0.7, -0.7])
def test_hg_sampling_follows_hg_eval(g):
    axis = mi.Vector3f(*AXIS)

    def sample(u):
        direction, _ = hg_sample(g, axis, mi.Point2f(u.x, u.y))
        return direction

    def pdf(direction):
        return hg_eval(g, dr.dot(direction, axis))

    test = ChiSquareTest(SphericalDomain(), sample, pdf, sample_dim=2, sample_count=500_000, res=101)
    assert test.run(), test.messages


@pytest.mark.parametrize("g", [0.9, 0.95, -0.95])
def test_hg_sampling_of_peaked_lobes_follows_the_exact_cdf(g):
    """Peaked lobes defeat the trapezoid integration of the spherical chi² test
    (its PDF sum drifts above 1), so test the cos θ marginal against the
    closed-form CDF F(μ) = (1 − g²)/(2g)·((1 + g² − 2gμ)^(−1/2) − (1 + g)^(−1)),
    with bins refined towards the peak."""
    count = 1_000_000
    u = np.random.default_rng(32).uniform(size=(2, count)).astype(np.float32)
    direction, _ = hg_sample(g, mi.Vector3f(0, 0, 1), mi.Point2f(mi.Float(u[0]), mi.Float(u[1])))
    mu = np.array(direction.z, np.float64)
    peak = np.sign(g) * (1 - np.geomspace(1e-5, 0.05, 60))
    edges = np.unique(np.concatenate([np.linspace(-1, 1, 201), peak]))

    def cdf(x):
        return (1 - g * g) / (2 * g) * (1 / np.sqrt(1 + g * g - 2 * g * x) - 1 / (1 + g))
    observed, _ = np.histogram(mu, edges)
    expected = np.diff(cdf(edges)) * count
    keep = expected > 5
    statistic = np.sum((observed - expected)[keep] ** 2 / expected[keep])
    assert scipy.stats.chi2.sf(statistic, np.count_nonzero(keep) - 1) > 0.01 / 3
    phi = np.arctan2(np.array(direction.y), np.array(direction.x))
    assert scipy.stats.kstest(phi, scipy.stats.uniform(-np.pi, 2 * np.pi).cdf).pvalue > 0.01 / 3


@pytest.mark.parametrize("g", [0.0, 0.5, -0.8])
def test_hg_sample_returns_its_density_and_hg_eval_integrates_to_one(g):
    u = np.random.default_rng(30).uniform(size=(2, 10_000))
    direction, pdf = hg_sample(g, mi.Vector3f(*AXIS), mi.Point2f(*[mi.Float(x.astype(np.float32)) for x in u]))
    cos_theta = np.array(dr.dot(direction, mi.Vector3f(*AXIS)))
    np.testing.assert_allclose(np.array(pdf), hg_eval(g, cos_theta.astype(np.float64)), rtol=1e-3)
    np.testing.assert_allclose(np.linalg.norm(np.stack([np.array(direction[a]) for a in range(3)]), axis=0), 1, atol=1e-6)
    # ∫ p dω = 2π ∫ p(μ) dμ, by Gauss–Legendre quadrature; the maximum bounds every value.
    mu, weights = np.polynomial.legendre.leggauss(400)
    assert 2 * math.pi * np.sum(weights * hg_eval(g, mu)) == pytest.approx(1.0, abs=1e-6)
    assert hg_max(g) == pytest.approx(np.max(hg_eval(g, np.linspace(-1, 1, 20001))), rel=1e-9)


@dataclasses.dataclass
class Flight:
    length: mi.Float     # path length since the last scattering
    scatters: mi.UInt32  # SCATTER events so far
    result: mi.Float     # length of the flight asked for
    faces: mi.UInt32     # FACE events during the flights


def flight_lengths(scene, count, which_flight, seed=0):
    """Path lengths of the ``which_flight``-th free flight (0: from the start) of rays from the centre."""
    medium = scene_medium(scene)
    rng = np.random.default_rng(seed)
    directions = rng.normal(size=(count, 3))
    directions /= np.linalg.norm(directions, axis=1)[:, None]

    def on_event(event, state, sampler):
        state.faces += mi.UInt32(event.kind == marcher.FACE)
        scatter = event.kind == marcher.SCATTER
        total = state.length + event.length
        done = scatter & (state.scatters == which_flight)
        state.result = dr.select(done, total, state.result)
        state.length = dr.select(scatter, 0.0, total)
        state.scatters += mi.UInt32(scatter)
        # A new uniform direction after each scattering.
        u = sampler.next_2d(scatter)
        new_direction = mi.warp.square_to_uniform_sphere(u)
        return state, new_direction, ~done

    sampler = mi.load_dict({"type": "independent"})
    sampler.seed(seed, count)
    d = mi.Vector3f(*[mi.Float(directions[:, a].astype(np.float32)) for a in range(3)])
    state = Flight(dr.zeros(mi.Float, count), dr.zeros(mi.UInt32, count), dr.full(mi.Float, -1.0, count),
                   dr.zeros(mi.UInt32, count))
    state, _ = marcher.march(scene, medium, dr.zeros(mi.Point3f, count), d, dr.full(mi.Bool, True, count),
                             sampler, on_event, state, report_faces=True)
    dr.eval(state)
    return state.result, int(dr.sum(state.faces)[0])


FLIGHT_MEDIA = {
    "constant": {"ior_type": "constant", "ior": 1.3},
    # Strongly varying layers 0.05 apart: each flight crosses many faces and
    # reflects totally at some of them.
    "layered": {"ior_values": np.random.default_rng(31).uniform(1.0, 1.6, 1200)},
}


@pytest.mark.parametrize("medium", sorted(FLIGHT_MEDIA))
@pytest.mark.parametrize("which_flight", [0, 1])
def test_free_flights_are_exponential_in_path_length(medium, which_flight):
    sigma_t = 1.5
    half = 30.0  # e^(-σt·30): no flight reaches the boundary among the samples
    scene = box_scene({"sigma_t": sigma_t, "albedo": 1.0, **FLIGHT_MEDIA[medium]}, [-half] * 3, [half] * 3)
    count = 400_000
    lengths, faces = flight_lengths(scene, count, which_flight)
    assert dr.all(lengths >= 0.0)  # every ray scattered
    if medium == "layered":
        assert faces > 2 * count

    def sample(u):
        return mi.Vector2f(lengths, 0.0)

    def pdf(x):
        return dr.select(x >= 0, sigma_t * dr.exp(-sigma_t * x), 0.0)

    test = ChiSquareTest(LineDomain([0.0, 14.0]), sample, pdf, sample_dim=1, sample_count=count, res=141)
    assert test.run(), test.messages
