"""``nlvrl_lighttrace``: exact in the furnaces, per pixel equal to ``nlvrl_volpath``
(and to Mitsuba's ``volpath``) where its straight camera connections are exact,
with power checks; components, determinism, compile once, refusals.

Statistics
----------
- **Image means** (the furnaces). K renders, render k with photon seed and
  render seed k, so the K image means are independent draws, whatever the
  per-pixel noise (heavy-tailed with the camera inside the medium: the
  connection's 1/d²). The average is held to the exact answer by a one-sample
  Student t-test (K − 1 degrees of freedom), at a family-wise level of 1% split
  (Bonferroni) over the file's MEAN_TESTS mean tests; the measured standard
  error must be below a stated bound, so that the test resolves a bias of a few
  of them. Power: the closed furnace's wrong exponent (Le·(n/n_e)¹, as
  ``tests/test_furnace.py``) is rejected.
- **Per pixel** (the Cornell boxes). The light tracer's per-pixel mean and
  variance come from K independent renders, the reference's from Mitsuba's
  ``moment`` integrator (per-sample variance over its spp, in XYZ: a linear map
  of RGB, so the light tracer's renders are mapped to XYZ too). Each value gets
  Welch's t statistic with the Welch–Satterthwaite degrees of freedom (the
  reference's are its spp − 1), and the family of 8×8×3 values is held at 1%
  by Holm's step-down correction. Power: a wrong weight (the transmittance
  dropped, or the other radiance model's index weights) must be rejected by
  the same test, in many pixels.

Scenes
------
- **The closed furnace** (``scenes.furnace``, layered field) with its camera
  turned to the emitting ceiling: a light tracer's straight connections cannot
  end on the mirror that the shipped view looks at (``docs/design.md`` §14).
  Everything the camera sees is the medium and the ceiling, and there the
  straight connection is exact (basic radiance is uniform, §7).
- **The medium-in-vacuum furnace** (``scenes.furnace_in_vacuum``, layered).
- **The constant-index Cornell box** with the small diffuse box and a light
  covering most of the ceiling (as ``tests/test_volpath.py``: a path tracer
  without next-event estimation must hit it), stratified camera samples.
- **A curved Cornell box whose camera rays are linear.** Index 1.0 below
  y = 0.2 and 1.0 → 0.75 above it (the shipped box's gradient, 320 layers), the
  camera low, looking at the lower half: every line of sight stays in constant
  index, so the straight connections are exact, while the light reaches the
  lower half through the gradient (curved photon paths, index weights).
"""
import gc
import math
import random
import sys

import numpy as np
import pytest
from scipy import stats

import nlvrl  # noqa: F401  (variant and LLVM set-up before mitsuba)
import drjit as dr
import mitsuba as mi

from nlvrl import scenes
from nlvrl.integrators import lighttrace as lighttrace_module
from nlvrl.integrators.common import CompileMeter
from nlvrl.media.nonlinear import scene_medium

LE = 1.5
SIGNIFICANCE = 0.01
MEAN_TESTS = 2          # the closed and the vacuum furnace, under basic (plain by identity)
RENDERS = 6
PIXEL_RENDERS = 8       # light-tracer renders behind each per-pixel mean and variance
CORNELL_EMISSIONS = 100_000
CORNELL_SPP = 16        # the camera pass (directly seen light), stratified
REFERENCE_SPP = 4096
MAX_DEPTH = 64
XYZ = np.array([[0.412453, 0.357580, 0.180423], [0.212671, 0.715160, 0.072169], [0.019334, 0.119193, 0.950227]])


def lighttrace(**props):
    return {"type": "nlvrl_lighttrace", "progress": False, **props}


def render(scene, props, spp, seed):
    """(image as float64 numpy, record); ``seed`` is the photon and the render seed."""
    integrator = mi.load_dict({**props, "seed": seed})
    image = np.array(mi.render(scene, integrator=integrator, spp=spp, seed=seed), np.float64)
    assert np.all(np.isfinite(image)) and integrator.record["nonfinite_samples"] == 0
    return image, integrator.record


# ---------------------------------------------------------------------------
# furnaces: exact image means
# ---------------------------------------------------------------------------

CEILING_VIEW = mi.ScalarTransform4f().look_at(origin=list(scenes.FURNACE_CAMERA),
                                              target=[scenes.FURNACE_CAMERA[0], 1.0, scenes.FURNACE_CAMERA[2]],
                                              up=[0, 0, -1])


def closed_furnace(model):
    scene = scenes.furnace(field="layered", wall_radiance=LE, resolution=(8, 8), medium={"radiance": model})
    scene["sensor"]["to_world"] = CEILING_VIEW
    return mi.load_dict(scene)


def vacuum_furnace(model):
    return mi.load_dict(scenes.furnace_in_vacuum(field="layered", wall_radiance=LE, resolution=(8, 8),
                                                 medium={"radiance": model}))


