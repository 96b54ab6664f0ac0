"""Lightcuts at the render level: ``nlvrl_vrl`` with ``lightcut='deterministic'``
and ``'stochastic'`` against the brute-force sum over all VRLs (``'none'``).

Scene: the laser tank at 16×16, 4 spp, straight camera rays, 4000 VRLs
(chords of the default ``chord_tolerance``), multiple scattering. One photon pass (``seed`` 2) for
every render: the VRLs are identical, and in the same (sorted) order, so with
the same render seed a lightcut render and the brute-force render trace the
same camera rays and give every (query, VRL) pair the same random numbers. A
stochastic lightcut's leaf then contributes exactly the term the brute-force
sum has for that VRL, and the paired difference D = lightcut − brute force of
two such renders holds only what the lightcut changes. Its expectation over
render seeds is the lightcut's bias; its spread over seeds, the noise the
lightcut adds. Deterministic lightcuts' leaves are pieces of the VRLs
(``tree_piece_fraction``), each with numbers of its own: their D also holds
the pieces' sampling noise, which has expectation 0 (the pieces add up to
their VRL) and widens the standard error the test allows for.

Deterministic lightcuts promise, per query, that every cluster they
approximate has an error bound below ε = ``error_threshold`` times the
query's estimate (unless the cut reaches ``max_cut``). Cluster errors of both
signs largely cancel, so in practice a query's error stays below ε of its
value (Walter et al. 2005); a pixel is a sum of queries, so the same relative
bound holds per pixel. The test therefore asks per pixel: is E[D] within
ε · E[brute force]? Over K render seeds, the mean D̄ and its standard error
s_D/√K estimate E[D]; a pixel fails when (|D̄| − ε·B̄)/(s_D/√K) exceeds the
one-sided Student-t quantile for K − 1 degrees of freedom at the level
1% / pixels (Bonferroni): the sampling noise of the leaf estimates (the
representatives' one-sample estimates stand for whole clusters) is the only
slack beyond ε.

Stochastic lightcuts are unbiased with respect to the brute-force sum given
the pair numbers, so E[D] = 0 exactly: a one-sample t-test per image quadrant
of D̄ against 0, Bonferroni over quadrants and ``max_leaves`` values.
"""
import numpy as np
import pytest
from scipy import stats

import nlvrl  # noqa: F401  (variant and LLVM set-up before mitsuba)
import mitsuba as mi

from nlvrl import scenes

SIGNIFICANCE = 0.01
SPP = 4
# The beams' light is the same in a lightcut render and the brute-force one (same photon pass,
# same camera rays), so D holds none of it: the VRL set's own indirect beams are enough, and
# spare each of the many renders' photon passes the ~20x emissions of a budget of their own.
BASE = dict(type="nlvrl_vrl", components="multiple", vrl_count=4000, indirect_beam_count=0,
            camera_rays="linear", seed=2)
ERROR_THRESHOLD = 0.02
DETERMINISTIC_RENDERS = 16
STOCHASTIC_RENDERS = 16
MAX_LEAVES = (1, 4, 16)


@pytest.fixture(scope="module")
def scene():
    return mi.load_dict(scenes.laser(resolution=(16, 16)))


def green(scene, render_seed, **props):
    """The green channel (the laser is green) of one render, and the integrator's record."""
    integrator = mi.load_dict({**BASE, **props})
    image = np.array(mi.render(scene, integrator=integrator, spp=SPP, seed=render_seed), np.float64)[..., 1]
    return image, integrator.record


@pytest.fixture(scope="module")
def brute_force(scene):
    """Brute-force renders for render seeds 0 … K − 1 (K the largest number the tests use)."""
    renders = [green(scene, k) for k in range(max(DETERMINISTIC_RENDERS, STOCHASTIC_RENDERS))]
    return np.array([image for image, _ in renders]), renders[0][1]


