"""Photon pass and ``nlvrl_vpm`` benchmarks: ``python -m nlvrl.bench vpm``.

All in the laser tank (``scenes.laser()``: index 1.0 → 0.95 in 640 layers,
σt = 0.0025, albedo 0.25), volume photons only, as docs/design.md §4's Table 1.
Figures, each with its baseline:

- ``vpm.trace_rate_curved``: volume photons stored per second by
  :func:`~nlvrl.integrators.photons.trace_photons` with the layered index,
  against the same pass with a constant index (``nonlinear=False``), same run;
- ``vpm.trace_100k_vs_thesis``: the time to trace 100k volume photons,
  against the thesis's C++ code on this machine (51.5 s; 8.34 s on the
  thesis's 8 cores in ``extra``);
- ``vpm.render_256_vs_thesis``: the gather (render) time at 256², 1 spp,
  over those 100k photons with linear camera rays, as the thesis's row, against
  its 7.7 s (0.26 s on 8 cores); curved camera rays in ``extra``;
- ``vpm.gather_per_ray_{10k,100k,1M}``: render time per camera ray (128²,
  1 spp, curved) against the 10k figure of the same run; ``extra`` has the
  photons within the radius of a ray on average and photon-grid visits;
- ``vpm.map_bytes_per_photon``: bytes of the device maps per volume photon
  (records, grid cells and entries) at 100k, against the thesis's 10.7 MiB for
  its 100k photons;
- ``vpm.lookup_grid_vs_bvh``: beam queries of 4096 straight camera segments
  (every 4th of 128²) through the tank over its 100k volume photons, the photon grid against
  Mitsuba's BVH over the photons' spheres (an ``ellipsoids`` shape; each
  photon found costs one closest-hit query, continued past the hit), same run.

Pre-pass timings are medians after a warm-up call (which compiles the
kernels, ``compile_s``); gather timings are the integrator's own
``record['render_s']`` (camera pass only) over repeated renders, with
``kernel_s``, the execution time of the camera-pass kernel alone (Dr.Jit's
kernel history), beside it: the rest is Python tracing of the symbolic
program. ``cpu_s`` is process CPU time, steadier than wall time on a shared
machine.
"""
import statistics

import drjit as dr
import mitsuba as mi
import numpy as np

from nlvrl import scenes
from nlvrl.bench import Figure, benchmark, time_call_with_cpu
from nlvrl.integrators.photons import PhotonTargets, trace_photons

THESIS_TRACE_S, THESIS_TRACE_8_CORES_S = 51.5, 8.34
THESIS_RENDER_S, THESIS_RENDER_8_CORES_S = 7.7, 0.26
THESIS_MAP_BYTES = 10.7 * 2**20
THESIS_PHOTONS = 100_000
GATHER_COUNTS = (10_000, 100_000, 1_000_000)
GATHER_RESOLUTION = 128


def _trace(scene, count, repeats=3):
    result = {}

    def run():
        result["photons"] = trace_photons(scene, PhotonTargets(volume=count))
    timing, cpu = time_call_with_cpu(run, repeats)
    return timing, cpu, result["photons"]


def _gather(scene, volume_photons, camera_rays="curved", repeats=2):
    """Median camera-pass time over ``repeats`` renders after a warm-up (each
    render traces its photons first, outside ``render_s``), the median
    camera-kernel execution time, and the integrator."""
    integrator = mi.load_dict({"type": "nlvrl_vpm", "volume_photons": volume_photons,
                               "components": "volume", "camera_rays": camera_rays})
    rays = dr.prod(scene.sensors()[0].film().crop_size())
    wall, kernel = [], []
    for _ in range(repeats + 1):
        dr.set_flag(dr.JitFlag.KernelHistory, True)
        dr.kernel_history()
        dr.eval(mi.render(scene, integrator=integrator, spp=1, seed=1))
        history = dr.kernel_history()
        dr.set_flag(dr.JitFlag.KernelHistory, False)
        wall.append(integrator.record["render_s"])
        kernel.append(sum(k["execution_time"] for k in history
                          if k["type"] == dr.KernelType.JIT and k["size"] == rays) / 1e3)
    median = statistics.median(wall[1:])
    return median, statistics.median(kernel[1:]), max(0.0, wall[0] - median), integrator