def closed_exact(scene, model, exponent=2.0):
    if model == "plain":
        return LE
    n_camera = float(scene_medium(scene).field.index_at(mi.Point3f(*scenes.FURNACE_CAMERA))[0])
    return LE * (n_camera / scenes.FURNACE_WALL_INDEX) ** exponent


def check_mean(means, expected, max_relative_error, label):
    """The t-test of the module docstring, and the bound on the standard error."""
    means = np.asarray(means)
    error = means.std(ddof=1) / math.sqrt(len(means))
    result = stats.ttest_1samp(means, expected)
    summary = (f"{label}: {means.mean():.5f} ± {error:.5f} (relative {means.mean() / expected - 1:+.4f} ± "
               f"{error / expected:.4f}) vs exact {expected:.5f}, t = {result.statistic:.2f}, p = {result.pvalue:.3g}")
    print(summary)
    assert result.pvalue > SIGNIFICANCE / MEAN_TESTS, summary
    assert error < max_relative_error * expected, summary
    return result


def test_the_ceiling_view_of_the_closed_furnace_sees_no_mirror():
    """The precondition of the closed-furnace test: every corner ray meets the ceiling."""
    sensor = closed_furnace("basic").sensors()[0]
    corners = mi.Point2f(mi.Float([0.0, 1.0, 0.0, 1.0]), mi.Float([0.0, 0.0, 1.0, 1.0]))
    rays, _ = sensor.sample_ray(0.0, 0.5, corners, mi.Point2f(0.5, 0.5))
    si = closed_furnace("basic").ray_intersect(rays)
    assert dr.all(si.is_valid() & (dr.abs(si.p.y - 1.0) < 1e-3))


@pytest.mark.slow
def test_closed_furnace_is_exact_under_both_models():
    """K = 6 renders of 200k emissions under ``basic``: the standard error is ~0.8% of the
    answer (the camera in the medium: 1/d² near it), so the test resolves a bias of ~3%; the
    wrong exponent (20% off) is rejected. ``plain`` is the same paths scaled: the photons carry
    w = n_e² there and the camera w = n(camera)² under ``basic``, so plain = basic·n_e²/n(camera)²
    seed for seed (within 1e-3: the index at the float32 wall points)."""
    scene = closed_furnace("basic")
    images = [render(scene, lighttrace(emissions=200_000), 4, k)[0] for k in range(RENDERS)]
    means = [image.mean() for image in images]
    expected = closed_exact(scene, "basic")
    check_mean(means, expected, 0.015, "closed furnace, basic")
    wrong = stats.ttest_1samp(means, closed_exact(scene, "basic", exponent=1.0))
    assert wrong.pvalue < SIGNIFICANCE, f"the wrong exponent is not rejected (p = {wrong.pvalue:.3g})"
    plain, _ = render(closed_furnace("plain"), lighttrace(emissions=200_000), 4, 0)
    np.testing.assert_allclose(plain * expected / LE, images[0], rtol=1e-3)


@pytest.mark.slow
def test_vacuum_furnace_is_exact_under_both_models():
    """K = 6 renders of 400k emissions under ``basic``: standard error ~0.3% of Le, resolves
    ~1.5% (6 renders of 2M emissions read −0.09% ± 0.17%). The camera sees the medium (splats)
    and, through it, the emitting back wall (the camera pass). Here the two models' weights
    coincide (emitters and camera at index 1, no BSDF surface in the medium: both light weights
    start at 1 and take the null boundaries' factors, and w_cam is 1), so ``plain`` gives the
    same image, seed for seed."""
    scene = vacuum_furnace("basic")
    images = [render(scene, lighttrace(emissions=400_000), 4, k)[0] for k in range(RENDERS)]
    check_mean([image.mean() for image in images], LE, 0.008, "vacuum furnace, basic")
    plain, _ = render(vacuum_furnace("plain"), lighttrace(emissions=400_000), 4, 0)
    np.testing.assert_allclose(plain, images[0], rtol=1e-6)


# ---------------------------------------------------------------------------
# Cornell boxes: per pixel against nlvrl_volpath (and Mitsuba's volpath)
# ---------------------------------------------------------------------------

BIG_LIGHT = {"to_world": mi.ScalarTransform4f().translate([0, 0.99, 0]).rotate([1, 0, 0], 90).scale(0.9),
             "emitter": {"type": "area", "radiance": {"type": "rgb", "value": [1.5, 1.2, 0.6]}}}
LOW_CAMERA = mi.ScalarTransform4f().look_at(origin=[0, -0.5, 3.9], target=[0, -0.7, -1.0], up=[0, 1, 0])
LOW_CAMERA_FOV = 16.0
GRADIENT_FROM = 0.2     # the curved box's index is 1 below this height


