"""The furnace (``scenes.furnace``): a closed cube whose walls emit Le inwards
and reflect nothing, filled with a medium of albedo 1. nlvrl conserves plain radiance
along curved rays, so the exact image is Le in every pixel at every
scattering order, with or without an index gradient: each integrator's image
mean must converge to Le.

Statistics
----------
K renders per integrator and index field, render k with photon-pass seed k
(``seed``) and render seed k, so the K image means are independent draws of
the estimator's image mean whatever its (spatially correlated, heavy-tailed)
per-pixel noise is. Their average is tested against the exact Le by a
one-sample, two-sided Student t-test (K − 1 degrees of freedom) at a
family-wise level of 1% split evenly (Bonferroni) over the six mean tests of
this file, and each test also bounds the standard error of the average, so
that it resolves a bias of a few standard errors (stated per test): without
the bound a noisy estimator would pass anything.

Photon methods in the furnace
-----------------------------
- There is no specular surface, so no light path is a caustic: the default
  ``caustic_photons`` would trace 2^20 emissions, store nothing and refuse
  the scene. The walls are black, so surface photons (``global_photons``)
  would only ever be gathered at surfaces that reflect nothing. Both are 0.
- ``volume_radius`` is 0.02 of the scene diagonal (0.069), four times the
  default. At constant index the furnace's photon density is uniform (σt
  times a uniform fluence), so the beam estimate has no bias inside the
  cube; only where a camera ray meets a wall obliquely does its cylinder
  leave the medium (measured −1.3% with the camera moved to y = ±0.8, whose
  outer rays meet the floor or ceiling obliquely; below noise for this
  camera). The default radius leaves the few photons within r of
  the camera, which every camera ray of the image gathers, to dominate the
  spread of the image means (twice the spread, skewed).

The camera is at mid-height, where the index gradient's first-order effect
on the photon methods cancels. Photons are traced forward with the same
Snell steps, which conserve étendue (n² dA dω) rather than plain radiance,
and with the camera moved to y = −0.8 (+0.8) ``nlvrl_vpm``'s gradient image
mean measured 0.958 ± 0.004 (1.014 ± 0.004) of Le, against 0.987 ± 0.004 at
constant index at both heights and ``nlvrl_volpath``'s 1.0000 ± 0.0003:
this scene does not test that difference.
"""
import math

import numpy as np
import pytest
from scipy import stats

import nlvrl  # noqa: F401  (variant and LLVM set-up before mitsuba)
import mitsuba as mi

from nlvrl import scenes
from nlvrl.media.nonlinear import NonlinearMedium, scene_medium

LE = 1.5              # the walls' radiance: not 1, so that a lost normalisation shows
SIGNIFICANCE = 0.01   # family-wise, over the six mean tests below
MEAN_TESTS = 6
PHOTONS = dict(caustic_photons=0, global_photons=0, volume_radius=0.02)  # see the module docstring
VRL = dict(type="nlvrl_vrl", vrl_count=2000, lightcut="none", **PHOTONS)
VRL_RENDERS = 16
MAX_NOISE_RATIO = 1.5


def furnace(nonlinear):
    return mi.load_dict(scenes.furnace(nonlinear=nonlinear, radiance=LE))


def render(scene, props, spp, seed):
    """One render as float64 numpy; ``seed`` is both the photon-pass and the render seed."""
    if props["type"] != "nlvrl_volpath":
        props = {**props, "seed": seed}
    image = np.array(mi.render(scene, integrator=mi.load_dict(props), spp=spp, seed=seed), np.float64)
    assert np.all(np.isfinite(image))
    return image


def check_mean_is_le(means, max_relative_error, label):
    """The t-test of the module docstring on the K image means, and the bound on their standard error."""
    means = np.asarray(means, np.float64)
    error = means.std(ddof=1) / math.sqrt(len(means))
    result = stats.ttest_1samp(means, LE)
    summary = (f"{label}: mean of {len(means)} image means {means.mean():.5f} ± {error:.5f} "
               f"(relative {means.mean() / LE - 1:+.4f} ± {error / LE:.4f}) vs Le = {LE}, "
               f"t = {result.statistic:.2f}, p = {result.pvalue:.3g}")
    print(summary)
    assert result.pvalue > SIGNIFICANCE / MEAN_TESTS, summary
    assert error < max_relative_error * LE, summary


# ---------------------------------------------------------------------------
# the builder
# ---------------------------------------------------------------------------

@pytest.mark.parametrize("radiance", [0.0, -1.0, float("nan"), float("inf")])
def test_bad_radiance_is_refused_naming_it(radiance):
    with pytest.raises(ValueError, match="radiance"):
        scenes.furnace(radiance=radiance)


@pytest.mark.parametrize("nonlinear", [True, False])
def test_the_camera_and_the_walls_are_in_one_non_absorbing_medium(nonlinear):
    scene = mi.load_dict(scenes.build("furnace", nonlinear=nonlinear, medium={"sigma_t": 0.5}))
    medium = scene_medium(scene)
    assert isinstance(medium, NonlinearMedium)
    assert scene.sensors()[0].get_medium() is medium
    assert medium.albedo == 1.0 and medium.sigma_t == 0.5
    assert medium.field.is_constant != nonlinear
    assert len(scene.emitters()) == 1


