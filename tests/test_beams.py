"""Photon beams from the VRL set: the beam × camera-ray kernel against a float64
quadrature of the 1-D blur, the range query against brute force, and the
estimator against photon points, Mitsuba's volpath and its own components."""
import numpy as np
import pytest

import nlvrl  # noqa: F401
import drjit as dr
import mitsuba as mi

from nlvrl.integrators.beams import PhotonBeams, beam_camera_estimate
from nlvrl.integrators.photons import VRLRecords
from nlvrl.media.phase import hg_eval
from nlvrl.tree import build_tree, split_segments
from nlvrl.tree.ranges import RangeTree, segment_range_sum

from recording import vectors


def _unit(v):
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def beam_configurations(rng, count, radius):
    """Camera chords and beams that pass within about ``radius`` of each other:
    a third at random angles, a third nearly parallel (sin θ from 1e-4 to
    1e-2), a third crossing (|u| < radius / 100)."""
    x = rng.uniform(-1, 1, (count, 3))
    ωc = _unit(rng.normal(size=(count, 3)))
    s = rng.uniform(0.5, 3.0, count)
    t_c = rng.uniform(-0.2, 1.2, count) * s       # the crossing, sometimes off the chord
    t = rng.uniform(0.5, 3.0, count)
    t_b = rng.uniform(-0.2, 1.2, count) * t       # and sometimes off the beam
    kind = np.arange(count) % 3
    random_dir = _unit(rng.normal(size=(count, 3)))
    side = _unit(np.cross(ωc, rng.normal(size=(count, 3))))
    sin_θ = 10 ** rng.uniform(-4, -2, count)
    nearly_parallel = _unit(ωc * np.sqrt(1 - sin_θ[:, None] ** 2) * rng.choice([-1, 1], (count, 1))
                            + side * sin_θ[:, None])
    ωb = np.where((kind == 1)[:, None], nearly_parallel, random_dir)
    normal = _unit(np.cross(ωc, ωb))
    u = np.where(kind == 2, rng.uniform(-0.01, 0.01, count), rng.uniform(-1.3, 1.3, count)) * radius
    # The beam's point nearest the camera line is x + t_c ωc + u n; its origin lies t_b before it.
    y = x + t_c[:, None] * ωc + u[:, None] * normal - t_b[:, None] * ωb
    return x, ωc, s, y, ωb, t


def ribbon_quadrature(x, ωc, s, y, ωb, t, Φ, radius, σs, σt, g, thickness=1e-7, nodes=16):
    """float64: the camera segment's integral of σs f e^{−σt τ} times the blurred beam,
    a ribbon y + t_b ωb + w n (|w| < r, 0 ≤ t_b ≤ t) of flux density Φ/(2r) per area,
    thickened to a slab of ``thickness`` along its normal m. Gauss–Legendre over
    the part of the segment inside the slab (the indicators are linear in τ)."""
    n = _unit(np.cross(ωc, ωb))
    m = np.cross(ωb, n)
    gl_x, gl_w = np.polynomial.legendre.leggauss(nodes)
    out = np.zeros((len(s), 3))
    for i in range(len(s)):
        d = x[i] - y[i]
        lo, hi = 0.0, s[i]
        if abs(np.dot(n[i], d)) >= radius:          # w is constant along the camera line
            continue
        for offset, slope, a, b in ((np.dot(m[i], d), np.dot(m[i], ωc[i]), -thickness / 2, thickness / 2),
                                    (np.dot(ωb[i], d), np.dot(ωb[i], ωc[i]), 0.0, t[i])):
            if abs(slope) < 1e-300:
                if not a <= offset <= b:
                    lo, hi = 1.0, 0.0
                continue
            τa, τb = sorted(((a - offset) / slope, (b - offset) / slope))
            lo, hi = max(lo, τa), min(hi, τb)
        if hi <= lo:
            continue
        τ = 0.5 * (hi - lo) * gl_x + 0.5 * (hi + lo)
        integrand = σs * hg_eval(g, -np.dot(ωb[i], ωc[i])) * np.exp(-σt * τ) / (2 * radius) / thickness
        out[i] = Φ[i] * 0.5 * (hi - lo) * np.dot(gl_w, integrand)
    return out