def cornell(curved=False, model="basic"):
    """The Cornell box of the module docstring, 8×8, constant index or the curved one."""
    scene = scenes.cornell(resolution=(8, 8), nonlinear=curved, sphere=False)
    scene["light"] = {**scene["light"], **BIG_LIGHT}
    scene["sensor"]["sampler"] = {"type": "stratified", "sample_count": CORNELL_SPP}
    if curved:
        medium = {k: v for k, v in scene["medium"].items() if not k.startswith("ior_")}
        height = np.linspace(-1.001, 1.001, 321)
        centres = (height[1:] + height[:-1]) / 2
        index = np.where(centres < GRADIENT_FROM, 1.0, 1.0 - 0.25 * (centres - GRADIENT_FROM) / (1.0 - GRADIENT_FROM))
        scene["medium"] = {**medium, "ior_values": mi.TensorXf(index.astype(np.float32)), "ior_axis": "y",
                           "radiance": model}
        scene["sensor"] = {**scene["sensor"], "to_world": LOW_CAMERA, "fov": LOW_CAMERA_FOV, "fov_axis": "x"}
    return mi.load_dict(scene)


def to_xyz(images):
    return np.asarray(images) @ XYZ.T


def moments(scene, integrator, spp, seed):
    """Per-pixel mean and per-sample variance (XYZ) of ``spp`` samples."""
    moment = mi.load_dict({"type": "moment", "nested": {"type": integrator, "max_depth": MAX_DEPTH}})
    image = np.array(mi.render(scene, integrator=moment, spp=spp, seed=seed), np.float64)
    m1, m2 = image[..., 3:6], image[..., 6:9]
    return m1, np.maximum(m2 - m1 * m1, 0.0), spp


def light_tracer_moments(scene, renders=PIXEL_RENDERS, emissions=CORNELL_EMISSIONS):
    """Per-pixel mean and variance of one render (XYZ) over ``renders`` seeds, and their count."""
    images = to_xyz([render(scene, lighttrace(emissions=emissions, max_depth=MAX_DEPTH), CORNELL_SPP, 10 + k)[0]
                     for k in range(renders)])
    return images.mean(axis=0), images.var(axis=0, ddof=1), renders


def per_pixel_test(ours, reference):
    """Welch's t per value, Holm's correction at SIGNIFICANCE: (passed, |t| max, rejected count, t)."""
    (m_a, v_a, n_a), (m_b, v_b, n_b) = ours, reference
    a, b = v_a / n_a, v_b / n_b
    t = (m_a - m_b) / np.sqrt(a + b)
    df = (a + b) ** 2 / (a ** 2 / (n_a - 1) + b ** 2 / (n_b - 1))
    p = np.sort(2 * stats.t.sf(np.abs(t), df).ravel())
    m = p.size
    over = p > SIGNIFICANCE / (m - np.arange(m))
    rejected = int(np.argmax(over)) if over.any() else m   # Holm: stop at the first p above its level
    return rejected == 0, float(np.max(np.abs(t))), rejected, t


@pytest.fixture(scope="module")
def constant_box():
    return cornell()


@pytest.fixture(scope="module")
def constant_ours(constant_box):
    return light_tracer_moments(constant_box)


@pytest.fixture(scope="module")
def constant_reference(constant_box):
    return moments(constant_box, "nlvrl_volpath", REFERENCE_SPP, seed=1)


@pytest.mark.slow
def test_constant_index_cornell_box_matches_nlvrl_volpath_per_pixel(constant_ours, constant_reference):
    passed, t_max, rejected, _ = per_pixel_test(constant_ours, constant_reference)
    print(f"constant-index box vs nlvrl_volpath: max |t| {t_max:.2f} over {constant_ours[0].size} values")
    assert passed, f"{rejected} values rejected, max |t| {t_max:.2f}"
    assert np.all(constant_reference[0] > 0)


@pytest.mark.slow
def test_constant_index_cornell_box_matches_mitsuba_volpath_per_pixel(constant_box, constant_ours):
    """Mitsuba sees the constant-index medium as homogeneous; its volpath (next-event
    estimation) is a reference that shares none of nlvrl's code."""
    reference = moments(constant_box, "volpath", 1024, seed=2)
    passed, t_max, rejected, _ = per_pixel_test(constant_ours, reference)
    print(f"constant-index box vs Mitsuba volpath: max |t| {t_max:.2f}")
    assert passed, f"{rejected} values rejected, max |t| {t_max:.2f}"


@pytest.mark.slow
def test_the_per_pixel_test_rejects_a_connection_without_transmittance(constant_box, constant_reference,
                                                                       monkeypatch):
    """The power check: connections with visibility but no e^{−σt ℓ} (optical depths up to 3
    across the box) are rejected in most of the pixels."""
    module = sys.modules["nlvrl.integrators.lighttrace"]
    exact = module.straight_connection

    def visibility_only(scene, medium, **options):
        connection = exact(scene, medium, **options)
        return lambda V, B, active, inside=True: dr.select(connection(V, B, active, inside) > 0, 1.0, 0.0)

    monkeypatch.setattr(module, "straight_connection", visibility_only)
    wrong = light_tracer_moments(constant_box, renders=4, emissions=50_000)
    passed, t_max, rejected, _ = per_pixel_test(wrong, constant_reference)
    assert not passed and rejected > 20, f"{rejected} values rejected, max |t| {t_max:.2f}"


