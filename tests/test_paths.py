"""Rays marched without scattering (nlvrl.media.paths): TIR counts and curved paths
against the layered medium's invariant n·cos(angle to the layers)."""
import numpy as np

import nlvrl  # noqa: F401  (variant and plugins first)
import drjit as dr
import mitsuba as mi

from nlvrl import scenes
from nlvrl.media.paths import count_tir, trace_paths


def test_count_tir_and_trace_paths_follow_the_layered_invariant():
    scene = mi.load_dict(scenes.mirage(resolution=(8, 8), spp=1))
    n0 = 1.015  # index at y = 0 (1.03 bottom to 1.0 top over y = ±250)
    angles = np.radians([1.0, 2.0, 20.0, 40.0])  # turning (TIR) iff n0·cos(angle) > 1.0 (top)
    # From x = −450 the low rays turn (x ≈ 150 at 2°) before leaving the box at x = 500.
    origins = mi.Point3f(np.full(4, -450.0), np.zeros(4), np.zeros(4))
    directions = mi.Vector3f(np.cos(angles), np.sin(angles), np.zeros(4))
    inside = dr.full(mi.Bool, True, 4)
    tir = count_tir(scene, origins, directions, inside)
    assert list(tir > 0) == list(n0 * np.cos(angles) > 1.0)
    paths = trace_paths(scene, origins, directions, inside=True, max_vertices=8192)
    top = np.nanmax(paths[:2, :, 1], axis=1)
    # Turning height where n(y) = n0·cos(angle), n(y) = 1.015 − 0.03·y/500, to two layers (500/2400).
    expected = (n0 - n0 * np.cos(angles[:2])) / 0.03 * 500
    assert np.allclose(top, expected, atol=2 * 500 / 2400), (top, expected)
    assert np.all(np.nanmax(paths[2:, :, 1], axis=1) > 250)  # the steep rays leave through the top
