"""Light tree build time and size (:func:`nlvrl.tree.build_tree`).

Random VRLs in a unit box (uniform origins and directions, lengths 0.05–0.5,
RGB flux 0.1–1), 1k to 128k of them, built by both methods ('lbvh', Karras
2012; 'ploc', agglomerative after Walter et al. 2008). Figures:

- build seconds (median of repeats) against the thesis's C++ greedy O(n²)
  build on this machine (docs/design.md §4) where it was measured;
- n log n scaling: CPU seconds / (n log₂ n), relative to the same method's 1k
  figure (1 = exactly n log n; the thesis's own build reaches 1900 at 64k);
- tree bytes per VRL against the thesis's LC map (4.88 MiB for 16k VRLs,
  tree and VRL list together; ours adds 40 B/VRL for the VRL list).

Each timing also carries the CPU seconds per call: on a shared machine wall
time swings with other processes, CPU time much less.
"""
import math

import drjit as dr
import numpy as np

from nlvrl.bench import Figure, benchmark, time_call_with_cpu
from nlvrl.tree.build import METHODS, build_tree

COUNTS = (1_000, 4_000, 16_000, 64_000, 128_000)
THESIS = "thesis C++ greedy build (docs/design.md §4)"
THESIS_BUILD_S = {1_000: 0.011, 4_000: 0.23, 16_000: 11.1, 64_000: 278.0}
THESIS_MAP_BYTES_PER_VRL = 4.88 * 2 ** 20 / 16_000
VRL_LIST_BYTES = 40   # origin, direction, length, Φ as float32


def random_vrls(count, seed=0):
    rng = np.random.default_rng(seed)
    direction = rng.normal(size=(count, 3))
    direction /= np.linalg.norm(direction, axis=1, keepdims=True)
    return rng.random((count, 3)), direction, rng.uniform(0.05, 0.5, count), rng.uniform(0.1, 1.0, (count, 3))


@benchmark("tree_build")
def tree_build():
    per_nlogn = {}
    for n in COUNTS:
        vrls = random_vrls(n)
        for method in METHODS:
            timing, cpu = time_call_with_cpu(lambda: build_tree(*vrls, method=method), repeats=5 if n <= 16_000 else 3)
            extra = dict(method=method, vrls=n, compile_s=timing.compile_s, cpu_s=cpu,
                         samples_s=list(timing.samples_s))
            known = n in THESIS_BUILD_S
            yield Figure(f"tree_build {method} {n}", timing.median_s, "s",
                         THESIS if known else f"{THESIS}: not measured at {n}",
                         THESIS_BUILD_S.get(n, 0.0), extra)
            per_nlogn[n, method] = cpu / (n * math.log2(n))
            if n > COUNTS[0]:
                yield Figure(f"tree_build {method} {n} time/(n log2 n)",
                             per_nlogn[n, method] / per_nlogn[COUNTS[0], method], "× the 1k figure",
                             f"{method} {COUNTS[0]} build, CPU s/(n log2 n)", 1.0,
                             dict(extra, thesis_same_ratio=_thesis_scaling(n)))
        tree = build_tree(*vrls)
        yield Figure(f"tree_bytes per VRL {n}", tree.nbytes / n, "B/VRL",
                     "thesis LC map (tree + VRL list), 16k VRLs (docs/design.md §4)", THESIS_MAP_BYTES_PER_VRL,
                     dict(vrls=n, nodes=tree.n_nodes, tree_bytes=tree.nbytes,
                          with_vrl_list_bytes_per_vrl=tree.nbytes / n + VRL_LIST_BYTES, max_depth=tree.max_depth))


def _thesis_scaling(n):
    """The thesis build's s/(n log₂ n) relative to its 1k figure, where both are known."""
    if n not in THESIS_BUILD_S:
        return None
    base = THESIS_BUILD_S[COUNTS[0]] / (COUNTS[0] * math.log2(COUNTS[0]))
    return THESIS_BUILD_S[n] / (n * math.log2(n)) / base


CUT_VRLS = 16_000
CUT_RESOLUTION = 64
CUT_MEDIUM = (0.4, 0.8, 0.0)   # σs, σt, g: isotropic, as the seed scenes


@benchmark("tree_cut")
def tree_cut():
    """Deterministic lightcut (ε = 0.02) on 16k random VRLs for 64² pinhole pieces through the
    unit box, with the Novák one-sample pair estimate (fixed per-pair numbers) as leaf estimate:
    median cut size (against n, what brute force evaluates) and time against the brute-force
    sum over all VRLs of the same estimates (:func:`nlvrl.integrators.vrl_kernels.vrl_camera_sum`)."""
    import mitsuba as mi
    from nlvrl._device import owned
    from nlvrl.integrators.vrl_kernels import VRLSet, lane_seeds, pair_samples, vrl_camera_estimate, vrl_camera_sum
    from nlvrl.tree import DeviceLightTree, Query, lightcut_deterministic

    vrls = random_vrls(CUT_VRLS, seed=3)
    device_vrls = VRLSet.from_numpy(*vrls)
    i, j = np.meshgrid(np.arange(CUT_RESOLUTION), np.arange(CUT_RESOLUTION), indexing="ij")
    ndc = (np.stack([i.ravel(), j.ravel()]) + 0.5) / CUT_RESOLUTION - 0.5
    direction = np.vstack([ndc, np.ones(ndc.shape[1])])
    direction /= np.linalg.norm(direction, axis=0)
    origin = np.array([0.5, 0.5, 0.0])[:, None] + 0.0 * direction
    # Owned copies: arrays aliasing numpy memory defeat the kernel cache (docs/design.md §3).
    query = Query(owned(mi.Point3f, origin), owned(mi.Vector3f, direction), owned(mi.Float, 1.0 / direction[2]))
    seeds = lane_seeds(7, dr.width(query.origin))

    def leaf_estimate(vrl, active):
        y, ωl, t, Φ = device_vrls.gather(vrl, active)
        return vrl_camera_estimate(query.origin, query.direction, query.length, y, ωl, t, Φ, *CUT_MEDIUM,
                                   pair_samples(seeds, vrl), active=active)[0]

    brute, brute_cpu = time_call_with_cpu(lambda: dr.eval(vrl_camera_sum(query.origin, query.direction, query.length,
                                                             device_vrls, *CUT_MEDIUM, seed=7)), repeats=3)
    for method in METHODS:
        tree = DeviceLightTree.from_tree(build_tree(*vrls, method=method))
        result = []

        def cut():
            result[:] = [lightcut_deterministic(tree, query, *CUT_MEDIUM, leaf_estimate, max_cut=4096)]
            dr.eval(result[0])
        timing, cpu = time_call_with_cpu(cut, repeats=3)
        sizes = result[0].cut_size.numpy()
        extra = dict(method=method, vrls=CUT_VRLS, pieces=dr.width(query.origin),
                     cut_p90=float(np.quantile(sizes, 0.9)), cut_at_max=float(np.mean(sizes >= 4096)),
                     compile_s=timing.compile_s, cpu_s=cpu)
        yield Figure(f"tree_cut {method} median cut size", float(np.median(sizes)), "nodes",
                     "brute force: every VRL", CUT_VRLS, extra)
        yield Figure(f"tree_cut {method} lightcut time", timing.median_s, "s",
                     "brute-force vrl_camera_sum, same run", brute.median_s,
                     dict(extra, baseline_cpu_s=brute_cpu))
