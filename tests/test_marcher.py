"""The curved-ray marcher against analytic oracles: straight lines, Snell's
invariant, total internal reflection, the exact parabola of a linear n² field,
and surfaces found as if every piece were intersected."""
import numpy as np
import pytest

from recording import (ESCAPE, FACE, PASS, SCATTER, SURFACE, box_scene, random_directions, ray_box_exit,
                       record, vectors)

import nlvrl  # noqa: F401
import mitsuba as mi

from nlvrl import scenes
from nlvrl.media import marcher, surface_culling


# --- Constant index: straight rays -------------------------------------------

@pytest.mark.parametrize("medium, ior", [
    ({"ior_type": "constant", "ior": 1.33}, 1.33),
    ({"ior_values": [1.2] * 7}, 1.2),                                        # a layered field with one value
    ({"ior_grid": mi.TensorXf(np.full((4, 4, 5), 1.4, np.float32))}, 1.4),  # a grid with one value
])
def test_constant_index_rays_are_straight(medium, ior):
    rng = np.random.default_rng(3)
    scene = box_scene({"sigma_t": 0.0, **medium}, (-1, -2, -1), (3, 2, 1))
    origins = rng.uniform([-0.99, -1.99, -0.99], [2.99, 1.99, 0.99], (2048, 3))
    directions = random_directions(rng, 2048)
    events = record(scene, origins, directions, True, max_events=4)

    # One piece to the boundary (PASS), then the escape: no other event.
    assert np.all(events.count == 2)
    assert np.all(events.kind[:, 0] == PASS) and np.all(events.kind[:, 1] == ESCAPE)
    np.testing.assert_array_equal(events.ior[:, :2], np.tile(np.float32([ior, 1.0]), (len(origins), 1)))
    np.testing.assert_allclose(events.direction[:, 0], directions, atol=1e-6)
    np.testing.assert_allclose(events.direction[:, 1], directions, atol=1e-6)
    exit_t = ray_box_exit(origins, directions, (-1, -2, -1), (3, 2, 1))
    np.testing.assert_allclose(events.length[:, 0], exit_t, rtol=1e-5, atol=1e-5)
    # The escape continues the same line from the exit point (up to the
    # surface offset of spawned rays, (1 + |p|)·RayEpsilon along the normal).
    offset = events.origin[:, 1] - origins
    across = np.linalg.norm(np.cross(offset, directions), axis=1)
    assert np.all(across < 2 * (1 + np.abs(events.origin[:, 1]).max(axis=1)) * mi.math.RayEpsilon)


def test_rays_from_outside_cross_a_constant_medium_on_one_line():
    rng = np.random.default_rng(4)
    scene = box_scene({"sigma_t": 0.0, "ior_type": "constant", "ior": 1.5})
    targets = rng.uniform(-0.9, 0.9, (512, 3))
    origins = targets - 5.0 * random_directions(rng, 512)
    directions = (targets - origins) / np.linalg.norm(targets - origins, axis=1)[:, None]
    events = record(scene, origins, directions, False, max_events=5)
    assert np.all(events.count == 3)
    assert np.all(events.kind[:, :3] == [PASS, PASS, ESCAPE])
    assert np.array_equal(events.inside[:, :3], np.tile([False, True, False], (512, 1)))
    for i in range(3):
        np.testing.assert_allclose(events.direction[:, i], directions, atol=1e-6)
        offset = events.origin[:, i] - origins
        spawn_offset = 2 * (1 + np.abs(events.origin[:, i]).max(axis=1)) * mi.math.RayEpsilon * i
        assert np.all(np.linalg.norm(np.cross(offset, directions), axis=1) < 1e-5 + spawn_offset)


# --- Layered fields: Snell's invariant and total internal reflection ---------

def layer_index(values, y, box_y=(-1.0, 1.0)):
    """Index of the layer holding height ``y`` (numpy oracle)."""
    cell = np.floor((y - box_y[0]) / (box_y[1] - box_y[0]) * len(values)).astype(int)
    return np.asarray(values)[np.clip(cell, 0, len(values) - 1)]