def _straight_segments(scene):
    """The camera's pixel-centre rays clipped to the medium box (origins, directions, lengths)."""
    sensor = scene.sensors()[0]
    width, height = sensor.film().crop_size()
    index = np.arange(width * height)
    uv = mi.Point2f(mi.Float(((index % width) + 0.5) / width), mi.Float(((index // width) + 0.5) / height))
    rays, _ = sensor.sample_ray(0.0, 0.5, uv, mi.Point2f(0.5, 0.5))
    o, d = np.array(rays.o).reshape(3, -1).T, np.array(rays.d).reshape(3, -1).T
    lo, hi = (np.array(v, float) for v in scenes.LASER_BOX)
    with np.errstate(divide="ignore"):
        near, far = (lo - o) / d, (hi - o) / d
    t0, t1 = np.minimum(near, far).max(1), np.maximum(near, far).min(1)
    keep = t1 > t0
    return o[keep] + d[keep] * t0[keep, None], d[keep], (t1 - t0)[keep]


def _lookup_comparison(positions, radius, segments, repeats=1):
    """Seconds per call of the grid's and the BVH's beam queries, and the photons each found."""
    from nlvrl.integrators.photon_grid import PhotonGrid, locality_order

    lo, hi = (np.array(v, float) for v in scenes.LASER_BOX)
    positions = positions[locality_order(positions, radius, lo, hi)]
    grid = PhotonGrid(positions, radius, lo, hi)
    data = np.zeros((len(positions), 10), np.float32)  # centre, scale, quaternion (x, y, z, w)
    data[:, 0:3], data[:, 3:6], data[:, 9] = positions, radius, 1.0
    spheres = mi.load_dict({"type": "scene", "photons": {"type": "ellipsoids", "data": mi.TensorXf(data),
                                                          "extent": 1.0}})
    origin, direction, length = (dtype(np.ascontiguousarray(v.T if v.ndim > 1 else v, np.float32))
                                 + dr.opaque(dtype, 0) for dtype, v in
                                 ((mi.Point3f, segments[0]), (mi.Vector3f, segments[1]), (mi.Float, segments[2])))
    dr.eval(origin, direction, length)
    found = {}

    def grid_query():
        total = grid.beam_query(origin, direction, length, lambda index, t, active: mi.Spectrum(1.0))
        dr.eval(total)
        found["grid"] = total[0]

    def bvh_query():
        # Closest hits one at a time: the ellipsoids shape culls back faces, so a
        # ray continued just past an entry point does not find that sphere again.
        def body(t, total, active):
            ray = mi.Ray3f(origin + direction * t, direction)
            ray.maxt = dr.maximum(length - t, 0.0)
            scene_hit = spheres.ray_intersect_preliminary(ray, coherent=False, active=active)
            hit = active & scene_hit.is_valid()
            p = dr.gather(mi.Point3f, grid.positions, scene_hit.prim_index, hit)
            along = dr.dot(p - origin, direction)
            total += dr.select(hit & (along >= 0) & (along <= length), 1.0, 0.0)
            return dr.select(hit, t + scene_hit.t + 1e-3 * radius, t), total, hit

        width = dr.width(origin)
        _, total, _ = dr.while_loop((dr.zeros(mi.Float, width), dr.zeros(mi.Float, width),
                                     dr.full(mi.Bool, True, width)), lambda t, total, active: active, body)
        dr.eval(total)
        found["bvh"] = total

    grid_timing, grid_cpu = time_call_with_cpu(grid_query, repeats)
    bvh_timing, bvh_cpu = time_call_with_cpu(bvh_query, repeats)
    return grid_timing, grid_cpu, bvh_timing, bvh_cpu, {k: float(dr.sum(v)[0]) for k, v in found.items()}


@benchmark("vpm")
def vpm_benchmarks():
    curved_scene = mi.load_dict(scenes.laser(resolution=(256, 256)))
    straight_scene = mi.load_dict(scenes.laser(resolution=(256, 256), nonlinear=False))

    # Photon pass: curved against straight photon paths.
    curved, curved_cpu, photons = _trace(curved_scene, THESIS_PHOTONS)
    straight, straight_cpu, straight_photons = _trace(straight_scene, THESIS_PHOTONS)
    rate = photons.volume.count / curved.median_s
    straight_rate = straight_photons.volume.count / straight.median_s
    yield Figure("vpm.trace_rate_curved", rate / 1e3, "k photons/s", "constant index, same pass (same run)",
                 straight_rate / 1e3,
                 {"emissions_per_s": photons.emissions / curved.median_s,
                  "straight_emissions_per_s": straight_photons.emissions / straight.median_s,
                  "cpu_s": curved_cpu, "straight_cpu_s": straight_cpu, "compile_s": curved.compile_s})
    yield Figure("vpm.trace_100k_vs_thesis", curved.median_s, "s", "thesis C++ on this machine (docs/design.md §4)",
                 THESIS_TRACE_S, {"photons": photons.volume.count, "emissions": photons.emissions,
                                  "thesis_8_cores_s": THESIS_TRACE_8_CORES_S, "cpu_s": curved_cpu})

    # Gather at Table 1's size: 256², 1 spp, 100k photons.
    linear, linear_kernel, compile_s, integrator = _gather(curved_scene, THESIS_PHOTONS, camera_rays="linear")
    curved_render, curved_kernel, _, _ = _gather(curved_scene, THESIS_PHOTONS, camera_rays="curved")
    yield Figure("vpm.render_256_vs_thesis", linear, "s", "thesis C++ on this machine (docs/design.md §4)",
                 THESIS_RENDER_S, {"camera_rays": "linear", "kernel_s": linear_kernel,
                                   "curved_camera_rays_s": curved_render, "curved_kernel_s": curved_kernel,
                                   "thesis_8_cores_s": THESIS_RENDER_8_CORES_S,
                                   "build_s": integrator.record["build_s"], "compile_s": compile_s})
    record = integrator.record
    grid = integrator._estimates.volume_grid
    yield Figure("vpm.map_bytes_per_photon", record["map_bytes"] / record["volume_photons"], "B/photon",
                 "thesis C++ map, 10.7 MiB for 100k photons (docs/design.md §4)", THESIS_MAP_BYTES / THESIS_PHOTONS,
                 {"map_bytes": record["map_bytes"], "photons": record["volume_photons"],
                  "grid_cells": int(grid.resolution.prod()), "entries_per_photon": dr.width(grid.entries) / grid.count})

    # Gather cost per camera ray against the photon count.
    small_scene = mi.load_dict(scenes.laser(resolution=(GATHER_RESOLUTION, GATHER_RESOLUTION)))
    rays = GATHER_RESOLUTION**2
    base = None
    for count in GATHER_COUNTS:
        render_s, kernel_s, compile_s, integrator = _gather(small_scene, count)
        per_ray = render_s / rays
        base = base if base is not None else per_ray
        grid = integrator._estimates.volume_grid
        label = f"{count // 1000}k" if count < 1_000_000 else f"{count // 1_000_000}M"
        yield Figure(f"vpm.gather_per_ray_{label}", per_ray * 1e6, "µs/ray",
                     f"{GATHER_COUNTS[0] // 1000}k photons (same run)", base * 1e6,
                     {"photons": grid.count, "rays": rays, "render_s": render_s, "kernel_s": kernel_s,
                      "kernel_us_per_ray": kernel_s / rays * 1e6, "trace_s": integrator.record["trace_s"],
                      "map_bytes": integrator.record["map_bytes"], "radius": grid.radius,
                      "cell_size": grid.cell_size, "grid_entries": int(dr.width(grid.entries)),
                      "compile_s": compile_s})

    # The photon lookup structure: grid against Mitsuba's BVH over photon spheres.
    radius = float(integrator._estimates.volume_grid.radius)
    segments = tuple(v[::4] for v in _straight_segments(small_scene))  # every 4th: the BVH is slow
    grid_timing, grid_cpu, bvh_timing, bvh_cpu, found = _lookup_comparison(
        photons.volume.position.astype(np.float64), radius, segments)
    yield Figure("vpm.lookup_grid_vs_bvh", grid_timing.median_s, "s", "Mitsuba BVH over photon spheres (same run)",
                 bvh_timing.median_s, {"segments": len(segments[2]), "photons": photons.volume.count,
                                       "grid_cpu_s": grid_cpu, "bvh_cpu_s": bvh_cpu,
                                       "grid_found": found["grid"], "bvh_found": found["bvh"]})
