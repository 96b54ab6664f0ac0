"""Compile once: after one warm render, renders at another count, seed, resolution
and radius (or lightcut error threshold: each case's ``float`` value) compile no
new kernel (``dr.kernel_history()``, through the integrators'
``record["kernels_compiled"]``).

Every value that changes between renders reaches the kernels as an opaque
variable, never as a literal (``docs/design.md`` §12). Each case renders a
scene twice with one set of values (the second render checks that a warm
render compiles nothing at all), then once with every value changed at once,
and once more with each value changed alone, so that a failure names the value
that was baked in. The new values are drawn at random, so that a kernel that a
literal made cannot come from an earlier run's on-disk cache unnoticed (the
count is of kernels missing from this process's cache, disk hits included).

One exception, which is Mitsuba's: its sensors write the film's size into
their ray generation, and its image blocks into their splatting. The camera
rays and the splatting are kernels of their own (and so is the chord
tolerance's pixel footprint, which asks the sensor for three rays), so a new
resolution compiles those, each of at most a few hundred operations and some
milliseconds, and nothing else.

Renders here load their scene after the previous one is freed: a scene loaded
while another is alive gets other registry IDs for its BSDFs and emitters, and
Dr.Jit's virtual calls over them compile anew (``docs/design.md`` §12).
"""
import gc
import random

import pytest

import nlvrl  # noqa: F401
import drjit as dr
import mitsuba as mi

from nlvrl import scenes
from nlvrl.integrators.common import CompileMeter

CASES = {
    "volpath": ({"type": "nlvrl_volpath"}, None, None),   # in the Cornell box: the laser cannot be hit
    "vpm": ({"type": "nlvrl_vpm", "volume_photons": 4000, "volume_radius": 0.02}, "volume_photons",
            "volume_radius"),
    "vrl_brute_force": ({"type": "nlvrl_vrl", "vrl_count": 300, "lightcut": "none"}, "vrl_count", "beam_radius"),
    "vrl_lightcuts": ({"type": "nlvrl_vrl", "vrl_count": 300, "lightcut": "deterministic"}, "vrl_count",
                      "error_threshold"),
    "vrl_stochastic": ({"type": "nlvrl_vrl", "vrl_count": 300, "lightcut": "stochastic"}, "vrl_count",
                       "indirect_beam_radius"),
    "vrl_atomic_curved": ({"type": "nlvrl_vrl", "vrl_count": 300, "lightcut": "deterministic", "query": "atomic",
                           "camera_rays": "curved"}, "vrl_count", "beam_radius"),
}
RESOLUTION = 12
SENSOR_KERNEL_OPS = 500   # the sensor's and the image block's kernels have fewer; an integrator's, thousands


def render(props, resolution, seed):
    """One render; the kernels it compiled, as (operations, seconds) pairs."""
    build = scenes.cornell if props["type"] == "nlvrl_volpath" else scenes.laser
    gc.collect()   # the previous render's scene, held in reference cycles
    scene = mi.load_dict(build(resolution=(resolution, resolution)))
    if props["type"] != "nlvrl_volpath":
        props = {**props, "seed": seed}
    integrator = mi.load_dict(props)
    mi.render(scene, integrator=integrator, spp=1, seed=seed)
    compiled = [(k["operation_count"], round((k["codegen_time"] + k["backend_time"]) / 1000, 3))
                for k in CompileMeter.history if k["type"] == dr.KernelType.JIT and not k["cache_hit"]]
    assert integrator.record["kernels_compiled"] == len(compiled)
    return compiled


def changed(props, count_key, float_key, what, draw):
    """(props, resolution, seed) with ``what`` changed ("all": every value at once)."""
    new = dict(props)
    resolution, seed = RESOLUTION, 0
    if what in ("all", "count") and count_key:
        new[count_key] = props[count_key] + draw.randrange(1, 200)
    if what in ("all", "float") and float_key:
        new[float_key] = draw.uniform(0.01, 0.05)
    if what in ("all", "resolution"):
        resolution = RESOLUTION + draw.randrange(1, 9)
    if what in ("all", "seed"):
        seed = draw.randrange(1, 2 ** 31)
    return new, resolution, seed


@pytest.mark.parametrize("case", sorted(CASES))
def test_renders_with_other_values_compile_no_kernel(case):
    props, count_key, float_key = CASES[case]
    draw = random.Random()
    render(props, RESOLUTION, 0)
    assert render(props, RESOLUTION, 0) == [], "a warm render compiled again"
    compiled = {what: render(*changed(props, count_key, float_key, what, draw))
                for what in ("all", "count", "float", "resolution", "seed")}
    message = f"kernels compiled (operations, seconds), by the value changed: {compiled}"
    assert all(not kernels for what, kernels in compiled.items() if what not in ("all", "resolution")), message
    assert all(ops < SENSOR_KERNEL_OPS for what in ("all", "resolution") for ops, _ in compiled[what]), message


def test_a_value_that_sizes_a_kernel_does_compile_again():
    """The power check: ``max_cut`` sizes the lightcut's heap (a local array), so it is a
    literal by necessity, and a render with another one must show the compile."""
    props = CASES["vrl_lightcuts"][0]
    render(props, RESOLUTION, 0)
    compiled = render({**props, "max_cut": 100 + random.randrange(1, 500)}, RESOLUTION, 0)
    assert any(ops > SENSOR_KERNEL_OPS for ops, _ in compiled), compiled


def test_other_depths_compile_no_kernel():
    """``max_depth`` bounds the camera paths' specular bounces (and the photon paths), and
    ``rr_depth`` starts the photon pass's roulette: both reach the kernels opaque."""
    props = CASES["vpm"][0]
    render({**props, "max_depth": 40}, RESOLUTION, 0)
    depths = {"max_depth": 41 + random.randrange(1, 100), "rr_depth": 2 + random.randrange(1, 30)}
    compiled = render({**props, **depths}, RESOLUTION, 0)
    assert compiled == [], f"{depths}: {compiled}"
