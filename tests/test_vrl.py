"""``nlvrl_vrl`` at the render level: agreement with Mitsuba's ``volpath`` and
with ``nlvrl_vpm``, segment against atomic queries, behaviour at the 1/w²
singularity, the bias of ``min_distance_clamp``, reproducibility and refusals.

Scenes
------
- The constant-index Cornell box (``scenes.cornell(nonlinear=False)``), 16×16,
  with the small diffuse box in place of the glass sphere: without specular
  surfaces there are no caustic paths, so ``caustic_photons=0`` leaves nothing
  out (with the sphere, 10k caustic photons cost 3.6M emissions). Mitsuba sees
  ``nlvrl_nonlinear`` as a homogeneous medium, so its ``volpath`` (next-event
  estimation) is an independent reference. The sensor samples pixels
  stratified, which keeps the noise of the partly covered light pixels low.
- The laser tank (``scenes.laser``), 8×8, with a quarter of the thesis's 640
  index layers (about 55 curved pieces per camera ray instead of 217).
- A laser through a medium cube (:func:`laser_box`): every laser photon's
  first VRL lies on the beam, so hundreds of VRLs are collinear and camera
  rays that cross the beam pass within float32 rounding of them.

Statistics
----------
VRL images are noisy in two ways: the photon pass (``seed``: which VRLs and
photons exist) and the camera pass (the render seed: rays and the per-pair
random numbers). Between renders with different seeds both are independent,
so a comparison takes K renders per estimator, each with its own seeds, and
treats each render's image (or region) mean as one sample: the K means are
independent draws whose average estimates the expectation and whose sample
standard deviation / √K its standard error, whatever the (heavy-tailed,
spatially correlated) per-pixel noise is. Two estimators are then compared by
Welch's t statistic t = (x̄ − ȳ) / √(s_x²/K_x + s_y²/K_y) with the
Welch–Satterthwaite degrees of freedom, two-sided, at a family-wise level of
1% split evenly (Bonferroni) over the values compared. Each agreement test has
a twin that shows it could fail (a wrong albedo must be rejected).
"""
import numpy as np
import pytest
from scipy import stats

import nlvrl  # noqa: F401  (variant and LLVM set-up before mitsuba)
import mitsuba as mi

from nlvrl import scenes
from nlvrl.integrators.vrl import VirtualRayLights
from nlvrl.media.nonlinear import scene_medium

SIGNIFICANCE = 0.01


# ---------------------------------------------------------------------------
# scenes and helpers
# ---------------------------------------------------------------------------

def cornell_box(resolution=(16, 16), **medium):
    """The constant-index Cornell box with the small box (no glass), stratified pixels."""
    scene = scenes.cornell(resolution=resolution, nonlinear=False, sphere=False, medium=medium or None)
    scene["sensor"]["sampler"] = {"type": "stratified", "sample_count": 16}
    return mi.load_dict(scene)


def laser_box(resolution=(16, 16)):
    """A green laser along +x through the medium cube [-1, 1]³ (σt = 2, albedo 0.8, constant index);
    camera at z = −4 looking at the centre, fov 40. No surfaces but the null boundary."""
    return mi.load_dict({
        "type": "scene",
        "medium": {"type": "nlvrl_nonlinear", "sigma_t": 2.0, "albedo": 0.8, "ior_type": "constant"},
        "boundary": {"type": "cube", "bsdf": {"type": "null"}, "interior": {"type": "ref", "id": "medium"}},
        "laser": {"type": "nlvrl_laser", "origin": [-1.5, 0.0, 0.0], "direction": [1.0, 0.0, 0.0], "power": 100.0},
        "sensor": {"type": "perspective", "fov": 40.0,
                   "to_world": mi.ScalarTransform4f().look_at(origin=[0, 0, -4], target=[0, 0, 0], up=[0, 1, 0]),
                   "sampler": {"type": "stratified", "sample_count": 16},
                   "film": {"type": "hdrfilm", "width": resolution[0], "height": resolution[1],
                            "rfilter": {"type": "box"}, "pixel_format": "rgb"}},
    })


def render(scene, props, spp, seed):
    """(image as float64 numpy, the integrator) for one render; ``seed`` is the render seed."""
    integrator = mi.load_dict(props)
    return np.array(mi.render(scene, integrator=integrator, spp=spp, seed=seed), np.float64), integrator


def vrl(**props):
    return {"type": "nlvrl_vrl", **props}


