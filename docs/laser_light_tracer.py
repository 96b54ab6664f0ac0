"""The laser tank against its light tracer: the image-mean bias of VRL brute force and VPM.

Run from the repository root (about 10 minutes on 2 cores)::

    .venv/bin/python docs/laser_light_tracer.py          # writes docs/laser_light_tracer.md
    .venv/bin/python docs/laser_light_tracer.py --quick  # a smoke run, to stdout only

``nlvrl_lighttrace`` (straight connections to the pinhole and to its images in the
planar mirrors, ``docs/design.md`` §14) is unbiased for the image with linear camera
rays, so it is the reference here; ``nlvrl_vrl`` (``lightcut='none'``, brute force) and
``nlvrl_vpm`` render with ``camera_rays='linear'`` too, ``components='multiple'``, at
32×32. Each estimator renders SEEDS images with seeds 0 … SEEDS − 1 (its photon pass and
its camera samples); the standard error of an image mean is the seeds' spread / √SEEDS,
and a bias's z is (mean_X / mean_LT − 1) over the delta-method standard error of that
ratio. The same with the mirrors made black (``specular_reflectance`` 0), and per region:
the pixels whose camera ray meets the medium before any mirror ("direct": the beam and the
tank seen straight) and those whose ray, through the medium, ends on the floor mirror
("in the floor mirror").
"""
import argparse
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

import nlvrl  # noqa: F401  (variant before mitsuba)
import drjit as dr
import mitsuba as mi

from nlvrl import scenes

RESOLUTION = (32, 32)
SEEDS = 8
LIGHT_EMISSIONS = 4_000_000
METHODS = {
    "light tracer": {"type": "nlvrl_lighttrace", "emissions": LIGHT_EMISSIONS, "components": "multiple",
                     "progress": False},
    "VRL brute force": {"type": "nlvrl_vrl", "lightcut": "none", "camera_rays": "linear", "components": "multiple"},
    "VPM": {"type": "nlvrl_vpm", "camera_rays": "linear", "components": "multiple"},
}
OUT = Path(__file__).with_suffix(".md")


def laser(black_mirrors):
    scene = scenes.laser(resolution=RESOLUTION)
    if black_mirrors:
        for key in ("mirror-floor", "mirror-wall"):
            scene[key] = {**scene[key], "bsdf": {"type": "conductor", "material": "none",
                                                 "specular_reflectance": 0.0}}
    return mi.load_dict(scene)


def regions(scene):
    """Pixel masks (height × width): 'direct' (the first non-null surface of the pixel's
    centre ray is not a mirror) and 'in the floor mirror' (it is the floor, y = −149.1)."""
    sensor = scene.sensors()[0]
    width, height = RESOLUTION
    u, v = np.meshgrid((np.arange(width) + 0.5) / width, (np.arange(height) + 0.5) / height)
    ray, _ = sensor.sample_ray(0.0, 0.5, mi.Point2f(u.ravel(), v.ravel()), mi.Point2f(0.5))
    si = scene.ray_intersect(ray)
    for _ in range(4):   # through the tank's null boundary
        null = si.is_valid() & mi.has_flag(si.bsdf().flags(), mi.BSDFFlags.Null)
        si = dr.select(null, scene.ray_intersect(si.spawn_ray(ray.d)), si)
    on_floor = (np.abs(si.p.y.numpy() + 149.1) < 1e-2) & si.is_valid().numpy()
    on_floor = on_floor.reshape(height, width)
    return {"all": np.ones_like(on_floor), "direct": ~on_floor, "in the floor mirror": on_floor}


def render_all(scene, props, seeds):
    """(images K × H × W, seconds per render)."""
    images, start = [], time.perf_counter()
    for seed in range(seeds):
        integrator = mi.load_dict({**props, "seed": seed})
        image = np.array(mi.render(scene, integrator=integrator, spp=1, seed=seed), np.float64)
        assert np.all(np.isfinite(image))
        images.append(image.mean(axis=2))
    return np.array(images), (time.perf_counter() - start) / seeds


def ratio(x, ref):
    """(bias, its standard error, z) of mean(x)/mean(ref) − 1 from per-seed values."""
    mx, mr = x.mean(), ref.mean()
    sx, sr = x.std(ddof=1) / np.sqrt(len(x)), ref.std(ddof=1) / np.sqrt(len(ref))
    r = mx / mr
    se = r * np.hypot(sx / mx, sr / mr)
    return r - 1.0, se, (r - 1.0) / se


def main():
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--quick", action="store_true", help="2 seeds, 10× fewer emissions, stdout only")
    args = parser.parse_args()
    seeds = 2 if args.quick else SEEDS
    methods = {name: dict(props) for name, props in METHODS.items()}
    if args.quick:
        methods["light tracer"]["emissions"] = LIGHT_EMISSIONS // 10
    commit = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True).stdout.strip()
    lines = ["# The laser tank against its light tracer", "",
             f"`{' '.join(['python'] + sys.argv)}` (commit {commit}, {mi.variant()}), "
             f"{RESOLUTION[0]}×{RESOLUTION[1]}, `components='multiple'`, linear camera rays, "
             f"{seeds} seeds (0 … {seeds - 1}) per estimator; light tracer "
             f"{methods['light tracer']['emissions']:,} emissions a render, VRL and VPM at their defaults "
             "(16k VRLs brute force; 100k volume photons). Bias: image mean relative to the light "
             "tracer's, ± its standard error from the seeds, and z.", ""]
    start = time.perf_counter()
    for black in (False, True):
        scene = laser(black)
        masks = regions(scene)
        results = {name: render_all(scene, props, seeds) for name, props in methods.items()}
        reference = results["light tracer"][0]
        title = "mirrors made black" if black else "the shipped tank (mirror wall and floor)"
        lines += [f"## {title}", "", "| estimator | region | image mean | rel. s.e. | bias vs light tracer | z | s/render |",
                  "|---|---|---|---|---|---|---|"]
        for region, mask in masks.items():
            if not mask.any():
                continue
            ref_means = reference[:, mask].mean(axis=1)
            for name, (images, seconds) in results.items():
                means = images[:, mask].mean(axis=1)
                se = means.std(ddof=1) / np.sqrt(seeds) / means.mean()
                if name == "light tracer":
                    cells = ["—", "—"]
                else:
                    bias, bias_se, z = ratio(means, ref_means)
                    cells = [f"{bias:+.2%} ± {bias_se:.2%}", f"{z:+.1f}"]
                lines.append(f"| {name} | {region} ({int(mask.sum())} px) | {means.mean():.5f} | {se:.2%} | "
                             + " | ".join(cells) + f" | {seconds:.1f} |")
        lines.append("")
        print("\n".join(lines[-(len(masks) * len(methods) + 4):]), flush=True)
    lines += [f"Total time {time.perf_counter() - start:.0f} s.", ""]
    if not args.quick:
        OUT.write_text("\n".join(lines))
        print(f"wrote {OUT}")


if __name__ == "__main__":
    main()
