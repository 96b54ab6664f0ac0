"""The shared photon pass against analytic expectations.

Scenes with known answers, each tested by a z-test with the estimator's own
variance (binomial, geometric or exponential per emission), |z| < 4 (two-sided
p ≈ 6e-5 per check; the seeds are fixed, so the tests are deterministic):

- a laser through a constant-index slab of optical depth σt·L: each emission
  makes one first-scattering (``direct``) photon with probability
  1 − e^{−σt L}, placed along the beam by the truncated exponential law (KS
  test), and one first VRL whose length is min(free flight, L), of mean
  (1 − e^{−σt L})/σt = ∫0^L e^{−σt v} dv;
- a laser inside an optically thick medium (40 mean free paths to any wall,
  so escape is negligible): every emission makes exactly one direct photon,
  a geometric number of collisions with mean 1/(1 − α) (albedo survival), and
  VRL track length of mean 1/(σt (1 − α)) (a geometric sum of exponential
  flights is exponential);
- a laser inside a closed two-sided diffuse sphere (reflectance ρ, no medium)
  aimed at a mirror: one caustic photon per emission, at the analytic point
  where the reflected beam meets the sphere, and ρ/(1 − ρ) global photons per
  emission on average;
- Russian roulette from the first vertex in the thick medium: each vertex
  passes the albedo, then the roulette (survival q = 0.95, power × 1/q), so
  the k-th flight carries q^−k; the collision power and the VRL track length
  per emission keep their analog means 1/(1 − α) and 1/(σt (1 − α)), with
  variances derived below. Power check: the same paths without the division,
  and VRLs given the power from before their start's roulette, are rejected.

Those scenes run their paths analog (``rr_depth`` at ``DEPTH_CAP``: no
roulette), so that their counts keep the laws above.

Also: the flag split of volume photons, disjoint global and caustic maps,
maps independent of batching and of the other maps traced, and refusals of
bad targets and scenes.
"""
import dataclasses
import math

import numpy as np
import pytest
from scipy import stats

import nlvrl  # noqa: F401  (variant and LLVM set-up before mitsuba)
import mitsuba as mi

from nlvrl import scenes
from nlvrl.integrators.photons import (AFTER_MEDIUM, CAUSTIC, DEPTH_CAP, DIRECT, RR_MAX_SURVIVAL, PhotonTargets,
                                      trace_photons, trace_vertices)

Z_MAX = 4.0
NO_ROULETTE = dict(rr_depth=DEPTH_CAP)   # an rr_depth at max_depth: analog paths
T = mi.ScalarTransform4f


def medium_box(sigma_t, albedo, laser_origin, laser_direction=(1.0, 0.0, 0.0)):
    """A cube [-1, 1]³ of constant-index medium and a white laser of power 1."""
    return mi.load_dict({
        "type": "scene",
        "medium": {"type": "nlvrl_nonlinear", "sigma_t": sigma_t, "albedo": albedo, "ior_type": "constant"},
        "boundary": {"type": "cube", "bsdf": {"type": "null"}, "interior": {"type": "ref", "id": "medium"}},
        "laser": {"type": "nlvrl_laser", "origin": list(laser_origin), "direction": list(laser_direction),
                  "power": 1.0, "color": [1.0, 1.0, 1.0]},
    })


def z_score(observed_mean, expected_mean, variance_per_emission, emissions):
    return (observed_mean - expected_mean) / math.sqrt(variance_per_emission / emissions)


# ---------------------------------------------------------------------------
# A laser through a slab: first scattering and first VRLs
# ---------------------------------------------------------------------------

SLAB_SIGMA_T, SLAB_ALBEDO, SLAB_LENGTH = 1.0, 0.5, 2.0


@pytest.fixture(scope="module")
def slab():
    scene = medium_box(SLAB_SIGMA_T, SLAB_ALBEDO, (-3.0, 0.0, 0.0))
    return trace_photons(scene, PhotonTargets(volume=20_000, vrls=20_000, seed=1, **NO_ROULETTE))


