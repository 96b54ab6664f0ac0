"""The property readers (``nlvrl.params``): strict types, named errors, at load."""
import math

import pytest

import nlvrl  # noqa: F401
import mitsuba as mi

from nlvrl.params import read_bool, read_float


@pytest.mark.parametrize("value, expected", [(True, True), (False, False), ("true", True), ("False", False),
                                             (" TRUE ", True)])
def test_booleans_and_their_two_strings_are_read_as_such(value, expected):
    assert read_bool({"visibility": value}, "visibility", not expected) is expected


@pytest.mark.parametrize("value", ["no", "", "0", 0, 1, 1.0, None])
def test_anything_else_is_not_a_boolean(value):
    with pytest.raises(ValueError, match=r"visibility: must be a boolean \(true or false\), got"):
        read_bool({"visibility": value}, "visibility", True)


@pytest.mark.parametrize("value", ["abc", "1.5", True, math.nan, math.inf, -math.inf, None])
def test_a_number_is_a_finite_number_never_a_string(value):
    with pytest.raises(ValueError, match="beam_radius: must be a finite number > 0, got"):
        read_float({"beam_radius": value}, "beam_radius", 1.0, minimum=0.0, exclusive_minimum=True)


@pytest.mark.parametrize("value, message", [(0.0, "> 0"), (-1, "> 0")])
def test_the_range_is_named(value, message):
    with pytest.raises(ValueError, match=f"x: must be a finite number {message}, got {value!r}"):
        read_float({"x": value}, "x", 1.0, minimum=0.0, exclusive_minimum=True)
    assert read_float({"x": 3}, "x", 1.0, minimum=0.0, maximum=4.0) == 3.0
    with pytest.raises(ValueError, match=r"x: must be a finite number in \[0, 1\], got 2"):
        read_float({"x": 2}, "x", 1.0, minimum=0.0, maximum=1.0)


def test_vrl_visibility_given_as_the_string_false_is_false():
    """It was read as truthy: the image was that of visibility=true."""
    for value, expected in (("false", False), ("true", True), (False, False)):
        assert mi.load_dict({"type": "nlvrl_vrl", "visibility": value}).visibility is expected


@pytest.mark.parametrize("props, named", [
    ({"type": "nlvrl_vrl", "visibility": 1}, "visibility"),
    ({"type": "nlvrl_vrl", "chord_tolerance": "abc"}, "chord_tolerance"),
    ({"type": "nlvrl_vrl", "error_threshold": "0.1"}, "error_threshold"),
    ({"type": "nlvrl_vrl", "min_distance_clamp": math.nan}, "min_distance_clamp"),
    ({"type": "nlvrl_vrl", "beam_radius": "wide"}, "beam_radius"),
    ({"type": "nlvrl_vpm", "chord_tolerance": math.inf}, "chord_tolerance"),
    ({"type": "nlvrl_nonlinear", "sigma_t": "thick"}, "sigma_t"),
    ({"type": "nlvrl_nonlinear", "albedo": 1.5}, "albedo"),
    ({"type": "nlvrl_nonlinear", "ior": "water"}, "ior: must be a finite number > 0"),
    ({"type": "nlvrl_nonlinear", "ior_type": "smooth", "ior_step": 0.0, "bbox_min": [0, 0, 0],
      "bbox_max": [1, 1, 1]}, "ior_step"),
    ({"type": "nlvrl_laser", "origin": [math.nan, 0.0, 0.0]}, "origin"),
    ({"type": "nlvrl_laser", "power": "lots"}, "power"),
    ({"type": "nlvrl_vrl", "max_cut": 65536}, r"max_cut: must be in \[1, 65535\]"),
    ({"type": "nlvrl_vrl", "max_leaves": 100_000}, "max_leaves"),
])
def test_plugins_refuse_bad_values_at_load_naming_them(props, named):
    with pytest.raises(Exception, match=named):
        mi.load_dict(props)


def test_a_mitsuba_medium_beside_ours_is_refused_by_name():
    """It was passed through as vacuum: the image was that of the scene without it."""
    from nlvrl import scenes
    from nlvrl.media.nonlinear import scene_medium
    scene = scenes.cornell(resolution=(4, 4))
    scene["fog"] = {"type": "homogeneous", "sigma_t": 1.0, "albedo": 0.5}
    scene["fog-box"] = {"type": "cube", "to_world": mi.ScalarTransform4f().scale(0.2), "bsdf": {"type": "null"},
                        "interior": {"type": "ref", "id": "fog"}}
    loaded = mi.load_dict(scene)
    with pytest.raises(ValueError, match="render nlvrl_nonlinear media only.*a HomogeneousMedium \\(id 'fog'\\)"):
        scene_medium(loaded)
    with pytest.raises(Exception) as raised:   # mi.render wraps what the integrator raised
        mi.render(loaded, integrator=mi.load_dict({"type": "nlvrl_vpm", "volume_photons": 1000}), spp=1)
    error = raised.value
    while error.__cause__ is not None or error.__context__ is not None:
        error = error.__cause__ or error.__context__
    assert isinstance(error, ValueError) and "HomogeneousMedium" in str(error)