def test_kernel_matches_the_quadrature_of_the_1d_blur():
    rng = np.random.default_rng(1)
    count, radius, σs, σt, g = 3000, 0.05, 0.7, 0.9, 0.3
    # The oracle sees the float32 inputs the kernel sees.
    x, ωc, s, y, ωb, t = (a.astype(np.float32).astype(np.float64) for a in beam_configurations(rng, count, radius))
    Φ = rng.uniform(0.5, 2.0, (count, 3))
    value, point = beam_camera_estimate(vectors(x, mi.Point3f), vectors(ωc), mi.Float(s), vectors(y, mi.Point3f),
                                        vectors(ωb), mi.Float(t), vectors(Φ, mi.Color3f), radius, σs, σt, g)
    value = np.array(value).T
    expected = ribbon_quadrature(x, ωc, s, y, ωb, t, Φ, radius, σs, σt, g)
    assert np.all(np.isfinite(value))
    # Configurations within float32 resolution of an indicator's edge can go either way.
    n = _unit(np.cross(ωc, ωb))
    u = np.einsum("ij,ij->i", x - y, n)
    sin_θ = np.linalg.norm(np.cross(ωc, ωb), axis=1)
    t_c = np.einsum("ij,ij->i", np.cross(y - x, ωb), np.cross(ωc, ωb)) / sin_θ ** 2
    t_b = np.einsum("ij,ij->i", np.cross(y - x, ωc), np.cross(ωc, ωb)) / sin_θ ** 2
    slack = 1e-5 / sin_θ
    edge = ((np.abs(np.abs(u) - radius) < 1e-5) | (np.abs(t_c) < slack) | (np.abs(t_c - s) < slack)
            | (np.abs(t_b) < slack) | (np.abs(t_b - t) < slack))
    kind = np.arange(count) % 3
    np.testing.assert_allclose(value[~edge], expected[~edge], rtol=1e-3, atol=1e-6)
    for k in range(3):  # every family is exercised, with hits and misses
        hits = (expected[:, 0] > 0) & (kind == k) & ~edge
        assert hits.sum() > 100 and ((expected[:, 0] == 0) & (kind == k)).sum() > 50
    assert edge.mean() < 0.05
    # The nearest beam point is the crossing.
    hit = expected[:, 0] > 0
    nearest = y + t_b[:, None] * ωb
    # Its float32 error grows as 1/sin θ along near-parallel lines, where a shift along them changes nothing.
    error = np.abs(np.array(point).T - nearest).max(axis=1)
    assert np.all((error <= 1e-4 + 1e-6 / sin_θ)[hit])


def test_exactly_parallel_lines_give_zero_not_nan():
    x = vectors(np.zeros((2, 3)), mi.Point3f)
    ω = vectors(np.tile([0.0, 0.0, 1.0], (2, 1)))
    y = vectors([[0.01, 0.0, 0.0], [0.0, 0.0, 0.0]], mi.Point3f)
    value, _ = beam_camera_estimate(x, ω, mi.Float(1.0), y, ω, mi.Float(1.0), mi.Color3f(1.0), 0.05, 1.0, 1.0, 0.0)
    assert np.all(np.array(value) == 0)


def random_segments(rng, count, box=1.0, length=(0.05, 0.6)):
    origin = rng.uniform(-box, box, (count, 3))
    direction = _unit(rng.normal(size=(count, 3)))
    return origin, direction, rng.uniform(*length, count)


def segment_distances(p, u, lu, q, v, lv):
    """float64 distances between every segment p + [0, lu]·u and every q + [0, lv]·v, (len(p), len(q)).

    The squared distance is a convex quadratic on the rectangle of the two
    parameters: its minimum is the unconstrained one if that lies inside, or
    else the best of the four edges, each minimised by clamping."""
    w = p[:, None, :] - q[None, :, :]
    b = u @ v.T
    d, e = np.einsum("ij,ikj->ik", u, w), np.einsum("kj,ikj->ik", v, w)
    lu, lv = lu[:, None] + 0 * b, lv[None, :] + 0 * b

    def dist(a, c):
        return np.linalg.norm(w + a[..., None] * u[:, None, :] - c[..., None] * v[None, :, :], axis=2)

    denom = 1 - b * b
    with np.errstate(divide="ignore", invalid="ignore"):
        a0, c0 = (b * e - d) / denom, (e - b * d) / denom
    inside = (denom > 1e-12) & (a0 >= 0) & (a0 <= lu) & (c0 >= 0) & (c0 <= lv)
    best = np.where(inside, dist(np.where(inside, a0, 0), np.where(inside, c0, 0)), np.inf)
    for a in (np.zeros_like(b), lu):                       # edges a = 0, a = lu: c = clamp(e + b a)
        best = np.minimum(best, dist(a, np.clip(e + b * a, 0, lv)))
    for c in (np.zeros_like(b), lv):                       # edges c = 0, c = lv: a = clamp(b c − d)
        best = np.minimum(best, dist(np.clip(b * c - d, 0, lu), c))
    return best


