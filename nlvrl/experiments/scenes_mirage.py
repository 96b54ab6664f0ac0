"""Mirage sweeps (docs/design.md §4, thesis §9.3, Figs. 16–17): a thin fog
(σt = 0.002, albedo 0.9) in an atmosphere whose index falls from 1.03
(bottom) to 1.0 (top) in 2400 layers, lit by a sky; curved camera rays show
an inverted copy of the horizon (superior mirage).

The sky can be hit, so ``nlvrl_volpath`` is the reference and a swept
method. Only curved camera rays are swept: with linear ones there is no
mirage. The full preset keeps the thesis's counts but not its 1024×512
film: a path-traced reference of that size would take a day here.

Radii are the thesis's fractions of the scene's bounding-box size.
"""
from dataclasses import replace

from nlvrl.experiments.config import (VOLPATH, VPM, VRL_ALC, VRL_LC, Experiment, Reference, SppStudy,
                                      geometric, vrl_salc)

MAX_DEPTH = 16
_CURVED = ("curved",)

FULL = Experiment(
    name="mirage",
    scene="mirage",
    scene_overrides={"fog": True},
    description="Superior mirage in thin fog: every method against nlvrl_volpath, curved camera rays.",
    resolution=(256, 128),
    methods=(VOLPATH, replace(VPM, camera_rays=_CURVED), replace(VRL_LC, camera_rays=_CURVED), VRL_ALC,
             vrl_salc(1), vrl_salc(10)),
    references=(Reference(VOLPATH, spp=1024,
                          note="nlvrl_volpath, unbiased here: the sky can be hit"),),
    # No surfaces but the sky: no surface photon maps.
    plugin_params={
        "nlvrl_volpath": {"max_depth": MAX_DEPTH},
        "nlvrl_vpm": {"components": "all", "volume_radius": 0.01, "global_photons": 0, "caustic_photons": 0,
                      "max_depth": MAX_DEPTH},
        "nlvrl_vrl": {"components": "all", "global_photons": 0, "caustic_photons": 0,
                      "max_depth": MAX_DEPTH, "error_threshold": 0.02},
    },
    counts={"vrl_count": geometric(1000, 128_000), "volume_photons": geometric(1000, 8_000_000)},
    spp=1,
    spp_values=geometric(1, 256, 4),
    spp_study=SppStudy(methods=("vrl_salc1", "vrl_salc10"), count=8000, spp_values=geometric(1, 128)),
)

# 256×128 since camera paths are chords (455 index layers per ray become ~7 chords at
# this size): the preset took 2.2 min at 64×32 and 2.4 min at 128×64 (photon passes dominate).
DEFAULT = replace(
    FULL,
    resolution=(256, 128),
    references=tuple(replace(r, spp=256) for r in FULL.references),
    counts={"vrl_count": geometric(1000, 16_000), "volume_photons": geometric(4000, 1_024_000, 4)},
    spp_values=geometric(1, 64, 4),
    spp_study=replace(FULL.spp_study, count=4000, spp_values=geometric(1, 16)),
)

QUICK = replace(
    DEFAULT,
    warm_up=False,  # a smoke test: its timings include JIT compilation
    resolution=(32, 16),
    references=tuple(replace(r, spp=128) for r in DEFAULT.references),
    counts={"vrl_count": (1000, 4000), "volume_photons": (10_000, 40_000)},
    spp_values=(1, 4, 16),
    spp_study=replace(DEFAULT.spp_study, count=1000, spp_values=(1, 4)),
)

PRESETS = {"full": FULL, "default": DEFAULT, "quick": QUICK}