def test_the_low_camera_sees_only_constant_index():
    """The precondition of the curved-box test: the camera and the top edge of its view (the
    highest points it sees, on the back wall) lie below the gradient."""
    sensor = cornell(curved=True).sensors()[0]
    top = mi.Point2f(mi.Float([0.0, 0.5, 1.0]), mi.Float([0.0, 0.0, 0.0]))
    rays, _ = sensor.sample_ray(0.0, 0.5, top, mi.Point2f(0.5, 0.5))
    at_back_wall = rays.o.y + rays.d.y * (-1.0 - rays.o.z) / rays.d.z
    assert dr.all(at_back_wall < GRADIENT_FROM) and dr.all(rays.o.y < GRADIENT_FROM)


@pytest.fixture(scope="module")
def curved_reference():
    return moments(cornell(curved=True), "nlvrl_volpath", REFERENCE_SPP, seed=3)


@pytest.mark.slow
def test_curved_box_with_linear_camera_rays_matches_nlvrl_volpath_per_pixel(curved_reference):
    ours = light_tracer_moments(cornell(curved=True))
    passed, t_max, rejected, _ = per_pixel_test(ours, curved_reference)
    print(f"curved box vs nlvrl_volpath: max |t| {t_max:.2f}")
    assert passed, f"{rejected} values rejected, max |t| {t_max:.2f}"


@pytest.mark.slow
def test_the_per_pixel_test_rejects_the_other_radiance_model(curved_reference):
    """The power check of the index weights: the light tracer under ``plain`` (photons carry
    w = ñ² of the light's index 0.75, the camera none) against the ``basic`` reference."""
    wrong = light_tracer_moments(cornell(curved=True, model="plain"), renders=4, emissions=50_000)
    passed, t_max, rejected, _ = per_pixel_test(wrong, curved_reference)
    assert not passed and rejected > 20, f"{rejected} values rejected, max |t| {t_max:.2f}"


# ---------------------------------------------------------------------------
# components, determinism, compile once
# ---------------------------------------------------------------------------

def test_components_partition_the_image_and_renders_are_deterministic(constant_box):
    """single + multiple + surface = all, seed for seed (float32 rounding of float64 sums);
    the same seed gives the same image bit for bit, another seed another image."""
    parts = {name: render(constant_box, lighttrace(emissions=20_000, components=name), 4, 5)[0]
             for name in ("all", "single", "multiple", "surface")}
    np.testing.assert_allclose(parts["single"] + parts["multiple"] + parts["surface"], parts["all"],
                               rtol=1e-5, atol=1e-7)
    assert all(parts[name].mean() > 0.02 * parts["all"].mean() for name in parts)
    again, record = render(constant_box, lighttrace(emissions=20_000), 4, 5)
    np.testing.assert_array_equal(again, parts["all"])
    assert record["emissions"] == 20_000 and 0 < record["splats"] <= record["connections"]
    assert {"trace_s", "render_s", "total_s", "compile_s", "kernels_compiled"} <= set(record)
    other, _ = render(constant_box, lighttrace(emissions=20_000), 4, 6)
    assert not np.array_equal(other, again)


def compiled_kernels(emissions, seed, resolution):
    """The kernels one render compiled, as operation counts (a freshly loaded box)."""
    gc.collect()   # the previous render's scene
    scene = scenes.cornell(resolution=(resolution, resolution), nonlinear=False, sphere=False)
    integrator = mi.load_dict(lighttrace(emissions=emissions, seed=seed))
    mi.render(mi.load_dict(scene), integrator=integrator, spp=1, seed=seed)
    compiled = [k["operation_count"] for k in CompileMeter.history
                if k["type"] == dr.KernelType.JIT and not k["cache_hit"]]
    assert integrator.record["kernels_compiled"] == len(compiled)
    return compiled


def test_another_emission_count_or_seed_compiles_no_kernel():
    """As ``tests/test_compile_once.py``: after a warm render, another count and seed compile
    nothing; another resolution only the sensor's and the image block's small kernels."""
    draw = random.Random()
    compiled_kernels(20_000, 0, 8)
    assert compiled_kernels(20_000, 0, 8) == [], "a warm render compiled again"
    assert compiled_kernels(20_000 + draw.randrange(1, 5000), draw.randrange(1, 2 ** 31), 8) == []
    assert all(ops < 500 for ops in compiled_kernels(20_000, 0, 8 + draw.randrange(1, 8)))


# ---------------------------------------------------------------------------
# refusals
# ---------------------------------------------------------------------------

@pytest.mark.parametrize("key, value", [("emissions", 0), ("emissions", -5), ("emissions", 2.5),
                                        ("components", "direct"), ("camera_rays", "bent"),
                                        ("max_depth", 0), ("seed", -1), ("mirror_bounces", -1),
                                        ("mirror_bounces", 1.5), ("mirror_bounces", "two"),
                                        ("mirror_bounces", 9), ("camera_table", 4), ("camera_table", 4096),
                                        ("camera_table_knots", 2), ("connection_tolerance", 0.0),
                                        ("connection_tolerance", 0.5), ("connection_iterations", 0)])
