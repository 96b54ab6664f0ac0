"""Where the VRL bias on the laser tank's floor comes from: ``python docs/laser_floor_bias.py``.

The tank with its mirrors made black, 32², ``components='multiple'``, linear
camera rays, 6 seeds: VRL brute force against the light tracer
(``docs/laser_light_tracer.py``'s methods and regions), at constant index
(``scenes.laser(nonlinear=False)``) and in the gradient, there also with VRL
chords held 5× tighter (``vrl_tolerance`` 0.05 pixel). Measured 2026-12-22
(about 80 s on 2 cores), pixels that look at the floor:

- constant index: +0.72% ± 0.57% (z 1.3);
- gradient: +4.67% ± 0.68% (z 6.9); with the tighter chords +4.48% ± 0.83%.

So the bias needs the gradient and is not the chords': what is left of VRL's
approximations there is the straight VRL–camera connection (the light tracer
follows the curved path up to the last vertex), which docs/design.md §14 names.
"""
import pathlib
import sys
import time

sys.path.insert(0, str(pathlib.Path(__file__).parent))

import nlvrl  # noqa: F401,E402  (variant and plugins first)
import mitsuba as mi  # noqa: E402

import laser_light_tracer as tracer  # noqa: E402
from nlvrl import scenes  # noqa: E402

SEEDS = 6
LIGHT_TRACER = {**tracer.METHODS["light tracer"], "emissions": 2_000_000}
VRL = tracer.METHODS["VRL brute force"]


def black_mirror_tank(nonlinear):
    scene = scenes.laser(resolution=tracer.RESOLUTION, nonlinear=nonlinear)
    for key in ("mirror-floor", "mirror-wall"):
        scene[key] = {**scene[key], "bsdf": {"type": "conductor", "material": "none", "specular_reflectance": 0.0}}
    return mi.load_dict(scene)


def main():
    cases = ((False, {"VRL": VRL}),
             (True, {"VRL": VRL, "VRL, vrl_tolerance 0.05": {**VRL, "vrl_tolerance": 0.05}}))
    for nonlinear, variants in cases:
        scene = black_mirror_tank(nonlinear)
        masks = tracer.regions(scene)
        start = time.perf_counter()
        reference, _ = tracer.render_all(scene, LIGHT_TRACER, SEEDS)
        for name, props in variants.items():
            images, _ = tracer.render_all(scene, props, SEEDS)
            for region in ("all", "in the floor mirror"):
                mask = masks[region]
                bias, error, z = tracer.ratio(images[:, mask].mean(axis=1), reference[:, mask].mean(axis=1))
                print(f"{'gradient' if nonlinear else 'constant index'}, {name}, {region}: "
                      f"{bias:+.2%} ± {error:.2%} (z {z:+.1f})", flush=True)
        print(f"({time.perf_counter() - start:.0f} s)", flush=True)


if __name__ == "__main__":
    main()
