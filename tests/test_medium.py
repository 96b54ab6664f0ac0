"""The ``nlvrl_nonlinear`` plugin refuses bad input with errors naming the
parameter, and renders of curved rays stay finite (grazing rays, TIR)."""
import math

import numpy as np
import pytest

from recording import FACE, box_scene, record

import nlvrl  # noqa: F401
import mitsuba as mi

from nlvrl import scenes
from nlvrl.media.nonlinear import FIELD_PROPERTIES, scene_medium

BOX = {"bbox_min": [-1, -1, -1], "bbox_max": [1, 1, 1]}


def tensor(values):
    return mi.TensorXf(np.asarray(values, np.float32))


BAD_MEDIA = [
    ({"ior_type": "constant", "ior": 0.0}, "ior: must be a finite number > 0"),
    ({"ior_type": "constant", "ior": -1.5}, "ior: must be a finite number > 0"),
    ({"ior_type": "constant", "ior": math.nan}, "ior: must be a finite number > 0"),
    ({"ior_type": "constant", "ior": "water"}, "ior: must be a finite number > 0"),
    ({"ior_bottom": 1.0, "ior_top": -0.5, "ior_res": 10, **BOX}, "ior_top: must be a finite number > 0"),
    ({"ior_bottom": math.nan, "ior_top": 1.0, "ior_res": 10, **BOX}, "ior_bottom: must be a finite number > 0"),
    ({"ior_values": tensor([1.0, 0.0, 1.2]), **BOX}, "ior_values"),
    ({"ior_values": tensor([1.0, math.nan]), **BOX}, "ior_values"),
    ({"ior_values": tensor(np.ones((2, 3))), **BOX}, "ior_values"),
    ({"ior_values": tensor([1.0, 1.1]), "ior_res": 2, **BOX}, "ior_values"),
    ({"ior_grid": tensor(-np.ones((2, 2, 2))), **BOX}, "ior_grid"),
    ({"ior_grid": tensor(np.ones((2, 2))), **BOX}, "ior_grid"),
    ({"ior_grid": tensor(np.ones((2, 2, 2, 3))), **BOX}, "ior_grid"),
    ({"ior_n2_grid": tensor(np.ones((2, 2, 1))), **BOX}, "n2_grid"),
    ({"ior_gradient_n2": [0.0, -2.0, 0.0], **BOX}, "gradient_n2"),
    ({"ior_gradient_n2": [0.0, -0.1, 0.0], "ior_step": 0.0, **BOX}, "step"),
    ({"sigma_t": -0.1}, "sigma_t"),
    ({"sigma_t": math.nan}, "sigma_t"),
    ({"scale": -1.0}, "scale"),
    ({"albedo": 1.5}, "albedo"),
    ({"albedo": -0.1}, "albedo"),
    ({"ior_bottom": 1.0, "ior_top": 0.9, "ior_res": 0, **BOX}, "ior_res"),
    ({"ior_bottom": 1.0, "ior_top": 0.9, "ior_res": -4, **BOX}, "ior_res"),
    ({"ior_bottom": 1.0, "ior_top": 0.9, "ior_res": 2.5, **BOX}, "ior_res"),
    ({"ior_bottom": 1.0, "ior_top": 0.9, "ior_res": float("nan"), **BOX}, "ior_res"),
    ({"ior_bottom": 1.0, "ior_top": 0.9, **BOX}, "ior_res"),
    ({"ior_bottom": 1.0, "ior_top": 0.9, "ior_res": 4, "bbox_min": [0, 0, 0]}, "bbox_max"),
    ({"ior_bottom": 1.0, "ior_top": 0.9, "ior_res": 4, "bbox_min": [0, 0, 0], "bbox_max": [1, 0, 1]}, "bbox"),
    ({"ior_bottom": 1.0, "ior_top": 0.9, "ior_res": 4, "ior_axis": "w", **BOX}, "ior_axis"),
    ({"ior_type": "quadratic", **BOX}, "ior_type"),
]


