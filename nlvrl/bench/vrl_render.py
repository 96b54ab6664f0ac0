"""``nlvrl_vrl`` render times on the laser tank, brute force and lightcuts.

The thesis's Table 1 set-up (docs/design.md §4): ``scenes.laser`` at 256², 1 spp,
16k VRLs (chords within the default ``chord_tolerance``), multiple scattering only, seed 0. Baselines
are the thesis's C++ code built and run on this machine (docs/design.md §4) and,
for lightcuts, nlvrl's own brute force (``lightcut='none'``) measured in the
same run on the same pixels.

Crops. Brute force with curved camera rays evaluates ~5 chords × 16k VRLs per
ray (each pair with a shadow ray): the whole image would take many minutes
here, so brute-force segment queries on curved rays render a centred vertical strip
of the 256² image, 2 columns × 256 rows, and the full-image figure is the
strip's time per ray × 256² (``extrapolated`` in the extra fields). A
vertical strip crosses every row, so it sees the vertical spread of piece
counts (they grow with the ray's steepness) and, in proportion, the
horizontal laser beam. Everything else renders the full image.

Timings: every configuration first renders a 4×4 crop (compiling and caching
its kernels), then the measured crop once (renders here take seconds to
minutes; repeats would multiply that). A strip's figure is extrapolated with
render time = ``fixed_s`` + per-ray time × rays, the line through the strip
and the 4×4 crop rendered again (kernels cached): the per-render cost that
does not grow with the rays is not scaled. ``render_s`` is the integrator's
camera pass; the photon pass and tree build (``trace_s``, ``build_s``) are
reported apart. ``render_call_cpu_s`` is the process's CPU time over the whole render call
(both cores; photon pass and build included), steadier than the wall time on
a shared machine. Results are cached
per configuration, so ``python -m nlvrl.bench vrl_render lightcut`` renders
each brute-force image once.
"""
import dataclasses
import functools
import time

import drjit as dr
import mitsuba as mi

from nlvrl import scenes
from nlvrl.bench import Figure, benchmark

