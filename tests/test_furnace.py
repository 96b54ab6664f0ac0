"""The furnace (``scenes.furnace``): a closed box filled with a medium of albedo 1,
whose floor and ceiling emit Le and whose side walls are perfect mirrors. The
exact image is known under both radiance models (:mod:`nlvrl.media.radiance`):
- ``basic``: L = Le·n(camera)²/n_e² in every pixel (n_e = 1.1, the index at
  the emitting walls, so that the light's index weight is not 1 either);
- ``plain``: L = Le.
Each integrator is tested under both models, with one field of each type
(constant, layered, grid, smooth).

Statistics
----------
- **Renders.** K renders per integrator, field and model. Render k uses
  photon-pass seed k (``seed``) and render seed k, so the K image means are
  independent draws of the estimator's image mean, whatever its spatially
  correlated, heavy-tailed per-pixel noise is.
- **Mean test.** The average of the K means is tested against the exact
  answer by a one-sample, two-sided Student t-test (K − 1 degrees of
  freedom). The family-wise level is 1%, split evenly (Bonferroni) over the
  file's MEAN_TESTS mean tests.
- **Resolution bound.** Each test also bounds the standard error of the
  average, so that it resolves a bias of a few standard errors (stated per
  integrator). Without the bound, a noisy estimator would pass anything.
- **Power check.** Against a wrong exponent, Le·(n/n_e)¹ instead of n², the
  same t-test must fail at the 1% level, for every integrator.
- **The photon methods under ``plain``.** In this scene the two models differ
  by constant factors. Under ``plain`` the photons carry w = n_e², and under
  ``basic`` the camera carries w = n(camera)². With the same seeds the two
  images must agree to float rounding once scaled. So those methods are
  tested statistically under ``basic``, and under ``plain`` by that identity.

Photon methods in the furnace
-----------------------------
- **Maps left out.** There is no diffuse surface that reflects anything (the
  emitting walls are black), so the surface maps are left out:
  ``caustic_photons`` and ``global_photons`` are 0.
- **Photon path length.** The defaults: paths end by Russian roulette
  (from the 32nd vertex), not at a cap. Nothing is absorbed, and light above the
  critical angle is trapped by total internal reflection in the high index of
  the middle. So photon paths are long: at a cap of 32 vertices the VPM image
  was 2.6% dark.
- **Radius.** ``volume_radius`` is 0.03 of the scene diagonal. Near a mirror
  the beam estimate's cylinder reaches past it, where there are no photons:
  a bias below this file's resolution.
"""
import math

import numpy as np
import pytest
from scipy import stats

import nlvrl  # noqa: F401  (variant and LLVM set-up before mitsuba)
import mitsuba as mi

from nlvrl import scenes
from nlvrl.integrators.photons import DEPTH_CAP, trace_vertices
from nlvrl.media.nonlinear import NonlinearMedium, scene_medium

LE = 1.5              # the walls' radiance: not 1, so that a lost normalisation shows
SIGNIFICANCE = 0.01   # family-wise, over the mean tests below
Z_MAX = 4.0           # the flux balance's z-tests (two-sided p ≈ 6e-5 each)
FIELDS = scenes.FURNACE_FIELDS
MODELS = ("basic", "plain")
# volpath under both models, VPM and VRL under basic; in this furnace and in
# tests/test_furnace_in_vacuum.py, which shares the family-wise level; and the
# TIR trap's three (VPM, VRL, the light tracer)
MEAN_TESTS = 2 * len(FIELDS) * (len(MODELS) + 2) + 3
PHOTONS = dict(caustic_photons=0, global_photons=0, volume_photons=30_000, volume_radius=0.03)
VPM = dict(type="nlvrl_vpm", **PHOTONS)
# Furnace paths are long (12 VRLs an emission): 2000 VRLs come from some 170 emissions, and their
# beams carry single scattering and the light from the mirrors. The mean tests take four times as many.
VRL = dict(type="nlvrl_vrl", vrl_count=2000, lightcut="none", **PHOTONS)
VRL_MEANS = {**VRL, "vrl_count": 8000}
VRL_MEAN_RENDERS = 10
VRL_NOISE_RENDERS = 6
MAX_NOISE_RATIO = 1.5
LOOSEST_VRL_TOLERANCE = 4.0
CONNECTIONS_ALONE = dict(components="multiple", single_scattering="photons", volume_photons=0)