@pytest.mark.parametrize("props, name", BAD_MEDIA, ids=[name + str(i) for i, (_, name) in enumerate(BAD_MEDIA)])
def test_bad_medium_properties_raise_naming_the_parameter(props, name):
    with pytest.raises((RuntimeError, ValueError)) as info:
        mi.load_dict({"type": "nlvrl_nonlinear", **props})
    assert name in str(info.value)
    assert "nlvrl_nonlinear" in str(info.value) or "ior" in str(info.value) or "bbox" in str(info.value)


MISTYPED_FIELD_PROPERTIES = [
    ({"ior_type": "smooth", "ior_gradient": [0.0, 0.1, 0.0], **BOX}, "smooth", "ior_gradient"),
    ({"ior_gradient_n2": [0.0, 0.1, 0.0], "ior_steps": 0.1, **BOX}, "smooth", "ior_steps"),
    ({"ior_bottom": 1.0, "ior_top": 0.9, "ior_res": 4, "ior_axes": "x", **BOX}, "layered", "ior_axes"),
    ({"ior_grid": tensor(np.ones((2, 2, 2))), "ior_res": 2, **BOX}, "grid", "ior_res"),
    ({"ior": 1.2, "ior_n0": 1.3}, "constant", "ior_n0"),
    ({"ior_type": "constant", "ior_grid": tensor(np.ones((2, 2, 2))), **BOX}, "constant", "ior_grid"),
]


@pytest.mark.parametrize("props, ior_type, key", MISTYPED_FIELD_PROPERTIES,
                         ids=[key for _, _, key in MISTYPED_FIELD_PROPERTIES])
def test_a_field_property_its_type_does_not_read_is_refused_naming_the_ones_it_does(props, ior_type, key):
    """The medium reads every ior*/bbox* key (the box may come from the boundary shape later),
    so Mitsuba's own check of unreferenced properties cannot catch a mistyped one: before
    this check, a mistyped ``ior_gradient`` left a constant field without a word."""
    with pytest.raises((RuntimeError, ValueError)) as info:
        mi.load_dict({"type": "nlvrl_nonlinear", **props})
    message = str(info.value)
    assert f"ior_type {ior_type!r} does not take {key!r}" in message
    assert all(name in message for name in FIELD_PROPERTIES[ior_type])


def test_any_other_unknown_medium_property_is_refused_by_mitsuba():
    with pytest.raises(RuntimeError, match="(?s)unreferenced property.*albdo"):
        mi.load_dict({"type": "nlvrl_nonlinear", "albdo": 0.5})


@pytest.mark.parametrize("value", ["physical", "Basic", ""])
def test_an_unknown_radiance_model_is_refused_naming_the_allowed_ones(value):
    with pytest.raises((RuntimeError, ValueError), match="radiance.*allowed: basic, plain"):
        mi.load_dict({"type": "nlvrl_nonlinear", "radiance": value})


def test_the_radiance_model_defaults_to_basic():
    assert mi.load_dict({"type": "nlvrl_nonlinear"}).radiance == "basic"
    assert mi.load_dict({"type": "nlvrl_nonlinear", "radiance": "plain"}).radiance == "plain"


def test_a_gridvolume_child_with_several_channels_is_refused():
    volume = {"type": "gridvolume", "data": tensor(np.ones((2, 2, 2, 3)))}
    with pytest.raises(RuntimeError, match="ior_grid.*single-channel"):
        mi.load_dict({"type": "nlvrl_nonlinear", "ior_grid": volume, **BOX})


def test_a_gridvolume_child_gives_the_grid():
    values = np.random.default_rng(40).uniform(1.0, 1.5, (2, 3, 4, 1))
    medium = mi.load_dict({"type": "nlvrl_nonlinear", "ior_grid": {"type": "gridvolume", "data": tensor(values)},
                           **BOX})
    np.testing.assert_array_equal(medium.field.values_np, values[..., 0].astype(np.float32))


@pytest.mark.parametrize("resolution", [(0, 8), (8, 0), (-1, 4), "big"])
def test_scene_builders_refuse_bad_resolutions(resolution):
    with pytest.raises(ValueError, match="resolution"):
        scenes.laser(resolution=resolution)


def test_scene_builders_refuse_zero_spp():
    with pytest.raises(ValueError, match="spp"):
        scenes.mirage(spp=0)


# --- Finite renders where rays graze the layers or reflect totally ----------