RESOLUTION = 256
VRL_COUNT = 16_000
PROPS = dict(type="nlvrl_vrl", components="multiple", vrl_count=VRL_COUNT, seed=0)
FULL = (0, 0, RESOLUTION, RESOLUTION)                 # crop: offset x, offset y, width, height
STRIP = (RESOLUTION // 2 - 1, 0, 2, RESOLUTION)
WARM_UP = (RESOLUTION // 2 - 2, RESOLUTION // 2 - 2, 4, 4)
CPP = "thesis C++ code on this machine, 256², 16k VRLs (docs/design.md §4)"
CPP_LC_LINEAR_S = 25.0
CPP_SLC_LINEAR_S = 6.9
CPP_LC_CURVED_S = 28.4 * 60
CPP_ALC_CURVED_S = 4.3 * 60
CPP_MAP_BYTES_PER_VRL = 4.88 * 2 ** 20 / 16_000       # tree and VRL list
VRL_LIST_BYTES = 40                                   # origin, direction, length, Φ as float32
#: (label, lightcut settings): the defaults, cuts allowed to grow until they keep the
#: error promise (the default max_cut 256 stops 20% of the linear-ray cuts early), and
#: stochastic lightcuts with the thesis's 1 and 10 leaf evaluations.
LIGHTCUTS = (("deterministic", dict(lightcut="deterministic")),
             ("deterministic max_cut=4096", dict(lightcut="deterministic", max_cut=4096)),
             ("stochastic max_leaves=1", dict(lightcut="stochastic", max_leaves=1)),
             ("stochastic max_leaves=10", dict(lightcut="stochastic", max_leaves=10)))


@dataclasses.dataclass(frozen=True)
class Run:
    """One measured render: the crop's camera-pass seconds, the CPU seconds of the whole render
    call (photon pass and tree build included) and the integrator's record."""
    render_s: float
    cpu_s: float
    record: dict
    crop: tuple
    fixed_s: float = 0.0
    """Per-render cost that does not grow with the rays (tracing and launching the kernels)."""

    @property
    def rays(self):
        return self.crop[2] * self.crop[3]

    @property
    def full_image_s(self):
        """render_s with its per-ray part scaled to the full image."""
        return self.fixed_s + (self.render_s - self.fixed_s) * RESOLUTION ** 2 / self.rays

    def extra(self):
        r = self.record
        out = dict(crop=list(self.crop), rays=self.rays, crop_render_s=self.render_s, render_call_cpu_s=self.cpu_s,
                   extrapolated=self.crop != FULL, fixed_s=self.fixed_s, trace_s=r["trace_s"], build_s=r["build_s"],
                   queries=r["queries"], queries_per_ray=r["queries"] / self.rays,
                   pair_evaluations=r["pair_evaluations"], vrls=r["vrls"])
        for key in ("mean_cut_size", "cut_limit_fraction", "chords_per_path_mean", "pieces_per_path_mean",
                    "polyline_overflows", "vrls_per_emission"):
            if key in r:
                out[key] = r[key]
        return out


@functools.lru_cache(maxsize=None)
def _scene(camera_crop):
    scene = scenes.laser(resolution=(RESOLUTION, RESOLUTION))
    x, y, width, height = camera_crop
    scene["sensor"]["film"].update(crop_offset_x=x, crop_offset_y=y, crop_width=width, crop_height=height)
    return mi.load_dict(scene)


def _render(props, crop):
    integrator = mi.load_dict(props)
    start = time.process_time()
    image = mi.render(_scene(crop), integrator=integrator, spp=1, seed=0)
    dr.eval(image)
    dr.sync_thread()
    return Run(integrator.record["render_s"], time.process_time() - start, dict(integrator.record), crop)


@functools.lru_cache(maxsize=None)
def measure(camera_rays, query, label="none"):
    """A :class:`Run` of the laser tank for one configuration (on its crop), after a warm-up render;
    ``label`` names brute force (``'none'``) or one of :data:`LIGHTCUTS`."""
    crop = _crop_for(camera_rays, query, label)
    props = dict(PROPS, camera_rays=camera_rays, query=query, **dict(LIGHTCUTS).get(label, {}))
    _render(props, WARM_UP)
    run = _render(props, crop)
    if crop == FULL:
        return run
    # render_s = fixed + per ray × rays, through the small crop (kernels now cached) and the strip.
    small = _render(props, WARM_UP)
    small_rays = WARM_UP[2] * WARM_UP[3]
    per_ray = (run.render_s - small.render_s) / (run.rays - small_rays)
    return dataclasses.replace(run, fixed_s=min(max(small.render_s - per_ray * small_rays, 0.0), run.render_s))


def _crop_for(camera_rays, query, label):
    return STRIP if (camera_rays, query, label) == ("curved", "segment", "none") else FULL


@benchmark("vrl_render")
def vrl_render():
    """Brute-force render times (every VRL for every query) against the C++ lightcut renders."""
    cases = (("linear", "segment", "C++ VRL LC, linear rays", CPP_LC_LINEAR_S),
             ("curved", "segment", "C++ VRL LC, curved rays", CPP_LC_CURVED_S),
             ("curved", "atomic", "C++ VRL ALC, curved rays", CPP_ALC_CURVED_S))
    for camera_rays, query, what, seconds in cases:
        run = measure(camera_rays, query)
        extra = dict(run.extra(), camera_rays=camera_rays, query=query, lightcut="none",
                     pairs_per_s=run.record["pair_evaluations"] / run.render_s)
        yield Figure(f"vrl_render brute force {camera_rays} {query} 256² render", run.full_image_s, "s",
                     f"{what}: {CPP}", seconds, extra)


@benchmark("lightcut")
def lightcut():
    """Deterministic and stochastic lightcuts against brute force on the same pixels, same run:
    render time and pair evaluations, for linear and curved camera rays, segment and atomic queries;
    then the full-image figures against the C++ code, and tree bytes per VRL."""
    for camera_rays in ("linear", "curved"):
        for query in ("segment", "atomic"):
            brute = measure(camera_rays, query)
            for label, settings in LIGHTCUTS:
                run = measure(camera_rays, query, label)
                extra = dict(run.extra(), camera_rays=camera_rays, query=query, **settings,
                             brute_force_render_s=brute.render_s,
                             brute_force_pair_evaluations=brute.record["pair_evaluations"],
                             speed_up=brute.render_s / run.render_s,
                             fewer_evaluations=brute.record["pair_evaluations"] / run.record["pair_evaluations"])
                name = f"lightcut {label} {camera_rays} {query}"
                yield Figure(f"{name} render", run.render_s, "s", "brute force, same pixels, same run",
                             brute.render_s, extra)
                yield Figure(f"{name} pair evaluations", run.record["pair_evaluations"], "pairs",
                             "brute force, same pixels, same run", brute.record["pair_evaluations"], extra)

    comparisons = (("linear", "segment", "deterministic", "C++ VRL LC, linear rays", CPP_LC_LINEAR_S),
                   ("linear", "segment", "deterministic max_cut=4096", "C++ VRL LC, linear rays", CPP_LC_LINEAR_S),
                   ("linear", "segment", "stochastic max_leaves=1", "C++ VRL SLC, linear rays", CPP_SLC_LINEAR_S),
                   ("curved", "segment", "deterministic", "C++ VRL LC, curved rays", CPP_LC_CURVED_S),
                   ("curved", "atomic", "deterministic", "C++ VRL ALC, curved rays", CPP_ALC_CURVED_S))
    for camera_rays, query, label, what, seconds in comparisons:
        run = measure(camera_rays, query, label)
        yield Figure(f"lightcut {label} {camera_rays} {query} 256² render", run.full_image_s, "s",
                     f"{what}: {CPP}", seconds, run.extra())

    record = measure("linear", "segment", "deterministic").record
    per_vrl = record["tree_bytes"] / record["vrls"]
    yield Figure("lightcut tree bytes per VRL", per_vrl + VRL_LIST_BYTES, "B/VRL",
                 f"C++ LC map (tree and VRL list): {CPP}", CPP_MAP_BYTES_PER_VRL,
                 dict(tree_bytes_per_vrl=per_vrl, vrl_list_bytes_per_vrl=VRL_LIST_BYTES, vrls=record["vrls"],
                      tree_bytes=record["tree_bytes"]))
