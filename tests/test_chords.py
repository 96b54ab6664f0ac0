"""Adaptive chords (``nlvrl.media.chords``) against the marcher's exact pieces and the exact parabola.

Every test marches rays, feeds the events to :func:`chords.advance` in the
same callback, and records each in-medium piece (with the number of the
chord it joined) and each closed chord. The oracles are numpy geometry: the
distance of every piece end to its chord's segment, sums of lengths, the
analytic parabola of a linear n² field.
"""
import dataclasses
import math

import numpy as np
import pytest

from recording import box_scene, random_directions, vectors
from test_marcher import GRADIENT_N2, parabola_distance

import nlvrl  # noqa: F401
import drjit as dr
import mitsuba as mi

from nlvrl import scenes
from nlvrl.media import chords, marcher
from nlvrl.media.nonlinear import scene_medium

MAX_PIECES = 1200
MAX_CHORDS = 400


@dataclasses.dataclass
class _Trace:
    chords: chords.ChordState
    closed: mi.UInt32       # chords closed so far
    pieces: mi.UInt32       # in-medium pieces recorded so far
    tir_unclosed: mi.UInt32  # TIR events after which the chord stayed open


def trace_chords(scene, origins, directions, tolerance, inside=True, stop_at=(marcher.PASS,)):
    """March rays (no scattering) and record pieces and chords, as numpy arrays per ray."""
    medium = scene_medium(scene)
    o, d = vectors(origins, mi.Point3f), vectors(directions)
    n = dr.width(o)
    lane = dr.arange(mi.UInt32, n)
    piece_buffers = {k: dr.zeros(mi.Float, n * MAX_PIECES * 3) for k in ("start", "end")}
    piece_chord = dr.zeros(mi.UInt32, n * MAX_PIECES)
    piece_length = dr.zeros(mi.Float, n * MAX_PIECES)
    piece_depth = dr.zeros(mi.Float, n * MAX_PIECES)
    chord_buffers = {k: dr.zeros(mi.Float, n * MAX_CHORDS * 3) for k in ("origin", "direction")}
    chord_length = dr.zeros(mi.Float, n * MAX_CHORDS)
    chord_depth = dr.zeros(mi.Float, n * MAX_CHORDS)

    def store_chord(state, chord):
        slot = lane * MAX_CHORDS + state.closed
        ok = chord.valid & (state.closed < MAX_CHORDS)
        for a in range(3):
            dr.scatter(chord_buffers["origin"], chord.origin[a], slot * 3 + a, ok)
            dr.scatter(chord_buffers["direction"], chord.direction[a], slot * 3 + a, ok)
        dr.scatter(chord_length, chord.length, slot, ok)
        dr.scatter(chord_depth, chord.optical_depth, slot, ok)
        state.closed += mi.UInt32(chord.valid)

    def on_event(event, state, sampler):
        state.chords, before, at, _ = chords.advance(state.chords, event, tolerance)
        store_chord(state, before)
        in_medium = event.inside & dr.isfinite(event.length)
        slot = lane * MAX_PIECES + state.pieces
        ok = in_medium & (state.pieces < MAX_PIECES)
        end = event.origin + event.direction * dr.select(in_medium, event.length, 0.0)
        for a in range(3):
            dr.scatter(piece_buffers["start"], event.origin[a], slot * 3 + a, ok)
            dr.scatter(piece_buffers["end"], end[a], slot * 3 + a, ok)
        dr.scatter(piece_chord, state.closed, slot, ok)
        dr.scatter(piece_length, event.length, slot, ok)
        dr.scatter(piece_depth, event.optical_depth, slot, ok)
        state.pieces += mi.UInt32(in_medium)
        store_chord(state, at)
        state.tir_unclosed += mi.UInt32(event.reflects & ~at.valid)
        keep = (state.pieces < MAX_PIECES)
        for kind in stop_at:
            keep &= event.kind != kind
        return state, event.direction, keep

    sampler = mi.load_dict({"type": "independent"})
    sampler.seed(0, n)
    state = _Trace(chords.ChordState.empty(n), dr.zeros(mi.UInt32, n), dr.zeros(mi.UInt32, n),
                   dr.zeros(mi.UInt32, n))
    state, _ = marcher.march(scene, medium, o, d, dr.full(mi.Bool, inside, n), sampler, on_event, state,
                             sample_scattering=False, report_faces=True)
    dr.eval(state, piece_buffers, piece_chord, chord_buffers, chord_length)
    pieces = np.array(state.pieces)
    assert pieces.max() < MAX_PIECES, "a path outgrew the recording"
    return dict(
        pieces=pieces, closed=np.array(state.closed), tir_unclosed=np.array(state.tir_unclosed),
        start=np.array(piece_buffers["start"]).reshape(n, MAX_PIECES, 3),
        end=np.array(piece_buffers["end"]).reshape(n, MAX_PIECES, 3),
        piece_chord=np.array(piece_chord).reshape(n, MAX_PIECES),
        piece_length=np.array(piece_length).reshape(n, MAX_PIECES),
        piece_depth=np.array(piece_depth).reshape(n, MAX_PIECES),
        origin=np.array(chord_buffers["origin"]).reshape(n, MAX_CHORDS, 3),
        direction=np.array(chord_buffers["direction"]).reshape(n, MAX_CHORDS, 3),
        length=np.array(chord_length).reshape(n, MAX_CHORDS),
        depth=np.array(chord_depth).reshape(n, MAX_CHORDS))