def render(scene_dict, spp, seed=0, **integrator):
    scene = mi.load_dict(scene_dict)
    image = mi.render(scene, integrator=mi.load_dict({"type": "nlvrl_volpath", **integrator}), spp=spp, seed=seed)
    return np.array(image)


@pytest.mark.parametrize("fog", [False, True])
def test_mirage_renders_are_finite(fog):
    # The camera sits at mid-height looking along the layers: rays graze them,
    # and the upward-thinning index turns rising rays back (TIR).
    image = render(scenes.mirage(resolution=(48, 24), spp=4, fog=fog), spp=4)
    assert np.all(np.isfinite(image))
    assert image.mean() > 0.05


def test_laser_tank_under_a_sky_renders_finite():
    # The laser is invisible to nlvrl_volpath (delta emitter); a constant sky
    # lights the tank so that paths carry radiance through the mirrors and layers.
    scene = scenes.laser(resolution=(32, 32), spp=4)
    scene["sky"] = {"type": "constant", "radiance": {"type": "rgb", "value": 1.0}}
    image = render(scene, spp=4, max_depth=16)
    assert np.all(np.isfinite(image))
    assert image.mean() > 0.01


def test_grazing_rays_and_rays_on_faces_stay_finite():
    rng = np.random.default_rng(41)
    values = np.repeat(rng.uniform(1.0, 1.5, 20), 2)
    scene = box_scene({"sigma_t": 0.0, "ior_values": values}, (-1, -1, -1), (1, 1, 1))
    count = 4096
    face_heights = -1 + np.arange(1, 40) / 20.0
    origins = np.column_stack([rng.uniform(-0.5, 0.5, count), rng.choice(face_heights, count),
                               rng.uniform(-0.5, 0.5, count)])
    tilt = rng.choice([0.0, 1e-7, -1e-7, 1e-4, -1e-4, 1e-2], count)
    directions = np.column_stack([np.ones(count), tilt, rng.uniform(-0.2, 0.2, count)])
    directions /= np.linalg.norm(directions, axis=1)[:, None]
    events = record(scene, origins, directions, True, max_events=200)
    recorded = np.arange(200)[None, :] < events.count[:, None]
    assert np.all(np.isfinite(events.origin[recorded]))
    assert np.all(np.isfinite(events.direction[recorded]))
    np.testing.assert_allclose(np.linalg.norm(events.direction[recorded], axis=1), 1.0, atol=1e-5)
    assert not np.any(np.isnan(events.length[recorded]))
    assert np.all(events.length[recorded & (events.kind == FACE)] >= 0)


def _medium_in_cube(scale, **box):
    return mi.load_dict({"type": "scene",
                         "fog": {"type": "nlvrl_nonlinear", "ior_bottom": 1.0, "ior_top": 1.2, "ior_res": 8, **box},
                         "boundary": {"type": "cube", "to_world": mi.ScalarTransform4f().scale(scale),
                                      "bsdf": {"type": "null"}, "interior": {"type": "ref", "id": "fog"}}})


def test_the_field_box_defaults_to_the_boundary_shape():
    field = scene_medium(_medium_in_cube(2.0)).field
    np.testing.assert_allclose(field.bbox_min, [-2, -2, -2], atol=1e-5)
    np.testing.assert_allclose(field.bbox_max, [2, 2, 2], atol=1e-5)


def test_a_box_smaller_than_the_boundary_shape_warns(capfd):
    scene = _medium_in_cube(2.0, bbox_min=[-1, -1, -1], bbox_max=[1, 1, 1])
    from nlvrl.errors import log_to_stderr
    log_to_stderr()
    scene_medium(scene)
    assert "do not cover the medium's boundary shape" in capfd.readouterr().err


def test_a_field_without_box_or_boundary_shape_is_refused_naming_the_box():
    scene = mi.load_dict({"type": "scene", "fog": {"type": "nlvrl_nonlinear", "ior_bottom": 1.0, "ior_top": 1.2,
                                                    "ior_res": 8},
                          "sensor": {"type": "perspective", "medium": {"type": "ref", "id": "fog"}}})
    with pytest.raises(ValueError, match="bbox_min"):
        scene_medium(scene)
