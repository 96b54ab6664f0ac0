"""Pictures of ``nlvrl_vrl`` in the laser tank, written next to this script.

    python docs/make_vrl_pictures.py [--quick]

``vrl_laser_single.png``: the laser tank (index 1.0 → 0.95, curved camera
rays, 160², 16k VRLs), volume light in three panels from one photon pass:
- single scattering through the VRLs' direct photon beams (the beam, its
  reflections off the mirrors and its mirror image in the floor);
- the same through volume photon points (``single_scattering='photons'``,
  100k photons): the blotches the beams remove;
- multiple scattering (deterministic lightcuts): VRL connections plus the
  indirect beams (light that scattered, met a mirror, then scattered on the
  camera ray).

Each panel's title gives the counts and times; the script prints them too.
``--quick`` uses a tenth of the VRLs and photons (to check the script).
"""
import argparse
import functools
import pathlib

import nlvrl  # noqa: F401  (variant and plugins before mitsuba)
import mitsuba as mi

from nlvrl import scenes
from nlvrl.io import save_panels

from make_vpm_pictures import render as render_with   # this folder: the scripts run from here

HERE = pathlib.Path(__file__).resolve().parent
render = functools.partial(render_with, plugin="nlvrl_vrl")


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="a tenth of the VRLs and photons")
    args = parser.parse_args(argv)
    scale = 10 if args.quick else 1
    laser = mi.load_dict(scenes.laser(resolution=(160, 160)))
    vrls = 16_000 // scale
    beams, record = render(laser, 4, vrl_count=vrls, components="single")
    print(f"vrl_laser_single.png beams: {record}")
    points, record_points = render(laser, 4, vrl_count=vrls, components="single", single_scattering="photons",
                                   volume_photons=100_000 // scale)
    print(f"vrl_laser_single.png photon points: {record_points}")
    multiple, record_multiple = render(laser, 4, vrl_count=vrls, components="multiple", lightcut="deterministic")
    print(f"vrl_laser_single.png multiple: {record_multiple}")
    # The single-scattering lines are far brighter than the glow: shown at 1/16.
    save_panels(HERE / "vrl_laser_single.png", [beams / 16.0, points / 16.0, multiple * 4.0],
                [f"single (×1/16), {record['beams']} direct beams\nrender {record['render_s']:.1f} s",
                 f"single (×1/16), {record_points['photons'] / 1e3:.0f}k photon points\n"
                 f"render {record_points['render_s']:.1f} s",
                 f"multiple (×4): {record_multiple['vrls'] / 1e3:.0f}k VRLs,\n"
                 f"{record_multiple['indirect_beams']} indirect beams, render {record_multiple['render_s']:.1f} s"],
                exposure=2.0)


if __name__ == "__main__":
    main()