def test_bad_properties_are_refused_naming_them(key, value):
    with pytest.raises((RuntimeError, ValueError), match=key):
        mi.load_dict(lighttrace(**{key: value}))


@pytest.mark.parametrize("change, key", [({"rfilter": {"type": "gaussian"}}, "rfilter"),
                                         ({"type": "thinlens", "aperture_radius": 0.1, "focus_distance": 3.0},
                                          "sensor")])
def test_sensors_a_pinhole_connection_cannot_serve_are_refused(change, key):
    scene = scenes.cornell(resolution=(4, 4), nonlinear=False, sphere=False)
    if "rfilter" in change:
        scene["sensor"]["film"] = {**scene["sensor"]["film"], **change}
    else:
        scene["sensor"] = {**scene["sensor"], **change}
    integrator = mi.load_dict(lighttrace(emissions=1000))
    with pytest.raises(ValueError, match=key):
        integrator.render(mi.load_dict(scene), spp=1)


# ---------------------------------------------------------------------------
# planar mirrors: connections to the camera's images
# ---------------------------------------------------------------------------

T = mi.ScalarTransform4f
MIRROR_EMISSIONS = 200_000
MIRROR_REFERENCE_SPP = 8192
MIRROR_VIEW = dict(origin=[0, 0.9, 3.0], target=[0, -0.4, -1], fov=13)
CORNER_VIEW = dict(origin=[0.3, 0.9, 2.0], target=[-1, -0.5, -1], fov=24)
LIGHT_IN_MIRROR_VIEW = dict(origin=[0, 0.9, 3.0], target=[0, 1.2, -1], fov=8)


def mirror_scene(view=MIRROR_VIEW, corner=False, material="Au"):
    """A diffuse floor (y = −1) lit by a large area light above it (y = 1.5, facing down), a
    gold mirror (Mitsuba's ``conductor``) standing on the floor's far edge (z = −1, facing
    the camera), a cube of constant-index fog between them, and, with ``corner``, a second
    gold mirror at x = −1 at right angles to the first. The views: ``MIRROR_VIEW`` sees the
    mirror only, and in it the floor and the fog; ``CORNER_VIEW`` looks into the corner, most
    pixels through both mirrors (either order); ``LIGHT_IN_MIRROR_VIEW`` sees the light in the
    mirror (and, at the bottom, the sky beyond it), never straight. The camera is in vacuum, 8×8."""
    conductor = {"type": "conductor", "material": material}
    scene = {
        "type": "scene",
        "fog": {"type": "nlvrl_nonlinear", "sigma_t": 1.0, "albedo": 0.8, "ior_type": "constant",
                "bbox_min": [-0.6, -0.9, 0.0], "bbox_max": [0.6, 0.1, 1.2]},
        "fog-box": {"type": "cube", "to_world": T().translate([0, -0.4, 0.6]).scale([0.6, 0.5, 0.6]),
                    "bsdf": {"type": "null"}, "interior": {"type": "ref", "id": "fog"}},
        "floor": {"type": "rectangle", "to_world": T().translate([0, -1, 2]).rotate([1, 0, 0], -90).scale([2, 3, 1]),
                  "bsdf": {"type": "diffuse", "reflectance": {"type": "rgb", "value": [0.7, 0.6, 0.5]}}},
        "light": {"type": "rectangle", "to_world": T().translate([0, 1.5, 2]).rotate([1, 0, 0], 90).scale([2, 3, 1]),
                  "emitter": {"type": "area", "radiance": {"type": "rgb", "value": [1.0, 1.0, 1.0]}}},
        "mirror": {"type": "rectangle", "to_world": T().translate([0, 0.25, -1]).scale([2, 1.25, 1]),
                   "bsdf": conductor},
        "sensor": {"type": "perspective", "fov": view["fov"],
                   "to_world": T().look_at(origin=view["origin"], target=view["target"], up=[0, 1, 0]),
                   "sampler": {"type": "stratified", "sample_count": CORNELL_SPP},
                   "film": {"type": "hdrfilm", "width": 8, "height": 8, "rfilter": {"type": "box"},
                            "pixel_format": "rgb"}}}
    if corner:
        scene["side"] = {"type": "rectangle", "bsdf": conductor,
                         "to_world": T().translate([-1, 0.25, 2]).rotate([0, 1, 0], 90).scale([3, 1.25, 1])}
    return mi.load_dict(scene)


SURFACE_PLANES = {"floor": (1, -1.0), "light": (1, 1.5), "mirror": (2, -1.0), "side": (0, -1.0)}