def segment_distance(points, origin, end):
    """Distance from points [m, 3] to the segment origin → end."""
    axis = end - origin
    t = np.clip((points - origin) @ axis / max(axis @ axis, 1e-300), 0.0, 1.0)
    return np.linalg.norm(points - (origin + t[:, None] * axis), axis=1)


def check_tube(trace, tolerance_of, slack=0.0):
    """Every piece end lies within the tolerance of its chord's segment; returns the worst
    distance / tolerance and the chords per ray."""
    worst = 0.0
    for ray in range(len(trace["pieces"])):
        k = trace["pieces"][ray]
        owners = trace["piece_chord"][ray, :k]
        assert np.all(owners < trace["closed"][ray]), "a piece joined a chord that never closed"
        for chord in np.unique(owners):
            mine = owners == chord
            origin = trace["origin"][ray, chord].astype(np.float64)
            vertices = np.concatenate([trace["start"][ray, :k][mine], trace["end"][ray, :k][mine]]).astype(np.float64)
            end = trace["end"][ray, :k][mine][-1].astype(np.float64)
            np.testing.assert_allclose(origin, trace["start"][ray, :k][mine][0], atol=1e-5)
            distance = segment_distance(vertices, origin, end)
            worst = max(worst, float(np.max(distance / (tolerance_of(vertices) + slack))))
    return worst


def constant_tolerance(value):
    return (lambda vertex, path_distance: dr.full(mi.Float, value, dr.width(vertex))), \
        (lambda points: np.full(len(points), value))


LAYERED = {"sigma_t": 0.5, "albedo": 0.5, "ior_bottom": 1.0, "ior_top": 1.5, "ior_res": 200, "ior_axis": "y"}


@pytest.mark.parametrize("value", [1e-3, 1e-2])
def test_chords_stay_within_their_tolerance_of_the_pieces(value):
    """Layered index 1.0 → 1.5: strongly bent paths, some turned back by TIR."""
    rng = np.random.default_rng(3)
    scene = box_scene(LAYERED)
    origins = rng.uniform(-0.5, 0.5, (96, 3))
    directions = random_directions(rng, 96)
    tolerance, tolerance_of = constant_tolerance(value)
    trace = trace_chords(scene, origins, directions, tolerance)
    worst = check_tube(trace, tolerance_of, slack=2e-6)  # float32 positions of a unit box
    assert worst <= 1.0, worst
    # The tolerance is used, not just respected: far fewer chords than pieces.
    assert trace["closed"].sum() < 0.5 * trace["pieces"].sum(), (trace["closed"].sum(), trace["pieces"].sum())


def test_chords_keep_the_arc_length_and_optical_depth_of_their_pieces():
    rng = np.random.default_rng(4)
    scene = box_scene(LAYERED)
    tolerance, _ = constant_tolerance(1e-2)
    trace = trace_chords(scene, rng.uniform(-0.5, 0.5, (64, 3)), random_directions(rng, 64), tolerance)
    σt = LAYERED["sigma_t"]
    for ray in range(64):
        k = trace["pieces"][ray]
        owners = trace["piece_chord"][ray, :k]
        for chord in range(trace["closed"][ray]):
            mine = owners == chord
            lengths = trace["piece_length"][ray, :k][mine].astype(np.float64)
            np.testing.assert_allclose(trace["length"][ray, chord], lengths.sum(), rtol=1e-5, atol=1e-6)
            first_depth = trace["piece_depth"][ray, :k][mine][0]
            np.testing.assert_allclose(trace["depth"][ray, chord], first_depth, rtol=1e-6, atol=1e-7)
            # The next chord starts at the optical depth this one ends with.
            if chord + 1 < trace["closed"][ray]:
                np.testing.assert_allclose(trace["depth"][ray, chord + 1], first_depth + σt * lengths.sum(),
                                           rtol=1e-4, atol=1e-6)