def furnace(field, model, resolution=(8, 8)):
    return mi.load_dict(scenes.furnace(field=field, wall_radiance=LE, resolution=resolution,
                                       medium={"radiance": model}))


def camera_index(scene):
    return float(scene_medium(scene).field.index_at(mi.Point3f(*scenes.FURNACE_CAMERA))[0])


def exact(scene, model, exponent=2.0):
    """The exact image value; ``exponent`` other than 2 gives the wrong answers of the power check.
    At constant index the walls have the camera's index, so L = Le in both models."""
    if model == "plain" or scene_medium(scene).field.is_constant:
        return LE
    return LE * (camera_index(scene) / scenes.FURNACE_WALL_INDEX) ** exponent


def render(scene, props, spp, seed):
    """One render as float64 numpy; ``seed`` is both the photon-pass and the render seed."""
    if props["type"] != "nlvrl_volpath":
        props = {**props, "seed": seed}
    image = np.array(mi.render(scene, integrator=mi.load_dict(props), spp=spp, seed=seed), np.float64)
    assert np.all(np.isfinite(image))
    return image


def t_test(means, expected, alternative="two-sided"):
    means = np.asarray(means, np.float64)
    error = means.std(ddof=1) / math.sqrt(len(means))
    return stats.ttest_1samp(means, expected, alternative=alternative), error


def check_mean(means, expected, max_relative_error, label):
    """The t-test of the module docstring on the K image means, and the bound on their standard error."""
    result, error = t_test(means, expected)
    mean = float(np.mean(means))
    summary = (f"{label}: mean of {len(means)} image means {mean:.5f} ± {error:.5f} "
               f"(relative {mean / expected - 1:+.4f} ± {error / expected:.4f}) vs exact {expected:.5f}, "
               f"t = {result.statistic:.2f}, p = {result.pvalue:.3g}")
    print(summary)
    assert result.pvalue > SIGNIFICANCE / MEAN_TESTS, summary
    assert error < max_relative_error * expected, summary


def check_wrong_exponent_is_rejected(means, scene, label):
    """The power check: the same test rejects L = Le·(n/n_e)¹."""
    wrong = exact(scene, "basic", exponent=1.0)
    result, _ = t_test(means, wrong)
    assert result.pvalue < SIGNIFICANCE, (
        f"{label}: the means {np.mean(means):.5f} do not reject the wrong answer {wrong:.5f} (p = {result.pvalue:.3g})")


# ---------------------------------------------------------------------------
# the builder
# ---------------------------------------------------------------------------

@pytest.mark.parametrize("radiance", [0.0, -1.0, float("nan"), float("inf")])
def test_bad_wall_radiance_is_refused_naming_it(radiance):
    with pytest.raises(ValueError, match="wall_radiance"):
        scenes.furnace(wall_radiance=radiance)


def test_an_unknown_field_is_refused_naming_the_known_ones():
    with pytest.raises(ValueError, match="field.*constant, layered, grid, smooth"):
        scenes.furnace(field="wavy")


@pytest.mark.parametrize("field", FIELDS)
def test_the_camera_and_the_walls_are_in_one_non_absorbing_medium(field):
    scene = mi.load_dict(scenes.build("furnace", field=field, medium={"sigma_t": 0.5}))
    medium = scene_medium(scene)
    assert isinstance(medium, NonlinearMedium) and medium.radiance == "basic"
    assert scene.sensors()[0].get_medium() is medium
    assert medium.albedo == 1.0 and medium.sigma_t == 0.5
    assert medium.field.is_constant == (field == "constant")
    assert len(scene.emitters()) == 2


