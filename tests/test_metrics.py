"""nlvrl.metrics: known answers on synthetic images, and the Z-test's error
rates: it rejects biased images and falsely rejects unbiased ones at no more
than the stated family-wise rate."""
import math

import numpy as np
import pytest
from scipy import stats

import nlvrl  # noqa: F401  (variant set-up before mitsuba)
import mitsuba as mi

from nlvrl import metrics

SHAPE = (16, 16, 3)


def test_rmse_of_a_constant_offset():
    ref = np.random.default_rng(0).random(SHAPE)
    assert metrics.rmse(ref + 0.25, ref) == pytest.approx(0.25, rel=1e-12)
    assert metrics.rmse(ref, ref) == 0.0


def test_relative_mse_known_answer():
    ref = np.full(SHAPE, 2.0)
    img = ref + 1.0
    assert metrics.relative_mse(img, ref) == pytest.approx(1.0 / (4.0 + 1e-2), rel=1e-12)
    assert metrics.relative_mse(img, ref, epsilon=1.0) == pytest.approx(1.0 / 5.0, rel=1e-12)
    with pytest.raises(ValueError, match="epsilon"):
        metrics.relative_mse(img, ref, epsilon=0.0)


def test_mean_relative_bias_is_the_relative_error_of_the_mean():
    ref = np.random.default_rng(1).random(SHAPE) + 0.5
    noise = np.random.default_rng(2).standard_normal(SHAPE)
    noise -= noise.mean()  # zero-mean noise leaves the bias unchanged
    assert metrics.mean_relative_bias(1.1 * ref + 0.01 * noise, ref) == pytest.approx(0.1, rel=1e-9)
    with pytest.raises(ValueError, match="non-zero mean"):
        metrics.mean_relative_bias(ref, np.zeros(SHAPE))


def test_metrics_accept_mitsuba_tensors():
    ref = np.linspace(0.0, 1.0, 48, dtype=np.float32).reshape(4, 4, 3)
    img = mi.TensorXf(ref + np.float32(0.5))
    assert metrics.rmse(img, mi.TensorXf(ref)) == pytest.approx(0.5, rel=1e-6)


def test_mismatched_shapes_and_nan_are_refused():
    with pytest.raises(ValueError, match=r"\(4, 4, 3\).*\(4, 4, 1\)"):
        metrics.rmse(np.zeros((4, 4, 3)), np.zeros((4, 4, 1)))
    bad = np.zeros((4, 4, 3))
    bad[1, 2, 0] = np.nan
    with pytest.raises(ValueError, match="1 NaN"):
        metrics.relative_mse(bad, np.zeros((4, 4, 3)))
    with pytest.raises(ValueError, match="img_variance"):
        metrics.z_test(np.zeros(SHAPE), np.ones((4, 4)), np.zeros(SHAPE), np.ones(SHAPE), 8, 8)
    with pytest.raises(ValueError, match="ref_mean"):
        metrics.z_test(np.zeros(SHAPE), np.ones(SHAPE), bad, np.ones(SHAPE), 8, 8)
    with pytest.raises(ValueError, match="n_ref"):
        metrics.z_test(np.zeros(SHAPE), np.ones(SHAPE), np.zeros(SHAPE), np.ones(SHAPE), 8, 0)


def test_z_statistic_p_value_and_sidak_level():
    result = metrics.z_test(np.array([1.3]), np.array([4.0]), np.array([1.0]), np.array([9.0]),
                            n_img=100, n_ref=900, significance=0.05)
    z = 0.3 / math.sqrt(4.0 / 100 + 9.0 / 900)
    assert result.z[0] == pytest.approx(z, rel=1e-12)
    assert result.p_values[0] == pytest.approx(2 * stats.norm.sf(z), rel=1e-9)
    many = metrics.z_test(*(np.zeros(SHAPE),) * 4, n_img=1, n_ref=1, significance=0.05)
    assert many.n_tests == 768
    assert many.alpha == pytest.approx(1 - 0.95 ** (1 / 768), rel=1e-9)
    assert many.passed and many.rejected_count == 0  # equal means, zero variance


def test_exact_reference_with_infinite_sample_count():
    result = metrics.z_test(np.array([1.0]), np.array([1.0]), np.array([1.0]), np.array([5.0]),
                            n_img=4, n_ref=math.inf)
    assert result.z[0] == 0.0 and result.passed


