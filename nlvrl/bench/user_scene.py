"""Lightcuts against brute force on a scene a user would write (issue 19's "user's scene").

A unit cube of fog (σt 0.8, albedo 0.8, constant index 1.2) over a diffuse floor, lit by an
area light above it, seen from outside; none of the shipped scenes looks like it. 128², 1 spp,
multiple scattering, 16k VRLs, linear camera rays (the index is constant, so curved ones
would trace the same lines). Each configuration renders once untimed (compiling its
kernels; its excess over the median is ``compile_s``), then is timed as the median of three
renders with other seeds. Figures: the camera pass (``render_s``) of deterministic and
stochastic lightcuts against brute force, and the whole render call's wall time against
brute force's.
"""
import statistics

import drjit as dr
import mitsuba as mi

from nlvrl.bench import Figure, benchmark, time_call

RESOLUTION = 128
VRL_COUNT = 16_000
REPEATS = 3
T = mi.ScalarTransform4f
VRL = dict(type="nlvrl_vrl", components="multiple", vrl_count=VRL_COUNT, camera_rays="linear")
MODES = (("brute force", dict(lightcut="none")), ("deterministic", dict(lightcut="deterministic")),
         ("stochastic", dict(lightcut="stochastic")))


def user_scene():
    """The scene dictionary, written with Mitsuba's own plugins around an ``nlvrl_nonlinear`` medium."""
    rgb = lambda value: {"type": "rgb", "value": value}  # noqa: E731
    return {
        "type": "scene",
        "fog": {"type": "nlvrl_nonlinear", "sigma_t": 0.8, "albedo": 0.8, "ior_bottom": 1.2, "ior_top": 1.2,
                "ior_res": 4, "bbox_min": [-1, -1, -1], "bbox_max": [1, 1, 1]},
        "box": {"type": "cube", "bsdf": {"type": "null"}, "interior": {"type": "ref", "id": "fog"}},
        "floor": {"type": "rectangle", "to_world": T().translate([0, -1.3, 0]).rotate([1, 0, 0], -90).scale(4),
                  "bsdf": {"type": "diffuse", "reflectance": rgb([0.6, 0.6, 0.6])}},
        "light": {"type": "rectangle", "to_world": T().translate([0, 2.5, 0]).rotate([1, 0, 0], 90).scale(0.8),
                  "emitter": {"type": "area", "radiance": rgb([12.0] * 3)}},
        "sensor": {"type": "perspective", "fov": 45,
                   "to_world": T().look_at(origin=[0, 0.3, -4.5], target=[0, 0, 0], up=[0, 1, 0]),
                   "film": {"type": "hdrfilm", "width": RESOLUTION, "height": RESOLUTION,
                            "rfilter": {"type": "box"}},
                   "sampler": {"type": "independent", "sample_count": 1}},
    }


def _timed(scene, props):
    """(:class:`~nlvrl.bench.Timing` of the render call, median camera-pass seconds, last record),
    each call at a new seed."""
    integrator = mi.load_dict(props)
    seeds = iter(range(REPEATS + 1))
    renders = []

    def render():
        dr.eval(mi.render(scene, integrator=integrator, spp=1, seed=next(seeds)))
        renders.append(integrator.record["render_s"])

    timing = time_call(render, repeats=REPEATS)
    return timing, statistics.median(renders[1:]), dict(integrator.record)


@benchmark("user_scene")
def user_scene_lightcuts():
    scene = mi.load_dict(user_scene())
    results = {label: _timed(scene, {**VRL, **settings}) for label, settings in MODES}
    brute_timing, brute_render, brute_record = results["brute force"]
    brute_wall = brute_timing.median_s
    for label, _ in MODES[1:]:
        timing, render, record = results[label]
        wall = timing.median_s
        extra = dict(wall_s=wall, compile_s=timing.compile_s, brute_force_wall_s=brute_wall,
                     wall_speed_up=brute_wall / wall,
                     render_speed_up=brute_render / render, trace_s=record["trace_s"], build_s=record["build_s"],
                     pair_evaluations=record["pair_evaluations"],
                     brute_force_pair_evaluations=brute_record["pair_evaluations"],
                     mean_cut_size=record.get("mean_cut_size"), vrls=record["vrls"])
        yield Figure(f"user_scene {label} render", render, "s", "brute force, same scene, same run",
                     brute_render, extra)
