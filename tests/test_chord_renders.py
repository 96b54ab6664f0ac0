"""Chords at the render level: camera polylines against the exact pieces, and the atomic query.

The exact-pieces reference is the same integrator with a camera chord
tolerance of 10⁻⁴ pixels (every piece that bends is its own chord) and a
polyline large enough for every piece (``camera_path.POLYLINE_CAPACITY``
raised for the test). The VRLs (``vrl_tolerance``, default) and photons come
from one photon pass (``seed``) in both, so only the camera side differs.

Statistics: K renders per configuration with render seeds 0 … K − 1; each
pixel's K values are independent draws, compared by Welch's t-test per pixel
(``test_vrl.agree``) at a family-wise level of 1% split over the pixels.
"""
import numpy as np
import pytest

from test_vrl import agree, quadrant_means, render, vrl

import nlvrl  # noqa: F401
import mitsuba as mi

from nlvrl import scenes
from nlvrl.integrators import camera_path

RENDERS = 8
EXACT = dict(chord_tolerance=1e-4, vrl_tolerance=0.25)


@pytest.fixture
def exact_pieces(monkeypatch):
    """Room for every piece of the test scenes' camera paths in the polyline."""
    monkeypatch.setattr(camera_path, "POLYLINE_CAPACITY", 512)


def green_renders(scene, props, spp=1, renders=RENDERS):
    images, records = [], []
    for k in range(renders):
        image, integrator = render(scene, props, spp, k)
        images.append(image[..., 1])
        records.append(integrator.record)
    return np.array(images), records[0]


LASER = dict(resolution=(16, 16), medium={"ior_res": 160})
MIRAGE = dict(resolution=(16, 8), fog=True, spp=1, medium={"ior_res": 240})
LC = dict(components="multiple", vrl_count=1000, volume_photons=0, global_photons=0, caustic_photons=0,
          lightcut="deterministic", seed=2)


def test_exact_piece_reference_has_one_chord_per_bent_piece(exact_pieces):
    scene = mi.load_dict(scenes.laser(**LASER))
    _, record = green_renders(scene, vrl(**LC, **EXACT), renders=1)
    assert record["polyline_overflows"] == 0 and record["nonfinite_samples"] == 0
    assert record["chords_per_path_mean"] > 0.9 * record["pieces_per_path_mean"] > 20, record


@pytest.mark.slow
@pytest.mark.parametrize("scene_name", ["laser", "mirage"])
def test_segment_lightcuts_over_chords_match_exact_pieces_per_pixel(scene_name, exact_pieces):
    """Per pixel, the chord render and the exact-piece render estimate the same value
    (up to a quarter pixel of image motion), with far fewer queries."""
    build = scenes.laser(**LASER) if scene_name == "laser" else scenes.mirage(**MIRAGE)
    scene = mi.load_dict(build)
    props = LC if scene_name == "laser" else dict(LC, components="all", volume_photons=20_000)
    chords_images, chords_record = green_renders(scene, vrl(**props))
    exact_images, exact_record = green_renders(scene, vrl(**props, **EXACT))
    assert chords_record["vrls"] == exact_record["vrls"]
    assert chords_record["nonfinite_samples"] == exact_record["nonfinite_samples"] == 0
    assert chords_record["queries"] < 0.25 * exact_record["queries"], (chords_record["queries"],
                                                                         exact_record["queries"])
    lit = exact_images.mean(axis=0).ravel() > 0
    same, t = agree(chords_images.reshape(RENDERS, -1)[:, lit], exact_images.reshape(RENDERS, -1)[:, lit])
    assert same, f"max |t| = {np.abs(t).max():.2f} over {lit.sum()} pixels"
    # The test resolves differences of a few percent: the image means agree to that.
    assert abs(chords_images.mean() / exact_images.mean() - 1) < 0.03


def beam_rows(image, peaks, half_width=3):
    """Per column, the intensity-weighted row centroid within ``half_width`` rows of ``peaks``."""
    rows = np.arange(image.shape[0])[:, None]
    window = np.abs(rows - peaks[None, :]) <= half_width
    weight = np.where(window, image, 0.0)
    return (weight * rows).sum(axis=0) / np.maximum(weight.sum(axis=0), 1e-30)


