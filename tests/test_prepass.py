"""The pre-pass integrators run their pre-pass once per render, however the
sensor is named, and the reason they need a re-entry guard to do so."""
import pytest

import nlvrl  # noqa: F401
import drjit as dr
import mitsuba as mi

from nlvrl import scenes
from nlvrl.integrators.common import render_with_prepass

SMALL = {
    "nlvrl_volpath": {},
    "nlvrl_vpm": {"volume_photons": 2000, "global_photons": 2000, "caustic_photons": 200},
    "nlvrl_vrl": {"vrl_count": 200, "volume_photons": 2000, "global_photons": 2000, "caustic_photons": 200},
}


@pytest.mark.parametrize("plugin", sorted(SMALL))
@pytest.mark.parametrize("named_by", ["index", "sensor", "mi.render"])
def test_one_prepass_per_render(plugin, named_by):
    scene = mi.load_dict(scenes.cornell(resolution=(4, 4)))
    integrator = mi.load_dict({"type": plugin, **SMALL[plugin]})
    prepared = []
    prepare = integrator.prepare

    def counting_prepare(scene, sensor=0):
        prepared.append(sensor)
        return prepare(scene, sensor)

    integrator.prepare = counting_prepare
    sensor = scene.sensors()[0]
    if named_by == "index":
        image = integrator.render(scene, 0, spp=2)
    elif named_by == "sensor":
        image = integrator.render(scene, sensor, spp=2)
    else:
        image = mi.render(scene, integrator=integrator, spp=2)
    assert len(prepared) == 1
    assert image.shape == (4, 4, 3) and dr.all(dr.isfinite(image), axis=None)
    assert integrator.record["render_s"] > 0 and integrator.record["total_s"] >= integrator.record["render_s"]


class _Reentering(mi.SamplingIntegrator):
    """Counts how often ``render`` is entered during one render."""

    def __init__(self, props):
        super().__init__(props)
        self.entered = 0

    def render(self, scene, sensor=0, seed=0, spp=0, develop=True, evaluate=True):
        self.entered += 1
        return render_with_prepass(self, scene, sensor, seed, spp, develop, evaluate)

    def prepare(self, scene, sensor=0):
        self.record = {"trace_s": 0.0, "build_s": 0.0}

    def sample(self, scene, sampler, ray, medium=None, active=True):
        return mi.Spectrum(1.0), mi.Bool(active), []

    def aov_names(self):
        return []

    def traverse(self, callback):
        pass


@pytest.mark.parametrize("named_by", ["index", "sensor"])
def test_mitsubas_camera_pass_enters_render_again(named_by):
    """Why the guard exists (and why a shared base class would not remove it):
    ``mi.SamplingIntegrator.render`` dispatches to the Python override again,
    even when it is handed a sensor object. If Mitsuba stops doing so, this
    fails and the guard in ``render_with_prepass`` can go."""
    scene = mi.load_dict({"type": "scene", "sensor": {"type": "perspective",
                                                      "film": {"type": "hdrfilm", "width": 2, "height": 2}}})
    integrator = _Reentering(mi.Properties())
    image = integrator.render(scene, 0 if named_by == "index" else scene.sensors()[0], spp=1)
    assert integrator.entered == 2
    assert dr.allclose(image, 1.0)
