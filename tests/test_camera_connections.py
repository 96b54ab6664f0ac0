r"""Camera connections (:mod:`nlvrl.media.camera_connections`) and the ray tangents the march
carries (:class:`nlvrl.media.point_connections._RayTangents`).

Scene: the laser tank (``scenes.laser``), its camera 650 units in front of the tank, a mirror
floor and a mirror wall (both planar, conductors of reflectance 1).

**Constant index** (``nonlinear=False``): rays are straight and the mirrors planar, so the
rays from the camera C to a point x are known in closed form: one per mirror sequence s (the
direct one included) whose apparent position a = T_s x (:class:`nlvrl.media.mirrors.MirrorImage`)
is in view and whose straight line from C, marched through the mirrors, does reach x. Each has
launch direction (a − C)/|a − C|, arc length |a − C| and J = |a − C|² (the unfolded ray is a
straight line of that length). The table-seeded connections must find exactly these: the same
count per point, directions within 1e-4 rad, arc lengths within 1e-4 and J within 1e-3
relative.

**Tangents.** Where every piece ends at a plane, :meth:`PointConnections._shoot` carries the
derivatives of the closest point itself (Snell's law at each face differentiated, the planes'
intersections, the mirrors' reflections); forward-mode AD through the same march is the
oracle. In the layered tank (through its mirrors) and in a grid field their across-ray parts
must agree within 1e-3 relative.

**Miss rate** (:func:`~nlvrl.media.camera_connections.camera_miss_rate`: points on the camera's
own rays). At constant index it is 0. In the layered tank it is measured and printed; the
measure's power: connections from a coarse table and a coarse scan, refined by one step, miss
more.

**Layered scans past mirrors.** A mirror parallel or perpendicular to the layer axis maps the
layered field onto itself, so unfolded the rays past it lie in the plane through C, the axis and
the point's apparent position: the scan searches that plane per mirror sequence. In the closed
furnace (four mirror walls parallel to the axis, camera inside) the scans of the direct plane
alone miss the rays past the walls.

**Branches of the layered tank's ray family.** Its boundary does not refract, so a camera ray
enters the 640 layers with the invariant n sin θ of the layer it enters: rays entering either
side of a face differ by that face's step, and the family breaks into branches (one per entry
layer and per turning face) whose edges the miss jumps across; neighbouring branches overlap,
so a point near the horizon has up to twenty rays. On the camera's rays in the film's rows
27–34 the miss measure (which counts a ray found only where a connection is that ray: the ray's
own tube maps the two launch directions within a few tolerances at the point) finds almost
every ray; with the scan's branch edges left unlocated it misses a large share.

**The volume-measure identity** (:func:`~nlvrl.media.camera_connections.camera_measure`): for
points uniform in a region, (V/N) Σ over their connections of W_e T / J, by the band of film rows
each lands in, equals ∫ dω W_e ∫ ds T over the camera's rays inside the region (dV = J dω ds),
which a plain march of camera rays estimates. In the lower tank, where the rays of rows 30–69%
graze the layers, both sides agree within 3 standard errors in each of three bands; with the
branch edges left unlocated the middle band falls short by more than 3.

**One ray, one connection.** A ray that grazes the layers slides far along itself for a small
turn of its launch direction (the closest point's derivative is mostly along the ray), so two
candidates of one root are compared across the ray only: on the rays of rows 30–44 no point
keeps two connections within a few tolerances / √J of each other.

**Points next to an end surface.** A table ray that ends on a surface holds its end point for the
knots past it, so a point between the last knot and the surface still lies in a cell: in the
curved Cornell box the points within 0.02 of its walls are found, and without the held ends a
large share of them are not.
"""
import numpy as np
import pytest

import nlvrl  # noqa: F401  (variant and LLVM set-up before mitsuba)
import drjit as dr
import mitsuba as mi

from nlvrl import scenes
from nlvrl.media import camera_connections, mirrors, point_connections
from nlvrl.media.camera_connections import CameraConnections, camera_measure, camera_miss_rate, read_table_settings
from nlvrl.media.nonlinear import scene_medium

TANK = np.array([390.0, 145.0, 145.0])      # points inside the tank, clear of its walls
SMALL_TABLE = {"camera_table": 64, "camera_table_knots": 128}


def laser(nonlinear):
    return mi.load_dict(scenes.laser(resolution=(32, 32), nonlinear=nonlinear))


def connections(scene, props=SMALL_TABLE, bounces=2):
    return CameraConnections(scene, scene_medium(scene), scene.sensors()[0], props, mirror_bounces=bounces)


def points(count, seed):
    rng = np.random.default_rng(seed)
    return (rng.random((count, 3)) * 2.0 - 1.0) * TANK


def to_device(p):
    return mi.Point3f(*(mi.Float(np.ascontiguousarray(p[:, a]).astype(np.float32)) for a in range(3)))


