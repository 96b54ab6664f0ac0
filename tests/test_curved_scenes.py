"""The curved seed scenes held to ``nlvrl_volpath``, the unbiased curved-ray path
tracer: the Cornell box with the index 1.0 → 0.75 (without the glass sphere,
whose caustic photons would cost millions of emissions) and the mirage
atmosphere with the thesis's fog. Both are rendered under the default
``basic`` radiance model. The Cornell box is also rendered under ``plain``.

Before the radiance models, photon and VRL estimates were physical while
camera paths were plain, which put VPM +12% and VRL +13% above
``nlvrl_volpath`` in the curved Cornell box (``docs/design.md`` §8).

Statistics: K renders per estimator, each with its own seeds; Welch's t-test
on the quadrant means (``tests/test_vrl.py``), at a family-wise level of 1%
per comparison split over the quadrants; the standard error of each
quadrant's difference is bounded, so that a comparison cannot pass by noise
alone.
"""
import numpy as np
import pytest

import nlvrl  # noqa: F401  (variant and LLVM set-up before mitsuba)
import mitsuba as mi

from nlvrl import scenes
from tests.test_vrl import agree, quadrant_means

RENDERS = 4


def cornell(model):
    return mi.load_dict(scenes.cornell(resolution=(8, 8), sphere=False, medium={"radiance": model}))


def mirage(model):
    return mi.load_dict(scenes.mirage(resolution=(16, 8), fog=True, medium={"radiance": model}))


SCENES = {"cornell": (cornell, 512), "mirage": (mirage, 64)}   # builder, nlvrl_volpath spp
ESTIMATORS = {"nlvrl_vpm": {"type": "nlvrl_vpm"},
              "nlvrl_vrl": {"type": "nlvrl_vrl", "vrl_count": 4000, "lightcut": "deterministic"}}
CASES = [("cornell", "basic"), ("cornell", "plain"), ("mirage", "basic")]


def quadrants(scene, props, spp):
    """Quadrant means of the luminance-like channel sum, (RENDERS, 4); render k uses seeds k."""
    means = []
    for k in range(RENDERS):
        integrator = props if props["type"] == "nlvrl_volpath" else {**props, "seed": k}
        image = np.array(mi.render(scene, integrator=mi.load_dict(integrator), spp=spp, seed=100 + k), np.float64)
        assert np.all(np.isfinite(image))
        means.append(image.sum(axis=2))
    return quadrant_means(np.array(means))


@pytest.fixture(scope="module")
def references():
    """{(scene, model): (scene, nlvrl_volpath quadrant means)}."""
    result = {}
    for name, model in CASES:
        build, spp = SCENES[name]
        scene = build(model)
        result[name, model] = scene, quadrants(scene, {"type": "nlvrl_volpath"}, spp)
    return result


@pytest.mark.slow
@pytest.mark.parametrize("estimator", ESTIMATORS)
@pytest.mark.parametrize("case", CASES, ids=[f"{n}-{m}" for n, m in CASES])
def test_photon_methods_match_the_path_tracer(references, case, estimator):
    scene, reference = references[case]
    ours = quadrants(scene, ESTIMATORS[estimator], 16)
    same, t = agree(ours, reference)
    summary = f"t = {t}: {estimator} {ours.mean(0)} vs nlvrl_volpath {reference.mean(0)}"
    print(summary)
    assert same, summary
    error = np.sqrt(ours.var(0, ddof=1) / RENDERS + reference.var(0, ddof=1) / RENDERS)
    assert np.all(error < 0.05 * reference.mean(0)), error / reference.mean(0)