def test_direct_photons_per_emission_match_the_beam_attenuation(slab):
    volume, emissions = slab.volume, slab.emissions_per_map["volume"]
    direct = (volume.flags & DIRECT) != 0
    p = 1.0 - math.exp(-SLAB_SIGMA_T * SLAB_LENGTH)
    z = z_score(direct.sum() / emissions, p, p * (1 - p), emissions)
    assert abs(z) < Z_MAX, f"direct photons per emission {direct.sum() / emissions:.4f}, expected {p:.4f} (z = {z:.2f})"
    # Analog paths: every photon carries the emitted power over the emissions,
    # so the direct map's power is Φ × (direct photons per emission).
    np.testing.assert_allclose(volume.power[direct].sum(0, dtype=np.float64), direct.sum() / emissions, rtol=1e-5)
    np.testing.assert_allclose(volume.power, 1.0 / emissions, rtol=1e-5)


def test_direct_photons_lie_on_the_beam_with_exponential_depths(slab):
    volume = slab.volume
    direct = (volume.flags & DIRECT) != 0
    position, direction = volume.position[direct], volume.direction[direct]
    assert np.abs(position[:, 1:]).max() < 1e-5
    np.testing.assert_allclose(direction, np.tile([1.0, 0.0, 0.0], (len(direction), 1)), atol=1e-6)
    depth = position[:, 0] + 1.0
    norm = 1.0 - math.exp(-SLAB_SIGMA_T * SLAB_LENGTH)
    result = stats.kstest(depth, lambda s: (1.0 - np.exp(-SLAB_SIGMA_T * np.clip(s, 0, SLAB_LENGTH))) / norm)
    assert result.pvalue > 1e-3, f"first-scattering depths are not truncated-exponential: {result}"


def test_volume_flags_split_direct_from_the_rest(slab):
    flags = slab.volume.flags
    direct = (flags & DIRECT) != 0
    after_medium = (flags & AFTER_MEDIUM) != 0
    # No surfaces: every photon is either the first collision or follows one.
    assert not np.any(direct & after_medium)
    assert np.all(direct | after_medium)
    assert not np.any(flags & CAUSTIC)
    assert direct.sum() + (~direct).sum() == slab.volume.count >= 20_000


def test_first_vrls_carry_the_transmittance_in_their_length(slab):
    vrls, emissions = slab.vrls, slab.emissions_per_map["vrls"]
    first = ((np.abs(vrls.origin[:, 0] + 1.0) < 1e-3) & (np.abs(vrls.origin[:, 1:]).max(1) < 1e-5)
             & (vrls.direction[:, 0] > 1 - 1e-6))
    # The beam always enters the slab: one first VRL per emission.
    assert first.sum() == emissions
    σt, L = SLAB_SIGMA_T, SLAB_LENGTH
    mean = (1.0 - math.exp(-σt * L)) / σt
    second_moment = 2.0 / σt**2 * (1.0 - math.exp(-σt * L) * (1.0 + σt * L))
    observed = float((vrls.length[first] * vrls.power[first, 1]).sum(dtype=np.float64))  # Σ length × power per emission
    z = z_score(observed, mean, second_moment - mean**2, emissions)
    assert abs(z) < Z_MAX, f"first-VRL length × power {observed:.4f} per emission, expected {mean:.4f} (z = {z:.2f})"
    assert vrls.length[first].max() <= L


# ---------------------------------------------------------------------------
# A laser inside an optically thick medium: collision counts and track length
# ---------------------------------------------------------------------------

THICK_SIGMA_T, THICK_ALBEDO = 40.0, 0.6


@pytest.fixture(scope="module")
def thick():
    scene = medium_box(THICK_SIGMA_T, THICK_ALBEDO, (0.0, 0.0, 0.0))
    return trace_photons(scene, PhotonTargets(volume=20_000, vrls=20_000, seed=2, **NO_ROULETTE))


def test_every_emission_scatters_once_directly_then_survives_by_the_albedo(thick):
    volume, emissions = thick.volume, thick.emissions_per_map["volume"]
    direct = (volume.flags & DIRECT) != 0
    assert direct.sum() == emissions
    assert np.all(direct | ((volume.flags & AFTER_MEDIUM) != 0))
    α = THICK_ALBEDO
    # Collisions per emission: geometric on {1, 2, …} with mean 1/(1 − α), variance α/(1 − α)².
    z = z_score(volume.count / emissions, 1 / (1 - α), α / (1 - α) ** 2, emissions)
    assert abs(z) < Z_MAX, f"{volume.count / emissions:.4f} collisions per emission, expected {1 / (1 - α):.4f}"
    np.testing.assert_allclose(volume.power.sum(0, dtype=np.float64), volume.count / emissions, rtol=1e-5)