def expected_rays(camera, p):
    """Per point, the closed-form rays at constant index: (point, direction, arc, J) rows."""
    sensor, solver = camera.sensor, camera.solver
    rows = []
    for code, image in camera.sequences():
        apparent = p if image is None else image.apparent_positions(p)
        to_point = apparent - camera.camera
        distance = np.linalg.norm(to_point, axis=1)
        direction = to_point / distance[:, None]
        it = dr.zeros(mi.Interaction3f, len(p))
        it.p = to_device(apparent)
        ds, weight = sensor.sample_direction(it, dr.zeros(mi.Point2f, len(p)), True)
        in_view = (ds.pdf.numpy() > 0) & (weight.numpy()[0] > 0)
        # The straight line through the mirrors must really reach the point (mirror extents, walls).
        shot = solver._shoot(mi.Point3f(*(float(c) for c in camera.camera)) + dr.zeros(mi.Point3f, len(p)),
                             mi.Vector3f(*(mi.Float(direction[:, a].astype(np.float32)) for a in range(3))),
                             to_device(p), dr.zeros(mi.Bool, len(p)), dr.full(mi.Bool, True, len(p)))
        reached = in_view & (shot.distance.numpy() <= 10 * solver._tolerance[0]) & \
            (distance > sensor.near_clip() / np.maximum(direction @ camera.forward, 1e-9))
        for k in np.flatnonzero(reached):
            rows.append((k, direction[k], distance[k], distance[k] ** 2))
    return rows


def test_constant_index_finds_every_straight_ray_through_the_mirrors():
    camera = connections(laser(False))
    p = points(3000, seed=1)
    found = camera.connect(to_device(p))
    expected = expected_rays(camera, p)
    counts = np.bincount([row[0] for row in expected], minlength=len(p))
    assert np.sum(counts > 1) > 500, "the mirrors give few points a second ray: no power"
    # Rays along the film's very edge count as in view for one and not the other: no others differ.
    made = found.found.numpy()
    uv, importance = camera.importance(found.direction)
    film = np.array(camera.sensor.film().crop_size(), np.float64)
    position = uv.numpy().T
    at_edge = np.any((position < 1e-3 * film) | (position > (1 - 1e-3) * film), axis=1) | \
        (importance.numpy()[0] == 0)
    found_counts = found.count.numpy()
    differ = np.flatnonzero(found_counts != counts)
    assert len(differ) <= 0.002 * len(p)
    for k in differ:
        interior = np.sum(~at_edge[(found.pair.numpy() == k) & made])
        assert interior <= counts[k] <= found_counts[k], \
            f"point {k}: {found_counts[k]} rays, {counts[k]} expected, at {position[found.pair.numpy() == k]}"
    pair, direction = found.pair.numpy()[made], found.direction.numpy().T[made]
    arc, jacobian = found.arc_length.numpy()[made], found.jacobian.numpy()[made]
    for k, want_direction, want_arc, want_jacobian in expected:
        mine = np.flatnonzero(pair == k)
        assert len(mine), f"point {k}: its ray {want_direction} not found"
        best = mine[np.argmin(np.linalg.norm(direction[mine] - want_direction, axis=1))]
        assert np.linalg.norm(direction[best] - want_direction) < 1e-4
        assert abs(arc[best] / want_arc - 1.0) < 1e-4
        assert abs(jacobian[best] / want_jacobian - 1.0) < 1e-3


def across(vector, tangent):
    v, t = vector.numpy().T, tangent.numpy().T
    return v - np.sum(v * t, axis=1, keepdims=True) * t


@pytest.mark.parametrize("name", ["laser", "grid furnace"])
def test_the_tangents_the_march_carries_match_forward_mode_ad(name, monkeypatch):
    if name == "laser":
        scene, count = laser(True), 1500
        origin = np.array([0.0, 0.0, -800.0])
        targets = points(count, seed=2)
        aim = targets - origin + np.array([0.0, 15.0, 0.0])      # near misses, above and below
    else:
        scene, count = mi.load_dict(scenes.furnace(field="grid", resolution=(8, 8))), 1500
        rng = np.random.default_rng(3)
        origin = np.array(scenes.FURNACE_CAMERA)
        targets = (rng.random((count, 3)) * 2.0 - 1.0) * 0.9
        aim = targets - origin + rng.normal(0.0, 0.05, (count, 3))
    solver = point_connections.PointConnections(scene, scene_medium(scene), {}, mirror_bounces=2)
    assert solver.planar_faces
    inside = name != "laser"
    args = (mi.Point3f(*(float(c) for c in origin)) + dr.zeros(mi.Point3f, count),
            dr.normalize(mi.Vector3f(*(mi.Float(aim[:, a].astype(np.float32)) for a in range(3)))),
            to_device(targets), dr.full(mi.Bool, inside, count), dr.full(mi.Bool, True, count))
    carried, c1, c2, _, _ = solver._shoot_with_tangents(*args)
    monkeypatch.setattr(point_connections.PointConnections, "planar_faces", property(lambda self: False))
    oracle, a1, a2, _, _ = solver._shoot_with_tangents(*args)
    same = np.linalg.norm(carried.point.numpy() - oracle.point.numpy(), axis=0) < 1e-3 * solver.diagonal
    assert same.mean() > 0.99
    if name == "laser":
        assert np.mean(oracle.throughput.numpy()[0] < 1.0) == 0.0       # conductors of reflectance 1
    t = oracle.direction
    for mine, theirs in ((c1, a1), (c2, a2)):
        error = np.linalg.norm(across(mine, t) - across(theirs, t), axis=1) / \
            np.maximum(np.linalg.norm(across(theirs, t), axis=1), 1e-30)
        print(f"{name}: carried tangents against AD, relative error median {np.median(error[same]):.1e}, "
              f"max {np.max(error[same]):.1e}")
        assert np.max(error[same]) < 1e-3