@pytest.mark.parametrize("field", FIELDS[1:])
def test_the_emitting_walls_have_the_wall_index_and_the_camera_a_higher_one(field):
    """The precondition of the exact answer: n = n_e all over the floor and the ceiling."""
    medium = scene_medium(mi.load_dict(scenes.furnace(field=field)))
    grid = np.linspace(-0.999, 0.999, 9)
    x, z = (np.repeat(grid, 9), np.tile(grid, 9))
    for y in (-1.0, 1.0):
        wall = medium.field.index_at(mi.Point3f(x, np.full_like(x, y), z)).numpy()
        np.testing.assert_allclose(wall, scenes.FURNACE_WALL_INDEX, rtol=1e-4)  # float32 trilinear
    assert camera_index(mi.load_dict(scenes.furnace(field=field))) > 1.1 * scenes.FURNACE_WALL_INDEX


# ---------------------------------------------------------------------------
# every integrator converges to the exact answer, under both models
# ---------------------------------------------------------------------------

CASES = [(field, model) for field in FIELDS for model in MODELS]


def ids(case):
    return f"{case[0]}-{case[1]}"


@pytest.mark.parametrize("case", CASES, ids=ids)
def test_volpath_image_mean_is_exact(case):
    """K = 6 renders at 32 spp. With albedo 1, black emitting walls and lossless mirrors a
    path's weight is exact until Russian roulette, whose noise alone is left: the standard
    error is ~0.2% of the answer, and the test resolves a bias of ~1%."""
    field, model = case
    scene = furnace(field, model, resolution=(16, 16))
    means = [render(scene, {"type": "nlvrl_volpath"}, 32, k).mean() for k in range(6)]
    check_mean(means, exact(scene, model), 0.004, f"nlvrl_volpath, {field}, {model}")
    if field != "constant" and model == "basic":
        check_wrong_exponent_is_rejected(means, scene, "nlvrl_volpath")


PHOTON_METHODS = {"nlvrl_vpm": (VPM, (8, 8)), "nlvrl_vrl": (VRL, (16, 16))}


@pytest.mark.slow
@pytest.mark.parametrize("field", FIELDS)
def test_vpm_image_mean_is_exact(field):
    """K = 10 renders, 30k volume photons, 8×8 at 1 spp, under ``basic``: standard error ~1% of
    the answer, so the test resolves a bias of ~4%. (With K = 6 the estimated standard error
    came out at 0.6–1.55%, at the bound's edge.) The photon map makes the spread: in the
    smooth field 10 renders spread by 2.8% at 1 spp and at 4 spp, which took 2.4× the time."""
    scene = furnace(field, "basic")
    means = [render(scene, VPM, 1, k).mean() for k in range(10)]
    check_mean(means, exact(scene, "basic"), 0.015, f"nlvrl_vpm, {field}")
    if field != "constant":
        check_wrong_exponent_is_rejected(means, scene, "nlvrl_vpm")


@pytest.mark.slow
@pytest.mark.parametrize("field", FIELDS)
def test_vrl_image_mean_is_exact(field):
    """K = 10 renders of all components, 8000 VRLs, 4×4 at 1 spp, under ``basic``. One render's
    mean spreads by ~7% in the grid field (the photon pass: some 1000 emissions; the camera rays
    add little: in the smooth field 10 renders spread by 5.8% at 4×4 and 5.2% at 8×8, at a third
    of the time, and by 4.7% at 1 spp and 4.6% at 4 spp, at half the time), so the standard
    error is ~2% of the answer and the test resolves a bias of ~6%. (The first six seeds alone
    average +5% there; 24 other seeds gave 0.992 ± 0.012 of the answer.) VRL connections are straight.
    In the furnace's equilibrium, where basic radiance is uniform, a straight connection that
    carries basic radiance from the VRL point is exact. One that carried it from the camera
    point measured −3.3% (three fields, 12 renders each)."""
    scene = furnace(field, "basic", resolution=(4, 4))
    means = [render(scene, VRL_MEANS, 1, k).mean() for k in range(VRL_MEAN_RENDERS)]
    check_mean(means, exact(scene, "basic"), 0.03, f"nlvrl_vrl, {field}")
    if field != "constant":
        check_wrong_exponent_is_rejected(means, scene, "nlvrl_vrl")


