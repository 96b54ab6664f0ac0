"""Compile once: what a render at another count, seed and resolution costs after a warm one.

For each integrator (VPM, VRL brute force, deterministic and stochastic
lightcuts, on the laser tank), one warm-up render at 32² with one count and
seed, then one render at 96² with another count and seed (the figure), then
that same render again with every kernel cached (the baseline, in the same
run). A ratio near 1 means nothing was compiled; ``kernels_compiled`` and
``compile_s`` come from the figure render's record (``dr.kernel_history()``).
Each scene is freed before the next is loaded (``docs/design.md`` §12).
"""
import random

from nlvrl.bench import Figure, benchmark, timed_laser_render

CONFIGS = {
    "vpm": ({"type": "nlvrl_vpm"}, "volume_photons", 50_000),
    "vrl_brute_force": ({"type": "nlvrl_vrl", "lightcut": "none", "components": "multiple"}, "vrl_count", 2000),
    "vrl_lightcuts": ({"type": "nlvrl_vrl", "lightcut": "deterministic", "components": "multiple"}, "vrl_count",
                      2000),
    "vrl_stochastic": ({"type": "nlvrl_vrl", "lightcut": "stochastic", "components": "multiple"}, "vrl_count",
                       2000),
}


@benchmark("compile")
def compile_once():
    draw = random.Random()
    for name, (props, count_key, count) in CONFIGS.items():
        timed_laser_render({**props, count_key: count, "seed": 0}, 32)
        seed = draw.randrange(1, 2 ** 31)
        changed = {**props, count_key: count + draw.randrange(1, 1000), "seed": seed}
        new_s, record = timed_laser_render(changed, 96, seed)
        cached_s, _ = timed_laser_render(changed, 96, seed)
        yield Figure(f"compile.{name}_other_count_seed_resolution", new_s, "s",
                     "the same render again, every kernel cached", cached_s,
                     {"kernels_compiled": record.get("kernels_compiled"), "compile_s": record.get("compile_s")})
