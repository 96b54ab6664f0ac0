"""Image error metrics and the statistical test every nlvrl comparison uses.

All functions take numpy arrays or Dr.Jit/Mitsuba tensors (``mi.TensorXf``)
of equal shape, compute in float64, and refuse NaN/Inf (ValueError): a
non-finite pixel is a bug to report, not a number to average. Means are over
all values (pixels × channels).

- :func:`rmse`, :func:`relative_mse`, :func:`mean_relative_bias`: error of an
  image against a reference;
- :func:`error_top1_share`: how much of that error a few pixels carry;
- :func:`z_test`: is an estimator's image consistent with a reference, given
  both images' per-sample variances? (Two-sample Z-test per value with a
  Šidák-corrected level, as in Mitsuba's rendering regression tests.)
"""
import dataclasses
import math

import numpy as np
from scipy import special

from nlvrl.luminance import LUMINANCE


def _values(array, name):
    """An argument as a finite float64 numpy array (owned copy)."""
    values = np.array(array, dtype=np.float64, copy=True)
    bad = int(np.count_nonzero(~np.isfinite(values)))
    if bad:
        raise ValueError(f"nlvrl.metrics: {name} holds {bad} NaN or Inf values of {values.size}")
    return values


def _pair(img, ref, img_name="img", ref_name="ref"):
    img, ref = _values(img, img_name), _values(ref, ref_name)
    if img.shape != ref.shape:
        raise ValueError(f"nlvrl.metrics: {img_name} has shape {img.shape} but {ref_name} has "
                         f"shape {ref.shape}; they must match")
    if img.size == 0:
        raise ValueError("nlvrl.metrics: empty images")
    return img, ref


def rmse(img, ref):
    """Root-mean-square error sqrt(mean((img − ref)²)) over all values.

    Parameters
    ----------
    img, ref : array-like of equal shape
        The image and its reference.
    """
    img, ref = _pair(img, ref)
    return float(np.sqrt(np.mean((img - ref) ** 2)))


def relative_mse(img, ref, epsilon=1e-2):
    """Relative MSE mean((img − ref)² / (ref² + ε)) (Rousselle et al. 2011;
    the form Mitsuba's tutorials use); ε keeps dark pixels from dominating.

    Parameters
    ----------
    img, ref : array-like of equal shape
        The image and its reference.
    epsilon : float
        Positive regulariser added to ref² (default 1e-2).
    """
    if not epsilon > 0:
        raise ValueError(f"nlvrl.metrics: epsilon must be positive, got {epsilon}")
    img, ref = _pair(img, ref)
    return float(np.mean((img - ref) ** 2 / (ref ** 2 + epsilon)))


def mean_relative_bias(img, ref):
    """Relative bias of the image mean: (mean(img) − mean(ref)) / mean(ref).

    Means are over all values, so the result says how much brighter (> 0) or
    darker (< 0) the whole image is; per-pixel noise averages out.

    Parameters
    ----------
    img, ref : array-like of equal shape
        The image and its reference; mean(ref) must not be zero.
    """
    img, ref = _pair(img, ref)
    ref_mean = np.mean(ref)
    if ref_mean == 0:
        raise ValueError("nlvrl.metrics: mean_relative_bias needs a reference with non-zero mean")
    return float(np.mean(img - ref) / ref_mean)


def error_top1_share(img, ref):
    """Share of the squared luminance error carried by the worst 1% of pixels.

    About 0.05–0.1 for Gaussian-like noise; near 1 when a few singular pixels
    (VRL singularities, lone photons) carry the error; 0 for equal images.

    Parameters
    ----------
    img, ref : array-like of equal shape H×W×C
        The image and its reference: grey (C = 1) or RGB in the first three channels.
    """
    img, ref = _pair(img, ref)
    squared = np.sort((_pixel_luminance(img) - _pixel_luminance(ref)).ravel() ** 2)[::-1]
    total = squared.sum()
    if total == 0:
        return 0.0
    worst = max(1, int(math.ceil(0.01 * squared.size)))
    return float(squared[:worst].sum() / total)


def _pixel_luminance(image):
    return image[:, :, 0] if image.shape[2] == 1 else image[:, :, :3] @ LUMINANCE


@dataclasses.dataclass(frozen=True)
class ZTestResult:
    """Outcome of :func:`z_test`; arrays have the images' shape.

    Attributes
    ----------
    z : numpy.ndarray
        Z statistic per value, (img_mean − ref_mean) / standard error.
    p_values : numpy.ndarray
        Two-sided p-value per value, P(|N(0,1)| ≥ |z|).
    rejected : numpy.ndarray of bool
        Values whose p-value is below ``alpha``.
    significance : float
        The family-wise level asked for.
    alpha : float
        The Šidák-corrected level per value, 1 − (1 − significance)^(1/n_tests).
    n_tests : int
        Number of values tested (pixels × channels).
    """
    z: np.ndarray
    p_values: np.ndarray
    rejected: np.ndarray
    significance: float
    alpha: float
    n_tests: int

    @property
    def rejected_count(self):
        """Number of rejected values."""
        return int(np.count_nonzero(self.rejected))

    @property
    def passed(self):
        """True when no value is rejected: the images are consistent."""
        return self.rejected_count == 0

    @property
    def min_p_value(self):
        return float(np.min(self.p_values))

    def __str__(self):
        verdict = "passed" if self.passed else "FAILED"
        return (f"Z-test {verdict}: {self.rejected_count} of {self.n_tests} values rejected at "
                f"per-value level {self.alpha:.3g} (family-wise {self.significance}); "
                f"min p-value {self.min_p_value:.3g}")