def test_the_laser_beam_moves_by_less_than_the_promised_fraction_of_a_pixel(exact_pieces):
    """Single scattering (the laser's own beam, from direct photons) at 64², 16 spp: the same
    photon map and camera rays, gathered along chords and along exact pieces. Around the
    brightest row of each column (the direct beam, before the mirrors), the beam's row
    centroid moves by less than ``chord_tolerance`` = 0.25 pixel."""
    scene = mi.load_dict(scenes.laser(resolution=(64, 64)))
    props = dict(type="nlvrl_vpm", components="single", volume_photons=200_000, global_photons=0,
                 caustic_photons=0, seed=3)
    chords_image, chords_vpm = render(scene, props, 16, 0)
    exact_image, exact_vpm = render(scene, dict(props, chord_tolerance=EXACT["chord_tolerance"]), 16, 0)
    assert exact_vpm.record["polyline_overflows"] == 0
    assert chords_vpm.record["chords_per_path_mean"] < 0.05 * exact_vpm.record["chords_per_path_mean"]
    chords_image, exact_image = chords_image[..., 1], exact_image[..., 1]
    peaks = exact_image.argmax(axis=0)
    beam = exact_image.max(axis=0) > 0.2 * exact_image.max()
    assert beam.sum() > 40
    shift = (beam_rows(chords_image, peaks) - beam_rows(exact_image, peaks))[beam]
    assert np.abs(shift).max() < 0.25, shift


ATOMIC_LASER = dict(resolution=(16, 16), medium={"ior_res": 160})


@pytest.mark.slow
def test_atomic_queries_are_unbiased_for_the_sum_over_chords():
    """Brute force (every VRL): one chord per VRL picked by importance, against the sum over
    all chords of the same VRL set; per-pixel Welch tests, K = 8 renders each."""
    scene = mi.load_dict(scenes.laser(**ATOMIC_LASER))
    props = dict(LC, lightcut="none", vrl_count=500)
    segment, _ = green_renders(scene, vrl(**props, query="segment"))
    atomic, record = green_renders(scene, vrl(**props, query="atomic"))
    assert record["queries"] == 16 * 16 and record["chords_per_path_mean"] > 1.5
    lit = segment.mean(axis=0).ravel() > 0
    same, t = agree(atomic.reshape(RENDERS, -1)[:, lit], segment.reshape(RENDERS, -1)[:, lit])
    assert same, f"max |t| = {np.abs(t).max():.2f}"
    assert abs(atomic.mean() / segment.mean() - 1) < 0.03


def relative_spread(images):
    """Median over lit pixels of the per-pixel standard deviation over renders / mean."""
    mean = images.mean(axis=0)
    lit = mean > 0.05 * mean.max()
    return float(np.median(images.std(axis=0, ddof=1)[lit] / mean[lit]))


@pytest.mark.slow
def test_atomic_lightcuts_agree_with_segment_lightcuts_and_are_barely_noisier():
    """Deterministic lightcuts, one cut per camera path (ALC) against one per chord (LC), the
    same VRLs: per-pixel Welch tests, and a per-pixel relative spread at most 1.5× LC's
    (measured 1.08× on the 32² tank; ALC's image correlates with LC's at NCC 0.9998)."""
    scene = mi.load_dict(scenes.laser(**ATOMIC_LASER))
    props = dict(LC, vrl_count=2000)
    segment, _ = green_renders(scene, vrl(**props, query="segment"))
    atomic, record = green_renders(scene, vrl(**props, query="atomic"))
    assert record["queries"] == 16 * 16
    lit = segment.mean(axis=0).ravel() > 0
    same, t = agree(atomic.reshape(RENDERS, -1)[:, lit], segment.reshape(RENDERS, -1)[:, lit])
    assert same, f"max |t| = {np.abs(t).max():.2f}"
    assert relative_spread(atomic) <= 1.5 * relative_spread(segment), (relative_spread(atomic),
                                                                       relative_spread(segment))


@pytest.mark.slow
def test_stochastic_atomic_lightcuts_are_unbiased():
    """SALC (one random descent per cut node of the path's polyline query, each leaf on a chord
    it picks) against brute-force segment queries, the same VRLs: Welch tests of the image
    quadrants' means, K = 8 renders (16 spp each: the estimator is noisy per pixel)."""
    scene = mi.load_dict(scenes.laser(**ATOMIC_LASER))
    props = dict(LC, vrl_count=500)
    brute, _ = green_renders(scene, vrl(**dict(props, lightcut="none"), query="segment"), spp=4)
    stochastic, record = green_renders(scene, vrl(**dict(props, lightcut="stochastic", max_leaves=4),
                                                  query="atomic"), spp=16)
    assert record["mean_cut_size"] <= 4 and record["queries"] == 16 * 16 * 16
    same, t = agree(quadrant_means(stochastic), quadrant_means(brute))
    assert same, t
