"""The curved scenes held to ``nlvrl_volpath``, the unbiased curved-ray path
tracer:
- **the Cornell box** with the index 1.0 → 0.75. The light is enlarged to 0.9 of
  the ceiling, where the index is lowest, so that the path tracer (which has no
  next-event estimation) converges. There is no glass sphere, whose caustic
  photons would cost millions of emissions.
- **the mirage atmosphere** with the thesis's fog, lit by the sky (under ``basic`` only).

Before the radiance models, photon and VRL estimates were physical while
camera paths were plain. That put VPM +12% and VRL +13% above
``nlvrl_volpath`` in the curved Cornell box (``docs/design.md`` §8).

Statistics: K renders per estimator, each with its own seeds. Welch's t-test
(``tests/test_vrl.py``) on the image means per channel, at a family-wise level
of 1% per comparison split over the channels. The standard error of the
difference is bounded, so that a comparison cannot pass by noise alone, and
the same test must reject the path tracer's image under the other radiance
model (in the Cornell box).
"""
import numpy as np
import pytest

import nlvrl  # noqa: F401  (variant and LLVM set-up before mitsuba)
import mitsuba as mi

from nlvrl import scenes
from tests.test_vrl import agree

RENDERS = 4


def cornell(model):
    scene = scenes.cornell(resolution=(8, 8), sphere=False, medium={"radiance": model})
    scene["light"] = {**scene["light"],
                      "to_world": mi.ScalarTransform4f().translate([0, 0.99, 0]).rotate([1, 0, 0], 90).scale(0.9),
                      "emitter": {"type": "area", "radiance": {"type": "rgb", "value": [1.5, 1.2, 0.6]}}}
    return mi.load_dict(scene)


def mirage(model):
    """The foggy mirage in 240 layers, not 2400: still a layered gradient that bends every ray,
    but its photon flights cross a tenth of the index faces (the photon pass dominated this file)."""
    return mi.load_dict(scenes.mirage(resolution=(16, 8), fog=True, medium={"radiance": model, "ior_res": 240}))


#: builder, nlvrl_volpath spp, the estimators' spp, the bound on the standard error of the
#: difference (relative). In the mirage the photon pass dominates the estimators' noise.
SCENES = {"cornell": (cornell, 256, 16, 0.03), "mirage": (mirage, 64, 4, 0.08)}
ESTIMATORS = {"nlvrl_vpm": {"type": "nlvrl_vpm"},
              "nlvrl_vrl": {"type": "nlvrl_vrl", "vrl_count": 4000, "lightcut": "deterministic"}}
# No light tree keeps the mirage's VRL renders short; the sky's single scattering, through beams, is
# smooth, so beams wider than the default cost little bias and much of the noise.
MIRAGE_VRL = {"vrl_count": 4000, "lightcut": "none", "beam_radius": 0.02}
# The models differ by a few percent at most in the mirage (n from 1.0 to 1.03): it is tested
# under the default alone.
CASES = [("cornell", "basic"), ("cornell", "plain"), ("mirage", "basic")]


def image_means(scene, props, spp):
    """Image means per channel, (RENDERS, 3); render k uses photon and render seed k."""
    means = []
    for k in range(RENDERS):
        integrator = props if props["type"] == "nlvrl_volpath" else {**props, "seed": k}
        image = np.array(mi.render(scene, integrator=mi.load_dict(integrator), spp=spp, seed=100 + k), np.float64)
        assert np.all(np.isfinite(image))
        means.append(image.mean(axis=(0, 1)))
    return np.array(means)


@pytest.fixture(scope="module")
def references():
    """{(scene, model): (scene, nlvrl_volpath image means)}."""
    result = {}
    for name, model in CASES:
        build, spp, _, _ = SCENES[name]
        scene = build(model)
        result[name, model] = scene, image_means(scene, {"type": "nlvrl_volpath"}, spp)
    return result


@pytest.mark.slow
@pytest.mark.parametrize("estimator", ESTIMATORS)
@pytest.mark.parametrize("case", CASES, ids=[f"{n}-{m}" for n, m in CASES])
def test_photon_methods_match_the_path_tracer(references, case, estimator):
    scene, reference = references[case]
    props = {**ESTIMATORS[estimator], **(MIRAGE_VRL if case[0] == "mirage" and estimator == "nlvrl_vrl" else {})}
    ours = image_means(scene, props, SCENES[case[0]][2])
    same, t = agree(ours, reference)
    summary = f"t = {t}: {estimator} {ours.mean(0)} vs nlvrl_volpath {reference.mean(0)}"
    print(summary)
    assert same, summary
    error = np.sqrt(ours.var(0, ddof=1) / RENDERS + reference.var(0, ddof=1) / RENDERS)
    assert np.all(error < SCENES[case[0]][3] * reference.mean(0)), error / reference.mean(0)
    # Power: the same test tells the two models apart in the Cornell box (the light sits at
    # n = 0.75, so they differ by up to 1/0.75²; in the mirage by a few percent at most).
    if case[0] != "cornell":
        return
    other = "plain" if case[1] == "basic" else "basic"
    assert not agree(ours, references[case[0], other][1])[0], f"{estimator} does not tell {case} from {other}"
