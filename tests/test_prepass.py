"""The pre-pass integrators run their pre-pass once per render, however the
sensor is named, and their camera pass is Mitsuba's, sample for sample."""
import numpy as np
import pytest

import nlvrl  # noqa: F401
import drjit as dr
import mitsuba as mi

from nlvrl import scenes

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


class _MitsubasCameraPass(mi.SamplingIntegrator):
    """Another integrator's ``sample`` under Mitsuba's own camera pass (no ``render`` override)."""

    def __init__(self, inner):
        super().__init__(mi.Properties())
        self.inner = inner

    def sample(self, scene, sampler, ray, medium=None, active=True):
        return self.inner.sample(scene, sampler, ray, medium, active)

    def aov_names(self):
        return []


@pytest.mark.parametrize("rfilter", ["box", "gaussian"])
def test_our_camera_pass_is_mitsubas(rfilter):
    """``camera_pass`` (opaque sizes, docs/design.md §12) draws the same samples in the same
    order as Mitsuba's ``SamplingIntegrator.render``: the same image, bit for bit with a box
    filter (float rounding of the splat weights with a wider one), on a cropped film
    rendered at another spp than the sensor's."""
    scene_dict = scenes.cornell(resolution=(24, 16), nonlinear=False, spp=3)
    scene_dict["sensor"]["film"].update({"rfilter": {"type": rfilter}, "crop_offset_x": 3, "crop_offset_y": 2,
                                         "crop_width": 17, "crop_height": 11})
    scene = mi.load_dict(scene_dict)
    integrator = mi.load_dict({"type": "nlvrl_volpath"})
    ours = np.array(mi.render(scene, integrator=integrator, spp=5, seed=3))
    mitsubas = np.array(mi.render(scene, integrator=_MitsubasCameraPass(integrator), spp=5, seed=3))
    assert ours.shape == mitsubas.shape == (11, 17, 3) and ours.mean() > 0
    np.testing.assert_allclose(ours, mitsubas, rtol=0 if rfilter == "box" else 1e-5, atol=0 if rfilter == "box" else 1e-6)