@pytest.mark.parametrize("method", PHOTON_METHODS)
@pytest.mark.parametrize("field", FIELDS)
def test_photon_methods_under_plain_are_basic_scaled_by_the_index_weights(method, field):
    """The identity of the module docstring, seed for seed: basic = plain·n(camera)²/n_e² (1 at
    constant index). Within 1e-3: camera rays start at the near-clip plane 0.01 ahead of the
    camera (and photons on float32 wall points), where the smooth field's n² differs from the
    values at the camera and on the walls by up to 6e-4."""
    props, resolution = PHOTON_METHODS[method]
    images = {model: render(furnace(field, model, resolution), props, 2, 3) for model in MODELS}
    scene = furnace(field, "basic", resolution)
    ratio = exact(scene, "basic") / exact(scene, "plain")
    assert images["plain"].mean() > 0.5 * LE
    np.testing.assert_allclose(images["basic"], images["plain"] * ratio, rtol=1e-3, atol=1e-6)


@pytest.mark.slow
def test_vrl_noise_with_gradient_matches_constant_index():
    """VRLs must not shatter at index faces. VRL connections alone (light whose scattering before
    the camera ray's lies on a VRL: ``components='multiple'`` without the beams) must be about as
    noisy in the layered field, 64 index faces, as at constant index, for the same VRL count:
    the per-pixel relative spread over the K seeds (standard deviation over mean), its median
    over the pixels (robust to the rare spikes of VRLs passing near a camera ray), at most 1.5×
    the constant-index one. VRLs that break at every face are many short VRLs from fewer
    emissions: so built (before photon-path chords) this ratio measured 3.9×.

    The chords here are held to the loosest ``vrl_tolerance`` (4 pixels), so that they end at
    scatterings, surfaces and total internal reflection only; measured 0.95× with the default
    roulette, 0.84× analog to 256 vertices (12×12 pixels; 1.08× at 16×16). Roulette from the
    5th vertex read 1.59×: its weights, not shattering. Power check: at 0.01 pixel the chords follow the bends at nearly every
    face, and the same ratio must exceed the limit (measured 1.96×; 2.7× at 16×16). At the
    default 0.25 pixel it measured 1.7× (16×16): the price of VRLs that keep their light
    within a quarter pixel of the curved path, not a shattering."""
    def noise(field, vrl_tolerance):
        scene = furnace(field, "basic", resolution=(12, 12))
        props = {**VRL, **CONNECTIONS_ALONE, "vrl_tolerance": vrl_tolerance}
        images = np.array([render(scene, props, 4, k) for k in range(VRL_NOISE_RENDERS)])
        return float(np.median(images.std(axis=0, ddof=1) / images.mean(axis=0)))

    constant = noise("constant", LOOSEST_VRL_TOLERANCE)
    ratios = {tolerance: noise("layered", tolerance) / constant for tolerance in (LOOSEST_VRL_TOLERANCE, 0.01)}
    summary = (f"VRL connections, median per-pixel relative spread over {VRL_NOISE_RENDERS} seeds, layered / "
               f"constant: {ratios[LOOSEST_VRL_TOLERANCE]:.2f} at vrl_tolerance {LOOSEST_VRL_TOLERANCE}, "
               f"{ratios[0.01]:.2f} at 0.01 (limit {MAX_NOISE_RATIO}; constant {constant:.4f})")
    print(summary)
    assert ratios[LOOSEST_VRL_TOLERANCE] <= MAX_NOISE_RATIO, summary
    assert ratios[0.01] > MAX_NOISE_RATIO, summary


# ---------------------------------------------------------------------------
# the TIR trap: light that total internal reflection holds, and Russian roulette
# ---------------------------------------------------------------------------
# The furnace with a layered field of index 2.0 in the middle (n_e = 1.1 on the
# emitting walls, σt and albedo as the shipped one): light above the critical
# angle at the middle, 84% of the directions there, never reaches a wall
# until it scatters, and flies between the mirrors (each reflection is a path
# vertex) meanwhile. The exact answers are the furnace's. Photon paths are
# long: a cap of 32 vertices loses 10.6% of the flux, the roulette nothing.

