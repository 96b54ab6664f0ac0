"""Laser-tank sweeps (docs/design.md §4, thesis §9.2, Table 1, Figs. 12–15): a
green laser bent downwards by an index falling from 1.0 (bottom) to 0.95
(top) in 640 layers, reflected by a mirror floor and wall.

As in the thesis only medium-to-medium transport is compared
(``components='multiple'``). The laser is a delta emitter no camera path can
hit, so ``nlvrl_volpath`` cannot make the reference. For linear camera rays
(Table 1) it is the light tracer's (``nlvrl_lighttrace``, docs/design.md
§14: photon paths connected straight to the pinhole and to its images in the
planar mirrors), unbiased for that image, so it shares none of the VRL
methods' approximations and measures their bias. For curved camera rays the
light tracer has no connections through the index field yet: they take the
most converged VRL render (brute force, one query per camera chord, the
light from the mirrors after a scattering through the VRLs' own photon
beams), which shares the VRL methods' approximations. When the light tracer
connects through the field, :data:`LIGHT_TRACER_CAMERA_RAYS` is the one line
to change. Both references of the default preset ship with the package
(``nlvrl/experiments/references/``, rebuilt by ``python -m nlvrl.experiments
laser --rebuild-reference``).

Brute-force VRL runs in the sweep with linear camera rays only: with curved
ones it is a few chords per ray against every VRL, which is what lightcuts
and ALC are for. Radii are the thesis's fractions of the scene's bounding-box
size.
"""
from dataclasses import replace

from nlvrl.experiments.config import (LIGHT_TRACER, VPM, VRL_ALC, VRL_BRUTE, VRL_LC, BiasCheck, Experiment,
                                      Reference, SppStudy, geometric, vrl_salc, vrl_slc)

# The camera-ray models the light tracer makes the reference for; the others take the VRL one.
# Once nlvrl_lighttrace connects through the index field: ("linear", "curved").
LIGHT_TRACER_CAMERA_RAYS = ("linear",)


def references(emissions, parts, vrl_count, vrl_spp):
    """The reference candidates: the light tracer (``parts`` renders of ``emissions`` each) for
    :data:`LIGHT_TRACER_CAMERA_RAYS`, the VRL brute force (two renders of ``vrl_count`` VRLs and
    ``vrl_spp`` / 2 spp each) for the rest."""
    return (
        Reference(LIGHT_TRACER, spp=1, count=emissions, parts=parts, camera_rays=LIGHT_TRACER_CAMERA_RAYS,
                  note="the light tracer (photon paths of the shared pass connected straight to the pinhole "
                       "and to its images in the planar mirrors, docs/design.md §14): unbiased for the image "
                       "with linear camera rays, it shares none of the VRL methods' approximations"),
        # At 1 spp most of a VRL render's noise is the camera ray's, so spp converges it as much as the count.
        Reference(VRL_BRUTE, spp=vrl_spp, count=vrl_count,
                  note="a VRL reference, not an unbiased one: the most converged VRL render (brute force, one "
                       "query per camera chord; the light from the mirrors after a scattering through photon "
                       "beams that continue the VRL set's indirect flights, half as many as the VRLs, whose "
                       "radius shrinks with their count), as the thesis did. It shares the VRL methods' "
                       "approximations (straight connections through the field, the beams' blur, chords), "
                       "so it cannot show their bias; the light tracer has no curved camera rays yet"),
    )


FULL = Experiment(
    name="laser",
    scene="laser",
    description="Laser tank, multiple scattering only (as the thesis's Table 1 and Fig. 14): VPM "
                "against VRLs with and without lightcuts, linear and curved camera rays.",
    resolution=(256, 256),
    methods=(VPM, replace(VRL_BRUTE, camera_rays=("linear",)), VRL_LC, vrl_slc(1), vrl_slc(10), VRL_ALC,
             vrl_salc(1), vrl_salc(10)),
    # The light tracer's per-pixel noise is ∝ √(pixels / emissions): at 256² a reference a third of
    # the methods' RMSE takes about 10⁹ emissions (hours on 2 cores), which is what this preset is for.
    references=references(emissions=16_000_000, parts=64, vrl_count=256_000, vrl_spp=8),
    # Mirrors are specular: no surface photon maps. VRLs take the light that reached
    # the medium from a mirror after a scattering through their photon beams.
    plugin_params={
        "nlvrl_vpm": {"components": "multiple", "volume_radius": 0.005, "global_photons": 0,
                      "caustic_photons": 0},
        "nlvrl_vrl": {"components": "multiple", "error_threshold": 0.02, "global_photons": 0,
                      "caustic_photons": 0},
        "nlvrl_lighttrace": {"components": "multiple"},
    },
    counts={"vrl_count": geometric(1000, 128_000), "volume_photons": geometric(1000, 8_000_000)},
    spp=1,
    spp_study=SppStudy(methods=("vrl_salc1", "vrl_salc10"), count=16_000, spp_values=geometric(1, 128)),
    # VRL brute force against the light tracer: one render's image mean has no error bar.
    bias_check=BiasCheck("vrl", "linear", seeds=8),
)

# 64², so that the light tracer's reference has its noise below a third of the best method's
# RMSE within 25 min on 2 cores: its per-pixel noise is 2.0 / √emissions at 64² and 4.1 / √emissions
# at 128² (measured), the best method's RMSE (VRL brute force, 4k-8k VRLs, 1 spp) about 0.0012 and
# 0.0008, so 128² needs about 2·10⁸ emissions (≈ 70 min), 64² 3·10⁷. The counts stop at 8k VRLs
# so that `make run` finishes in five minutes on 2 cores; both references ship with the package.
DEFAULT = replace(
    FULL,
    resolution=(64, 64),
    references=references(emissions=2_000_000, parts=16, vrl_count=64_000, vrl_spp=8),
    counts={"vrl_count": geometric(1000, 8000), "volume_photons": geometric(4000, 256_000, 4)},
    spp_study=replace(FULL.spp_study, count=4000, spp_values=geometric(1, 8)),
)

QUICK = replace(
    DEFAULT,
    warm_up=False,  # a smoke test: its timings include JIT compilation
    resolution=(32, 32),
    counts={"vrl_count": (1000, 4000), "volume_photons": (10_000, 40_000)},
    references=references(emissions=250_000, parts=2, vrl_count=8000, vrl_spp=2),
    spp_study=replace(DEFAULT.spp_study, count=1000, spp_values=(1, 4)),
)

PRESETS = {"full": FULL, "default": DEFAULT, "quick": QUICK}
