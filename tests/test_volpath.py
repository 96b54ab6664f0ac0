"""``nlvrl_volpath`` against Mitsuba's ``volpath`` by a per-pixel Z-test.

In a constant-index medium nlvrl's curved rays are straight and Mitsuba sees
the ``nlvrl_nonlinear`` plugin as a homogeneous medium, so both estimate the
same image. The Cornell box gets a light covering most of the ceiling: a path
tracer without next-event estimation must hit the light, and with the small
light its rare hits make the per-pixel distributions too heavy-tailed for a
normal approximation at these sample counts. Per-pixel means and per-sample
variances come from Mitsuba's ``moment`` integrator (in XYZ, a linear map of
RGB: the Z-test per channel is as valid there).
"""
import numpy as np
import pytest

import nlvrl  # noqa: F401
import mitsuba as mi

from nlvrl import scenes
from nlvrl.media.nonlinear import NonlinearMedium, scene_medium
from nlvrl.metrics import z_test

RESOLUTION = (16, 16)
SPP_OURS, SPP_REFERENCE = 8192, 4096
MAX_DEPTH = 16


def cornell_with_big_light(**overrides):
    scene = scenes.cornell(resolution=RESOLUTION, nonlinear=False, **overrides)
    scene["light"] = {**scene["light"],
                      "to_world": mi.ScalarTransform4f().translate([0, 0.99, 0]).rotate([1, 0, 0], 90).scale(0.9),
                      "emitter": {"type": "area", "radiance": {"type": "rgb", "value": [1.5, 1.2, 0.6]}}}
    return mi.load_dict(scene)


def moments(scene, integrator, spp, seed):
    """Per-pixel mean and per-sample variance (XYZ) of ``spp`` samples."""
    moment = mi.load_dict({"type": "moment", "nested": {"type": integrator, "max_depth": MAX_DEPTH}})
    image = np.array(mi.render(scene, integrator=moment, spp=spp, seed=seed), np.float64)
    m1, m2 = image[..., 3:6], image[..., 6:9]
    return m1, np.maximum(m2 - m1 * m1, 0.0)


@pytest.fixture(scope="module")
def scene():
    scene = cornell_with_big_light()
    assert isinstance(scene_medium(scene), NonlinearMedium)
    return scene


@pytest.fixture(scope="module")
def ours(scene):
    return moments(scene, "nlvrl_volpath", SPP_OURS, seed=1)


@pytest.mark.slow
def test_constant_index_cornell_box_matches_mitsuba_volpath(scene, ours):
    reference = moments(scene, "volpath", SPP_REFERENCE, seed=2)
    result = z_test(ours[0], ours[1], reference[0], reference[1], SPP_OURS, SPP_REFERENCE, significance=0.01)
    assert result.passed, str(result)
    assert np.all(ours[0] > 0)


@pytest.mark.slow
def test_the_z_test_has_the_power_to_see_a_wrong_albedo(ours):
    """The same comparison against a medium with albedo 0.65 instead of 0.7
    (images about 8% darker) must fail: the test above could fail."""
    wrong = moments(cornell_with_big_light(medium={"albedo": 0.65}), "volpath", SPP_REFERENCE, seed=3)
    result = z_test(ours[0], ours[1], wrong[0], wrong[1], SPP_OURS, SPP_REFERENCE, significance=0.01)
    assert not result.passed
    assert result.rejected_count > 20


@pytest.mark.parametrize("key, value", [("max_depth", 0), ("max_depth", -2), ("rr_depth", 0), ("max_pieces", 0),
                                        ("max_depth", 2.5), ("rr_depth", 1.5), ("max_pieces", float("nan"))])
def test_bad_integrator_properties_raise_naming_them(key, value):
    with pytest.raises(RuntimeError, match=key):
        mi.load_dict({"type": "nlvrl_volpath", key: value})


def test_max_depth_one_shows_only_directly_visible_emitters():
    scene = cornell_with_big_light()
    integrator = mi.load_dict({"type": "nlvrl_volpath", "max_depth": 1})
    image = np.array(mi.render(scene, integrator=integrator, spp=16))
    assert integrator.record["nonfinite_samples"] == 0 and integrator.record["render_s"] > 0
    lit = image.sum(axis=-1) > 0
    # Only the top rows of this view see the light; all other pixels are black.
    assert lit[:3].any() and not lit[6:].any()