def test_total_internal_reflection_always_ends_a_chord():
    """Rays launched upwards at grazing angles in 1.5 → 1.0 all turn back (TIR at
    some face); a generous tolerance would otherwise let a chord span the turn."""
    scene = box_scene({**LAYERED, "ior_bottom": 1.5, "ior_top": 1.0}, (-4, -1, -4), (4, 1, 4))
    rng = np.random.default_rng(5)
    count = 64
    elevation = rng.uniform(0.05, 0.3, count)  # radians above the layers
    azimuth = rng.uniform(0, 2 * np.pi, count)
    directions = np.stack([np.cos(elevation) * np.cos(azimuth), np.sin(elevation),
                           np.cos(elevation) * np.sin(azimuth)], axis=1)
    origins = np.column_stack([np.zeros(count), np.full(count, -0.9), np.zeros(count)])
    tolerance, tolerance_of = constant_tolerance(0.2)
    trace = trace_chords(scene, origins, directions, tolerance)
    assert trace["tir_unclosed"].sum() == 0
    # Every path turned back: its pieces go up, then down, and no chord holds both.
    for ray in range(count):
        k = trace["pieces"][ray]
        rising = (trace["end"][ray, :k, 1] - trace["start"][ray, :k, 1]) > 0
        assert rising[0] and not rising.all(), "the test ray did not turn back"
        owners = trace["piece_chord"][ray, :k]
        for chord in np.unique(owners):
            assert len(set(rising[owners == chord])) == 1, f"ray {ray}: chord {chord} spans the reflection"


def test_a_constant_index_path_is_exactly_one_chord():
    rng = np.random.default_rng(6)
    scene = box_scene({"sigma_t": 0.5, "albedo": 0.5, "ior": 1.3})
    origins = rng.uniform(-0.5, 0.5, (64, 3))
    directions = random_directions(rng, 64)
    tolerance, _ = constant_tolerance(1e-9)
    trace = trace_chords(scene, origins, directions, tolerance)
    assert np.all(trace["closed"] == 1)
    with np.errstate(divide="ignore"):
        exit_distance = np.where(directions > 0, (1 - origins) / directions, (-1 - origins) / directions).min(1)
    np.testing.assert_allclose(trace["length"][:, 0], exit_distance, rtol=1e-5)
    np.testing.assert_allclose(trace["direction"][:, 0], directions, atol=1e-6)


def test_a_straight_run_across_faces_is_one_chord_even_at_zero_tolerance():
    scene = box_scene(LAYERED)
    origins = np.array([[0.1, -0.95, 0.2], [-0.3, 0.9, 0.0]])
    directions = np.array([[0.0, 1.0, 0.0], [0.0, -1.0, 0.0]])
    tolerance, _ = constant_tolerance(0.0)
    trace = trace_chords(scene, origins, directions, tolerance)
    assert trace["pieces"].min() > 100 and np.all(trace["closed"] == 1)


def test_chords_of_a_linear_n2_field_follow_the_exact_parabola():
    """The smooth field's RK4 nodes lie on the exact parabola; chords built on
    them stay within the tolerance of it (plus the RK4 chord error, step²κ/8)."""
    half, step, value = 40.0, 0.5, 0.02
    scene = box_scene({"sigma_t": 0.0, "ior_type": "smooth", "ior_n0": 1.0, "ior_origin": [0, 0, 0],
                       "ior_gradient_n2": GRADIENT_N2.tolist(), "ior_step": step},
                      (-half, -half, -half), (half, half, half))
    rng = np.random.default_rng(8)
    origins = rng.uniform(-5, 5, (24, 3))
    directions = random_directions(rng, 24)
    tolerance, _ = constant_tolerance(value)
    trace = trace_chords(scene, origins, directions, tolerance, stop_at=(marcher.PASS,))
    pieces_per_chord = trace["pieces"].sum() / trace["closed"].sum()
    assert pieces_per_chord > 4, pieces_per_chord
    worst = 0.0
    for ray in range(24):
        x0 = origins[ray]
        v0 = math.sqrt(1.0 + x0 @ GRADIENT_N2) * directions[ray]
        k = trace["pieces"][ray]
        owners = trace["piece_chord"][ray, :k]
        starts = trace["start"][ray, :k].astype(np.float64)
        tau_nodes = np.concatenate([[0.0], np.cumsum(step / np.sqrt(1.0 + starts @ GRADIENT_N2))])
        for chord in np.unique(owners):
            mine = np.flatnonzero(owners == chord)
            origin = trace["origin"][ray, chord].astype(np.float64)
            end = trace["end"][ray, mine[-1]].astype(np.float64)
            fractions = np.linspace(0, 1, 9)
            points = origin + fractions[:, None] * (end - origin)
            tau_guess = tau_nodes[mine[0]] + fractions * (tau_nodes[mine[-1] + 1] - tau_nodes[mine[0]])
            worst = max(worst, parabola_distance(points, x0, v0, GRADIENT_N2, tau_guess).max())
    curvature = np.linalg.norm(GRADIENT_N2) / 2
    assert worst <= value + step ** 2 * curvature / 8 + 1e-4, worst


