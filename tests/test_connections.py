"""Connections that leave the medium (:mod:`nlvrl.media.connections`): the
function itself against geometry worked out by hand, and renders of two
scenes whose connections cross vacuum, against Mitsuba's ``volpath``.

Scenes (constant index, so Mitsuba's ``volpath`` is a reference; a
directional light from above)
--------------------------------------------------------------
- **hanging cube**: a cube of medium 0.8 above a diffuse floor. The camera,
  in the gap, looks down at the floor in the cube's shadow. Nearly all its
  light scattered in the cube and crossed the gap: VRL–surface connections
  that leave the medium.
- **two boxes**: two separate boxes of one medium over the floor. The camera
  sees both. VRLs in one box light camera rays in the other across the
  vacuum between them.

Statistics: the quadrant means of K renders per estimator, each with its own
seeds, compared by Welch's t-test (``tests/test_vrl.py``) at a family-wise
level of 1% per comparison, split over the quadrants (Bonferroni). Power:
with ``visibility=false`` a connection is taken to lie in the medium, which
attenuates it through the vacuum as the old code did. The same test must
reject those renders.
"""
import math

import numpy as np
import pytest

import nlvrl  # noqa: F401  (variant and LLVM set-up before mitsuba)
import drjit as dr
import mitsuba as mi

from nlvrl.media import connections
from nlvrl.media.nonlinear import scene_medium
from tests.test_vrl import agree, quadrant_means

T = mi.ScalarTransform4f
SIGMA_T = 1.5
RENDERS = 6
PHOTONS = dict(volume_photons=30_000, global_photons=100_000, caustic_photons=0)
VRL = dict(type="nlvrl_vrl", vrl_count=2000, **PHOTONS)
VPM = dict(type="nlvrl_vpm", **PHOTONS)


def medium(**props):
    return {"type": "nlvrl_nonlinear", "sigma_t": SIGMA_T, "albedo": 0.9, "ior_type": "constant", **props}


def box(centre, half, bsdf=None):
    return {"type": "cube", "to_world": T().translate(list(centre)).scale(list(half)),
            "bsdf": bsdf or {"type": "null"}, "interior": {"type": "ref", "id": "fog"}}


def floor():
    return {"type": "rectangle", "to_world": T().translate([0, -1.6, 0]).rotate([1, 0, 0], -90).scale(2),
            "bsdf": {"type": "diffuse", "reflectance": {"type": "rgb", "value": [0.7, 0.7, 0.7]}}}


def camera(origin, target, resolution=8):
    return {"type": "perspective", "fov": 70,
            "to_world": T().look_at(origin=list(origin), target=list(target), up=[0, 1, 0]),
            "film": {"type": "hdrfilm", "width": resolution, "height": resolution, "rfilter": {"type": "box"},
                     "pixel_format": "rgb"},
            "sampler": {"type": "stratified", "sample_count": 16}}


def light():
    return {"type": "directional", "direction": [0.15, -1.0, 0.1], "irradiance": {"type": "rgb", "value": [3.0] * 3}}


SCENES = {
    "hanging cube": lambda: {"type": "scene", "fog": medium(), "cube": box((0, 0, 0), (0.8, 0.8, 0.8)),
                             "floor": floor(), "light": light(),
                             "sensor": camera((0.05, -0.95, -0.1), (0, -1.6, 0.15))},
    "two boxes": lambda: {"type": "scene", "fog": medium(), "a": box((-1.1, -0.6, 0), (0.6, 0.6, 0.6)),
                          "b": box((1.1, -0.6, 0.3), (0.6, 0.6, 0.6)), "floor": floor(), "light": light(),
                          "sensor": camera((0.2, 0.9, -1.6), (0, -1.0, 0.2))},
}


# ---------------------------------------------------------------------------
# the connection function
# ---------------------------------------------------------------------------

def weights(scene, V, B, see_scene=True):
    connection = connections.straight_connection(scene, scene_medium(scene), see_scene)
    V, B = np.asarray(V, np.float32), np.asarray(B, np.float32)
    return connection(mi.Point3f(V.T), mi.Point3f(B.T), True).numpy()


def test_the_weight_is_the_transmittance_of_the_parts_inside_the_medium():
    """From box a to box b straight along x at y = −0.6, z = 0.15: 0.4 of box a, the gap,
    then 0.2 of box b (which spans x from 0.5); both boxes are in one medium."""
    scene = mi.load_dict({k: v for k, v in SCENES["two boxes"]().items() if k != "floor"})
    V = [[-0.9, -0.6, 0.15], [-1.0, -0.6, 0.0], [-1.2, -0.6, 0.1]]
    B = [[0.7, -0.6, 0.15], [-0.8, -0.6, 0.0], [-1.2, 1.5, 0.1]]
    inside = np.array([0.4 + 0.2, 0.2, 0.6])   # the last leaves box a upwards into vacuum
    np.testing.assert_allclose(weights(scene, V, B), np.exp(-SIGMA_T * inside), rtol=1e-3)
    # Without seeing the scene, at constant index, the kernels keep their own e^{−σt w}.
    assert connections.straight_connection(scene, scene_medium(scene), False) is None