TRAP_PEAK_INDEX = 2.0
TRAP_WALL_FLUX = 2 * math.pi * (2 * 1.001) ** 2   # π Le A / Le: floor and ceiling, 1.001 × the box's side
TRAP_EMISSIONS = 1 << 17
TRAP_CAP = 32


def tir_trap(model, resolution=(8, 8), ceiling_view=False):
    centres = (np.arange(64) + 0.5) / 32.0 - 1.0
    values = scenes.FURNACE_WALL_INDEX + (TRAP_PEAK_INDEX - scenes.FURNACE_WALL_INDEX) * (1.0 - centres ** 2)
    values[[0, -1]] = scenes.FURNACE_WALL_INDEX
    scene = scenes.furnace(field="layered", wall_radiance=LE, resolution=resolution,
                           medium={"radiance": model, "ior_values": mi.TensorXf(values.astype(np.float32))})
    if ceiling_view:   # the light tracer's pinhole connections see no mirror (tests/test_lighttrace.py)
        scene["sensor"]["to_world"] = mi.ScalarTransform4f().look_at(
            origin=list(scenes.FURNACE_CAMERA), target=[scenes.FURNACE_CAMERA[0], 1.0, scenes.FURNACE_CAMERA[2]],
            up=[0, 0, -1])
    return mi.load_dict(scene)


def absorbed_flux(**depths):
    """Per emission: the power the black walls absorb (the path's last vertex), over Le, and
    whether the path had any vertex (emissions from the walls' 0.1% overhang leave the box)."""
    scene = tir_trap("plain")
    absorbed, entered = np.zeros(TRAP_EMISSIONS), np.zeros(TRAP_EMISSIONS, bool)
    for first, count, rows in trace_vertices(scene, lambda v: ([v.power[0], mi.Float(v.surface)], v.scatter | v.surface),
                                             2, TRAP_EMISSIONS, seed=11, **depths):
        lanes = rows[:, -1].astype(np.int64)
        absorbed[first:first + count] = np.bincount(lanes, weights=rows[:, 0] * rows[:, 1], minlength=count) / LE
        entered[first:first + count] = np.bincount(lanes, minlength=count) > 0
    return absorbed, entered


def test_the_tir_trap_keeps_light_in_the_middle():
    """The precondition: 84% of the directions at the middle, those with n sinθ > n_e (θ from
    the layer axis), cannot reach the walls."""
    medium = scene_medium(tir_trap("basic"))
    middle = float(medium.field.index_at(mi.Point3f(0.0, 1.0 / 64, 0.0))[0])
    assert middle > 1.99
    assert math.sqrt(1.0 - (scenes.FURNACE_WALL_INDEX / middle) ** 2) > 0.83


def test_the_tir_trap_loses_no_light_with_roulette_and_a_cap_does():
    """Flux balance: nothing is absorbed in the medium or at the mirrors, so every path that
    enters ends on a black wall with the emitted power, in expectation. Without roulette
    (rr_depth at the safety cap) exactly so, path by path. With it (from the default 32nd
    vertex, and from the first) the absorbed flux over the emitted one is 1 within Z_MAX
    standard errors (the per-emission spread, 0.5 and 1.3 emitted powers, over 2^17
    emissions: 0.13% and 0.4%); the same paths without the roulette's division, and a cap of
    32 vertices, are rejected."""
    exact, entered = absorbed_flux(rr_depth=DEPTH_CAP)
    # All but 2 of the 131k that enter: those leave the box through a mirror's edge, a fault of
    # the marcher's to find, far below this test's resolution.
    assert np.mean(np.abs(exact[entered] / TRAP_WALL_FLUX - 1.0) > 1e-4) < 1e-4
    assert np.mean(entered) > 0.99

    def z(absorbed):
        ratio = absorbed[entered] / TRAP_WALL_FLUX
        return (ratio.mean() - 1.0) / (ratio.std(ddof=1) / math.sqrt(ratio.size)), ratio.mean()

    for depths in (dict(), dict(rr_depth=1)):
        absorbed, _ = absorbed_flux(**depths)   # the same emissions enter: they are drawn first
        score, ratio = z(absorbed)
        assert abs(score) < Z_MAX, f"{depths or 'the defaults'}: absorbed/emitted {ratio:.4f} (z = {score:.2f})"
        undivided, ratio = z(np.where(absorbed > 0, TRAP_WALL_FLUX, 0.0))
        assert undivided < -Z_MAX, f"{depths}: without the division {ratio:.4f} passes (z = {undivided:.2f})"
    capped, ratio = z(absorbed_flux(max_depth=TRAP_CAP, rr_depth=DEPTH_CAP)[0])
    print(f"TIR trap, a cap of {TRAP_CAP} vertices: absorbed/emitted {ratio:.4f} (z = {capped:.1f})")
    assert capped < -Z_MAX and ratio < 0.95


