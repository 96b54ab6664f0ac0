"""Throughput of the VRL–camera pair loop (:func:`nlvrl.integrators.vrl_kernels.vrl_camera_sum`).

256² camera pieces against a few thousand random VRLs in a unit medium box,
every pair estimated (the brute-force VRL cost). Figures: pair estimates per
second with importance and uniform sampling, against the microbenchmark
figure of docs/design.md §3 (470 M pairs/s) and against a minimal loop measured in
the same run — same loop, same gathers, only a distance per pair — which says
what the sampling and the integrand cost on top of memory traffic. Each figure
also carries the CPU seconds per call: on a shared machine the wall time
swings with the other processes, the CPU time much less.
"""

import drjit as dr
import mitsuba as mi
import numpy as np

from nlvrl.bench import Figure, benchmark, time_call_with_cpu
from nlvrl.integrators.vrl_kernels import VRLSet, vrl_camera_sum

RESOLUTION = 256
VRL_COUNT = 4096
MEDIUM = dict(σs=0.4, σt=0.8, g=0.3)


def _camera_pieces(resolution):
    """A pinhole's rays through a 2×2 box from z = −2, one straight piece each."""
    i, j = np.meshgrid(np.arange(resolution), np.arange(resolution), indexing="ij")
    ndc = (np.stack([i.ravel(), j.ravel()]) + 0.5) / resolution * 2 - 1
    direction = np.vstack([0.45 * ndc, np.ones(ndc.shape[1])])
    direction /= np.linalg.norm(direction, axis=0)
    origin = np.array([0.0, 0.0, -1.0])[:, None] + 0.0 * direction
    return mi.Point3f(origin), mi.Vector3f(direction), mi.Float(np.full(ndc.shape[1], 2.0))


def _random_vrls(count, seed=1):
    rng = np.random.default_rng(seed)
    direction = rng.normal(size=(count, 3))
    direction /= np.linalg.norm(direction, axis=1, keepdims=True)
    return VRLSet.from_numpy(rng.uniform(-1, 1, (count, 3)), direction, rng.uniform(0.2, 1.0, count),
                             rng.uniform(0.1, 1.0, (count, 3)))


def _distance_only_sum(x, vrls):
    """The minimal pair loop: gather a VRL, add Φ / (1 + |y − x|²)."""
    index = dr.zeros(mi.UInt32, dr.width(x))
    total = dr.zeros(mi.Spectrum, dr.width(x))

    def body(index, total):
        y, _, _, Φ = vrls.gather(index)
        return index + 1, total + Φ / (1.0 + dr.squared_norm(y - x))

    return dr.while_loop((index, total), lambda index, total: index < vrls.count, body)[1]


@benchmark("vrl_kernel")
def vrl_kernel():
    x, ωc, s = _camera_pieces(RESOLUTION)
    vrls = _random_vrls(VRL_COUNT)
    dr.eval(x, ωc, s)
    pairs = dr.width(x) * vrls.count

    baseline, baseline_cpu = time_call_with_cpu(lambda: dr.eval(_distance_only_sum(x, vrls)), repeats=3)
    baseline_rate = pairs / baseline.median_s
    for mode in ("importance", "uniform"):
        timing, cpu = time_call_with_cpu(
            lambda: dr.eval(vrl_camera_sum(x, ωc, s, vrls, **MEDIUM, seed=7, sampling=mode)), repeats=3)
        rate = pairs / timing.median_s
        extra = dict(pieces=dr.width(x), vrls=vrls.count, median_s=timing.median_s, compile_s=timing.compile_s,
                     cpu_s=cpu, pairs_per_cpu_s=pairs / cpu)
        yield Figure(f"vrl_camera_sum {mode} pair estimates", rate, "pairs/s",
                     "docs/design.md §3 microbenchmark", 470e6, extra)
        yield Figure(f"vrl_camera_sum {mode} vs distance-only pair loop", rate, "pairs/s",
                     "distance-only pair loop, same run", baseline_rate,
                     dict(extra, baseline_median_s=baseline.median_s, baseline_cpu_s=baseline_cpu,
                          cpu_ratio=baseline_cpu / cpu))