@pytest.mark.parametrize("method", ["ploc", "lbvh"])
def test_range_query_visits_every_beam_within_the_radius(method):
    """The tree walk against brute force over all beams: the same sum of a
    table, taken over the beams whose segment passes within r of the query,
    while most of the tree is never entered."""
    rng = np.random.default_rng(2)
    n, q, radius = 2000, 512, 0.03
    o, d, t = random_segments(rng, n)
    power = rng.uniform(0.1, 1.0, (n, 3))
    tree = RangeTree.from_tree(build_tree(o, d, t, power, method=method))
    x, ωc, s = random_segments(rng, q, length=(0.2, 1.0))
    weights = rng.uniform(0.5, 1.5, n)

    # Brute force: exact segment–segment distances of every pair (float64).
    near = segment_distances(x, ωc, s, o, d, t) < radius * 0.98
    table = mi.Float(weights.astype(np.float32))
    lane = dr.arange(mi.UInt32, q)
    near_dr = mi.Bool(near.ravel())

    def leaf_estimate(index, active):
        inside = dr.gather(mi.Bool, near_dr, lane * n + index, active)
        return mi.Spectrum(dr.select(inside, dr.gather(mi.Float, table, index, active), 0.0))

    result = segment_range_sum(tree, vectors(x, mi.Point3f), vectors(ωc), mi.Float(s), radius, leaf_estimate)
    expected = (near * weights[None]).sum(axis=1)
    np.testing.assert_allclose(np.array(result.estimate)[0], expected, rtol=1e-5, atol=1e-5)
    assert near.sum() > q  # the queries do meet beams
    assert np.array(result.leaves).mean() < 0.2 * n


def test_beam_set_equals_the_sum_of_its_kernels():
    """PhotonBeams.chord (tree walk) against the kernel summed over every beam."""
    rng = np.random.default_rng(3)
    n, q, radius, σs, σt, g = 1500, 256, 0.04, 0.6, 0.8, -0.2
    o, d, t = random_segments(rng, n)
    power = rng.uniform(0.1, 1.0, (n, 3))
    beams = PhotonBeams(VRLRecords(o, d, t, power, np.zeros(n, np.uint32)), radius)
    x, ωc, s = random_segments(rng, q, length=(0.2, 1.0))
    got = np.array(beams.chord(vectors(x, mi.Point3f), vectors(ωc), mi.Float(s), σs, σt, g).estimate).T
    lanes, index = np.repeat(np.arange(q), n), np.tile(np.arange(n), q)
    every, _ = beam_camera_estimate(vectors(x[lanes], mi.Point3f), vectors(ωc[lanes]), mi.Float(s[lanes]),
                                    vectors(o[index], mi.Point3f), vectors(d[index]), mi.Float(t[index]),
                                    vectors(power[index], mi.Color3f), radius, σs, σt, g)
    expected = np.array(every).T.reshape(q, n, 3).sum(axis=1)
    np.testing.assert_allclose(got, expected, rtol=1e-4, atol=1e-6)
    assert np.count_nonzero(expected[:, 0]) > q // 4