def test_opaque_surfaces_block_and_null_boundaries_do_not():
    scene = mi.load_dict({"type": "scene", "fog": medium(), "cube": box((0, 0, 0), (1, 1, 1)),
                          "plate": {"type": "rectangle", "to_world": T().translate([0, 0, 3]).scale(0.5)}})
    V = [[0, 0, 0.5], [0, 0, 0.5], [0.9, 0, 0.5]]
    B = [[0, 0, 4], [0, 0, 2.5], [0.9, 0, 4]]   # through the plate; short of it; beside it
    np.testing.assert_allclose(weights(scene, V, B), [0.0, math.exp(-SIGMA_T * 0.5), math.exp(-SIGMA_T * 0.5)],
                               rtol=1e-3)


def test_a_connection_through_too_many_boundaries_counts_as_blocked():
    slabs = {f"slab{k}": box((0, 0, 0.1 * k), (1, 1, 0.02)) for k in range(connections.MAX_CROSSINGS // 2 + 2)}
    scene = mi.load_dict({"type": "scene", "fog": medium(), **slabs})
    assert weights(scene, [[0, 0, 0]], [[0, 0, 2]])[0] == 0.0
    assert weights(scene, [[0, 0, 0]], [[0, 0, 0.01]])[0] > 0.0


def layered_medium(radiance):
    return medium(ior_type="layered", ior_bottom=1.0, ior_top=1.5, ior_res=2, radiance=radiance,
                  bbox_min=[-1, -1, -1], bbox_max=[1, 1, 1])


@pytest.mark.parametrize("radiance", ["basic", "plain"])
def test_the_index_factor_follows_the_radiance_model(radiance):
    """A two-layer field (1.0 below y = 0, 1.5 above) in a unit cube. From V in the top layer
    out through the side x = 1 to B in vacuum: 1/n²(V) in both models, and nothing at the
    boundary: under ``plain`` radiance passes it unchanged, under ``basic`` basic radiance
    does (the old factor ñ²(before)/ñ²(after) = 1.5² there made the medium-in-vacuum furnace
    read 14% bright, ``tests/test_furnace.py``)."""
    scene = mi.load_dict({"type": "scene", "fog": layered_medium(radiance), "cube": box((0, 0, 0), (1, 1, 1))})
    transmittance = math.exp(-SIGMA_T * 0.5)
    weight = weights(scene, [[0.5, 0.5, 0.0]], [[2.0, 0.5, 0.0]])[0]
    assert weight == pytest.approx(transmittance / 1.5 ** 2, rel=1e-3)
    inside = weights(scene, [[0.5, 0.5, 0.0]], [[-0.5, -0.5, 0.0]])[0]   # into the lower layer
    assert inside == pytest.approx(math.exp(-SIGMA_T * math.sqrt(2)) / 1.5 ** 2, rel=1e-3)


# ---------------------------------------------------------------------------
# renders against Mitsuba's volpath
# ---------------------------------------------------------------------------

def quadrants(scene, props, spp, renders=RENDERS):
    """Quadrant means (renders, 4) of the red channel; render k uses photon and render seed k."""
    means = []
    for k in range(renders):
        integrator = dict(props) if props["type"] == "volpath" else {**props, "seed": k}
        image = np.array(mi.render(scene, integrator=mi.load_dict(integrator), spp=spp, seed=1000 + k), np.float64)
        assert np.all(np.isfinite(image))
        means.append(image[..., 0])
    return quadrant_means(np.array(means))


@pytest.fixture(scope="module")
def rendered():
    """{scene: (scene, Mitsuba volpath quadrant means)}."""
    result = {}
    for name, build in SCENES.items():
        scene = mi.load_dict(build())
        result[name] = (scene, quadrants(scene, {"type": "volpath", "max_depth": 64}, 256))
    return result


CASES = [("hanging cube", VRL, "surface"), ("hanging cube", VRL, "all"), ("two boxes", VRL, "all"),
         ("hanging cube", VPM, "all"), ("two boxes", VPM, "all")]


@pytest.mark.slow
@pytest.mark.parametrize("name, props, components", CASES,
                         ids=[f"{c[0]}-{c[1]['type']}-{c[2]}" for c in CASES])
def test_renders_match_mitsuba_volpath(rendered, name, props, components):
    """K = 6 renders at 4 spp, 8×8. In the hanging cube's view the camera ray meets no medium, so
    ``surface`` is the whole image there. The standard error of a quadrant's difference is 1–3%
    of its mean (bounded at 4%), so the test resolves ~5–10%; the old floor under the cube was
    0.62 of the reference."""
    scene, reference = rendered[name]
    ours = quadrants(scene, {**props, "components": components}, 4)
    same, t = agree(ours, reference)
    assert same, f"t = {t}: {props['type']} {components} {ours.mean(0)} vs volpath {reference.mean(0)}"
    error = np.sqrt(ours.var(0, ddof=1) / RENDERS + reference.var(0, ddof=1) / RENDERS)
    assert np.all(error < 0.04 * reference.mean(0)), error / reference.mean(0)


@pytest.mark.slow
@pytest.mark.parametrize("name, components", [("hanging cube", "surface"), ("two boxes", "all")])
def test_the_comparison_sees_connections_attenuated_through_the_vacuum(rendered, name, components):
    """``visibility=false``: connections are attenuated over their whole length, as before they
    saw the scene (the floor under the cube measured 0.62 of the reference). Rejected."""
    scene, reference = rendered[name]
    wrong = quadrants(scene, {**VRL, "components": components, "visibility": False}, 4)
    same, t = agree(wrong, reference)
    assert not same, f"t = {t}: {wrong.mean(0)} vs volpath {reference.mean(0)}"