def test_vrl_track_length_per_emission_is_one_over_sigma_a(thick):
    vrls, emissions = thick.vrls, thick.emissions_per_map["vrls"]
    mean = 1.0 / (THICK_SIGMA_T * (1 - THICK_ALBEDO))
    observed = float((vrls.length * vrls.power[:, 0]).sum(dtype=np.float64))
    z = z_score(observed, mean, mean**2, emissions)
    assert abs(z) < Z_MAX, f"VRL length × power {observed:.5f} per emission, expected {mean:.5f} (z = {z:.2f})"
    # Each VRL is one free flight ending in a collision, so they pair with the collisions.
    assert abs(vrls.count / emissions - 1 / (1 - THICK_ALBEDO)) < 0.05


# ---------------------------------------------------------------------------
# Russian roulette from the first vertex, in the thick medium
# ---------------------------------------------------------------------------

def roulette_moments(α, q=RR_MAX_SURVIVAL):
    """Per emission in the thick medium with roulette at every vertex: the flights K (a path goes
    on with β = α q at each vertex, so P(K = k) = (1 − β) β^(k−1)), the k-th flight (k = 0, 1, …)
    carrying r^k, r = 1/q. Returns E[S], Var S of S = Σ_{k<K} r^k = (r^K − 1)/(r − 1), the
    collision power, with E[x^K] = (1 − β) x/(1 − β x); and E[Σ_{k<K} r^(2k)] = 1/(1 − β r²)."""
    β, r = α * q, 1.0 / q

    def generating(x):
        assert β * x < 1, "the moment is infinite"
        return (1 - β) * x / (1 - β * x)

    mean = 1.0 / (1 - α)   # Σ_k β^k r^k: the analog mean
    second = (generating(r * r) - 2 * generating(r) + 1) / (r - 1) ** 2
    return mean, second - mean ** 2, 1.0 / (1 - β * r * r)


@pytest.fixture(scope="module")
def thick_roulette():
    scene = medium_box(THICK_SIGMA_T, THICK_ALBEDO, (0.0, 0.0, 0.0))
    return trace_photons(scene, PhotonTargets(volume=100_000, vrls=300_000, rr_depth=1, seed=2))


def flight_of(power, emissions):
    """k of each record whose power is q^−k / emissions, checked to be a whole number."""
    k = np.log(power[:, 0].astype(np.float64) * emissions) / -math.log(RR_MAX_SURVIVAL)
    np.testing.assert_allclose(k, np.round(k), atol=1e-3)
    return np.round(k).astype(np.int64)


def test_roulette_keeps_the_collision_power_and_rejects_a_missing_division(thick_roulette):
    volume, emissions = thick_roulette.volume, thick_roulette.emissions_per_map["volume"]
    mean, variance, _ = roulette_moments(THICK_ALBEDO)
    observed = float(volume.power[:, 0].sum(dtype=np.float64))
    z = z_score(observed, mean, variance, emissions)
    assert abs(z) < Z_MAX, f"collision power {observed:.4f} per emission with roulette, expected {mean:.4f} (z = {z:.2f})"
    # Records come before their vertex's roulette: the direct photon carries the emitted power.
    direct = (volume.flags & DIRECT) != 0
    assert direct.sum() == emissions and np.all(flight_of(volume.power[direct], emissions) == 0)
    assert flight_of(volume.power, emissions).max() >= 5
    # The paths end sooner (mean 1/(1 − α q)); without the division their power is biased low.
    β = THICK_ALBEDO * RR_MAX_SURVIVAL
    count = volume.count / emissions
    z_count = z_score(count, 1 / (1 - β), β / (1 - β) ** 2, emissions)
    assert abs(z_count) < Z_MAX, f"{count:.4f} collisions per emission, expected {1 / (1 - β):.4f}"
    z_biased = z_score(count, mean, variance, emissions)
    assert z_biased < -Z_MAX, f"undivided powers {count:.4f} per emission pass as {mean:.4f} (z = {z_biased:.2f})"