def first_surfaces(scene, bounces=4, grid=24):
    """What the camera's rays through a grid over the film meet, mirror after mirror: one tuple
    of surface names per ray, by the plane hit (Mitsuba merges the two mirrors into one mesh;
    the fog's null box is passed; 'escape' where nothing is met)."""
    sensor = scene.sensors()[0]
    u, v = np.meshgrid((np.arange(grid) + 0.5) / grid, (np.arange(grid) + 0.5) / grid)
    ray, _ = sensor.sample_ray(0.0, 0.5, mi.Point2f(u.ravel(), v.ravel()), mi.Point2f(0.5))
    paths = [[] for _ in range(grid * grid)]
    open_lanes = np.ones(grid * grid, bool)
    for _ in range(bounces):
        dr.eval(ray)   # every bounce then traces the same kernel (cached after the first)
        si = scene.ray_intersect(ray)
        while True:   # through null surfaces
            null = si.is_valid() & mi.has_flag(si.bsdf().flags(), mi.BSDFFlags.Null)
            if not dr.any(null):
                break
            si = dr.select(null, scene.ray_intersect(si.spawn_ray(ray.d)), si)
        points, valid = si.p.numpy().T, si.is_valid().numpy()
        names = [next((name for name, (axis, at) in SURFACE_PLANES.items() if abs(p[axis] - at) < 1e-4), "other")
                 if ok else "escape" for p, ok in zip(points, valid)]
        for k in np.flatnonzero(open_lanes):
            paths[k].append(names[k])
        open_lanes &= np.array([name in ("mirror", "side") for name in names])
        ray = si.spawn_ray(si.to_world(mi.reflect(si.wi)))
    return [tuple(path) for path in paths]


def test_the_mirror_views_see_what_their_tests_need():
    """Preconditions: the mirror view sees the floor only in the mirror (never straight), the
    corner view sees the floor through both mirrors in both orders, the light view sees the
    light in the mirror only (or nothing)."""
    seen = set(first_surfaces(mirror_scene()))
    assert seen == {("mirror", "floor")}, seen
    corner = set(first_surfaces(mirror_scene(CORNER_VIEW, corner=True)))
    assert {("mirror", "side", "floor"), ("side", "mirror", "floor")} <= corner, corner
    light = set(first_surfaces(mirror_scene(LIGHT_IN_MIRROR_VIEW)))
    assert ("mirror", "light") in light and light <= {("mirror", "light"), ("mirror", "escape")}, light


def test_planar_mirrors_are_found_by_plane():
    """The laser tank's mirrors (Mitsuba merges them into one mesh of two planes) are two
    mirrors: the floor y = −149.1 and the wall x = 399.9; the fog box's null cube and the
    diffuse floor are none; a sphere of conductor is curved (skipped)."""
    from nlvrl.media import mirrors
    found = mirrors.planar_mirrors(mi.load_dict(scenes.laser(resolution=(4, 4))))
    planes = sorted((tuple(np.round(np.abs(m.normal), 6)), round(abs(m.offset), 3)) for m in found)
    assert planes == [((0.0, 1.0, 0.0), 149.1), ((1.0, 0.0, 0.0), 399.9)], planes
    scene = mirror_scene(corner=True)
    normals = sorted(tuple(np.round(np.abs(m.normal), 6)) for m in mirrors.planar_mirrors(scene))
    assert normals == [(0.0, 0.0, 1.0), (1.0, 0.0, 0.0)], normals
    curved = mi.load_dict({"type": "scene", "ball": {"type": "sphere", "bsdf": {"type": "conductor"}}})
    assert mirrors.planar_mirrors(curved) == []
    assert mirrors.mirror_sequences(2, 2) == [(0,), (1,), (0, 1), (1, 0)]
    assert len(mirrors.mirror_sequences(3, 3)) == 3 + 6 + 12


def conductor_fresnel(cos_theta, eta, k):
    """The unpolarised Fresnel reflectance of a conductor (the textbook closed form, numpy)."""
    sin2 = 1.0 - cos_theta ** 2
    t0 = eta ** 2 - k ** 2 - sin2
    a2b2 = np.sqrt(t0 ** 2 + 4 * eta ** 2 * k ** 2)
    a = np.sqrt(0.5 * (a2b2 + t0))
    rs = (a2b2 - 2 * a * cos_theta + cos_theta ** 2) / (a2b2 + 2 * a * cos_theta + cos_theta ** 2)
    rp = rs * (cos_theta ** 2 * a2b2 - 2 * a * cos_theta * sin2 + sin2 ** 2) / (
        cos_theta ** 2 * a2b2 + 2 * a * cos_theta * sin2 + sin2 ** 2)
    return 0.5 * (rs + rp)


def test_the_mirror_reflectance_is_the_conductors_fresnel_term():
    """``mirrors.reflectance`` (the delta lobe's weight) on the gold mirror, at incidences from
    0° to 80°, equals the closed-form conductor Fresnel term of the BSDF's η and k per
    channel; the back of a one-sided conductor reflects nothing."""
    from nlvrl.media import mirrors
    scene = mirror_scene()
    params = mi.traverse(scene.shapes()[[s.id() for s in scene.shapes()].index("mirror")])
    eta, k = (np.array(params[f"bsdf.{key}.value"], np.float64).ravel() for key in ("eta", "k"))
    angles = np.radians(np.arange(0, 81, 10))
    direction = mi.Vector3f(np.sin(angles), np.zeros_like(angles), -np.cos(angles))   # toward the mirror
    origin = mi.Point3f(0.0, 0.25, -1.0) - 0.5 * direction
    si = scene.ray_intersect(mi.Ray3f(origin, direction))
    got = np.array(mirrors.reflectance(si, direction, si.is_valid())).T
    expected = conductor_fresnel(np.cos(angles)[:, None], eta[None, :], k[None, :])
    np.testing.assert_allclose(got, expected, rtol=2e-4)
    behind = scene.ray_intersect(mi.Ray3f(mi.Point3f(0.0, 0.25, -2.0), mi.Vector3f(0, 0, 1)))
    assert np.all(np.array(mirrors.reflectance(behind, mi.Vector3f(0, 0, 1), behind.is_valid())) == 0)


