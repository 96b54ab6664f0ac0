"""The photon pass's batches for the indirect beams alone weigh medium scattering by the albedo
instead of absorbing paths (``photons._weighs_scattering``): the same map in expectation as
analog paths, from fewer emissions.

The laser tank (albedo 0.25, its indirect beams are flights from the mirrors after a
scattering), K photon seeds per mode. Per seed, the map's flux Σ Φ and its flux times length
Σ Φ ℓ (what a camera chord crossing the beams gathers, up to the kernel), each divided by the
emissions as stored powers are. Welch's t-test on both at a family-wise level of 1%; the
standard error of the difference is bounded so that a 10% bias would be rejected (checked on
the analog means scaled by 1.1). The analog reference is the same pass with the weighting
switched off.
"""
import dataclasses

import numpy as np
import pytest

import nlvrl  # noqa: F401  (variant and plugins first)
import mitsuba as mi

from nlvrl import scenes
from nlvrl.integrators import photons
from tests.test_vrl import agree

SEEDS = 8
INDIRECT_BEAMS = 1200


def indirect_beam_maps(scene, targets):
    """(K, 2) per seed: the map's Σ Φ and Σ Φ ℓ (green), and the emissions each map took."""
    sums, emissions = [], []
    for seed in range(SEEDS):
        result = photons.trace_photons(scene, dataclasses.replace(targets, seed=seed))
        beams = result.indirect_beams
        assert beams.count >= INDIRECT_BEAMS   # whole emissions: the last may add a few more
        sums.append((beams.power[:, 1].sum(), (beams.power[:, 1] * beams.length).sum()))
        emissions.append(result.emissions_per_map["indirect_beams"])
    return np.array(sums, np.float64), np.array(emissions)


@pytest.mark.slow
def test_weighted_scattering_gives_the_analog_indirect_beams_from_fewer_emissions(monkeypatch):
    scene = mi.load_dict(scenes.laser(resolution=(8, 8), medium={"ior_res": 160}))
    integrator = mi.load_dict({"type": "nlvrl_vrl", "vrl_count": 2000, "components": "multiple"})
    targets, _, own_indirect = integrator._targets(scene, scene.sensors()[0])
    assert own_indirect
    targets = dataclasses.replace(targets, vrls=0, indirect_beams=INDIRECT_BEAMS)
    weighted, weighted_emissions = indirect_beam_maps(scene, targets)
    monkeypatch.setattr(photons, "_weighs_scattering", lambda open_maps: False)
    analog, analog_emissions = indirect_beam_maps(scene, targets)

    print(f"weighted {weighted.mean(0)} from {np.median(weighted_emissions)} emissions, "
          f"analog {analog.mean(0)} from {np.median(analog_emissions)}")
    same, t = agree(weighted, analog)
    assert same, f"t = {t}: weighted {weighted.mean(0)} vs analog {analog.mean(0)}"
    error = np.sqrt(weighted.var(0, ddof=1) / SEEDS + analog.var(0, ddof=1) / SEEDS)
    assert np.all(error < 0.03 * analog.mean(0)), error / analog.mean(0)
    assert not agree(weighted, analog * 1.1)[0], "a 10% bias would pass"
    # The point of it: at albedo 0.25 a path survives its scatterings, so each emission
    # gives several times the flights from a mirror after a scattering.
    assert np.median(weighted_emissions) < np.median(analog_emissions) / 3, (weighted_emissions, analog_emissions)