def quadrants(images):
    """(K, 4) means of the image quadrants from (K, H, W)."""
    k, h, w = images.shape
    return images.reshape(k, 2, h // 2, 2, w // 2).mean(axis=(2, 4)).reshape(k, 4)


def promise_excess(images, reference, threshold=ERROR_THRESHOLD):
    """Per pixel, by how many standard errors |E[D]| exceeds ``threshold`` · E[brute force]
    (module docstring), the one-sided critical value, and the paired differences D."""
    difference = images - reference
    renders = len(difference)
    mean, error = difference.mean(axis=0), difference.std(axis=0, ddof=1) / np.sqrt(renders)
    excess = (np.abs(mean) - threshold * reference.mean(axis=0)) / np.maximum(error, 1e-30)
    return excess, stats.t.isf(SIGNIFICANCE / mean.size, renders - 1), difference


def deterministic(scene, threshold, max_cut=2048):
    """K deterministic-lightcut renders (render seeds 0 … K − 1), by default with uncut-short
    cuts, and a record."""
    renders = [green(scene, k, lightcut="deterministic", error_threshold=threshold, max_cut=max_cut)
               for k in range(DETERMINISTIC_RENDERS)]
    return np.array([image for image, _ in renders]), renders[0][1]


@pytest.mark.slow
def test_deterministic_lightcut_matches_brute_force_per_pixel(scene, brute_force):
    """Per pixel, E[lightcut − brute force] within ε·E[brute force] up to the sampling noise
    (module docstring), K = 16 render pairs, with ``max_cut`` large enough that no cut is cut
    short; and far fewer pair evaluations than brute force."""
    reference, brute_record = brute_force
    images, record = deterministic(scene, ERROR_THRESHOLD)
    assert record["cut_limit_fraction"] == 0
    assert record["queries"] == brute_record["queries"]
    # Measured 0.13 of brute force: VRLs are whole chords of photon flights here (the
    # tank's 16-pixel footprint is wide), so clusters are long boxes and cuts larger.
    assert record["pair_evaluations"] < brute_record["pair_evaluations"] / 5
    excess, critical, difference = promise_excess(images, reference[:DETERMINISTIC_RENDERS])
    assert np.all(excess < critical), (excess.max(), critical)
    # The image as a whole is within ε as well.
    assert abs(difference.mean()) < ERROR_THRESHOLD * reference.mean()


@pytest.mark.slow
def test_the_per_pixel_test_sees_lightcuts_that_break_their_promise(scene, brute_force):
    """Lightcuts stopped at 128 nodes (every cut ends before its bounds are below ε; pixel
    errors up to ~36% of the mean) fail the ε = 0.02 test above by standard errors to spare
    (measured excess 10.7 against the critical 5.4, the leaves VRL pieces): that test could fail. (A looser ε alone
    barely changes these cuts: with VRLs as whole flights most of a cut is leaves; ε = 1
    measured an excess of only 4.9.)"""
    images, record = deterministic(scene, ERROR_THRESHOLD, max_cut=128)
    assert record["cut_limit_fraction"] > 0.95
    excess, critical, _ = promise_excess(images, brute_force[0][:DETERMINISTIC_RENDERS])
    assert excess.max() > critical


@pytest.fixture(scope="module")
def stochastic(scene):
    """{max_leaves: (renders (K, H, W), record)} of stochastic lightcuts, render seeds 0 … K − 1."""
    result = {}
    for leaves in MAX_LEAVES:
        renders = [green(scene, k, lightcut="stochastic", max_leaves=leaves) for k in range(STOCHASTIC_RENDERS)]
        result[leaves] = np.array([image for image, _ in renders]), renders[0][1]
    return result


@pytest.mark.slow
def test_stochastic_lightcut_is_unbiased(brute_force, stochastic):
    """One-sample t-test of the paired difference's quadrant means against 0 (module docstring),
    K = 16 render seeds, Bonferroni over 4 quadrants × 3 ``max_leaves``; each test resolves a
    bias of ~20% of the quadrant's value (standard errors below 6%)."""
    reference = quadrants(brute_force[0][:STOCHASTIC_RENDERS])
    tests = len(MAX_LEAVES) * reference.shape[1]
    critical = stats.t.isf(SIGNIFICANCE / (2 * tests), STOCHASTIC_RENDERS - 1)
    for leaves, (images, record) in stochastic.items():
        difference = quadrants(images) - reference
        error = difference.std(axis=0, ddof=1) / np.sqrt(STOCHASTIC_RENDERS)
        t = difference.mean(axis=0) / error
        assert np.all(np.abs(t) < critical), (leaves, t, critical)
        assert np.all(error < 0.06 * reference.mean(axis=0)), (leaves, error / reference.mean(axis=0))
        assert record["pair_evaluations"] == leaves * record["queries"]


@pytest.mark.slow
def test_stochastic_noise_falls_with_max_leaves(brute_force, stochastic):
    """The noise the stochastic choice adds falls with ``max_leaves``. Per pixel, the noise is
    the standard deviation over render seeds of the paired difference relative to the
    brute-force value; its median over the pixels (the mean is ruled by a few pixels' rare
    spikes) measured 0.47, 0.27 and 0.18 for 1, 4 and 16 leaves (VRLs as chords of whole
    flights; with the thesis's 50-unit VRLs it was 0.48, 0.36 and 0.12). Each quadrupling of
    the leaves must cut it by at least 15%."""
    reference = brute_force[0][:STOCHASTIC_RENDERS]
    lit = reference.mean(axis=0) > 0
    noise = [np.median((stochastic[leaves][0] - reference).std(axis=0, ddof=1)[lit] / reference.mean(axis=0)[lit])
             for leaves in MAX_LEAVES]
    assert noise[0] > 1.15 * noise[1] and noise[1] > 1.15 * noise[2] > 0, noise