# (integrator, resolution, the ceiling view, spp, bound on the standard error)
TRAP_CASES = {"nlvrl_vpm": ({**VPM, "volume_photons": 100_000}, (4, 4), False, 1, 0.015),
              "nlvrl_vrl": (VRL_MEANS, (4, 4), False, 1, 0.03),
              "nlvrl_lighttrace": ({"type": "nlvrl_lighttrace", "emissions": 200_000}, (8, 8), True, 1, 0.015)}


def trap_means(method, renders, extra=None):
    props, resolution, ceiling_view, spp, _ = TRAP_CASES[method]
    scene = tir_trap("basic", resolution, ceiling_view)
    return scene, [render(scene, {**props, **(extra or {})}, spp, k).mean() for k in range(renders)]


def test_vpm_in_the_tir_trap_is_exact_with_the_defaults_and_not_with_a_cap():
    """K = 6 renders with the defaults, 100k volume photons at 4×4, under ``basic``: a render
    spreads by 2.2% (the photon map; 4.5% at 30k photons), so the standard error is ~0.9% and
    the test resolves a bias of ~4% (8 renders read −1.2%, the radius's bias near the mirrors).
    Four renders with ``max_depth`` 32 read 14% dark and are rejected by a one-sided test (a cap
    only loses light; with three renders, t ≈ −10 on 2 degrees of freedom sat at p ≈ 0.01)."""
    scene, means = trap_means("nlvrl_vpm", 6)
    check_mean(means, exact(scene, "basic"), TRAP_CASES["nlvrl_vpm"][4], "nlvrl_vpm in the TIR trap")
    _, capped = trap_means("nlvrl_vpm", 4, {"max_depth": TRAP_CAP})
    result, _ = t_test(capped, exact(scene, "basic"), alternative="less")
    assert result.pvalue < SIGNIFICANCE, (
        f"a cap of {TRAP_CAP}: {np.mean(capped) / exact(scene, 'basic'):.4f} of the answer passes (p = {result.pvalue:.3g})")


def test_vrl_in_the_tir_trap_is_exact_with_the_defaults():
    """K = 10 renders of all components, 8000 VRLs (brute force), 4×4 at 1 spp, under ``basic``:
    a render spreads by ~8% (the photon pass: few emissions, and the roulette's weights), so
    the standard error is ~2.5% and the test resolves a bias of ~8% (10 renders read +4.3%).
    The roulette of its records is tested exactly in tests/test_photons.py; a cap of 32, −7.7%,
    is not resolved here, only by the VPM test above."""
    scene, means = trap_means("nlvrl_vrl", VRL_MEAN_RENDERS)
    check_mean(means, exact(scene, "basic"), TRAP_CASES["nlvrl_vrl"][4], "nlvrl_vrl in the TIR trap")


@pytest.mark.slow
def test_the_light_tracer_in_the_tir_trap_is_exact_with_the_defaults():
    """Under ``basic``, K = 6 renders of 200k emissions, the ceiling view (no mirror in its
    connections): standard error ~0.7%, so the test resolves ~3%."""
    scene, means = trap_means("nlvrl_lighttrace", 6)
    check_mean(means, exact(scene, "basic"), TRAP_CASES["nlvrl_lighttrace"][4], "nlvrl_lighttrace in the TIR trap")