def z_test(img_mean, img_variance, ref_mean, ref_variance, n_img, n_ref, significance=0.01,
           min_variance=0.0):
    """Two-sample Z-test per pixel and channel with a Šidák correction.

    The null hypothesis is that both images estimate the same expectation.
    Each value's statistic is z = (m_img − m_ref) / sqrt(v_img/n_img +
    v_ref/n_ref), with v the variance of one sample (the ``moment``
    integrator's m2 − m1²) and n the number of samples averaged (spp). Each
    value is rejected when its two-sided p-value is below
    α = 1 − (1 − significance)^(1/n_tests), so that an unbiased image fails
    the whole test with probability at most ``significance`` (Šidák's
    inequality holds for two-sided tests of jointly normal statistics, so
    correlated channels keep the bound). Mitsuba's
    ``RenderingRegressionTest`` corrects for the pixel count only and passes
    when 97.5% of pixels pass; here every value counts and one rejection
    fails, so the family-wise rate is the stated one.

    The normal approximation needs sample counts large enough for the means
    to be normal and the variances well estimated (hundreds of samples at the
    small corrected levels; fewer inflate the false-rejection rate).

    Parameters
    ----------
    img_mean, img_variance : array-like
        The tested image and its per-sample variance.
    ref_mean, ref_variance : array-like
        The reference and its per-sample variance (zeros for an exact
        reference).
    n_img, n_ref : int, float or array-like
        Samples per value behind each mean (positive; ``math.inf`` for an
        exact reference); arrays must broadcast to the images' shape.
    significance : float
        Family-wise significance level in (0, 1), default 0.01.
    min_variance : float
        Floor for both per-sample variances, as Mitsuba clamps the reference's
        to 1e-4: values whose variance is zero in both images otherwise fail
        on float round-off in their means.

    Returns a :class:`ZTestResult`. Raises ValueError for mismatched shapes,
    NaN/Inf, negative variances, non-positive counts or a bad significance.
    """
    if not 0 < significance < 1:
        raise ValueError(f"nlvrl.metrics: significance must be in (0, 1), got {significance}")
    if not min_variance >= 0:
        raise ValueError(f"nlvrl.metrics: min_variance must be >= 0, got {min_variance}")
    img_mean, ref_mean = _pair(img_mean, ref_mean, "img_mean", "ref_mean")
    img_variance, _ = _pair(img_variance, img_mean, "img_variance", "img_mean")
    ref_variance, _ = _pair(ref_variance, img_mean, "ref_variance", "img_mean")
    for name, variance in (("img_variance", img_variance), ("ref_variance", ref_variance)):
        if np.any(variance < 0):
            raise ValueError(f"nlvrl.metrics: {name} has negative values")
    counts = []
    for name, n in (("n_img", n_img), ("n_ref", n_ref)):
        count = np.asarray(n, dtype=np.float64)
        if np.any(np.isnan(count)) or np.any(count <= 0):
            raise ValueError(f"nlvrl.metrics: {name} must be positive, got {n!r}")
        try:
            counts.append(np.broadcast_to(count, img_mean.shape))
        except ValueError:
            raise ValueError(f"nlvrl.metrics: {name} of shape {count.shape} does not broadcast to "
                             f"the images' shape {img_mean.shape}") from None
    n_img, n_ref = counts

    # Standard error of the difference of the two means.
    variance_of_difference = (np.maximum(img_variance, min_variance) / n_img
                              + np.maximum(ref_variance, min_variance) / n_ref)
    difference = img_mean - ref_mean
    with np.errstate(divide="ignore", invalid="ignore"):
        z = difference / np.sqrt(variance_of_difference)
    # Zero standard error: equal means are consistent, different ones are not.
    z = np.where(variance_of_difference > 0, z, np.where(difference == 0, 0.0, np.inf))
    p_values = special.erfc(np.abs(z) / math.sqrt(2.0))

    n_tests = img_mean.size
    # 1 − (1 − s)^(1/N) without the cancellation of the direct form at large N.
    alpha = -math.expm1(math.log1p(-significance) / n_tests)
    return ZTestResult(z=z, p_values=p_values, rejected=p_values < alpha, significance=significance,
                       alpha=alpha, n_tests=n_tests)