def test_snell_invariant_is_conserved_through_layers():
    rng = np.random.default_rng(5)
    values = rng.uniform(1.0, 1.6, 40)
    scene = box_scene({"sigma_t": 0.0, "ior_values": values.tolist()}, (-50, -1, -50), (50, 1, 50))
    origins = np.column_stack([rng.uniform(-1, 1, 1024), rng.uniform(-0.99, 0.99, 1024), rng.uniform(-1, 1, 1024)])
    directions = random_directions(rng, 1024)
    events = record(scene, origins, directions, True, max_events=300, stop_at=(PASS,))

    checked = 0
    for ray in range(len(origins)):
        count = events.count[ray]
        kinds = events.kind[ray, :count]
        d = events.direction[ray, :count].astype(np.float64)
        n = events.ior[ray, :count].astype(np.float64)
        # The index the event reports is the one of the layer the piece runs through.
        middle = events.origin[ray, :count, 1] + 0.5 * d[:, 1] * np.where(np.isfinite(events.length[ray, :count]),
                                                                           events.length[ray, :count], 0)
        np.testing.assert_array_equal(n[:-1], layer_index(values, middle[:-1]).astype(np.float32))
        faces = np.flatnonzero(kinds[:-1] == FACE)
        invariant = n * np.hypot(d[:, 0], d[:, 2])
        # Across each face (refraction or TIR), and over the whole path.
        np.testing.assert_allclose(invariant[faces + 1], invariant[faces], rtol=3e-6, atol=1e-7)
        np.testing.assert_allclose(invariant[:count], invariant[0], rtol=3e-5, atol=1e-6)
        # The plane of incidence does not turn.
        horizontal = d[:, [0, 2]] / np.maximum(np.hypot(d[:, 0], d[:, 2]), 1e-30)[:, None]
        np.testing.assert_allclose(horizontal, np.broadcast_to(horizontal[0], horizontal.shape), atol=1e-5)
        checked += faces.size
    assert checked > 20_000


