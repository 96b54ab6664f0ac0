"""Pictures of ``nlvrl_vpm`` in the three seed scenes, written next to this script.

    python docs/make_vpm_pictures.py [--quick]

- ``vpm_laser.png``: the laser tank (index 1.0 → 0.95, curved camera rays),
  volume light only: all of it, single scattering (the beam itself, its
  reflections off the wall and floor mirrors, and its mirror image in the
  floor; the wall mirror at x = 400 is outside the camera's view), and
  multiple scattering (the glow around it).
- ``vpm_mirage.png``: the mirage atmosphere with the thesis's fog: the sky
  seen through it plus the fog's in-scattered light, and the fog alone.
- ``vpm_cornell.png``: the Cornell box with the index 1.0 → 0.75 and the glass
  sphere: everything, the volume part and the rest (global and caustic
  maps, and the light seen directly).

Each panel's title gives the photon counts and times; the script prints them
too. The scenes use the medium's default radiance model, ``basic``. ``--quick`` uses a tenth of the photons (to check the script).
"""
import argparse
import pathlib

import numpy as np

import nlvrl  # noqa: F401  (variant and plugins before mitsuba)
import mitsuba as mi

from nlvrl import scenes
from nlvrl.io import save_panels

HERE = pathlib.Path(__file__).resolve().parent


def render(scene, spp, plugin="nlvrl_vpm", **props):
    """(image, record) of one render (render seed 1); refuses NaN or Inf."""
    integrator = mi.load_dict({"type": plugin, **props})
    image = np.array(mi.render(scene, integrator=integrator, spp=spp, seed=1))
    if not np.all(np.isfinite(image)):
        raise RuntimeError(f"{plugin} {props}: the image holds NaN or Inf")
    return image, integrator.record


def describe(record):
    return (f"{record['volume_photons'] / 1e3:.0f}k vol, {record['global_photons'] / 1e3:.0f}k glob, "
            f"{record['caustic_photons'] / 1e3:.0f}k caus photons\ntrace {record['trace_s']:.1f} s, "
            f"render {record['render_s']:.1f} s")


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="a tenth of the photons")
    args = parser.parse_args(argv)
    scale = 10 if args.quick else 1

    # Laser: volume light in its two parts, from one photon pass (volume =
    # single + multiple exactly, tests/test_vpm.py).
    laser = mi.load_dict(scenes.laser(resolution=(160, 160)))
    single, record = render(laser, 4, volume_photons=400_000 // scale, components="single")
    print(f"vpm_laser.png single: {record}")
    multiple, record_multiple = render(laser, 4, volume_photons=400_000 // scale, components="multiple")
    print(f"vpm_laser.png multiple: {record_multiple}")
    save_panels(HERE / "vpm_laser.png", [single + multiple, single, multiple * 4.0],
           ["volume = single + multiple\n(one photon pass)", f"single: {describe(record)}",
            f"multiple (×4): {describe(record_multiple)}"], exposure=2.0)

    # Mirage with fog: no diffuse surfaces, so no surface photons.
    mirage = mi.load_dict(scenes.mirage(resolution=(256, 128), fog=True))
    mirage_props = dict(volume_photons=300_000 // scale, global_photons=0, caustic_photons=0, volume_radius=0.01)
    everything, record = render(mirage, 2, **mirage_props, components="all")
    print(f"vpm_mirage.png all: {record}")
    fog, record_fog = render(mirage, 2, **mirage_props, components="volume")
    print(f"vpm_mirage.png volume: {record_fog}")
    save_panels(HERE / "vpm_mirage.png", [everything, fog],
           [f"sky through the fog + fog: {describe(record)}", f"fog only: {describe(record_fog)}"],
           panel_width=4.8, columns=1)

    # Cornell box, curved rays, glass sphere: everything, its volume part and
    # the rest (surface maps and the light seen directly; all = volume + surface exactly).
    cornell = mi.load_dict(scenes.cornell(resolution=(128, 128)))
    cornell_props = dict(volume_photons=200_000 // scale, global_photons=200_000 // scale,
                         caustic_photons=5_000 // scale, volume_radius=0.01, surface_radius=0.01)
    everything, record = render(cornell, 4, **cornell_props, components="all")
    print(f"vpm_cornell.png all: {record}")
    volume, record_volume = render(cornell, 4, **cornell_props, components="volume")
    print(f"vpm_cornell.png volume: {record_volume}")
    save_panels(HERE / "vpm_cornell.png", [everything, volume, everything - volume],
           [f"all: {describe(record)}", f"volume: {describe(record_volume)}", "surface = all − volume\n(same photons: the parts add up exactly)"])

if __name__ == "__main__":
    main()