# ---------------------------------------------------------------------------
# every integrator converges to Le
# ---------------------------------------------------------------------------

@pytest.mark.parametrize("nonlinear", [True, False], ids=["gradient", "constant"])
def test_volpath_image_mean_is_le(nonlinear):
    """K = 8 renders at 64 spp. With albedo 1 and black walls a path's weight is 1 until
    Russian roulette, so the estimate is nearly exact: the test resolves a bias of 0.1%."""
    scene = furnace(nonlinear)
    means = [render(scene, {"type": "nlvrl_volpath"}, 64, k).mean() for k in range(8)]
    check_mean_is_le(means, 0.001, f"nlvrl_volpath, {'gradient' if nonlinear else 'constant'} index")


@pytest.mark.slow
@pytest.mark.parametrize("nonlinear", [True, False], ids=["gradient", "constant"])
def test_vpm_image_mean_is_le(nonlinear):
    """K = 24 renders, 100k volume photons, 4 spp: standard error ~0.4% of Le, so the test
    resolves a bias of ~2% (at most ~3% under the bound)."""
    scene = furnace(nonlinear)
    means = [render(scene, {"type": "nlvrl_vpm", **PHOTONS}, 4, k).mean() for k in range(24)]
    check_mean_is_le(means, 0.008, f"nlvrl_vpm, {'gradient' if nonlinear else 'constant'} index")


class Renders(dict):
    """{nonlinear: {component: images}}, with a short repr for pytest's failure reports."""

    def __repr__(self):
        return f"<nlvrl_vrl furnace renders: {VRL_RENDERS} per index field>"


@pytest.fixture(scope="module")
def vrl_renders():
    """{nonlinear: {component: images (K, H, W, 3)}} for K photon/render seeds, 4 spp, 2000 VRLs.

    The components are rendered apart (``multiple``: the VRLs; ``single`` and ``surface``: the
    photons and the directly seen walls, the same code as ``nlvrl_vpm``) so that the noise test
    sees the VRLs' noise alone; their sum is ``all`` (checked for render 0)."""
    result = Renders()
    for nonlinear in (True, False):
        scene = furnace(nonlinear)
        images = {c: np.array([render(scene, {**VRL, "components": c}, 4, k) for k in range(VRL_RENDERS)])
                  for c in ("multiple", "single", "surface")}
        images["all"] = images["multiple"] + images["single"] + images["surface"]
        np.testing.assert_allclose(render(scene, {**VRL, "components": "all"}, 4, 0), images["all"][0],
                                   rtol=1e-4, atol=1e-6)
        result[nonlinear] = images
    return result


@pytest.mark.slow
@pytest.mark.parametrize("nonlinear", [True, False], ids=["gradient", "constant"])
def test_vrl_image_mean_is_le(vrl_renders, nonlinear):
    """K = 16 renders of all components: standard error ~0.55% of Le in both cases, so the
    test resolves a bias of ~2.5% (~6% under the bound). VRLs that broke at every index face
    (before photon-path chords) made the gradient case's error ~2%."""
    means = vrl_renders[nonlinear]["all"].mean(axis=(1, 2, 3))
    check_mean_is_le(means, 0.015, f"nlvrl_vrl, {'gradient' if nonlinear else 'constant'} index")


@pytest.mark.slow
def test_vrl_noise_with_gradient_matches_constant_index(vrl_renders):
    """The VRL estimate (``components='multiple'``: in the furnace's black-walled box, light
    that VRLs carry and nothing else) must be about as noisy with the index gradient as at
    constant index: the per-pixel relative spread over the K seeds (standard deviation over
    mean), its median over the pixels (robust to the rare spikes of VRLs passing near a camera
    ray), at most 1.5× the constant-index one. VRLs that break at every index face (64 here)
    are many short VRLs instead of a few long ones: so built (before photon-path chords) the
    gradient case measured 3.9× the constant one, as chords 1.0×. The photon-estimated single
    scattering and the walls seen directly are left out: they are the same code in both cases
    and dilute the ratio (all components measured 1.5× with broken VRLs)."""
    def noise(images):
        return float(np.median(images.std(axis=0, ddof=1) / images.mean(axis=0)))

    gradient, constant = (noise(vrl_renders[nonlinear]["multiple"]) for nonlinear in (True, False))
    ratio = gradient / constant
    all_ratio = noise(vrl_renders[True]["all"]) / noise(vrl_renders[False]["all"])
    summary = (f"nlvrl_vrl multiple scattering, median per-pixel relative spread over {VRL_RENDERS} seeds: "
               f"gradient {gradient:.4f}, constant {constant:.4f}, ratio {ratio:.2f} (limit {MAX_NOISE_RATIO}; "
               f"all components, diluted by the photon and wall terms: ratio {all_ratio:.2f})")
    print(summary)
    assert ratio <= MAX_NOISE_RATIO, summary
