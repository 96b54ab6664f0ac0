"""Laser-tank sweeps (DESIGN.md §4, thesis §9.2, Table 1, Figs. 12–15): a
green laser bent downwards by an index falling from 1.0 (bottom) to 0.95
(top) in 640 layers, reflected by a mirror floor and wall.

As in the thesis only medium-to-medium transport is compared
(``components='multiple'``). The laser is a delta emitter no path can hit,
so ``nlvrl_volpath`` cannot make the reference: it is the most converged VRL
render (brute force, the largest VRL count, more spp; atomic queries for
curved camera rays, one query per straight piece would be far slower) or,
while nlvrl_vrl is missing, the most converged VPM render. One reference is
made per camera-ray model, so linear-ray points (Table 1) are scored against
a linear-ray reference.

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
        Reference(VRL_BRUTE, spp=16, per_camera_rays={"curved": {"query": "atomic"}},
                  note="the most converged VRL render (brute force, the largest VRL count), as the "
                       "thesis did: the laser is a delta emitter that nlvrl_volpath cannot hit"),
        Reference(VPM, spp=16,
                  note="the most converged VPM render (the largest photon count): nlvrl_vrl is not "
                       "available and the laser is a delta emitter that nlvrl_volpath cannot hit"),
    ),
    plugin_params={
        "nlvrl_vpm": {"components": "multiple", "volume_radius": 0.005},
        "nlvrl_vrl": {"components": "multiple", "error_threshold": 0.02, "min_vrl_length": 50.0,
                      "volume_radius": 0.005},
    },
    counts={"vrl_count": geometric(1000, 128_000), "volume_photons": geometric(1000, 8_000_000)},
    spp=1,
    spp_study=SppStudy(methods=("vrl_salc1", "vrl_salc10"), count=16_000, spp_values=geometric(1, 128)),
)

DEFAULT = replace(
    FULL,
    resolution=(96, 96),
    references=tuple(replace(r, spp=8) for r in FULL.references),
    counts={"vrl_count": geometric(1000, 16_000), "volume_photons": geometric(4000, 1_024_000, 4)},
    spp_study=replace(FULL.spp_study, count=4000, spp_values=geometric(1, 16)),
)

QUICK = replace(
    DEFAULT,
    resolution=(32, 32),
    references=tuple(replace(r, spp=4) for r in DEFAULT.references),
    counts={"vrl_count": (1000, 4000), "volume_photons": (10_000, 40_000)},
    spp_study=replace(DEFAULT.spp_study, count=1000, spp_values=(1, 4)),
)

PRESETS = {"full": FULL, "default": DEFAULT, "quick": QUICK}