def test_beams_cut_into_pieces_give_the_same_estimate():
    """The estimate is a sum over each beam's point nearest the camera line, so a beam cut
    into pieces for the tree (beam_piece_fraction) adds up to the whole beam: only the piece
    that holds that point contributes."""
    rng = np.random.default_rng(5)
    n, q, radius, σs, σt, g = 600, 256, 0.04, 0.6, 0.8, 0.3
    o, d, t = random_segments(rng, n)
    power = rng.uniform(0.1, 1.0, (n, 3))
    records = VRLRecords(o, d, t, power, np.zeros(n, np.uint32))

    def cut(*segments):
        return split_segments(*segments, 0.05)[:4]

    whole, pieces = PhotonBeams(records, radius), PhotonBeams(records, radius, pieces=cut)
    assert whole.pieces == n and pieces.pieces > 3 * n
    x, ωc, s = random_segments(rng, q, length=(0.2, 1.0))
    queries = (vectors(x, mi.Point3f), vectors(ωc), mi.Float(s), σs, σt, g)
    expected, got = (np.array(b.chord(*queries).estimate).T for b in (whole, pieces))
    np.testing.assert_allclose(got, expected, rtol=1e-4, atol=1e-7)
    assert np.count_nonzero(expected[:, 0]) > q // 4


@pytest.mark.parametrize("radius", [0.0, -1.0, float("nan"), float("inf")])
def test_bad_beam_radius_is_refused(radius):
    with pytest.raises(Exception, match="beam_radius: must be a finite number > 0"):
        mi.load_dict({"type": "nlvrl_vrl", "beam_radius": radius})
    with pytest.raises(Exception, match="single_scattering: unknown value .*allowed: beams, photons"):
        mi.load_dict({"type": "nlvrl_vrl", "single_scattering": "points"})


# ---------------------------------------------------------------------------
# renders: the partition, and beams against photon points and Mitsuba
# ---------------------------------------------------------------------------

from tests.test_vrl import agree, laser_box, quadrant_means  # noqa: E402

T = mi.ScalarTransform4f
RENDERS = 6


def area_lit_box(resolution=8):
    """A cube of constant-index medium under a square area light that faces down into it.
    The light is out of the camera's view and every surface is black, so Mitsuba's
    ``volpath`` with ``max_depth=2`` is exactly single scattering."""
    return mi.load_dict({
        "type": "scene",
        "fog": {"type": "nlvrl_nonlinear", "sigma_t": 1.2, "albedo": 0.8, "ior_type": "constant"},
        "cube": {"type": "cube", "bsdf": {"type": "null"}, "interior": {"type": "ref", "id": "fog"}},
        "light": {"type": "rectangle", "to_world": T().translate([0.3, 1.6, 0]).rotate([1, 0, 0], 90).scale(0.7),
                  "bsdf": {"type": "diffuse", "reflectance": {"type": "rgb", "value": [0.0] * 3}},
                  "emitter": {"type": "area", "radiance": {"type": "rgb", "value": [4.0] * 3}}},
        "sensor": {"type": "perspective", "fov": 45,
                   "to_world": T().look_at(origin=[0.2, -0.2, -3.5], target=[0, -0.3, 0], up=[0, 1, 0]),
                   "sampler": {"type": "stratified", "sample_count": 16},
                   "film": {"type": "hdrfilm", "width": resolution, "height": resolution,
                            "rfilter": {"type": "box"}, "pixel_format": "rgb"}},
    })