def test_roulette_keeps_the_vrl_track_length_and_rejects_vrls_without_their_start_division(thick_roulette):
    """T = Σ_{k<K} r^k E_k, with E_k the exponential flights: E[T] = E[S]/σt and
    E[T²] = (E[S²] + E[Σ_{k<K} r^(2k)])/σt². The wrong variant gives each VRL the power from
    before its start's roulette (r^(k−1) for k ≥ 1)."""
    vrls, emissions = thick_roulette.vrls, thick_roulette.emissions_per_map["vrls"]
    σt = THICK_SIGMA_T
    mean_s, variance_s, squares = roulette_moments(THICK_ALBEDO)
    mean, variance = mean_s / σt, (variance_s + mean_s ** 2 + squares) / σt ** 2 - (mean_s / σt) ** 2
    observed = float((vrls.length * vrls.power[:, 0]).sum(dtype=np.float64))
    z = z_score(observed, mean, variance, emissions)
    assert abs(z) < Z_MAX, f"VRL length × power {observed:.5f} per emission, expected {mean:.5f} (z = {z:.2f})"
    k = flight_of(vrls.power, emissions)
    undivided = vrls.power[:, 0] * np.where(k > 0, RR_MAX_SURVIVAL, 1.0)
    wrong = float((vrls.length * undivided).sum(dtype=np.float64))
    z_wrong = z_score(wrong, mean, variance, emissions)
    assert z_wrong < -Z_MAX, f"VRLs without their start's division {wrong:.5f} pass as {mean:.5f} (z = {z_wrong:.2f})"


# ---------------------------------------------------------------------------
# Surface maps in a closed diffuse sphere with a mirror
# ---------------------------------------------------------------------------

SPHERE_REFLECTANCE = 0.5
LASER_ORIGIN, LASER_DIRECTION = np.array([-0.3, 0.0, 0.0]), np.array([0.6, -0.8, 0.0])
MIRROR_Y = -0.5


def mirror_in_sphere():
    t_mirror = (MIRROR_Y - LASER_ORIGIN[1]) / LASER_DIRECTION[1]
    mirror_point = LASER_ORIGIN + t_mirror * LASER_DIRECTION
    scene = mi.load_dict({
        "type": "scene",
        "sphere": {"type": "sphere", "radius": 1.0,
                   "bsdf": {"type": "twosided", "bsdf": {"type": "diffuse", "reflectance":
                                                         {"type": "rgb", "value": SPHERE_REFLECTANCE}}}},
        "mirror": {"type": "rectangle", "bsdf": {"type": "twosided", "bsdf": {"type": "conductor", "material": "none"}},
                   "to_world": T().translate(mirror_point.tolist()).rotate([1, 0, 0], -90).scale(0.1)},
        "laser": {"type": "nlvrl_laser", "origin": LASER_ORIGIN.tolist(), "direction": LASER_DIRECTION.tolist(),
                  "power": 1.0, "color": [1.0, 1.0, 1.0]},
    })
    # Where the reflected beam meets the unit sphere: the only caustic point.
    reflected = LASER_DIRECTION * np.array([1.0, -1.0, 1.0])
    b = mirror_point @ reflected
    t_hit = -b + math.sqrt(b * b - (mirror_point @ mirror_point - 1.0))
    return scene, mirror_point + t_hit * reflected, reflected


@pytest.fixture(scope="module")
def mirror_sphere():
    scene, caustic_point, reflected = mirror_in_sphere()
    return trace_photons(scene, PhotonTargets(global_surface=20_000, caustic_surface=2_000, seed=3,
                                                   **NO_ROULETTE)), caustic_point, reflected


def test_caustic_map_holds_the_mirrored_beam_only(mirror_sphere):
    photons, caustic_point, reflected = mirror_sphere
    caustic, emissions = photons.caustic_surface, photons.emissions_per_map["caustic"]
    assert caustic.count == emissions
    np.testing.assert_allclose(caustic.position, np.tile(caustic_point, (caustic.count, 1)), atol=1e-4)
    np.testing.assert_allclose(caustic.direction, np.tile(reflected, (caustic.count, 1)), atol=1e-5)
    np.testing.assert_allclose(caustic.power, 1.0 / emissions, rtol=1e-5)


