"""Point-to-point connection benchmarks: ``python -m nlvrl.bench connections``.

Figures (each with its baseline measured in the same run):

- ``connections.layered``: pairs connected per second by
  :class:`nlvrl.media.point_connections.PointConnections` (every ray found) in the
  vacuum furnace's layered field (64 layers, ``scenes.furnace_in_vacuum``), from its
  camera, outside the medium, to points uniform in the medium: the light tracer's
  connection through curved camera rays. Baseline: rays per second of
  :func:`nlvrl.media.marcher.march` from the camera toward the same points, followed
  to their first surface (the cost of one marched ray there). ``ratio`` is then one
  over the marched rays a connection costs.
- ``connections.smooth``: the same in the furnace's smooth field (trilinear n² on 5×9×5
  corners, Newton through the differentiated march).
- ``connections.camera_layered`` and ``connections.camera_smooth``: the same pairs by
  :class:`nlvrl.media.camera_connections.CameraConnections` (one table of camera rays
  seeds Newton; its build is in ``extra``, not in the rate), against the same marcher
  baseline; ``extra`` has its miss rate on the camera's own rays
  (:func:`~nlvrl.media.camera_connections.camera_miss_rate`).

``extra`` holds the solver's record (candidates, connections, unconverged), the
default settings, the compile time, and the share of connections the solver misses from
that camera (:func:`~nlvrl.media.point_connections.miss_rate` with rays aimed at points
uniform in the medium's box, ``MISS_SAMPLES`` of them).
"""
import dataclasses
import gc

import drjit as dr
import mitsuba as mi
import numpy as np

from nlvrl import scenes
from nlvrl._device import owned
from nlvrl.bench import Figure, benchmark, time_call
from nlvrl.media import marcher
from nlvrl.media.camera_connections import CameraConnections, camera_miss_rate
from nlvrl.media.nonlinear import scene_medium
from nlvrl.media.point_connections import PointConnections, miss_rate

PAIRS = 4096   # connect() pays a fixed cost per call (its loops trace the march anew): amortised here
RAYS = 1 << 15
REPEATS = 3
MISS_SAMPLES = 2048


@dataclasses.dataclass
class _Pieces:
    pieces: mi.UInt32  # straight pieces marched


def _to_first_surface(event, state, sampler):
    state.pieces += 1
    return state, event.direction, (event.kind == marcher.FACE) | (event.kind == marcher.PASS)


def _points_in_box(count, seed):
    rng = np.random.default_rng(seed)
    lo, hi = (np.asarray(corner, float) for corner in scenes.FURNACE_BOX)
    centre, half = (lo + hi) / 2, (hi - lo) / 2 * 0.98
    return owned(mi.Point3f, rng.uniform(centre - half, centre + half, (count, 3)).T.astype(np.float32))


def _rates(field):
    """(connection timing, record, marcher timing, pieces per ray) in the vacuum furnace with ``field``."""
    gc.collect()
    scene = mi.load_dict(scenes.furnace_in_vacuum(resolution=(8, 8), field=field))
    medium = scene_medium(scene)
    connections = PointConnections(scene, medium)
    camera = [float(c) for c in scenes.VACUUM_FURNACE_CAMERA]

    targets = _points_in_box(PAIRS, seed=1)
    starts = dr.zeros(mi.Point3f, PAIRS) + mi.Point3f(*camera)
    outside = dr.zeros(mi.Bool, PAIRS)

    def connect():
        found = connections.connect(starts, targets, outside)
        dr.eval(found.count)

    connect_timing = time_call(connect, repeats=REPEATS)
    record = dict(connections.record)

    points = _points_in_box(RAYS, seed=2)
    origins = dr.zeros(mi.Point3f, RAYS) + mi.Point3f(*camera)
    directions = dr.normalize(points - origins)
    sampler = mi.load_dict({"type": "independent"})
    result = {}

    def march():
        sampler.seed(0, RAYS)
        state, _ = marcher.march(scene, medium, origins, directions, dr.zeros(mi.Bool, RAYS), sampler,
                                 _to_first_surface, _Pieces(dr.zeros(mi.UInt32, RAYS)), sample_scattering=False,
                                 report_faces=True)
        result["pieces"] = state.pieces
        dr.eval(state.pieces)

    march_timing = time_call(march, repeats=REPEATS)
    pieces = int(dr.sum(result["pieces"])[0]) / RAYS
    missed = miss_rate(connections, mi.Point3f(*camera), False, MISS_SAMPLES, seed=3, toward=scenes.FURNACE_BOX)
    table_timing = time_call(lambda: CameraConnections(scene, medium, scene.sensors()[0]), repeats=1)
    from_camera = CameraConnections(scene, medium, scene.sensors()[0])

    def connect_from_camera():
        found = from_camera.connect(targets)
        dr.eval(found.count)

    camera_timing = time_call(connect_from_camera, repeats=REPEATS)
    camera_record = {**from_camera.record, "table_s": table_timing.median_s,
                     **{f"miss_{key}": value for key, value in camera_miss_rate(from_camera, MISS_SAMPLES).items()}}
    return connect_timing, record, march_timing, pieces, connections, missed, camera_timing, camera_record


@benchmark("connections")
def connection_benchmarks():
    for field in ("layered", "smooth"):
        connect_timing, record, march_timing, pieces, connections, missed, camera_timing, camera_record = \
            _rates(field)
        rate = PAIRS / connect_timing.median_s
        rays = RAYS / march_timing.median_s
        yield Figure(f"connections.{field}", rate, "pairs/s",
                     "marcher rays/s from the camera to points in the medium, first surface (same run)", rays,
                     {"pairs": PAIRS, "method": record["method"], "candidates": record["candidates"],
                      "connections": record["connections"], "unconverged": record["unconverged"],
                      "marched_rays_per_pair": rays / rate, "pieces_per_ray": pieces,
                      "settings": {"connection_tolerance": connections.tolerance,
                                   "connection_iterations": connections.iterations,
                                   "connection_starts": connections.starts, "connection_scan": connections.scan},
                      "miss_rate": missed["miss_rate"], "miss_standard_error": missed["standard_error"],
                      "miss_pairs": missed["pairs"], "compile_s": connect_timing.compile_s, "rays": RAYS})
        yield Figure(f"connections.camera_{field}", PAIRS / camera_timing.median_s, "pairs/s",
                     "marcher rays/s from the camera to points in the medium, first surface (same run)", rays,
                     {"pairs": PAIRS, **camera_record, "compile_s": camera_timing.compile_s,
                      "point_connections_pairs_per_s": rate})