def test_a_footprint_tolerance_grows_with_the_distance_from_the_camera():
    """The laser tank seen by its camera: chords near the camera are shorter, and
    every piece end lies within a quarter pixel footprint of its chord."""
    scene = mi.load_dict(scenes.laser(resolution=(64, 64)))
    sensor = scene.sensors()[0]
    spatial, angular, eye = chords.pixel_footprint(sensor)
    # Four horizontal pixel widths at the centre give 2 tan(fov/2)/width, up to the corner's shrinking.
    centre = 2 * math.tan(math.radians(39.0 / 2)) / 64
    assert 0.8 * centre < angular <= centre * 1.0001 and spatial < 1e-3
    tolerance = chords.FootprintTolerance.around(sensor, 0.25)
    rng = np.random.default_rng(9)
    origins = rng.uniform([-350, -140, -350], [350, 140, 350], (48, 3))
    directions = random_directions(rng, 48)
    trace = trace_chords(scene, origins, directions, tolerance)

    def tolerance_of(points):
        return 0.25 * (spatial + angular * np.linalg.norm(points - np.array(eye), axis=1))
    assert check_tube(trace, tolerance_of, slack=1e-3) <= 1.0
    assert trace["closed"].sum() < 0.1 * trace["pieces"].sum()


def test_cap_intersection_lies_in_both_caps():
    """Brute force: random directions in the returned cap lie in both input caps."""
    rng = np.random.default_rng(10)
    count = 2000
    axis_a = random_directions(rng, count)
    radius_a = rng.uniform(0.001, 0.5, count)
    # b's axis inside a (the only case the chord builder asks for).
    tilt = random_directions(rng, count)
    tilt -= (tilt * axis_a).sum(1)[:, None] * axis_a
    tilt /= np.linalg.norm(tilt, axis=1)[:, None]
    angle = rng.uniform(0, 1, count) * radius_a
    axis_b = axis_a * np.cos(angle)[:, None] + tilt * np.sin(angle)[:, None]
    radius_b = rng.uniform(0.001, 0.5, count)
    axis, radius = chords._intersect_caps(vectors(axis_a), mi.Float(radius_a), vectors(axis_b), mi.Float(radius_b))
    axis, radius = np.array(axis).T, np.array(radius)
    for _ in range(8):
        sample = random_directions(rng, count)
        sample -= (sample * axis).sum(1)[:, None] * axis
        sample /= np.linalg.norm(sample, axis=1)[:, None]
        spread = radius * np.sqrt(rng.uniform(0, 1, count))
        point = axis * np.cos(spread)[:, None] + sample * np.sin(spread)[:, None]
        for centre, r in ((axis_a, radius_a), (axis_b, radius_b)):
            assert np.all(np.arccos(np.clip((point * centre).sum(1), -1, 1)) <= r + 2e-4)
    # Not trivially small: the lens cap is the largest inscribed one.
    θ = np.arccos(np.clip((axis_a * axis_b).sum(1), -1, 1))
    expected = np.minimum(np.minimum(radius_a, radius_b), 0.5 * (radius_a + radius_b - θ))
    np.testing.assert_allclose(radius, expected, atol=2e-4)


@pytest.mark.parametrize("plugin", ["nlvrl_vpm", "nlvrl_vrl"])
@pytest.mark.parametrize("value", [0.0, -1.0, float("nan"), 1e6])
def test_bad_chord_tolerance_is_refused(plugin, value):
    with pytest.raises((ValueError, RuntimeError), match="chord_tolerance"):
        mi.load_dict({"type": plugin, "chord_tolerance": value})
