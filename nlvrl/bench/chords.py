"""Curved camera paths as chords: lightcut render times against linear camera rays.

The issue's benchmark (``docs/design.md``, chords): the laser tank at 256², 1
spp, 16k VRLs, multiple scattering, seed 0 (the set-up of
:mod:`nlvrl.bench.vrl_render`, whose :func:`~nlvrl.bench.vrl_render.measure`
renders each configuration after a warm-up render of a 4×4 crop). For
deterministic lightcuts with segment queries (LC), with atomic queries (ALC),
and stochastic lightcuts with one leaf (SLC), the render time with curved
camera rays is compared with the same method's time with linear camera rays,
measured in the same run. Queries per ray are reported before (one per
straight piece of the index field, what the per-piece design cost) and after
(one per chord).

Then the thesis's mirage at 1024×512, fog, LC on curved camera rays with 4k and
16k VRLs: the total time (photon pass, tree build, render) against the
10-minute budget of a default experiment; the thesis's C++ code needs about
10 h for it on this machine (``docs/design.md``). Each figure is one render:
they take tens of seconds to minutes, repeats would multiply that.
"""
import time

import drjit as dr
import mitsuba as mi

from nlvrl import scenes
from nlvrl.bench import Figure, benchmark
from nlvrl.bench.vrl_render import measure

METHODS = (("LC", "segment", "deterministic"), ("ALC", "atomic", "deterministic"),
           ("SLC", "segment", "stochastic max_leaves=1"))
MIRAGE_RESOLUTION = (1024, 512)
MIRAGE_BUDGET_S = 600.0
CPP_MIRAGE_S = 10 * 3600.0


@benchmark("chords")
def chords():
    """Curved against linear camera rays per lightcut method, then the mirage at full size."""
    for name, query, label in METHODS:
        linear, curved = measure("linear", query, label), measure("curved", query, label)
        extra = dict(curved.extra(), method=name, linear_render_s=linear.render_s,
                     linear_queries_per_ray=linear.extra()["queries_per_ray"])
        yield Figure(f"chords laser 256² {name} curved render", curved.render_s, "s",
                     f"{name} with linear camera rays, same run", linear.render_s, extra)

    scene = mi.load_dict(scenes.mirage(resolution=MIRAGE_RESOLUTION, fog=True, spp=1))
    warm = mi.load_dict(scenes.mirage(resolution=(8, 4), fog=True, spp=1))
    for vrl_count in (4000, 16_000):
        props = dict(type="nlvrl_vrl", vrl_count=vrl_count, lightcut="deterministic", components="all",
                     global_photons=0, caustic_photons=0, seed=0)
        mi.render(warm, integrator=mi.load_dict(props), spp=1)
        integrator = mi.load_dict(props)
        start = time.perf_counter()
        image = mi.render(scene, integrator=integrator, spp=1, seed=0)
        dr.eval(image)
        dr.sync_thread()
        wall = time.perf_counter() - start
        record = integrator.record
        extra = {key: record[key] for key in ("trace_s", "build_s", "render_s", "vrls", "queries",
                                              "chords_per_path_mean", "chords_per_path_max",
                                              "pieces_per_path_mean", "polyline_overflows", "mean_cut_size")}
        extra.update(wall_s=wall, thesis_cpp_s=CPP_MIRAGE_S)
        yield Figure(f"chords mirage 1024x512 fog LC {vrl_count} VRLs curved total", record["total_s"], "s",
                     "the 10-minute budget of a default experiment", MIRAGE_BUDGET_S, extra)
