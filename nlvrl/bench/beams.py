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
- ``beams.single_cost_at_equal_noise``: the ``single`` component's camera
  pass (``render_s``) per camera ray × relative noise², beams against photon
  points, at 4 spp with the same camera samples for every seed (the noise of
  the photon or VRL pass, not the aliasing of a thin line). Time × variance
  is the cost of a given noise (halving the noise takes four times the
  work), so the ratio compares the two at equal noise; ``extra`` has the
  beam tree's nodes entered and beams estimated per query.
"""
import statistics

import mitsuba as mi
import numpy as np

from nlvrl import scenes
from nlvrl.bench import Figure, benchmark

RESOLUTION = 128
SEEDS = 4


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
    beamed, _, record = _renders(scene, {"components": "multiple"})
    noise = {"alone": _noise(alone), "points": _noise(points), "beams": _noise(beamed)}
    means = {"mean_vrls_alone": float(alone.mean()), "mean_points": float(points.mean()),
             "mean_beams": float(beamed.mean())}
    yield Figure("beams.multiple_noise_vs_vrls_alone", noise["beams"], "relative noise", "VRL connections alone",
                 noise["alone"], {**means, "indirect_beams": record.get("indirect_beams"),
                                  "indirect_beam_radius": record.get("indirect_beam_radius")})
    yield Figure("beams.multiple_noise_vs_photons", noise["beams"], "relative noise",
                 "100k photon points", noise["points"], means)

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