def welch(x, y):
    """Welch's two-sample t statistic per column of ``x`` (K_x, m) and ``y`` (K_y, m), and its
    two-sided p-values (Welch–Satterthwaite degrees of freedom)."""
    x, y = np.asarray(x, np.float64), np.asarray(y, np.float64)
    vx, vy = x.var(axis=0, ddof=1) / len(x), y.var(axis=0, ddof=1) / len(y)
    t = (x.mean(axis=0) - y.mean(axis=0)) / np.sqrt(vx + vy)
    df = (vx + vy) ** 2 / (vx ** 2 / (len(x) - 1) + vy ** 2 / (len(y) - 1))
    return t, 2 * stats.t.sf(np.abs(t), df)


def agree(x, y, significance=SIGNIFICANCE):
    """Whether every column of x and y has the same mean, at a Bonferroni-split family-wise level."""
    t, p = welch(x, y)
    return bool(np.all(p > significance / np.size(p))), t


def quadrant_means(images):
    """Means of the four image quadrants per render: (K, 4) from (K, H, W)."""
    k, h, w = images.shape
    return images.reshape(k, 2, h // 2, 2, w // 2).mean(axis=(2, 4)).reshape(k, 4)


# ---------------------------------------------------------------------------
# 1. all components against Mitsuba's volpath
# ---------------------------------------------------------------------------

RENDERS = 6
CORNELL_VRL = dict(vrl_count=2000, volume_photons=30_000, global_photons=30_000, caustic_photons=0)


def volpath_means(scene, renders=RENDERS, spp=256):
    """Image means per channel (renders, 3) of Mitsuba's volpath."""
    integrator = {"type": "volpath", "max_depth": 64}
    return np.array([render(scene, integrator, spp, 1000 + k)[0].mean(axis=(0, 1)) for k in range(renders)])


@pytest.fixture(scope="module")
def cornell():
    return cornell_box()


@pytest.fixture(scope="module")
def vrl_all_means(cornell):
    """Image means per channel of K renders of all components, each with its own photon and render seed."""
    return np.array([render(cornell, vrl(components="all", seed=k, **CORNELL_VRL), 16, k)[0].mean(axis=(0, 1))
                     for k in range(RENDERS)])


@pytest.mark.slow
def test_all_components_match_mitsuba_volpath(cornell, vrl_all_means):
    """Image means per channel, Welch t-test (module docstring) between K = 6 VRL renders
    (2000 VRLs, 30k volume and 30k surface photons, 16 spp) and K = 6 volpath renders
    (256 spp). The photon parts' radius bias (blur at the walls) is below this resolution:
    halving ``volume_radius`` moves nlvrl_vpm's multiple scattering by 0.7%."""
    reference = volpath_means(cornell)
    same, t = agree(vrl_all_means, reference)
    assert same, f"t = {t}: VRL {vrl_all_means.mean(0)} vs volpath {reference.mean(0)}"
    # The test resolves a few percent: the standard error of the difference is ~1.3% of the mean.
    standard_error = np.sqrt(vrl_all_means.var(0, ddof=1) / RENDERS + reference.var(0, ddof=1) / RENDERS)
    assert np.all(standard_error < 0.025 * reference.mean(0))


@pytest.mark.slow
def test_the_volpath_comparison_sees_a_wrong_albedo(vrl_all_means):
    """Against a medium of albedo 0.65 instead of 0.7 (images ~8% darker) the same test fails."""
    wrong = volpath_means(cornell_box(albedo=0.65))
    same, t = agree(vrl_all_means, wrong)
    assert not same, f"t = {t}"


# ---------------------------------------------------------------------------
# 2. multiple scattering against nlvrl_vpm as both converge
# ---------------------------------------------------------------------------

@pytest.mark.slow
def test_multiple_scattering_agrees_with_vpm_as_both_converge(cornell):
    """VRL counts n = 250, 1000, 4000 against VPM with 40 n volume photons: the relative RMSE
    between the two images (seed 0 of each) falls by at least 1.25× per 4× the counts (noise
    alone halves it), and at the largest counts the image means per channel agree by the
    Welch test over K = 5 renders each."""
    def vrl_image(n, k):
        return render(cornell, vrl(components="multiple", vrl_count=n, volume_photons=20_000, seed=k), 16, k)[0]

    def vpm_image(n, k):
        props = {"type": "nlvrl_vpm", "components": "multiple", "volume_photons": 40 * n,
                 "global_photons": 0, "caustic_photons": 0, "seed": 100 + k}
        return render(cornell, props, 16, 100 + k)[0]

    counts, renders = (250, 1000, 4000), 5
    largest = [(vrl_image(counts[-1], k), vpm_image(counts[-1], k)) for k in range(renders)]
    pairs = [(vrl_image(n, 0), vpm_image(n, 0)) for n in counts[:-1]] + largest[:1]
    errors = [np.sqrt(np.mean((a - b) ** 2)) / b.mean() for a, b in pairs]
    assert all(later < earlier / 1.25 for earlier, later in zip(errors, errors[1:])), errors
    vrl_means, vpm_means = (np.array([image.mean(axis=(0, 1)) for image in images]) for images in zip(*largest))
    same, t = agree(vrl_means, vpm_means)
    assert same, f"t = {t}: VRL {vrl_means.mean(0)} vs VPM {vpm_means.mean(0)}; relative RMSE {errors}"


# ---------------------------------------------------------------------------
# 3. segment and atomic queries on curved camera rays
# ---------------------------------------------------------------------------

@pytest.mark.slow
def test_segment_and_atomic_queries_agree_on_curved_rays():
    """The laser tank with curved camera rays, the same photon pass (seed 2: identical VRLs
    and photons) for both query modes; K = 8 render seeds each (segment 4 spp, atomic 64
    spp); Welch test on the four quadrant means of the green channel (the laser is green)."""
    scene = mi.load_dict(scenes.laser(resolution=(8, 8), medium={"ior_res": 160}))
    base = dict(components="multiple", vrl_count=1000, volume_photons=5000, seed=2)
    samples = {}
    for query, spp in (("segment", 4), ("atomic", 64)):
        images, records = [], []
        for k in range(8):
            image, integrator = render(scene, vrl(query=query, **base), spp, 10 + k)
            images.append(image[..., 1])
            records.append((integrator.record["vrls"], integrator.record["emissions"]))
        assert len(set(records)) == 1    # the same photon pass every time
        queries_per_ray = integrator.record["queries"] / (8 * 8 * spp)
        samples[query] = (quadrant_means(np.array(images)), records[0], queries_per_ray,
                          integrator.record["chords_per_path_mean"])
    assert samples["segment"][1] == samples["atomic"][1]
    # Curved rays cross ~100 layers; segment queries run once per chord (a few), atomic ones once per path.
    segment_queries, chords_per_path = samples["segment"][2], samples["segment"][3]
    assert segment_queries == pytest.approx(chords_per_path) and 1 < chords_per_path < 10, samples["segment"]
    assert samples["atomic"][2] <= 1, samples["atomic"]
    same, t = agree(samples["segment"][0], samples["atomic"][0])
    assert same, f"t = {t}: segment {samples['segment'][0].mean(0)} vs atomic {samples['atomic'][0].mean(0)}"


# ---------------------------------------------------------------------------
# 4. the 1/w² singularity and min_distance_clamp
# ---------------------------------------------------------------------------

@pytest.mark.parametrize("lightcut", ["none", "deterministic", "stochastic"])
@pytest.mark.parametrize("query", ["segment", "atomic"])
def test_camera_rays_through_vrls_give_finite_positive_radiance(lightcut, query):
    """Camera rays that start inside the medium 0.05 before a point of a VRL (its start,
    middle or end; a third of them along the VRL itself, so the lines overlap) pass within
    float32 rounding of it. The radiance must be finite and positive (the camera path hides
    nothing: a NaN in any pair would show here and in ``record['nonfinite_samples']``)."""
    scene = laser_box()
    integrator = mi.load_dict(vrl(components="multiple", vrl_count=500, volume_photons=1000, seed=1,
                                  lightcut=lightcut, query=query))
    vrls = integrator.prepare(scene).vrls
    rng = np.random.default_rng(0)
    index = np.tile(rng.integers(0, vrls.count, 64), 3)
    fraction = np.repeat([0.0, 0.5, 1.0], 64)
    point = vrls.origin[index] + (fraction * vrls.length[index])[:, None] * vrls.direction[index]
    direction = rng.normal(size=point.shape)
    direction /= np.linalg.norm(direction, axis=1, keepdims=True)
    direction[::3] = vrls.direction[index[::3]]
    origin = point - 0.05 * direction
    keep = np.all(np.abs(origin) < 0.999, axis=1)
    origin, direction = origin[keep].astype(np.float32), direction[keep].astype(np.float32)
    sampler = mi.load_dict({"type": "independent"})
    sampler.seed(0, len(origin))
    ray = mi.Ray3f(mi.Point3f(origin.T), mi.Vector3f(direction.T))
    radiance, _, _ = integrator.sample(scene, sampler, ray, mi.MediumPtr(scene_medium(scene)), True)
    green = np.array(radiance)[1]
    assert len(green) > 100
    assert np.all(np.isfinite(green)) and np.all(green > 0), np.count_nonzero(~(green > 0))


def test_min_distance_clamp_is_documented_and_off_by_default():
    assert VirtualRayLights(mi.Properties()).min_distance_clamp == 0.0
    assert "min_distance_clamp" in VirtualRayLights.__doc__ and "bias" in VirtualRayLights.__doc__


@pytest.mark.slow
def test_min_distance_clamp_darkens_and_its_bias_shrinks_with_the_clamp():
    """In the laser cube, renders with clamps 0.2, 0.05, 0.0125 (the box is 2 wide) against the
    unclamped render with the same seeds (same VRLs, rays and pair numbers), K = 3 seed pairs.
    The clamp only lowers w's reciprocal, so each clamped image lies below the unclamped one
    pixel by pixel; its expected relative bias, the mean over the seeds of
    (mean_clamped − mean_free) / mean_free, is negative by many standard errors and shrinks
    with the clamp (measured: −26%, −7%, −1.6%)."""
    scene = laser_box()
    clamps, renders = (0.2, 0.05, 0.0125), 3
    bias = np.zeros((renders, len(clamps)))
    for k in range(renders):
        props = dict(components="multiple", vrl_count=2000, volume_photons=1000, seed=k)
        free = render(scene, vrl(**props), 4, k)[0]
        assert np.all(np.isfinite(free)) and free.mean() > 0
        for j, clamp in enumerate(clamps):
            clamped = render(scene, vrl(min_distance_clamp=clamp, **props), 4, k)[0]
            assert np.all(clamped <= free * (1 + 1e-5) + 1e-12)
            bias[k, j] = clamped.mean() / free.mean() - 1
    mean, error = bias.mean(axis=0), bias.std(axis=0, ddof=1) / np.sqrt(renders)
    assert np.all(mean < -5 * error), (mean, error)
    assert mean[0] < 2 * mean[1] < 4 * mean[2] < 0, mean    # at least halves with each 4× smaller clamp
    assert mean[0] < -0.1 and mean[2] > -0.05, mean


# ---------------------------------------------------------------------------
# reproducibility, records and refusals
# ---------------------------------------------------------------------------

def test_same_seeds_give_the_same_image_and_record():
    """The photon pass stores records in a run-dependent order; the integrator sorts the VRLs,
    so the VRL index of every pair (its random numbers, its place in the tree) and hence the
    image depend on the seeds alone. Deterministic lightcuts see any change of order."""
    scene = laser_box((8, 8))
    props = vrl(components="multiple", vrl_count=500, volume_photons=1000, seed=3, lightcut="deterministic")
    first, integrator = render(scene, props, 4, 5)
    second, again = render(scene, props, 4, 5)
    np.testing.assert_allclose(first, second, rtol=1e-5, atol=1e-7)
    assert integrator.record["mean_cut_size"] == again.record["mean_cut_size"]


def test_record_counts_queries_and_pairs():
    scene = laser_box((8, 8))
    _, integrator = render(scene, vrl(components="multiple", vrl_count=300, volume_photons=1000), 4, 0)
    record = integrator.record
    for key in ("trace_s", "build_s", "render_s", "total_s", "map_bytes", "emissions", "vrls", "queries"):
        assert record[key] > 0, key
    assert 0 < record["queries"] <= 8 * 8 * 4    # one straight piece per ray in the cube, some miss it
    assert record["pair_evaluations"] == record["queries"] * record["vrls"]
    _, integrator = render(scene, vrl(components="multiple", vrl_count=300, volume_photons=1000,
                                      lightcut="stochastic", max_leaves=3), 4, 0)
    assert integrator.record["mean_cut_size"] == pytest.approx(3, abs=0.5)
    assert integrator.record["pair_evaluations"] < record["pair_evaluations"] / 50


@pytest.mark.parametrize("key, value", [("lightcut", "greedy"), ("query", "piece"), ("sampling", "cdf"),
                                        ("min_distance_clamp", -1.0), ("error_threshold", -0.1),
                                        ("max_leaves", 0), ("max_cut", 0), ("vrl_count", 0),
                                        ("tree_method", "octree"), ("vrl_tolerance", 0.0)])
def test_bad_properties_raise_naming_them(key, value):
    with pytest.raises(Exception, match=key):
        mi.load_dict(vrl(components="multiple", **{key: value}))
