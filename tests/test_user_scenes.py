"""Scenes a user would write, none of them shipped, each rendered by every nlvrl integrator with its
default parameters (8×8 pixels, 4 spp): the image is finite, and not black where the integrator can
see the light. One scene is XML, the others ``mi.load_dict`` dictionaries.
"""
import numpy as np
import pytest

import nlvrl  # noqa: F401  (variant and plugins first)
import mitsuba as mi

T = mi.ScalarTransform4f
INTEGRATORS = ("nlvrl_volpath", "nlvrl_vpm", "nlvrl_vrl")


def medium(**props):
    return {"type": "nlvrl_nonlinear", "sigma_t": 0.8, "albedo": 0.8, "ior_bottom": 1.0, "ior_top": 1.1,
            "ior_res": 16, "bbox_min": [-1, -1, -1], "bbox_max": [1, 1, 1], **props}


def boundary(shape="cube"):
    return {"type": shape, "bsdf": {"type": "null"}, "interior": {"type": "ref", "id": "fog"}}


def camera(origin=(0, 0.3, -4.5), target=(0, 0, 0), fov=45, **extra):
    return {"type": "perspective", "fov": fov, "to_world": T().look_at(origin=list(origin), target=list(target),
                                                                       up=[0, 1, 0]),
            "film": {"type": "hdrfilm", "width": 8, "height": 8, "rfilter": {"type": "box"}},
            "sampler": {"type": "independent", "sample_count": 4}, **extra}


def floor(y=-1.3, bsdf=None):
    return {"type": "rectangle", "to_world": T().translate([0, y, 0]).rotate([1, 0, 0], -90).scale(4),
            "bsdf": bsdf or {"type": "diffuse", "reflectance": {"type": "rgb", "value": [0.6, 0.6, 0.6]}}}


def area_light(y=2.5, radiance=12.0):
    return {"type": "rectangle", "to_world": T().translate([0, y, 0]).rotate([1, 0, 0], 90).scale(0.8),
            "emitter": {"type": "area", "radiance": {"type": "rgb", "value": [radiance] * 3}}}


def user_scenes():
    """{name: (scene dict, integrators that cannot see its light: black is right for them)}."""
    return {
        "area light over a diffuse floor": ({"type": "scene", "fog": medium(), "box": boundary(), "floor": floor(),
                                             "light": area_light(), "sensor": camera()}, ()),
        "environment only": ({"type": "scene", "fog": medium(), "ball": boundary("sphere"),
                              "sky": {"type": "constant", "radiance": {"type": "rgb", "value": [0.5, 0.7, 1.0]}},
                              "sensor": camera()}, ()),
        "no surfaces but the medium's boundary, lit by a point light": (
            {"type": "scene", "fog": medium(), "box": boundary(),
             "lamp": {"type": "point", "position": [0, 0, 0], "intensity": {"type": "rgb", "value": [5.0] * 3}},
             "sensor": camera()}, ("nlvrl_volpath",)),
        "camera inside the medium": ({"type": "scene", "fog": medium(), "box": boundary(), "floor": floor(),
                                      "light": area_light(y=0.9, radiance=4.0),
                                      "sensor": camera(origin=(0, 0, -0.8), target=(0, 0, 1),
                                                       medium={"type": "ref", "id": "fog"})}, ()),
        "mirrors only": ({"type": "scene", "fog": medium(), "box": boundary(),
                          "floor": floor(bsdf={"type": "conductor"}), "light": area_light(),
                          "sensor": camera()}, ()),
        "a glass sphere inside the medium": (
            {"type": "scene", "fog": medium(), "box": boundary(), "floor": floor(), "light": area_light(),
             "glass": {"type": "sphere", "radius": 0.4, "bsdf": {"type": "dielectric"},
                       "exterior": {"type": "ref", "id": "fog"}},
             "sensor": camera()}, ()),
        "a spot light": ({"type": "scene", "fog": medium(), "box": boundary(), "floor": floor(),
                          "spot": {"type": "spot", "to_world": T().look_at(origin=[0, 2.5, 0], target=[0, 0, 0],
                                                                           up=[0, 0, 1]),
                                   "intensity": {"type": "rgb", "value": [30.0] * 3}, "cutoff_angle": 30},
                          "sensor": camera()}, ("nlvrl_volpath",)),
        "no nlvrl medium at all": ({"type": "scene", "floor": floor(), "light": area_light(),
                                    "ball": {"type": "sphere", "radius": 0.5, "bsdf": {"type": "diffuse"}},
                                    "sensor": camera()}, ()),
    }


SCENES = user_scenes()

XML_SCENE = """<scene version="3.0.0">
    <medium type="nlvrl_nonlinear" id="fog">
        <float name="sigma_t" value="0.6"/> <float name="albedo" value="0.9"/>
        <string name="ior_type" value="smooth"/> <float name="ior_n0" value="1.0"/>
        <vector name="ior_gradient_n2" x="0" y="-0.05" z="0"/>
        <point name="bbox_min" value="-1, -1, -1"/> <point name="bbox_max" value="1, 1, 1"/>
    </medium>
    <shape type="sphere"><bsdf type="null"/><ref name="interior" id="fog"/></shape>
    <shape type="rectangle">
        <transform name="to_world"><scale value="4"/><rotate x="1" angle="-90"/><translate y="-1.2"/></transform>
        <bsdf type="diffuse"/>
    </shape>
    <emitter type="directional"><vector name="direction" x="0.3" y="-1" z="0.2"/>
        <rgb name="irradiance" value="3"/></emitter>
    <emitter type="constant"><rgb name="radiance" value="0.2"/></emitter>
    <sensor type="perspective">
        <float name="fov" value="45"/>
        <transform name="to_world"><lookat origin="0, 0.3, -4.5" target="0, 0, 0" up="0, 1, 0"/></transform>
        <sampler type="independent"><integer name="sample_count" value="4"/></sampler>
        <film type="hdrfilm"><integer name="width" value="8"/><integer name="height" value="8"/></film>
    </sensor>
</scene>
"""


def check(scene, integrator, may_be_black):
    image = np.array(mi.render(scene, integrator=mi.load_dict({"type": integrator}), spp=4), np.float64)
    assert np.all(np.isfinite(image)), f"{integrator}: non-finite pixels"
    if not may_be_black:
        assert image.mean() > 0, f"{integrator}: black image"


@pytest.mark.slow
@pytest.mark.parametrize("integrator", INTEGRATORS)
@pytest.mark.parametrize("name", list(SCENES))
def test_user_scenes_render_with_default_parameters(name, integrator):
    scene_dict, black_for = SCENES[name]
    check(mi.load_dict(scene_dict), integrator, integrator in black_for)


@pytest.mark.slow
@pytest.mark.parametrize("integrator", INTEGRATORS)
def test_a_user_xml_scene_renders_with_default_parameters(integrator, tmp_path):
    """A smooth-index sphere of fog above a floor, a directional light and a dim sky."""
    path = tmp_path / "fog.xml"
    path.write_text(XML_SCENE)
    check(mi.load_file(str(path)), integrator, False)