def test_global_map_counts_the_diffuse_bounces_after_the_first(mirror_sphere):
    photons, caustic_point, _ = mirror_sphere
    global_map, emissions = photons.global_surface, photons.emissions_per_map["global"]
    ρ = SPHERE_REFLECTANCE
    # Later diffuse hits per emission: K with P(K ≥ k) = ρ^k, mean ρ/(1 − ρ), variance ρ/(1 − ρ)².
    z = z_score(global_map.count / emissions, ρ / (1 - ρ), ρ / (1 - ρ) ** 2, emissions)
    assert abs(z) < Z_MAX, f"{global_map.count / emissions:.4f} global photons per emission, expected {ρ / (1 - ρ)}"
    # Disjoint maps: no global photon sits at the caustic point.
    assert np.linalg.norm(global_map.position - caustic_point, axis=1).min() > 1e-4
    np.testing.assert_allclose(np.linalg.norm(global_map.position, axis=1), 1.0, atol=1e-4)
    np.testing.assert_allclose(global_map.power, 1.0 / emissions, rtol=1e-5)


# ---------------------------------------------------------------------------
# Maps of whole emissions, independent of what else is traced
# ---------------------------------------------------------------------------

def sorted_rows(*columns):
    rows = np.round(np.hstack([np.asarray(c, np.float64).reshape(len(c), -1) for c in columns]), 5)
    return rows[np.lexsort(rows.T[::-1])]


def test_maps_do_not_depend_on_the_other_maps_traced():
    scene = mi.load_dict(scenes.cornell(nonlinear=False, resolution=(8, 8), spp=1, sphere=False))
    both = trace_photons(scene, PhotonTargets(volume=3000, global_surface=6000, seed=5))
    volume_only = trace_photons(scene, PhotonTargets(volume=3000, seed=5))
    global_only = trace_photons(scene, PhotonTargets(global_surface=6000, seed=5))
    assert both.emissions_per_map["volume"] == volume_only.emissions_per_map["volume"]
    assert both.emissions_per_map["global"] == global_only.emissions_per_map["global"]
    v1, v2 = both.volume, volume_only.volume
    np.testing.assert_array_equal(sorted_rows(v1.position, v1.direction, v1.power, v1.flags),
                                  sorted_rows(v2.position, v2.direction, v2.power, v2.flags))
    g1, g2 = both.global_surface, global_only.global_surface
    np.testing.assert_array_equal(sorted_rows(g1.position, g1.power), sorted_rows(g2.position, g2.power))
    other_seed = trace_photons(scene, PhotonTargets(volume=3000, seed=6))
    assert not np.array_equal(np.sort(other_seed.volume.position[:, 0]), np.sort(v2.position[:, 0]))


def test_flags_in_the_cornell_box_with_a_glass_sphere():
    scene = mi.load_dict(scenes.cornell(nonlinear=False, resolution=(8, 8), spp=1))
    volume = trace_photons(scene, PhotonTargets(volume=5000, seed=7)).volume
    flags = volume.flags
    direct, caustic, after_medium = ((flags & f) != 0 for f in (DIRECT, CAUSTIC, AFTER_MEDIUM))
    assert not np.any(direct & after_medium)
    assert np.all(direct[caustic])  # caustic volume photons are first medium collisions
    assert 0 < direct.sum() < volume.count and after_medium.sum() > 0
    assert np.all(np.isfinite(volume.position)) and np.all(volume.power >= 0)


# ---------------------------------------------------------------------------
# Refusals
# ---------------------------------------------------------------------------

@pytest.mark.parametrize("kwargs, message", [
    (dict(volume=-1), "volume"),
    (dict(volume=1.5), "volume"),
    (dict(global_surface=-10), "global_surface"),
    (dict(), "all counts are zero"),
    (dict(volume=10, max_depth=0), "max_depth"),
    (dict(volume=10, max_depth=math.nan), "max_depth"),
    (dict(volume=10, rr_depth=0), r"rr_depth: must be an integer in \[1, 2\^31\)"),
    (dict(volume=10, rr_depth=-3), "rr_depth"),
    (dict(volume=10, rr_depth=2.5), "rr_depth"),
    (dict(volume=10, rr_depth=math.nan), "rr_depth"),
    (dict(volume=10, rr_depth=2**31), "rr_depth"),
    (dict(volume=10, vrl_tolerance=0.5), "vrl_tolerance"),
    (dict(volume=10, seed=-1), "seed"),
])
def test_bad_targets_are_refused(kwargs, message):
    with pytest.raises(ValueError, match=message):
        PhotonTargets(**kwargs)