@pytest.fixture(scope="module")
def mirror_reference():
    return moments(mirror_scene(), "nlvrl_volpath", MIRROR_REFERENCE_SPP, seed=4)


@pytest.mark.slow
def test_the_floor_seen_only_in_a_mirror_matches_nlvrl_volpath_per_pixel(mirror_reference, monkeypatch):
    """Everything the camera sees is in the gold mirror: the floor, the fog, the fog's shadow.
    Per pixel (Welch, Holm) against ``nlvrl_volpath``; renders after the first compile nothing.
    Power: with the reflectance left out (the mirror taken as perfect: gold reflects 32% of
    blue, 80% of green) the same test rejects the blue (Z) values and more, and without mirror connections (``mirror_bounces=0``) the image loses about
    half of its light."""
    scene = mirror_scene()
    images = [render(scene, lighttrace(emissions=MIRROR_EMISSIONS), CORNELL_SPP, 20 + k) for k in range(PIXEL_RENDERS)]
    assert all(record["kernels_compiled"] == 0 for _, record in images[1:])
    assert images[0][1]["mirror_images"] == 1
    xyz = to_xyz([image for image, _ in images])
    passed, t_max, rejected, _ = per_pixel_test((xyz.mean(0), xyz.var(0, ddof=1), PIXEL_RENDERS), mirror_reference)
    print(f"floor in a mirror vs nlvrl_volpath: max |t| {t_max:.2f}; means {xyz.mean():.4f} vs "
          f"{mirror_reference[0].mean():.4f}")
    assert passed, f"{rejected} values rejected, max |t| {t_max:.2f}"
    without, _ = render(scene, lighttrace(emissions=MIRROR_EMISSIONS, mirror_bounces=0), CORNELL_SPP, 20)
    assert to_xyz(without).mean() < 0.6 * mirror_reference[0].mean()

    from nlvrl.media import mirrors
    monkeypatch.setattr(mirrors, "reflectance", lambda si, direction, active: dr.select(active, 1.0, 0.0))
    wrong = to_xyz([render(scene, lighttrace(emissions=MIRROR_EMISSIONS // 2), CORNELL_SPP, 30 + k)[0]
                    for k in range(PIXEL_RENDERS)])
    passed, t_max, rejected, _ = per_pixel_test((wrong.mean(0), wrong.var(0, ddof=1), PIXEL_RENDERS),
                                                mirror_reference)
    print(f"reflectance left out: {rejected} values rejected, max |t| {t_max:.2f}")
    assert not passed and rejected > 40, f"{rejected} values rejected, max |t| {t_max:.2f}"


@pytest.mark.slow
def test_two_mirrors_at_right_angles_match_nlvrl_volpath_per_pixel():
    """The corner view: most pixels see the floor after two reflections (either order), some
    after one, some straight. Per pixel against ``nlvrl_volpath``; power: with one bounce
    (``mirror_bounces=1``) the two-reflection light is missing and the test rejects."""
    scene = mirror_scene(CORNER_VIEW, corner=True)
    reference = moments(scene, "nlvrl_volpath", MIRROR_REFERENCE_SPP, seed=5)
    xyz = to_xyz([render(scene, lighttrace(emissions=MIRROR_EMISSIONS // 2), CORNELL_SPP, 40 + k)[0]
                  for k in range(PIXEL_RENDERS)])
    passed, t_max, rejected, _ = per_pixel_test((xyz.mean(0), xyz.var(0, ddof=1), PIXEL_RENDERS), reference)
    print(f"corner of two mirrors vs nlvrl_volpath: max |t| {t_max:.2f}; means {xyz.mean():.4f} vs "
          f"{reference[0].mean():.4f}")
    assert passed, f"{rejected} values rejected, max |t| {t_max:.2f}"
    one = to_xyz([render(scene, lighttrace(emissions=MIRROR_EMISSIONS // 4, mirror_bounces=1), CORNELL_SPP,
                         50 + k)[0] for k in range(4)])
    passed, t_max, rejected, _ = per_pixel_test((one.mean(0), one.var(0, ddof=1), 4), reference)
    print(f"one bounce: {rejected} values rejected, max |t| {t_max:.2f}")
    assert not passed and rejected > 30, f"{rejected} values rejected, max |t| {t_max:.2f}"


def test_an_emitter_seen_in_a_mirror_comes_from_the_camera_pass():
    """The light seen in the gold mirror (``surface``: no photon vertex is in view): the
    camera pass reflects its rays at the planar mirror, as Mitsuba's ``path`` does (its
    emitter hit through a delta lobe is exact: the two agree to float precision per pixel,
    for the same samples' spread); with ``mirror_bounces=0`` the view is black."""
    scene = mirror_scene(LIGHT_IN_MIRROR_VIEW)
    ours, _ = render(scene, lighttrace(emissions=1000, components="surface"), 64, 1)
    reference = np.array(mi.render(scene, integrator=mi.load_dict({"type": "path", "max_depth": 3}), spp=64,
                                   seed=1), np.float64)
    np.testing.assert_allclose(ours, reference, rtol=1e-3)
    assert 0.3 < ours.mean() < 1.0
    black, _ = render(scene, lighttrace(emissions=1000, components="surface", mirror_bounces=0), 64, 1)
    assert np.all(black == 0)


def test_sequences_ending_on_a_mirror_out_of_view_are_skipped():
    """The laser tank's camera never sees its wall (not even in the floor): of the 4 sequences,
    (floor) and (wall, floor) remain; the closed furnace's ceiling view sees none of its four
    mirror walls, so none of its 16 sequences remains."""
    integrator = mi.load_dict(lighttrace())
    laser = mi.load_dict(scenes.laser(resolution=(4, 4)))
    found, images = integrator._images(laser, laser.sensors()[0])
    ends = {tuple(np.round(np.abs(image.mirrors[-1].normal), 6)) for image in images}
    assert len(found) == 2 and len(images) == 2 and ends == {(0.0, 1.0, 0.0)}
    furnace = closed_furnace("basic")
    found, images = integrator._images(furnace, furnace.sensors()[0])
    assert len(found) == 4 and images == []


# ---------------------------------------------------------------------------
# curved camera rays (docs/design.md §16)
# ---------------------------------------------------------------------------

CURVED_TABLE = {"camera_table": 64, "camera_table_knots": 128}


def test_curved_camera_rays_at_constant_index_give_the_linear_image():
    """At constant index a curved connection is the straight one (J = d², through the mirrors
    the unfolded distance²): the same photon paths give the linear image, splat for splat, but
    for splats on a pixel's edge (float32 directions) and on the film's."""
    scene = mi.load_dict(scenes.laser(resolution=(24, 24), nonlinear=False))
    linear, linear_record = render(scene, lighttrace(emissions=40_000, components="multiple"), 1, 5)
    curved, record = render(scene, lighttrace(emissions=40_000, components="multiple", camera_rays="curved",
                                              **CURVED_TABLE), 1, 5)
    assert record["camera_rays"] == "curved" and record["connection_miss_rate"] == 0.0
    assert linear_record["splats"] > 3000
    assert abs(record["splats"] / linear_record["splats"] - 1.0) < 0.003
    assert abs(curved.mean() / linear.mean() - 1.0) < 0.003
    assert np.abs(curved - linear).sum() / np.abs(linear).sum() < 0.01


def test_curved_camera_rays_warn_where_the_connections_miss(monkeypatch):
    """The layered tank's camera rays break into branches in its 640 layers, and a coarse scan
    (8 angles, one regula falsi step) does not resolve them: the render measures the share its
    connections miss (on 4096 rays here), records it and warns."""
    monkeypatch.setattr(lighttrace_module, "MISS_SAMPLES", 4096)
    scene = mi.load_dict(scenes.laser(resolution=(16, 16)))
    with pytest.warns(UserWarning, match="miss"):
        _, record = render(scene, lighttrace(emissions=2_000, components="multiple", camera_rays="curved",
                                             connection_scan=8, connection_iterations=1, **CURVED_TABLE), 1, 0)
    assert 0.01 < record["connection_miss_rate"] < 0.5 and record["connection_miss_error"] > 0


@pytest.mark.slow
@pytest.mark.filterwarnings("ignore:nlvrl_lighttrace. the curved camera connections miss")
def test_curved_camera_rays_keep_the_vacuum_furnace_exact(monkeypatch):
    """The medium-in-vacuum furnace (layered bump 1.1 → 1.35 → 1.1, camera outside) sees Le
    through curved camera rays too: its connections miss ~0.6% there (docs/design.md §16; each
    render measures it on 2048 rays here), and 3 renders of 30k emissions resolve about ±4%
    (4 × 40k read +0.9% ± 1.2%)."""
    monkeypatch.setattr(lighttrace_module, "MISS_SAMPLES", 2048)
    scene = vacuum_furnace("basic")
    images, misses = [], []
    for k in range(3):
        image, record = render(scene, lighttrace(emissions=30_000, camera_rays="curved", **CURVED_TABLE), 4, k)
        images.append(image)
        misses.append(record["connection_miss_rate"])
    print(f"curved camera rays: connections miss {np.mean(misses):.2%}")
    check_mean([image.mean() for image in images], LE, 0.03, "vacuum furnace, curved camera rays")
