"""Photon beams against photon points: ``python -m nlvrl.bench beams``.

The laser tank (``scenes.laser()``) at 128², 1 spp, 16k VRLs, curved camera
rays, each configuration rendered with ``SEEDS`` photon and render seeds. The
relative noise of a configuration is √(mean over pixels of the per-pixel
variance over seeds) / the image mean. Figures, each with its baseline from
the same run:

- ``beams.multiple_noise_vs_vrls_alone``: ``components='multiple'`` with the
  default beams, against VRL connections alone (``volume_photons=0`` with
  photon points): the noise the post-surface beams add;
- ``beams.multiple_noise_vs_photons``: the same against photon points at
  their defaults (100k volume photons, radius 0.005);
- ``beams.multiple_noise_vs_vrl_set_own``: the same against the VRL set's own
  indirect beams only (``indirect_beam_count=0``), the light left for beams
  when the photon pass does not go on for them; ``extra`` has both passes'
  ``trace_s``, the price of going on;
- ``beams.single_cost_at_equal_noise``: the ``single`` component's camera
  pass (``render_s``) per camera ray × relative noise², beams against photon
  points, at 4 spp with the same camera samples for every seed (the noise of
  the photon or VRL pass, not the aliasing of a thin line). Time × variance
  is the cost of a given noise (halving the noise takes four times the
  work), so the ratio compares the two at equal noise; ``extra`` has the
  beam tree's nodes entered and beams estimated per query.

``python -m nlvrl.bench beams_bias`` measures the bias the indirect beams'
radius leaves in the post-mirror light (light that scattered in the medium,
met a mirror and scatters on the camera ray): the ``multiple`` image less VRL
connections alone, seed for seed. Deterministic lightcuts make the
connections of one photon seed the same in every configuration (the VRL set
and its tree do not depend on the beams), so the difference is the beams'
estimate alone. The converged value extrapolates two renders with
``CONVERGED_INDIRECT_BEAMS`` indirect beams at radii r and r/2 to r → 0
(the loss is linear in r: the ribbon reaches out of the tank, where no camera
chord gathers): P0 = 2 P(r/2) − P(r).

- ``beams.post_mirror_light_vs_converged``: the defaults' post-mirror light
  against P0 (ratio: 1 is no bias); ``extra`` has the per-seed standard error
  of the ratio, 100k photon points' post-mirror light, and P(r), P(r/2).
"""
import statistics

import mitsuba as mi
import numpy as np

from nlvrl import scenes
from nlvrl.bench import Figure, benchmark

RESOLUTION = 128
SEEDS = 4
CONVERGED_INDIRECT_BEAMS = 64_000
CONVERGED_RADII = (0.004, 0.002)   # relative, r and r/2


def _renders(scene, props, spp=1, render_seeds=True):
    """(images over seeds (seeds, H, W), median render_s, the last integrator's record). Each
    render has its own photon seed and, if ``render_seeds``, its own render seed."""
    images, render_s = [], []
    record = {}
    for seed in range(SEEDS):
        integrator = mi.load_dict({"type": "nlvrl_vrl", "seed": seed, **props})
        image = np.array(mi.render(scene, integrator=integrator, spp=spp, seed=seed if render_seeds else 0),
                         np.float64).mean(axis=2)
        images.append(image)
        record = integrator.record
        render_s.append(record["render_s"])
    return np.array(images), statistics.median(render_s), record


def _noise(images):
    return float(np.sqrt(images.var(axis=0, ddof=1).mean()) / images.mean())


@benchmark("beams")
def beams():
    scene = mi.load_dict(scenes.laser(resolution=(RESOLUTION, RESOLUTION)))
    rays = RESOLUTION * RESOLUTION
    alone, _, _ = _renders(scene, {"components": "multiple", "single_scattering": "photons", "volume_photons": 0})
    points, _, _ = _renders(scene, {"components": "multiple", "single_scattering": "photons"})
    own, _, own_record = _renders(scene, {"components": "multiple", "indirect_beam_count": 0})
    beamed, _, record = _renders(scene, {"components": "multiple"})
    noise = {"alone": _noise(alone), "points": _noise(points), "own": _noise(own), "beams": _noise(beamed)}
    means = {"mean_vrls_alone": float(alone.mean()), "mean_points": float(points.mean()),
             "mean_vrl_set_own": float(own.mean()), "mean_beams": float(beamed.mean())}
    yield Figure("beams.multiple_noise_vs_vrls_alone", noise["beams"], "relative noise", "VRL connections alone",
                 noise["alone"], {**means, "indirect_beams": record.get("indirect_beams"),
                                  "indirect_beam_radius": record.get("indirect_beam_radius")})
    yield Figure("beams.multiple_noise_vs_photons", noise["beams"], "relative noise",
                 "100k photon points", noise["points"], means)
    yield Figure("beams.multiple_noise_vs_vrl_set_own", noise["beams"], "relative noise",
                 "the VRL set's own indirect beams", noise["own"],
                 {**means, "trace_s": record["trace_s"], "trace_s_vrl_set_own": own_record["trace_s"],
                  "indirect_beams_vrl_set_own": own_record.get("indirect_beams")})

    # A thin bright line at 1 spp is mostly aliasing: 4 spp, and the same camera samples for every
    # seed, so that the noise is the estimator's (the photon or VRL pass).
    single_points, points_s, _ = _renders(scene, {"components": "single", "single_scattering": "photons"}, 4,
                                          render_seeds=False)
    single_beams, beams_s, record = _renders(scene, {"components": "single"}, 4, render_seeds=False)
    cost = {name: seconds / rays * _noise(images) ** 2
            for name, seconds, images in (("points", points_s, single_points), ("beams", beams_s, single_beams))}
    yield Figure("beams.single_cost_at_equal_noise", cost["beams"], "s per ray × noise²", "100k photon points",
                 cost["points"], {"noise_beams": _noise(single_beams), "noise_points": _noise(single_points),
                                  "render_s_beams": beams_s, "render_s_points": points_s,
                                  "beam_nodes_per_query": record.get("beam_nodes_per_query"),
                                  "beams_per_query": record.get("beams_per_query")})


@benchmark("beams_bias")
def beams_bias():
    scene = mi.load_dict(scenes.laser(resolution=(RESOLUTION, RESOLUTION)))
    cut = {"components": "multiple", "lightcut": "deterministic"}
    alone, _, _ = _renders(scene, {**cut, "single_scattering": "photons", "volume_photons": 0})

    def post_mirror(props):
        """Per-seed image means of the post-mirror light, and the last record."""
        images, _, record = _renders(scene, {**cut, **props})
        return (images - alone).mean(axis=(1, 2)), record

    defaults, record = post_mirror({})
    points, _ = post_mirror({"single_scattering": "photons"})
    wide, narrow = (post_mirror({"indirect_beam_count": CONVERGED_INDIRECT_BEAMS, "indirect_beam_radius": radius})[0]
                    for radius in CONVERGED_RADII)
    converged = 2 * narrow - wide
    ratios = defaults / converged
    yield Figure("beams.post_mirror_light_vs_converged", float(defaults.mean()), "image mean",
                 f"{CONVERGED_INDIRECT_BEAMS} indirect beams extrapolated to r → 0", float(converged.mean()),
                 {"ratio_standard_error": float(ratios.std(ddof=1) / np.sqrt(SEEDS)),
                  "photon_points": float(points.mean()), "indirect_beam_radius": record.get("indirect_beam_radius"),
                  "converged_radii": CONVERGED_RADII, "at_radii": [float(wide.mean()), float(narrow.mean())]})