@pytest.mark.parametrize("value", [0, -3, 2.5, math.nan])
def test_a_bad_rr_depth_is_refused_by_the_vertex_pass_and_the_integrators(value):
    scene = medium_box(1.0, 0.5, (-3.0, 0.0, 0.0))
    with pytest.raises(ValueError, match="rr_depth"):
        next(trace_vertices(scene, lambda vertex: ([vertex.power[0]], vertex.scatter), 1, 10, rr_depth=value))
    for plugin in ("nlvrl_vpm", "nlvrl_vrl", "nlvrl_lighttrace"):
        with pytest.raises((ValueError, RuntimeError), match=r"rr_depth: must be an integer >= 1"):
            mi.load_dict({"type": plugin, "rr_depth": value})


def test_other_depths_compile_no_kernel():
    """max_depth and rr_depth reach the pass's kernels as opaque values: a pass with other
    depths (the roulette on or off, another cap) reuses the compiled kernels."""
    from nlvrl.integrators.common import CompileMeter
    scene = _layered_cube_with_laser(np.array([0.35, 1.0, 0.0]) / np.linalg.norm([0.35, 1.0, 0.0]))
    trace_photons(scene, PhotonTargets(volume=5000, vrls=5000, seed=4))
    for depths in (dict(rr_depth=2), dict(max_depth=7, rr_depth=DEPTH_CAP), dict(max_depth=3, rr_depth=1)):
        meter = CompileMeter().start()
        trace_photons(scene, PhotonTargets(volume=5000, vrls=5000, seed=4, **depths))
        assert meter.stop()["kernels_compiled"] == 0, f"{depths} compiled a kernel"


def test_targets_beyond_memory_are_refused_with_the_estimate():
    targets = PhotonTargets(volume=10**12)
    assert targets.estimated_bytes() == 2 * 4 * 11 * 10**12
    scene = medium_box(1.0, 0.5, (-3.0, 0.0, 0.0))
    with pytest.raises(MemoryError, match=r"need about [0-9.]+ GiB"):
        trace_photons(scene, targets)


def test_scene_without_emitters_is_refused():
    scene = mi.load_dict({"type": "scene", "box": {"type": "cube"}})
    with pytest.raises(ValueError, match="emitter"):
        trace_photons(scene, PhotonTargets(global_surface=10))


def test_volume_photons_without_a_medium_are_refused():
    scene, _, _ = mirror_in_sphere()
    with pytest.raises(ValueError, match="medium"):
        trace_photons(scene, PhotonTargets(volume=10))


def _layered_cube_with_laser(direction):
    return mi.load_dict({
        "type": "scene",
        "medium": {"type": "nlvrl_nonlinear", "sigma_t": 1.0, "albedo": 0.5, "ior_bottom": 1.0, "ior_top": 1.2,
                   "ior_res": 300, "ior_axis": "y", "bbox_min": [-1, -1, -1], "bbox_max": [1, 1, 1]},
        "boundary": {"type": "cube", "bsdf": {"type": "null"}, "interior": {"type": "ref", "id": "medium"}},
        "laser": {"type": "nlvrl_laser", "origin": [0.0, -3.0, 0.0], "direction": list(direction),
                  "power": 1.0, "color": [1.0, 1.0, 1.0]},
    })


def test_a_straight_flight_across_index_faces_is_one_vrl():
    """The laser crosses the 300 layers at normal incidence, so it stays straight:
    even without a chord tolerance its first flight is one VRL (collinear pieces
    share a chord), and the first-flight VRLs carry ∫0^L e^{−σt v} dv of
    length × power per emission."""
    σt, L = 1.0, 2.0
    photons = trace_photons(_layered_cube_with_laser((0.0, 1.0, 0.0)), PhotonTargets(vrls=20_000, seed=8))
    vrls, emissions = photons.vrls, photons.emissions_per_map["vrls"]
    first = (np.abs(vrls.origin[:, [0, 2]]).max(1) < 1e-5) & (vrls.direction[:, 1] > 1 - 1e-6)
    assert first.sum() == emissions  # one chord per first flight
    mean = (1.0 - math.exp(-σt * L)) / σt
    second_moment = 2.0 / σt**2 * (1.0 - math.exp(-σt * L) * (1.0 + σt * L))
    observed = float((vrls.length[first] * vrls.power[first, 1]).sum(dtype=np.float64))
    z = z_score(observed, mean, second_moment - mean**2, emissions)
    assert abs(z) < Z_MAX, f"first-flight length × power {observed:.4f} per emission, expected {mean:.4f} (z = {z:.2f})"


