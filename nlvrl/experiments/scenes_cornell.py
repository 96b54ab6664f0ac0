"""Cornell-box sweeps (docs/design.md §4, thesis §9.1): the box filled with a
medium whose index falls from 1.0 (bottom) to 0.75 (top), a glass sphere and
an area light.

The area light can be hit, so ``nlvrl_volpath`` is the reference and also a
swept method (error against spp). VPM and VRL render the whole transport
(``components='all'``) with photons for surfaces and single scattering.
VRL LC runs with linear and curved camera rays: the thesis saw 27× more
lightcut queries with curved ones. Brute-force VRL runs with linear camera
rays only (with curved ones it queries every VRL from every straight piece).

Radii are the thesis's fractions of the scene's bounding-box size. VRLs are
chords of the photon paths within a quarter of a pixel footprint (the
integrator's default ``chord_tolerance``), not the thesis's fixed 50-unit
minimum length.
"""
from dataclasses import replace

from nlvrl.experiments.config import (VOLPATH, VPM, VRL_ALC, VRL_BRUTE, VRL_LC, Experiment,
                                      Reference, SppStudy, geometric, vrl_salc, vrl_slc)

MAX_DEPTH = 16
_PHOTONS = {"components": "all", "volume_radius": 0.05, "surface_radius": 0.1, "max_depth": MAX_DEPTH}

FULL = Experiment(
    name="cornell",
    scene="cornell",
    description="Cornell box in a medium with a height-varying index (1.0 bottom to 0.75 top, 320 "
                "layers): every method against nlvrl_volpath.",
    resolution=(256, 256),
    methods=(VOLPATH, VPM, replace(VRL_BRUTE, camera_rays=("linear",)), VRL_LC,
             vrl_slc(1, ("curved",)), vrl_slc(10, ("curved",)), VRL_ALC, vrl_salc(1), vrl_salc(10)),
    references=(Reference(VOLPATH, spp=4096,
                          note="nlvrl_volpath, unbiased here: the area light can be hit"),),
    plugin_params={
        "nlvrl_volpath": {"max_depth": MAX_DEPTH},
        "nlvrl_vpm": {**_PHOTONS, "global_photons": 5_000_000, "caustic_photons": 500_000},
        "nlvrl_vrl": {**_PHOTONS, "global_photons": 5_000_000,
                      "caustic_photons": 500_000, "error_threshold": 0.02},
    },
    counts={"vrl_count": geometric(1000, 128_000), "volume_photons": geometric(1000, 8_000_000)},
    spp=1,
    spp_values=geometric(1, 1024, 4),
    spp_study=SppStudy(methods=("vrl_salc1", "vrl_salc10"), count=32_000, spp_values=geometric(1, 128)),
)

# Caustic photons must hit the small glass sphere first: here about 650 emissions
# each (1000 caustic photons: 0.65M emissions, ~10 s). The smaller presets trace
# none, so VPM and VRL miss the sphere's caustic that the reference has.
# 128² since camera paths are chords (156 index cells per ray become ~6 chords):
# the whole preset took 1.5 min at 32² and 2.2 min at 64² (photon passes dominate).
DEFAULT = replace(
    FULL,
    resolution=(128, 128),
    references=tuple(replace(r, spp=1024) for r in FULL.references),
    plugin_params={**FULL.plugin_params,
                   "nlvrl_vpm": {**FULL.plugin_params["nlvrl_vpm"], "global_photons": 50_000,
                                 "caustic_photons": 0},
                   "nlvrl_vrl": {**FULL.plugin_params["nlvrl_vrl"], "global_photons": 50_000,
                                 "caustic_photons": 0}},
    counts={"vrl_count": geometric(1000, 4000), "volume_photons": geometric(10_000, 160_000, 4)},
    spp_values=geometric(1, 256, 4),
    spp_study=replace(FULL.spp_study, count=1000, spp_values=geometric(1, 8)),
)

QUICK = replace(
    DEFAULT,
    warm_up=False,  # a smoke test: its timings include JIT compilation
    resolution=(24, 24),
    references=tuple(replace(r, spp=256) for r in DEFAULT.references),
    plugin_params={**DEFAULT.plugin_params,
                   "nlvrl_vpm": {**DEFAULT.plugin_params["nlvrl_vpm"], "global_photons": 10_000},
                   "nlvrl_vrl": {**DEFAULT.plugin_params["nlvrl_vrl"], "global_photons": 10_000}},
    counts={"vrl_count": (500, 2000), "volume_photons": (5000, 20_000)},
    spp_values=(1, 4, 16),
    spp_study=replace(DEFAULT.spp_study, count=500, spp_values=(1, 4)),
)

PRESETS = {"full": FULL, "default": DEFAULT, "quick": QUICK}
