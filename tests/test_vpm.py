"""``nlvrl_vpm``: consistency with Mitsuba's ``volpath``, exact component
sums, refusals of bad input, finite images.

The test scene is a constant-index medium box lit by an area light above it,
out of the camera's view (so no pixel mixes the light's radiance with the
glow), with a diffuse back wall inside the medium: the image is in-scattered
light plus the lit wall, i.e. the beam estimate and the global surface map.
Mitsuba sees ``nlvrl_nonlinear`` as a homogeneous medium, so its ``volpath``
(next-event estimation, converges fast) is the reference.
"""
import math

import numpy as np
import pytest
from scipy import stats

import nlvrl  # noqa: F401  (variant and LLVM set-up before mitsuba)
import drjit as dr
import mitsuba as mi

from nlvrl import scenes

T = mi.ScalarTransform4f
MEDIUM_REF = {"type": "ref", "id": "medium"}


def glow_box(resolution=32, wall=True, emitters=True, medium=True):
    """Medium cube [-1, 1]³ (σt = 1, albedo 0.8), a 0.8-wide area light at
    y = 1.3 facing down, a diffuse wall at z = −0.9; camera at z = 4.5, fov 30."""
    scene = {
        "type": "scene",
        "sensor": {"type": "perspective", "fov": 30,
                   "to_world": T().look_at(origin=[0, 0, 4.5], target=[0, 0, 0], up=[0, 1, 0]),
                   "sampler": {"type": "independent", "sample_count": 1},
                   "film": {"type": "hdrfilm", "width": resolution, "height": resolution,
                            "rfilter": {"type": "box"}, "pixel_format": "rgb"}},
    }
    if medium:
        scene["medium"] = {"type": "nlvrl_nonlinear", "sigma_t": 1.0, "albedo": 0.8, "ior_type": "constant"}
        scene["boundary"] = {"type": "cube", "bsdf": {"type": "null"}, "interior": MEDIUM_REF}
    if emitters:
        scene["light"] = {"type": "rectangle", "to_world": T().translate([0, 1.3, 0]).rotate([1, 0, 0], 90).scale(0.4),
                          "emitter": {"type": "area", "radiance": {"type": "rgb", "value": [10.0, 8.0, 6.0]}}}
    if wall:
        scene["wall"] = {"type": "rectangle", "to_world": T().translate([0, 0, -0.9]).scale(0.9),
                         "bsdf": {"type": "diffuse", "reflectance": {"type": "rgb", "value": [0.6, 0.5, 0.4]}},
                         **({"interior": MEDIUM_REF, "exterior": MEDIUM_REF} if medium else {})}
    return mi.load_dict(scene)


def vpm(**props):
    return mi.load_dict({"type": "nlvrl_vpm", "caustic_photons": 0, **props})


def render(scene, integrator, spp=4, seed=0):
    image = np.array(mi.render(scene, integrator=integrator, spp=spp, seed=seed), np.float64)
    assert np.all(np.isfinite(image))
    return image


# ---------------------------------------------------------------------------
# The photon grid against brute force
# ---------------------------------------------------------------------------

def test_photon_grid_queries_match_brute_force():
    """Beam queries count each photon within r of a segment exactly once (at
    its projection), point queries list every photon within r; photons far
    outside the box (stray ones) do not change the grid."""
    from nlvrl.integrators.photon_grid import PhotonGrid, locality_order

    rng = np.random.default_rng(3)
    lo, hi, radius = np.array([-1.0, -0.5, -1.0]), np.array([1.0, 0.5, 1.0]), 0.07
    photons = np.vstack([rng.uniform(lo, hi, (3000, 3)),
                         np.column_stack([np.linspace(-1, 1, 500), np.zeros(500), np.zeros(500)]),  # a beam
                         [[50.0, 80.0, -90.0]]])  # a stray photon
    grid = PhotonGrid(photons, radius, lo, hi)
    assert np.all(grid.resolution <= np.ceil((hi - lo + 2 * radius) / (2 * radius)))
    order = locality_order(photons, radius, lo, hi)
    assert sorted(order) == list(range(len(photons)))

    n = 400
    origin = rng.uniform(lo, hi, (n, 3))
    direction = rng.normal(size=(n, 3))
    direction[:50] = [1.0, 0.0, 0.0]  # along the beam and axis-aligned
    direction[50:60] = [0.0, 0.0, -1.0]
    direction /= np.linalg.norm(direction, axis=1, keepdims=True)
    length = rng.uniform(0.0, 2.5, n)
    weight = rng.uniform(0.5, 1.5, len(photons))
    device_weight = mi.Float(weight.astype(np.float32))

    def beam_visit(index, t, active):
        return mi.Spectrum(dr.gather(mi.Float, device_weight, index, active))

    total = grid.beam_query(mi.Point3f(origin.T.astype(np.float32)), mi.Vector3f(direction.T.astype(np.float32)),
                            mi.Float(length.astype(np.float32)), beam_visit)
    t = np.einsum("pk,nk->np", photons, direction) - np.einsum("nk,nk->n", origin, direction)[:, None]
    foot = origin[:, None, :] + t[..., None] * direction[:, None, :]
    near = (t >= 0) & (t <= length[:, None]) & (np.linalg.norm(photons[None] - foot, axis=2) <= radius)
    np.testing.assert_allclose(np.array(total)[0], near @ weight, rtol=1e-4, atol=1e-4)

    def point_visit(index, active):
        p = dr.gather(mi.Point3f, grid.positions, index, active)
        inside = active & (dr.squared_norm(p - query) <= radius * radius)
        return mi.Spectrum(dr.select(inside, dr.gather(mi.Float, device_weight, index, inside), 0.0))

    points = rng.uniform(lo, hi, (n, 3))
    query = mi.Point3f(points.T.astype(np.float32))
    total = grid.point_query(query, point_visit)
    within = np.linalg.norm(points[:, None, :] - photons[None], axis=2) <= radius
    np.testing.assert_allclose(np.array(total)[0], within @ weight, rtol=1e-4, atol=1e-4)