def test_the_miss_rate_is_zero_at_constant_index_and_sees_a_cut_refinement():
    exact = camera_miss_rate(connections(laser(False)), 4000)
    print(f"constant index: {exact}")
    assert exact["pairs"] > 1500 and exact["missed"] == 0
    layered = laser(True)
    default = camera_miss_rate(connections(layered), 1200)
    coarse = camera_miss_rate(connections(layered, {"camera_table": 8, "camera_table_knots": 32,
                                                    "connection_scan": 16, "connection_iterations": 1}), 1200)
    print(f"layered tank, 64-ray table: {default}; 8 rays, 16 scan angles, one step: {coarse}")
    assert coarse["miss_rate"] > default["miss_rate"] + 3 * np.hypot(coarse["standard_error"],
                                                                      default["standard_error"])


def test_the_table_is_unfolded_through_the_mirrors():
    """A ray's knots past a mirror are its apparent positions: one straight line at constant index."""
    camera = connections(laser(False))
    first, step = camera._arc
    knots, labels = camera._trace_table(first, step)
    camera._interpolate_gaps(knots, labels)
    reflected = np.flatnonzero((labels > 0).any(axis=1))
    assert len(reflected) > 100
    for ray in reflected[::50]:
        row = knots[ray][np.isfinite(knots[ray, :, 0])]
        direction = (row[-1] - row[0]) / np.linalg.norm(row[-1] - row[0])
        offsets = row - row[0]
        off_line = offsets - np.outer(offsets @ direction, direction)
        assert np.max(np.linalg.norm(off_line, axis=1)) < 1e-3 * camera.solver.diagonal


@pytest.mark.parametrize("key, value", [("camera_table", 7), ("camera_table", 1025), ("camera_table", "many"),
                                        ("camera_table_knots", 4), ("camera_table_knots", 5000)])
def test_bad_table_settings_are_refused_by_name(key, value):
    with pytest.raises(ValueError, match=key):
        read_table_settings({key: value})


def test_settings_in_range_are_accepted():
    assert read_table_settings({"camera_table": 8, "camera_table_knots": 4096}) == (8, 4096)
    assert camera_connections.TABLE[0] == read_table_settings({})[0]
    assert mirrors.mirror_sequences(2, 2) == [(0,), (1,), (0, 1), (1, 0)]


def test_each_mirror_sequence_is_scanned_in_its_own_plane():
    """The tank's floor is perpendicular to the layer axis (its sequences keep the direct plane),
    its wall parallel to it (their plane is the unfolded one); every sequence is scanned."""
    scene = laser(True)
    camera = connections(scene)
    axis = scene_medium(scene).field.axis
    planes = dict(camera._scan_planes_of)
    sequences = dict(camera.sequences())
    assert sorted(planes) == sorted(sequences)
    for code, image in sequences.items():
        through_wall = image is not None and any(abs(m.normal[axis]) < 0.5 for m in image.mirrors)
        assert (planes[code] is not None) == through_wall, code


def test_the_scans_past_the_walls_find_the_closed_furnaces_mirror_rays(monkeypatch):
    scene = mi.load_dict(scenes.furnace(resolution=(8, 8)))
    camera = connections(scene, {"camera_table": 64, "connection_scan": 128})
    unfolded = camera_miss_rate(camera, 400, seed=1)
    monkeypatch.setattr(camera, "_scan_planes_of", [(code, None) for code, image in camera._scan_planes_of
                                                     if image is None])
    direct = camera_miss_rate(camera, 400, seed=1)
    print(f"closed furnace: every plane {unfolded}; the direct plane alone {direct}")
    assert unfolded["miss_rate"] < 0.04
    assert direct["miss_rate"] > unfolded["miss_rate"] + 3 * np.hypot(direct["standard_error"],
                                                                      unfolded["standard_error"])