def test_total_internal_reflection_where_snell_says_so_two_layers():
    rng = np.random.default_rng(6)
    n_low, n_high = 1.5, 1.0
    count = 20_000
    # Upward rays from the dense lower layer, sin θ concentrated about the critical 1/1.5.
    sin_theta = np.concatenate([rng.uniform(0.60, 0.73, count // 2), rng.uniform(0.0, 0.99, count // 2)])
    phi = rng.uniform(0, 2 * np.pi, count)
    directions = np.column_stack([sin_theta * np.cos(phi), np.sqrt(1 - sin_theta**2), sin_theta * np.sin(phi)])
    directions = directions.astype(np.float32).astype(np.float64)
    origins = np.column_stack([np.zeros(count), np.full(count, -0.5), np.zeros(count)])
    scene = box_scene({"sigma_t": 0.0, "ior_values": [n_low, n_high]}, (-10, -1, -10), (10, 1, 10))
    events = record(scene, origins, directions, True, max_events=3)

    assert np.all(events.kind[:, 0] == FACE)
    np.testing.assert_allclose(events.end()[:, 0, 1], 0.0, atol=1e-6)
    reflected = events.direction[:, 1, 1] < 0
    snell_sin = n_low / n_high * np.hypot(directions[:, 0], directions[:, 2])
    clear = np.abs(snell_sin - 1.0) > 1e-5
    np.testing.assert_array_equal(reflected[clear], snell_sin[clear] > 1.0)
    assert 0.3 * count < np.count_nonzero(reflected) < 0.7 * count
    # Reflection mirrors the normal component; refraction follows Snell.
    d0, d1 = directions, events.direction[:, 1].astype(np.float64)
    np.testing.assert_allclose(d1[reflected], d0[reflected] * [1, -1, 1], atol=1e-6)
    refracted = ~reflected & clear
    np.testing.assert_allclose(d1[refracted][:, [0, 2]], n_low / n_high * d0[refracted][:, [0, 2]], atol=2e-6)
    # Downward rays from the light layer into the dense one never reflect.
    down = directions * [1, -1, 1]
    events_down = record(scene, -origins, down, True, max_events=3)
    assert np.all(events_down.kind[:, 0] == FACE) and np.all(events_down.direction[:, 1, 1] < 0)


def test_turning_layer_of_a_linear_profile_matches_snell():
    # The laser tank's profile: index falls with height, rays bend down and turn
    # back at the first face whose far side has an index below n·sin θ.
    box_min, box_max = scenes.LASER_BOX
    resolution = 640
    values = (1.0 + (0.95 - 1.0) * np.arange(resolution) / (resolution - 1)).astype(np.float32)
    scene = box_scene({"sigma_t": 0.0, "ior_bottom": 1.0, "ior_top": 0.95, "ior_res": resolution},
                      (box_min[0] * 100, box_min[1], box_min[2] * 100), (box_max[0] * 100, box_max[1], box_max[2] * 100))
    rng = np.random.default_rng(7)
    count = 2048
    cell = (box_max[1] - box_min[1]) / resolution
    start_cell = rng.integers(0, 200, count)
    origins = np.column_stack([np.zeros(count), box_min[1] + (start_cell + 0.5) * cell, np.zeros(count)])
    elevation = rng.uniform(1e-3, 0.3, count)  # radians above the horizontal
    directions = np.column_stack([np.cos(elevation), np.sin(elevation), np.zeros(count)]).astype(np.float32)
    events = record(scene, origins, directions, True, max_events=700, stop_at=(PASS,))

    invariant = values[start_cell].astype(np.float64) * np.hypot(directions[:, 0], directions[:, 2])
    ends = events.end()
    checked = 0
    for ray in range(count):
        # Oracle: the first face k (between cells k-1 and k) above the start with values[k] < invariant.
        below = np.flatnonzero(values[start_cell[ray] + 1:] < invariant[ray])
        k = events.count[ray]
        kinds, d = events.kind[ray, :k], events.direction[ray, :k]
        turns = np.flatnonzero((kinds[:-1] == FACE) & (d[:-1, 1] > 0) & (d[1:, 1] < 0))
        if below.size == 0:
            assert turns.size == 0 and kinds[-1] == PASS and d[-1, 1] > 0
            continue
        face = start_cell[ray] + 1 + below[0]
        margin = np.abs(values[[face - 1, face]].astype(np.float64) - invariant[ray]).min()
        if margin < 1e-6:
            continue  # float rounding may decide either way
        assert turns.size >= 1
        turn_y = ends[ray, turns[0], 1]
        np.testing.assert_allclose(turn_y, box_min[1] + face * cell, atol=1e-3)
        checked += 1
    assert checked > count // 2


# --- Smooth fields: the exact parabola of a linear n² field ----------------

GRADIENT_N2 = np.array([0.0, -0.01, 0.004])


def parabola_distance(points, x0, v0, gradient, tau_guess):
    """Distance from ``points`` to the curve x(τ) = x0 + v0 τ + g τ²/4 (Newton from ``tau_guess``)."""
    tau = tau_guess.copy()
    for _ in range(8):
        x = x0 + v0 * tau[:, None] + gradient * tau[:, None] ** 2 / 4
        dx = v0 + gradient * tau[:, None] / 2
        f = np.sum((x - points) * dx, axis=1)
        df = np.sum(dx * dx, axis=1) + np.sum((x - points) * gradient / 2, axis=1)
        tau -= f / df
    x = x0 + v0 * tau[:, None] + gradient * tau[:, None] ** 2 / 4
    return np.linalg.norm(x - points, axis=1)


def smooth_path_error(step, rays=32):
    """Max distance of the marched polyline (and of its vertices) to the exact parabola."""
    rng = np.random.default_rng(8)
    half = 40.0
    scene = box_scene({"sigma_t": 0.0, "ior_type": "smooth", "ior_n0": 1.0, "ior_origin": [0, 0, 0],
                       "ior_gradient_n2": GRADIENT_N2.tolist(), "ior_step": float(step)},
                      (-half, -half, -half), (half, half, half))
    origins = rng.uniform(-5, 5, (rays, 3))
    directions = random_directions(rng, rays)
    length = 30.0  # path length marched, inside the box
    events = record(scene, origins, directions, True, max_events=int(length / step) + 1, stop_at=(PASS,))
    chord_error, node_error = 0.0, 0.0
    for ray in range(rays):
        k = events.count[ray]
        assert np.all(events.kind[ray, :k - 1] == FACE)
        x0 = origins[ray]
        n2 = lambda x: 1.0 + x @ GRADIENT_N2  # noqa: E731
        v0 = np.sqrt(n2(x0)) * directions[ray]
        start = events.origin[ray, :k - 1].astype(np.float64)
        end = events.end()[ray, :k - 1].astype(np.float64)
        # τ of each node: the marcher's dτ = step / n at the piece's start.
        dtau = step / np.sqrt(n2(start))
        tau = np.concatenate([[0.0], np.cumsum(dtau)])[:-1]
        node_error = max(node_error, parabola_distance(end, x0, v0, GRADIENT_N2, tau + dtau).max())
        for fraction in (0.25, 0.5, 0.75):
            points = start + fraction * (end - start)
            chord_error = max(chord_error, parabola_distance(points, x0, v0, GRADIENT_N2, tau + fraction * dtau).max())
    return chord_error, node_error


def test_smooth_marcher_converges_to_the_exact_parabola_at_second_order():
    steps = np.array([4.0, 2.0, 1.0, 0.5])
    errors = np.array([smooth_path_error(step) for step in steps])
    chord, node = errors[:, 0], errors[:, 1]
    order = np.polyfit(np.log(steps), np.log(chord), 1)[0]
    # Chords of a curve deviate from it by curvature·h²/8: order 2.
    assert 1.8 < order < 2.3, (order, chord)
    assert chord[-1] < 1e-3
    # RK4 integrates x'' = const exactly: the nodes lie on the parabola up to
    # float round-off (|x| ≤ 40, float32 ulp 4e-6, a hundred steps).
    assert np.all(node < 5e-5), (node, chord)


# --- Media without extinction, and pieces that never pass through surfaces --

def test_zero_extinction_refracts_without_scattering():
    scene = mi.load_dict(scenes.laser(resolution=(8, 8), medium={"sigma_t": 0.0}))
    rng = np.random.default_rng(9)
    box_min, box_max = np.array(scenes.LASER_BOX[0]), np.array(scenes.LASER_BOX[1])
    origins = rng.uniform(box_min * 0.99, box_max * 0.99, (512, 3))
    events = record(scene, origins, random_directions(rng, 512), True, max_events=3000, stop_at=(PASS,))
    recorded = np.arange(events.kind.shape[1])[None, :] < events.count[:, None]
    assert not np.any((events.kind == SCATTER) & recorded)
    assert np.all(events.kind[np.arange(512), events.count - 1] == PASS)
    assert np.count_nonzero((events.kind == FACE) & recorded) > 50_000


def test_surface_skipping_changes_no_event(monkeypatch):
    """Pieces not intersected with the scene (surface-free ball, box test) give
    exactly the events of intersecting every piece."""
    scene = mi.load_dict(scenes.cornell(resolution=(8, 8)))
    rng = np.random.default_rng(10)
    origins = rng.uniform(-0.95, 0.95, (512, 3))
    directions = random_directions(rng, 512)
    skipping = record(scene, origins, directions, True, max_events=400, seed=3)
    monkeypatch.setattr(surface_culling.SurfaceCulling, "of_scene", classmethod(lambda cls, scene: None))
    every_piece = record(scene, origins, directions, True, max_events=400, seed=3)
    np.testing.assert_array_equal(skipping.count, every_piece.count)
    np.testing.assert_array_equal(skipping.kind, every_piece.kind)
    np.testing.assert_array_equal(skipping.origin, every_piece.origin)
    np.testing.assert_array_equal(skipping.direction, every_piece.direction)
    kinds, recorded = skipping.kind, np.arange(400)[None, :] < skipping.count[:, None]
    assert np.count_nonzero((kinds == SURFACE) & recorded) > 500
    assert np.count_nonzero((kinds == SCATTER) & recorded) > 500
    assert np.count_nonzero((kinds == FACE) & recorded) > 10_000


def test_culled_pieces_meet_no_surface():
    """Brute force: every piece the culling rules out misses the scene (a
    full query along it), and the culling rules out most short pieces."""
    scene = mi.load_dict(scenes.cornell(resolution=(8, 8)))
    culling = surface_culling.SurfaceCulling.of_scene(scene)
    assert culling is not None
    rng = np.random.default_rng(12)
    count = 20_000
    origins = rng.uniform(-0.99, 0.99, (count, 3))
    directions = random_directions(rng, count)
    lengths = rng.exponential(0.05, count)
    p, d = vectors(origins, mi.Point3f), vectors(directions)
    t = mi.Float(lengths.astype(np.float32))
    # Half the lanes keep a ball from an earlier point: a random fraction of
    # their true free distance, as the marcher's after some travel.
    ball = np.array(culling.distance(p)) * rng.uniform(0, 1, count) * (rng.uniform(size=count) < 0.5)
    may_hit, free = culling.may_hit(p, d, t, mi.Float(ball.astype(np.float32)), mi.Bool(True))
    ray = mi.Ray3f(p, d)
    ray.maxt = t
    hits = np.array(scene.ray_test(ray))
    may_hit = np.array(may_hit)
    assert not np.any(hits & ~may_hit)
    assert np.count_nonzero(~may_hit) > 0.5 * count and np.count_nonzero(hits) > 100
    # A lane still inside its ball keeps it; the others renew it at p.
    kept = lengths <= ball
    np.testing.assert_array_equal(np.array(free)[kept], ball.astype(np.float32)[kept])


def test_held_faces_change_no_other_event():
    """Without ``report_faces`` the callback sees exactly the other events, in
    order, with the same pieces and optical depths."""
    scene = box_scene({"sigma_t": 0.8, "albedo": 0.9, "ior_bottom": 1.0, "ior_top": 1.5, "ior_res": 50,
                       "ior_axis": "y"})
    rng = np.random.default_rng(13)
    origins = rng.uniform(-0.95, 0.95, (512, 3))
    directions = random_directions(rng, 512)
    every = record(scene, origins, directions, True, max_events=3000, seed=4)
    held = record(scene, origins, directions, True, max_events=3000, seed=4, report_faces=False)
    assert np.all(every.count < 3000) and np.all(every.kind[np.arange(512), every.count - 1] == ESCAPE)
    recorded = np.arange(3000)[None, :] < every.count[:, None]
    assert np.count_nonzero((every.kind == FACE) & recorded) > 3000
    assert not np.any((held.kind == FACE) & (np.arange(3000)[None, :] < held.count[:, None]))
    for ray in range(512):
        others = recorded[ray] & (every.kind[ray] != FACE)
        n = held.count[ray]
        assert np.count_nonzero(others) == n
        np.testing.assert_array_equal(held.kind[ray, :n], every.kind[ray, others])
        np.testing.assert_array_equal(held.origin[ray, :n], every.origin[ray, others])
        np.testing.assert_array_equal(held.optical_depth_end[ray, :n], every.optical_depth_end[ray, others])
    np.testing.assert_array_equal(held.pieces, every.pieces)


def test_optical_depth_at_a_piece_end():
    """The optical depth at a piece's end is σt × its length inside the medium
    more than at its start, and the next piece starts from it."""
    sigma_t = 0.8
    scene = box_scene({"sigma_t": sigma_t, "albedo": 0.9, "ior_bottom": 1.0, "ior_top": 1.5, "ior_res": 50,
                       "ior_axis": "y"})
    rng = np.random.default_rng(14)
    events = record(scene, rng.uniform(-0.95, 0.95, (256, 3)), random_directions(rng, 256), True,
                    max_events=3000, seed=5)
    recorded = np.arange(3000)[None, :] < events.count[:, None]
    finite = recorded & np.isfinite(events.length)
    grown = np.where(events.inside, sigma_t * events.length, 0.0)
    np.testing.assert_allclose((events.optical_depth_end - events.optical_depth)[finite], grown[finite],
                               rtol=1e-5, atol=1e-5)
    follows = recorded[:, 1:]
    np.testing.assert_array_equal(events.optical_depth[:, 1:][follows], events.optical_depth_end[:, :-1][follows])
    assert np.count_nonzero(events.optical_depth_end[finite] > 1.0) > 100


def test_laser_mirrors_are_hit_where_the_path_meets_them():
    scene = mi.load_dict(scenes.laser(resolution=(8, 8), medium={"sigma_t": 0.0}))
    rng = np.random.default_rng(11)
    box_min, box_max = np.array(scenes.LASER_BOX[0]), np.array(scenes.LASER_BOX[1])
    origins = rng.uniform(box_min * 0.99, box_max * 0.99, (1024, 3))
    origins[:, 1] = np.maximum(origins[:, 1], -149.0)
    events = record(scene, origins, random_directions(rng, 1024), True, max_events=1500, stop_at=(PASS,))
    recorded = np.arange(events.kind.shape[1])[None, :] < events.count[:, None]
    start, end = events.origin, events.end()
    floor = (start[..., 1] > -149.1) != (end[..., 1] > -149.1)
    floor &= (np.abs(end[..., 0]) < 400) & (np.abs(end[..., 2]) < 400)
    wall = ((start[..., 0] < 399.9) != (end[..., 0] < 399.9)) & (np.abs(end[..., 1]) < 200) & (np.abs(end[..., 2]) < 200)
    faces = (events.kind == FACE) & recorded
    # No FACE piece passes through a mirror or leaves the box ...
    assert not np.any(faces & (floor | wall))
    assert np.all(np.abs(end[faces]) <= box_max + 1e-3)
    # ... and each SURFACE event lies on one.
    surface_end = end[(events.kind == SURFACE) & recorded]
    on_floor = np.abs(surface_end[:, 1] + 149.1) < 1e-3
    on_wall = np.abs(surface_end[:, 0] - 399.9) < 1e-3
    assert np.all(on_floor | on_wall) and on_floor.sum() > 50 and on_wall.sum() > 50


# --- The mirage scene: looming with the linear profile, inversion with a hot layer ---

def exit_elevations(profile, elevations):
    """Elevation (degrees) at which camera rays of the mirage scene leave it."""
    scene = mi.load_dict(scenes.mirage(resolution=(8, 8), profile=profile))
    e = np.radians(elevations)
    directions = np.column_stack([np.zeros_like(e), np.sin(e), np.cos(e)])
    origins = np.tile([0.0, 0.01, -500.1], (len(e), 1))
    events = record(scene, origins, directions, False, max_events=3000, stop_at=(ESCAPE,))
    last = events.direction[np.arange(len(e)), events.count - 1]
    assert np.all(events.kind[np.arange(len(e)), events.count - 1] == ESCAPE)
    return np.degrees(np.arcsin(np.clip(last[:, 1], -1, 1)))


def fit(elevations, exits, mask):
    """Slope of a straight-line fit, and the fraction of rays within 0.1° of it."""
    slope, offset = np.polyfit(elevations[mask], exits[mask], 1)
    return slope, np.mean(np.abs(exits[mask] - (slope * elevations[mask] + offset)) < 0.1)


def test_mirage_linear_profile_looms_without_inversion_and_a_hot_layer_inverts():
    # Layers make exit directions a staircase (a ray's direction changes only
    # at faces) and send rays that meet a face at almost the critical angle
    # along it: so trends and fractions, not strict monotonicity.
    elevations = np.linspace(-6.0, 6.0, 1201)
    linear = exit_elevations("linear", elevations)
    # One curvature for all rays: the ridge (sky elevations 0.5°–3°) is seen
    # once, upright, by rays raised by about L/R = 1000·(0.03/500)/1.015 rad ≈ 3.4°.
    ridge = (linear > 0.5) & (linear < 3.0)
    seen = elevations[ridge]
    assert seen.min() > 3.5 and np.mean(np.diff(seen) < 0.011) > 0.98  # one interval, no second copy
    slope, close = fit(elevations, linear, ridge)
    assert 0.9 < slope < 1.1 and close > 0.99
    np.testing.assert_allclose((elevations - linear)[ridge], 3.4, atol=0.3)
    # Rays that turn back inside the box (elevations 0°–3.4°) see the ground.
    turning = (elevations > 0.05) & (elevations < 3.3)
    assert np.mean(linear[turning] < 0) > 0.97

    inferior = exit_elevations("inferior", elevations)
    # Rays looking down by 0.3°–4.3° turn back up in the hot layer: they see
    # the sky from 0.4° to 4.3°, ridge included, in reverse order.
    turned = (elevations < -0.3) & (elevations > -4.3)
    slope, close = fit(elevations, inferior, turned)
    assert -1.1 < slope < -0.9 and close > 0.99
    assert np.quantile(inferior[turned], 0.01) < 0.5 and inferior[turned].max() > 3.0
    slope, close = fit(elevations, inferior, elevations > 0.05)
    assert 0.9 < slope < 1.1 and close > 0.99


def test_mirage_refuses_an_unknown_profile():
    with pytest.raises(ValueError, match="profile"):
        scenes.mirage(profile="superior")