# ---------------------------------------------------------------------------
# Consistency with volpath
# ---------------------------------------------------------------------------

RESOLUTION = 32
REGION = (slice(8, 24), slice(8, 24))  # the middle of the box and of the wall
SUB_RUN_PHOTONS = 10_000
COUNTS = (10_000, 40_000, 160_000)
BASE_RADIUS = 0.04
REFERENCE_SPP = 2048


@pytest.mark.slow
def test_converges_to_mitsuba_volpath_as_photons_grow_and_radius_shrinks():
    """Error falls over three photon counts, and the mean over the region at
    the largest agrees with the reference within its standard error.

    Counts N = 10k, 40k, 160k volume and global photons with radius
    r = 0.04·(N/10k)^(−1/4) (relative): kernel bias ∝ r² falls like N^(−1/2),
    variance ∝ 1/(N r²) also like N^(−1/2), so the RMSE should drop by about
    √2 per step (the RMSE is corrected for the reference's own pixel variance).

    At a fixed radius a VPM image is an average over i.i.d. emissions, so the
    mean of K independent passes of N/K photons is the estimator for N photons
    (up to the cut at whole emissions); each count is rendered that way, in
    passes of 10k photons with distinct seeds. The spread of the 16 passes at
    160k gives the standard error of its region mean (15 degrees of freedom);
    the reference's comes from the ``moment`` integrator's per-pixel variances
    (pixels are independent). The test is Welch's t at two-sided level 0.001,
    so an estimator without bias would fail it once in a thousand seed choices;
    the kernel bias at r = 0.02 must be below that noise level, which the
    thesis's darker VPM would not be.
    """
    scene = glow_box(RESOLUTION)
    moment = mi.load_dict({"type": "moment", "nested": {"type": "volpath", "max_depth": 64}})
    raw = np.array(mi.render(scene, integrator=moment, spp=REFERENCE_SPP, seed=1), np.float64)
    reference = raw[..., 0:3]
    reference_variance = np.maximum(raw[..., 6:9] - reference**2, 0.0) / REFERENCE_SPP  # of each pixel's mean
    region_reference = reference[REGION]
    n_values = region_reference.size

    errors, passes_at_largest = [], None
    seed = 0
    for count in COUNTS:
        radius = BASE_RADIUS * (count / COUNTS[0]) ** -0.25
        passes = []
        for _ in range(count // SUB_RUN_PHOTONS):
            integrator = vpm(volume_photons=SUB_RUN_PHOTONS, global_photons=SUB_RUN_PHOTONS,
                             volume_radius=radius, surface_radius=radius, seed=seed)
            passes.append(render(scene, integrator, spp=4, seed=seed)[REGION])
            seed += 1
        image = np.mean(passes, axis=0)
        mse = np.mean((image - region_reference) ** 2) - np.mean(reference_variance[REGION])
        errors.append(math.sqrt(max(mse, 0.0)))
        passes_at_largest = np.array(passes)

    assert errors[0] > errors[1] > errors[2], f"RMSE by count {COUNTS}: {errors}"
    assert errors[2] < 0.75 * errors[0], f"RMSE by count {COUNTS}: {errors}"

    pass_means = passes_at_largest.mean(axis=(1, 2, 3))
    k = len(pass_means)
    vpm_mean, vpm_se = pass_means.mean(), pass_means.std(ddof=1) / math.sqrt(k)
    reference_mean = region_reference.mean()
    reference_se = math.sqrt(reference_variance[REGION].sum()) / n_values
    se = math.hypot(vpm_se, reference_se)
    df = se**4 / (vpm_se**4 / (k - 1))  # Welch–Satterthwaite; the reference's df is huge
    limit = stats.t.ppf(1 - 0.001 / 2, df) * se
    assert abs(vpm_mean - reference_mean) < limit, (
        f"VPM region mean {vpm_mean:.5f} vs volpath {reference_mean:.5f}: difference "
        f"{vpm_mean - reference_mean:+.5f} beyond {limit:.5f} (se {se:.5f}, df {df:.1f})")
    assert abs(vpm_mean / reference_mean - 1) < 0.02


# ---------------------------------------------------------------------------
# Components
# ---------------------------------------------------------------------------

def test_components_add_up_exactly():
    scene = glow_box(16)
    common = dict(volume_photons=5000, global_photons=5000, volume_radius=0.03, surface_radius=0.03, seed=4)
    image = {c: render(scene, vpm(components=c, **common), spp=1)
             for c in ("all", "volume", "single", "multiple", "surface")}
    np.testing.assert_allclose(image["single"] + image["multiple"], image["volume"], rtol=1e-4, atol=1e-7)
    np.testing.assert_allclose(image["volume"] + image["surface"], image["all"], rtol=1e-4, atol=1e-7)
    for c in ("single", "multiple", "surface"):
        assert image[c][4:12, 4:12].mean() > 0.05 * image["all"][4:12, 4:12].mean(), c


# ---------------------------------------------------------------------------
# Bad input and finite images
# ---------------------------------------------------------------------------

@pytest.mark.parametrize("props, message", [
    (dict(volume_photons=-1), "volume_photons"),
    (dict(volume_photons=2.5), "volume_photons"),
    (dict(global_photons=-5), "global_photons"),
    (dict(volume_photons=0, components="volume"), "volume_photons"),
    (dict(global_photons=0, caustic_photons=0, components="surface"), "surface photons"),
    (dict(volume_radius=0.0), "volume_radius"),
    (dict(volume_radius=-0.01), "volume_radius"),
    (dict(surface_radius=float("nan")), "surface_radius"),
    (dict(surface_radius=0.0), "surface_radius"),
    (dict(components="everything"), "components"),
    (dict(camera_rays="bent"), "camera_rays"),
    (dict(radius_units="feet"), "radius_units"),
    (dict(max_depth=0), "max_depth"),
    (dict(seed=-1), "seed"),
    (dict(volume_photons=10**12), r"nlvrl_vpm: volume_photons: the request would need about [0-9.]+ GiB"),
])
def test_bad_properties_are_refused_at_load_time(props, message):
    with pytest.raises((ValueError, RuntimeError, MemoryError), match=message):
        mi.load_dict({"type": "nlvrl_vpm", **props})


def test_scene_without_emitters_is_refused():
    scene = glow_box(4, emitters=False)
    with pytest.raises(ValueError, match="emitter"):
        vpm(volume_photons=100, global_photons=100).render(scene, spp=1)


def test_volume_components_need_a_medium():
    scene = glow_box(4, medium=False)
    with pytest.raises(ValueError, match="medium"):
        vpm(volume_photons=100, components="volume").render(scene, spp=1)
    image = render(scene, vpm(global_photons=2000, components="surface"), spp=1)
    assert image.max() > 0


@pytest.mark.parametrize("name, build, props", [
    ("laser, curved", lambda: scenes.laser(resolution=(24, 24)),
     dict(volume_photons=20_000, components="volume")),
    ("laser, linear camera rays", lambda: scenes.laser(resolution=(24, 24)),
     dict(volume_photons=20_000, components="volume", camera_rays="linear")),
    ("cornell with glass sphere", lambda: scenes.cornell(resolution=(16, 16)),
     dict(volume_photons=5000, global_photons=5000, caustic_photons=200, volume_radius=0.03, surface_radius=0.03)),
    ("foggy mirage", lambda: scenes.mirage(resolution=(32, 16), fog=True),
     dict(volume_photons=20_000, global_photons=0, components="volume", volume_radius=0.01)),
])
def test_images_are_finite_and_lit(name, build, props):
    integrator = mi.load_dict({"type": "nlvrl_vpm", **props})
    image = render(mi.load_dict(build()), integrator, spp=1)
    assert image.max() > 0, name
    record = integrator.record
    assert record["map_bytes"] > 0 and record["trace_s"] > 0 and record["render_s"] > 0