def halves(images):
    """Means of the left and right image halves per render: (K, 2) from (K, H, W)."""
    k, h, w = images.shape
    return images.reshape(k, h, 2, w // 2).mean(axis=(1, 3))


def quadrants(scene, props, spp, renders=RENDERS, regions=quadrant_means):
    """Region means (renders, 4) of the channel mean; render k uses photon and render seed k."""
    means = []
    for k in range(renders):
        integrator = dict(props) if props["type"] == "volpath" else {**props, "seed": k}
        image = np.array(mi.render(scene, integrator=mi.load_dict(integrator), spp=spp, seed=1000 + k), np.float64)
        assert np.all(np.isfinite(image))
        means.append(image.mean(axis=2))
    return regions(np.array(means))


def test_components_sum_exactly():
    """single + multiple = volume: the direct beams, the indirect beams and the connections
    partition the VRL set, from one photon pass (same seed)."""
    scene = laser_box()
    images = {}
    for components in ("single", "multiple", "volume"):
        integrator = mi.load_dict({"type": "nlvrl_vrl", "components": components, "vrl_count": 1500, "seed": 4})
        images[components] = np.array(mi.render(scene, integrator=integrator, spp=4, seed=2), np.float64)
    np.testing.assert_allclose(images["single"] + images["multiple"], images["volume"], rtol=1e-4, atol=1e-7)
    assert images["single"].mean() > 0.1 * images["volume"].mean()
    assert images["multiple"].mean() > 0.1 * images["volume"].mean()


@pytest.mark.slow
def test_single_scattering_through_beams_matches_mitsuba_volpath():
    """Area-lit, constant index: ``single`` through beams against Mitsuba's volpath at
    ``max_depth=2`` with black surfaces, and against ``nlvrl_vpm``'s ``single``
    (quadrant means of K renders, Welch at 1% family-wise)."""
    scene = area_lit_box()
    reference = quadrants(scene, {"type": "volpath", "max_depth": 2}, 256)
    beams = quadrants(scene, {"type": "nlvrl_vrl", "components": "single"}, 4)
    points = quadrants(scene, {"type": "nlvrl_vpm", "components": "single", "volume_photons": 40_000}, 4)
    for name, ours in (("beams", beams), ("nlvrl_vpm", points)):
        same, t = agree(ours, reference)
        assert same, f"{name}: t = {t}, {ours.mean(0)} vs volpath {reference.mean(0)}"
    # Power: in the two lit quadrants (near the light) the standard error of the
    # difference is below 2.5% of the mean, so an error of 10% would be seen.
    error = np.sqrt(beams.var(0, ddof=1) / RENDERS + reference.var(0, ddof=1) / RENDERS)
    lit = reference.mean(0) > 0.2 * reference.mean(0).max()
    assert lit.sum() == 2 and np.all(error[lit] < 0.025 * reference.mean(0)[lit]), error / reference.mean(0)


def laser_line_integral(scene, integrator, resolution=16, fov=40.0, steps=200_000):
    """The exact image of single scattering from ``laser_box``'s beam, as left/right half means.

    The direct flux Φ0 e^{−σt (x+1)} along the beam (x ∈ [−1, 1], Φ0 the channel mean of the
    pass's direct VRL powers, the flux that entered) scatters with σs/(4π) towards the camera at
    (0, 0, −4), leaving the cube through z = −1 (a quarter of the way). Each element adds
    dI/d² to ∫ L dω of the pixel it projects into, which is divided by the pixel's solid angle
    (pinhole, cos³ law). The beam runs along the border of the middle rows: half to each."""
    from nlvrl.integrators.photons import DIRECT
    vrls = integrator.prepare(scene).vrls
    flux = vrls.power[(vrls.flags & DIRECT) != 0].sum(axis=0).mean()
    σt, σs = 2.0, 1.6
    x = -1 + (np.arange(steps) + 0.5) * (2 / steps)
    distance = np.hypot(x, 4.0)
    element = σs / (4 * np.pi) * flux * np.exp(-σt * (x + 1) - σt * distance / 4) * (2 / steps) / distance ** 2
    half_width = np.tan(np.radians(fov / 2))
    tan_x = x / 4.0
    column = np.floor((1 - tan_x / half_width) / 2 * resolution).astype(int)   # image x runs along −x
    solid_angle = (2 * half_width / resolution) ** 2 / (1 + tan_x ** 2) ** 1.5
    image = np.zeros((1, resolution, resolution))
    for row in (resolution // 2 - 1, resolution // 2):
        np.add.at(image[0, row], column, 0.5 * element / solid_angle)
    return halves(image)[0]


@pytest.mark.slow
def test_single_scattering_of_a_laser_matches_its_line_integral():
    """Beams against the exact image of a laser's single scattering in a medium cube (a
    delta light, which Mitsuba's path tracers cannot render): Z-test on the half means of
    K renders, 64 spp against the thin beam's aliasing. Power: photon points at the same
    radius are 3% dark where the beam enters the medium (their kernel reaches outside it,
    where no camera chord gathers), and the test rejects them."""
    scene = laser_box()
    props = {"type": "nlvrl_vrl", "components": "single", "vrl_count": 8000, "beam_radius": 0.02}
    exact = laser_line_integral(scene, mi.load_dict(props))
    renders = 12

    def z_scores(props):
        ours = quadrants(scene, props, 64, renders=renders, regions=halves)
        return (ours.mean(0) - exact) / (ours.std(0, ddof=1) / np.sqrt(renders)), ours.mean(0) / exact

    z, ratio = z_scores(props)
    assert np.all(np.abs(z) < 3.0), (z, ratio)
    assert np.all(np.abs(ratio - 1) < 0.02), ratio
    z, ratio = z_scores({**props, "single_scattering": "photons", "volume_photons": 200_000, "volume_radius": 0.02})
    assert np.any(np.abs(z) > 4.0), (z, ratio)


@pytest.mark.slow
def test_beams_agree_with_photon_points_at_a_small_radius():
    """Consistency: at a quarter of that radius and high counts, beams and photon points
    estimate the same single scattering (Welch on the half means, 1% family-wise)."""
    scene = laser_box()
    common = {"type": "nlvrl_vrl", "components": "single", "vrl_count": 8000}
    beams = quadrants(scene, {**common, "beam_radius": 0.005}, 64, regions=halves)
    points = quadrants(scene, {**common, "single_scattering": "photons", "volume_photons": 400_000,
                               "volume_radius": 0.005}, 64, regions=halves)
    same, t = agree(beams, points)
    assert same, f"t = {t}: beams {beams.mean(0)} vs photons {points.mean(0)}"
    error = np.sqrt(beams.var(0, ddof=1) / RENDERS + points.var(0, ddof=1) / RENDERS)
    assert np.all(error < 0.06 * points.mean(0)), error / points.mean(0)


def test_the_indirect_beam_map_continues_the_vrl_sets_own():
    """With ``indirect_beams`` the pass goes on for those flights alone: its first records, of the
    emissions traced while the VRL map was open (analog paths, the same random streams), are
    exactly the VRL set's indirect flights, and its powers are per emission of its own, longer,
    run (whose later batches weigh scattering: tests/test_indirect_beams.py)."""
    from nlvrl import scenes
    from nlvrl.integrators.photons import AFTER_MEDIUM, DIRECT, PhotonTargets, trace_photons
    scene = mi.load_dict(scenes.laser(resolution=(8, 8)))
    vrls = trace_photons(scene, PhotonTargets(vrls=3000, seed=5))
    beams = trace_photons(scene, PhotonTargets(vrls=3000, indirect_beams=2000, seed=5))
    np.testing.assert_array_equal(beams.vrls.origin, vrls.vrls.origin)
    own = vrls.vrls.subset((vrls.vrls.flags & (DIRECT | AFTER_MEDIUM)) == 0)
    extra = beams.indirect_beams
    assert 20 < own.count < 2000 <= extra.count and np.all(extra.flags & (DIRECT | AFTER_MEDIUM) == 0)
    n = own.count
    np.testing.assert_array_equal(extra.origin[:n], own.origin)
    np.testing.assert_array_equal(extra.length[:n], own.length)
    ratio = beams.emissions_per_map["indirect_beams"] / vrls.emissions_per_map["vrls"]
    assert ratio > 1.5
    np.testing.assert_allclose(extra.power[:n] * ratio, own.power, rtol=1e-5)


def test_a_negative_indirect_beam_count_is_refused():
    with pytest.raises(Exception, match="indirect_beam_count"):
        mi.load_dict({"type": "nlvrl_vrl", "indirect_beam_count": -1})


def test_the_default_indirect_budget_is_half_the_vrl_count_at_its_documented_radius():
    """By default the pass goes on for indirect beams until it holds vrl_count / 2 of them, at
    the radius 0.006 × (8000 / budget)^(1/5) of the diagonal; ``indirect_beam_count=0`` keeps
    the VRL set's own (few in the tank), at 0.025 × (16000 / vrl_count)^(1/5)."""
    from nlvrl import scenes
    from nlvrl.integrators._props import scene_radius
    scene = mi.load_dict(scenes.laser(resolution=(8, 8)))
    records = {}
    for budget in (None, 0):
        props = {"type": "nlvrl_vrl", "vrl_count": 2000, "seed": 5}
        if budget is not None:
            props["indirect_beam_count"] = budget
        integrator = mi.load_dict(props)
        integrator.prepare(scene)
        records[budget] = integrator.record
    assert 1000 <= records[None]["indirect_beams"] < 1100          # whole emissions: a few more
    assert 10 < records[0]["indirect_beams"] < 200
    for budget, radius in ((None, 0.006 * (8000 / 1000) ** 0.2), (0, 0.025 * (16000 / 2000) ** 0.2)):
        np.testing.assert_allclose(records[budget]["indirect_beam_radius"], scene_radius(scene, radius, "relative"),
                                   rtol=1e-6)
