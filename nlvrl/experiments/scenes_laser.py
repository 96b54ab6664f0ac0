"""Laser-tank sweeps (docs/design.md §4, thesis §9.2, Table 1, Figs. 12–15): a
green laser bent downwards by an index falling from 1.0 (bottom) to 0.95
(top) in 640 layers, reflected by a mirror floor and wall.

As in the thesis only medium-to-medium transport is compared
(``components='multiple'``). The laser is a delta emitter no path can hit,
so ``nlvrl_volpath`` cannot make the reference: it is the most converged VRL
render (brute force at 4× the largest VRL count, since the VRL set's own
noise does not fall with spp; segment queries, one per camera chord, also
for curved camera rays; the light from the mirrors after a scattering through
the VRLs' own photon beams). One reference is made per camera-ray model, so
linear-ray points (Table 1) are scored against a linear-ray reference.
Brute-force VRL runs in the sweep with linear camera rays only: with curved
ones it is a few chords per ray against every VRL, which is what lightcuts
and ALC are for.

Radii are the thesis's fractions of the scene's bounding-box size.
"""
from dataclasses import replace

from nlvrl.experiments.config import (VPM, VRL_ALC, VRL_BRUTE, VRL_LC, Experiment, Reference,
                                      SppStudy, geometric, vrl_salc, vrl_slc)

FULL = Experiment(
    name="laser",
    scene="laser",
    description="Laser tank, multiple scattering only (as the thesis's Table 1 and Fig. 14): VPM "
                "against VRLs with and without lightcuts, linear and curved camera rays.",
    resolution=(256, 256),
    methods=(VPM, replace(VRL_BRUTE, camera_rays=("linear",)), VRL_LC, vrl_slc(1), vrl_slc(10), VRL_ALC,
             vrl_salc(1), vrl_salc(10)),
    references=(
        # The VRL set's noise does not fall with spp, so the reference's count does the converging.
        Reference(VRL_BRUTE, spp=2, count_factor=8,
                  note="the most converged VRL render (brute force, 8× the largest VRL count, one query "
                       "per camera chord; the light from the mirrors after a scattering through photon "
                       "beams that continue the VRL set's indirect flights, half as many as the VRLs, "
                       "whose radius shrinks with their count), as the thesis did: "
                       "the laser is a delta emitter that nlvrl_volpath cannot hit"),
    ),
    # Mirrors are specular: no surface photon maps. VRLs take the light that reached
    # the medium from a mirror after a scattering through their photon beams.
    plugin_params={
        "nlvrl_vpm": {"components": "multiple", "volume_radius": 0.005, "global_photons": 0,
                      "caustic_photons": 0},
        "nlvrl_vrl": {"components": "multiple", "error_threshold": 0.02, "global_photons": 0,
                      "caustic_photons": 0},
    },
    counts={"vrl_count": geometric(1000, 128_000), "volume_photons": geometric(1000, 8_000_000)},
    spp=1,
    spp_study=SppStudy(methods=("vrl_salc1", "vrl_salc10"), count=16_000, spp_values=geometric(1, 128)),
)

# 128²: camera chords made curved rays cheap, but at the thesis's 256² the brute-force
# curved reference alone (64k VRLs, ~5 chords a ray) takes most of an hour.
DEFAULT = replace(
    FULL,
    resolution=(128, 128),
    counts={"vrl_count": geometric(1000, 8000), "volume_photons": geometric(4000, 256_000, 4)},
    spp_study=replace(FULL.spp_study, count=4000, spp_values=geometric(1, 8)),
)

QUICK = replace(
    DEFAULT,
    warm_up=False,  # a smoke test: its timings include JIT compilation
    resolution=(32, 32),
    counts={"vrl_count": (1000, 4000), "volume_photons": (10_000, 40_000)},
    references=tuple(replace(r, count_factor=2) for r in DEFAULT.references),
    spp_study=replace(DEFAULT.spp_study, count=1000, spp_values=(1, 4)),
)

PRESETS = {"full": FULL, "default": DEFAULT, "quick": QUICK}