def sampled_moments(rng, mean, spp, shape):
    """Mean and per-sample variance images from spp exponential samples per
    value (skewed like rendering samples; mean = standard deviation = ``mean``)."""
    samples = rng.exponential(np.broadcast_to(mean, shape)[..., np.newaxis], size=shape + (spp,))
    return samples.mean(axis=-1), samples.var(axis=-1, ddof=1)


def test_z_test_rejects_a_few_biased_pixels():
    rng = np.random.default_rng(3)
    shape, spp = (16, 16, 1), 512
    truth = rng.uniform(0.5, 2.0, shape)
    img_mean, img_var = sampled_moments(rng, truth, spp, shape)
    ref_mean, ref_var = sampled_moments(rng, truth, 4 * spp, shape)
    # Shift three pixels by 8 standard errors of the difference.
    standard_error = np.sqrt(img_var / spp + ref_var / (4 * spp))
    biased = img_mean.copy()
    biased[[1, 7, 12], [2, 9, 15], 0] += 8 * standard_error[[1, 7, 12], [2, 9, 15], 0]
    assert metrics.z_test(img_mean, img_var, ref_mean, ref_var, spp, 4 * spp).passed
    result = metrics.z_test(biased, img_var, ref_mean, ref_var, spp, 4 * spp)
    assert not result.passed and result.rejected_count == 3
    assert set(zip(*np.nonzero(result.rejected[:, :, 0]))) == {(1, 2), (7, 9), (12, 15)}


def test_z_test_sees_a_small_global_bias_only_with_many_samples():
    rng = np.random.default_rng(4)
    truth = np.full(SHAPE, 1.0)
    # Per-sample standard deviation 1: a 1% bias is 10 standard errors at 10^6 spp, 0.1 at 100.
    for spp, detected in ((10**6, True), (100, False)):
        standard_error = 1.0 / math.sqrt(spp)
        img_mean = truth * 1.01 + standard_error * rng.standard_normal(SHAPE)
        ref_mean = truth + standard_error * rng.standard_normal(SHAPE)
        result = metrics.z_test(img_mean, np.ones(SHAPE), ref_mean, np.ones(SHAPE), spp, spp)
        assert result.passed is not detected


def false_rejection_bounds(trials, rate, tail=1e-6):
    """Counts outside [low, high] have probability < 2·tail under Binomial(trials, rate)."""
    return stats.binom.ppf(tail, trials, rate), stats.binom.isf(tail, trials, rate)


def test_z_test_false_rejection_rate_with_known_variances():
    # Normal means with the true variances: the test's error rate is exact.
    rng = np.random.default_rng(5)
    trials, significance, spp = 4000, 0.05, 64
    sigma = rng.uniform(0.1, 3.0, SHAPE)
    failures = 0
    for _ in range(trials):
        img_mean = 1.0 + sigma / math.sqrt(spp) * rng.standard_normal(SHAPE)
        ref_mean = 1.0 + sigma / math.sqrt(4 * spp) * rng.standard_normal(SHAPE)
        result = metrics.z_test(img_mean, sigma**2, ref_mean, sigma**2, spp, 4 * spp, significance)
        failures += not result.passed
    # 768 independent values: the family-wise rate is exactly the significance.
    low, high = false_rejection_bounds(trials, significance)
    assert low <= failures <= high, f"{failures} false rejections in {trials} trials"


def test_z_test_false_rejection_rate_with_estimated_variances():
    # Skewed samples and estimated variances, as from a renderer: the rate
    # must still not exceed the significance level (beyond binomial noise).
    rng = np.random.default_rng(6)
    trials, significance, spp, shape = 400, 0.1, 1000, (8, 8, 1)
    truth = rng.uniform(0.5, 2.0, shape)
    failures = 0
    for _ in range(trials):
        img_mean, img_var = sampled_moments(rng, truth, spp, shape)
        ref_mean, ref_var = sampled_moments(rng, truth, spp, shape)
        failures += not metrics.z_test(img_mean, img_var, ref_mean, ref_var, spp, spp, significance).passed
    _, high = false_rejection_bounds(trials, significance)
    assert failures <= high, f"{failures} false rejections in {trials} trials"
