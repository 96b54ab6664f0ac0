"""The furnace with its medium in vacuum (``scenes.furnace_in_vacuum``): the media of
``tests/test_furnace.py`` inside a larger enclosure whose six walls all emit Le,
the camera outside the medium. Paths cross the medium's null boundary, in and
out at different indices, and the exact answer is L = Le under both models. It
tests the index weights at the boundary, which the closed furnace never
crosses: under ``basic`` the old weights (radiance continuous across the
boundary) read +14% in the layered field.

The statistics are those of ``tests/test_furnace.py`` (its t-test, its
family-wise level shared with this file's tests). The photon methods are
tested under ``basic``, at a volume radius of 0.006 of the (larger) scene
diagonal: their estimate at a camera ray near the medium's edge reaches past
it, a bias that grows with the radius (−1.9% at 0.03, −0.8% at 0.012, −0.4% at
0.006, measured at constant index), held here below the tests' resolution.
Their photon paths take the defaults: Russian roulette from the 32nd vertex,
no cap below the safety cap.
"""
import pytest

import nlvrl  # noqa: F401
import drjit as dr
import mitsuba as mi

from nlvrl import scenes
from test_furnace import CASES, FIELDS, LE, check_mean, ids, render

VACUUM_PHOTONS = dict(caustic_photons=0, global_photons=0, volume_photons=60_000, volume_radius=0.006)
VACUUM_VRL = dict(type="nlvrl_vrl", vrl_count=4000, lightcut="none", **VACUUM_PHOTONS)


def furnace_in_vacuum(field, model, resolution=(8, 8)):
    return mi.load_dict(scenes.furnace_in_vacuum(field=field, wall_radiance=LE, resolution=resolution,
                                                 medium={"radiance": model}))


def test_the_vacuum_furnace_camera_sees_only_the_medium_from_outside():
    """The precondition of the test: the camera is in vacuum, every camera ray enters the
    medium, and all six walls emit."""
    scene = furnace_in_vacuum("layered", "basic")
    sensor = scene.sensors()[0]
    assert sensor.get_medium() is None and len(scene.emitters()) == 6
    corners = mi.Point2f(mi.Float([0.0, 1.0, 0.0, 1.0]), mi.Float([0.0, 0.0, 1.0, 1.0]))
    rays, _ = sensor.sample_ray(0.0, 0.5, corners, mi.Point2f(0.5, 0.5))
    si = scene.ray_intersect(rays)
    assert dr.all(si.is_valid() & mi.has_flag(si.bsdf().flags(), mi.BSDFFlags.Null)), "a corner ray misses the medium"


@pytest.mark.parametrize("case", CASES, ids=ids)
def test_volpath_in_the_vacuum_furnace_is_exact(case):
    """K = 6 renders at 32 spp, as in the closed furnace: resolves a bias of ~1%."""
    field, model = case
    scene = furnace_in_vacuum(field, model, resolution=(16, 16))
    means = [render(scene, {"type": "nlvrl_volpath"}, 32, k).mean() for k in range(6)]
    check_mean(means, LE, 0.004, f"nlvrl_volpath in vacuum, {field}, {model}")


@pytest.mark.slow
@pytest.mark.parametrize("field", FIELDS)
def test_vpm_in_the_vacuum_furnace_is_exact(field):
    """K = 6 renders, 60k volume photons, 8×8 at 4 spp, under ``basic``: standard error 0.2–0.6%
    of the answer (the grid field's the largest), so the test resolves a bias of ~2.5% (the
    radius's, −0.4%, lies below)."""
    scene = furnace_in_vacuum(field, "basic")
    means = [render(scene, {"type": "nlvrl_vpm", **VACUUM_PHOTONS}, 4, k).mean() for k in range(6)]
    check_mean(means, LE, 0.008, f"nlvrl_vpm in vacuum, {field}")


@pytest.mark.slow
@pytest.mark.parametrize("field", FIELDS)
def test_vrl_in_the_vacuum_furnace_is_exact(field):
    """K = 6 renders of all components, 4000 VRLs (brute force), 4×4 at 4 spp, under ``basic``:
    standard error ~2% of the answer (the photon pass), so the test resolves a bias of ~6%."""
    scene = furnace_in_vacuum(field, "basic", resolution=(4, 4))
    means = [render(scene, VACUUM_VRL, 4, k).mean() for k in range(6)]
    check_mean(means, LE, 0.03, f"nlvrl_vrl in vacuum, {field}")