def test_vrls_without_a_tolerance_chain_through_many_index_faces():
    """Without a chord tolerance every face that bends the path ends a VRL, so an
    emission stores about a hundred (more than any per-depth bound): the pass
    must size its buffers by what was stored. The first flight lies in the
    plane z = 0."""
    direction = np.array([0.35, 1.0, 0.0]) / np.linalg.norm([0.35, 1.0, 0.0])
    targets = PhotonTargets(vrls=100_000, max_depth=32, seed=8)
    photons = trace_photons(_layered_cube_with_laser(direction), targets)
    vrls, emissions = photons.vrls, photons.emissions_per_map["vrls"]
    first = (np.abs(vrls.origin[:, 2]) < 1e-6) & (np.abs(vrls.direction[:, 2]) < 1e-6)
    # About one piece per layer crossed (a mean free path crosses ~100): twice the depth bound.
    assert first.sum() > 2 * targets.max_depth * emissions
    assert np.all(np.isfinite(vrls.length)) and np.all(vrls.length >= 0)

def test_a_seed_gives_the_same_records_in_the_same_order():
    """Records reach the device buffers through atomic counters; the pass sorts each batch's
    by emission and value, so two passes with one seed give identical arrays."""
    scene = _layered_cube_with_laser(np.array([0.35, 1.0, 0.0]) / np.linalg.norm([0.35, 1.0, 0.0]))
    first, second = (trace_photons(scene, PhotonTargets(volume=20_000, vrls=20_000, seed=5)) for _ in range(2))
    for a, b in ((first.volume, second.volume), (first.vrls, second.vrls)):
        for x, y in zip(dataclasses.astuple(a), dataclasses.astuple(b)):
            np.testing.assert_array_equal(x, y)


def test_maps_the_scene_cannot_fill_stay_empty_at_once():
    """The layered cube has no surface at all: caustic and global maps are ruled out before
    tracing (under a second, nothing emitted for them); the volume map is filled as asked."""
    import time
    scene = _layered_cube_with_laser((0.0, 1.0, 0.0))
    start = time.perf_counter()
    photons = trace_photons(scene, PhotonTargets(global_surface=100_000, caustic_surface=10_000, seed=1))
    assert time.perf_counter() - start < 1.0
    assert photons.global_surface.count == photons.caustic_surface.count == photons.emissions == 0
    filled = trace_photons(scene, PhotonTargets(volume=5000, global_surface=100_000, caustic_surface=10_000, seed=1))
    assert filled.volume.count >= 5000 and filled.global_surface.count == 0


def test_a_map_that_tracing_finds_unreachable_stops_early():
    """A laser that misses the medium: the volume map stays empty after EMPTY_MAP_EMISSIONS
    emissions (and a batch), not after 2^20."""
    from nlvrl.integrators.photons import EMPTY_MAP_EMISSIONS
    scene = _layered_cube_with_laser((1.0, 0.0, 0.0))   # from (0, -3, 0) along +x: below the cube
    photons = trace_photons(scene, PhotonTargets(volume=10_000, seed=1))
    assert photons.volume.count == 0
    assert EMPTY_MAP_EMISSIONS <= photons.emissions <= 2 * EMPTY_MAP_EMISSIONS


def test_a_scene_loaded_again_gives_the_same_photons_for_the_same_seed():
    """Mitsuba lists a scene's emitters in an order that changes from one load to the next;
    the photon pass picks them in a fixed order, so a six-emitter scene loaded three times
    gives one image for one seed (before, three loads gave image means 1.4831, 1.4764, 1.5012)."""
    props = {"type": "nlvrl_vpm", "caustic_photons": 0, "global_photons": 0, "volume_photons": 5000, "seed": 3}
    images = [np.array(mi.render(mi.load_dict(scenes.furnace_in_vacuum(resolution=(6, 6))),
                                 integrator=mi.load_dict(props), spp=2, seed=3)) for _ in range(3)]
    assert images[0].mean() > 0
    assert all(np.array_equal(images[0], image) for image in images[1:])