def near_wall_misses(camera, box, samples=4000, within=0.02):
    """(points within ``within`` of the scene box's walls, how many of them were missed)."""
    result = camera_miss_rate(camera, samples, seed=2, details=True)
    sample = result["samples"]
    distance = np.min(np.minimum(sample["point"] - box[0], box[1] - sample["point"]), axis=1)
    near = sample["made"] & (distance < within)
    return int(near.sum()), int((near & sample["missed"]).sum())


def test_points_next_to_an_end_surface_get_seeds(monkeypatch):
    scene = mi.load_dict(scenes.cornell(resolution=(32, 32)))
    box = (np.array(scene.bbox().min), np.array(scene.bbox().max))
    near, missed = near_wall_misses(connections(scene), box)
    monkeypatch.setattr(CameraConnections, "_hold_ends", staticmethod(lambda knots, labels: None))
    near_unheld, missed_unheld = near_wall_misses(connections(scene), box)
    print(f"curved Cornell box, within 0.02 of a wall: {missed} of {near} missed; ends not held: "
          f"{missed_unheld} of {near_unheld}")
    held, unheld = missed / near, missed_unheld / near_unheld
    spread = np.hypot(np.sqrt(held * (1 - held) / near), np.sqrt(unheld * (1 - unheld) / near_unheld))
    assert near > 40 and held < 0.15
    assert unheld > held + 3 * spread


def test_the_branches_beside_their_edges_are_found(monkeypatch):
    camera = connections(laser(True), bounces=0)
    rows = (27 / 64, 34 / 64)
    located = camera_miss_rate(camera, 600, seed=4, film_rows=rows)
    monkeypatch.setattr(point_connections.PointConnections, "_split_branches", lambda self, scan, *unused: scan)
    unlocated = camera_miss_rate(camera, 600, seed=4, film_rows=rows)
    print(f"rows 27-34 of the layered tank: edges located {located}; not located {unlocated}")
    assert located["pairs"] > 300
    assert located["miss_rate"] < 0.02
    assert unlocated["miss_rate"] > located["miss_rate"] + 3 * np.hypot(located["standard_error"],
                                                                        unlocated["standard_error"])


def test_a_ray_that_grazes_the_layers_is_one_connection():
    camera = connections(laser(True), bounces=0)
    sample = camera_miss_rate(camera, 400, seed=5, details=True, film_rows=(30 / 64, 44 / 64))["samples"]
    reached = sample["point"][sample["made"]]
    found = camera.connect(mi.Point3f(*(mi.Float(np.ascontiguousarray(reached[:, a])) for a in range(3))))
    kept = found.found.numpy()
    pair, direction = found.pair.numpy()[kept], found.direction.numpy().T[kept]
    width = 3.0 * camera.solver.tolerance * camera.solver.diagonal / np.sqrt(found.jacobian.numpy()[kept])
    twice = 0
    for p in np.unique(pair):
        mine = np.flatnonzero(pair == p)
        apart = np.linalg.norm(direction[mine, None] - direction[None, mine], axis=2)
        np.fill_diagonal(apart, np.inf)
        twice += bool(np.any(apart < width[mine, None]))
    print(f"{len(reached)} points on rays of rows 30-44, {kept.sum()} connections, {twice} points with a ray twice")
    assert len(reached) > 200 and twice == 0


@pytest.mark.slow
def test_the_connections_integrate_the_camera_rays_measure_band_by_band(monkeypatch):
    camera = connections(laser(True), bounces=0)
    region = ((-400.0, -150.0, 0.0), (400.0, 30.0, 400.0))
    bands = ((0.30, 0.42), (0.42, 0.53), (0.53, 0.69))
    measured = camera_measure(camera, 3000, 1 << 16, region=region, seed=1, bands=bands)
    monkeypatch.setattr(point_connections.PointConnections, "_split_branches", lambda self, scan, *unused: scan)
    unlocated = camera_measure(camera, 3000, 1 << 16, region=region, seed=1, bands=bands)
    print(f"connected / marched by band: {measured['connected'] / measured['marched']}, z {measured['z']}; "
          f"branch edges not located: z {unlocated['z']}")
    assert np.all(measured["marched"] > 10 * measured["marched_error"])
    assert np.all(np.abs(measured["z"]) < 3.0)
    assert unlocated["z"].min() < -3.0


@pytest.mark.parametrize("key", ["points", "rays"])
def test_the_measure_refuses_an_empty_sample_by_name(key):
    counts = {"points": 10, "rays": 10, key: 0}
    with pytest.raises(ValueError, match=key):
        camera_measure(connections(laser(False)), counts["points"], counts["rays"])
