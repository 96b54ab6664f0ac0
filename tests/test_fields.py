"""Index fields against brute force: layered runs, the 3-D DDA, grids that
are layered profiles, one step per run of equal index, and the analytic helpers."""
import numpy as np
import pytest

from recording import FACE, PASS, box_scene, random_directions, record, vectors

import nlvrl  # noqa: F401
import drjit as dr
import mitsuba as mi

from nlvrl.media.fields import GridField, LayeredField, SmoothField, gladstone_dale_index


def run_profile(rng, size, choices=(1.0, 1.1, 1.3, 1.6), max_run=6):
    """A 1-D profile made of runs of equal index (lengths 1..max_run)."""
    values = []
    while len(values) < size:
        values += [rng.choice(choices)] * int(rng.integers(1, max_run + 1))
    return np.array(values[:size])


def snell(d, axis, n1, n2):
    """Direction after a face with normal ``axis`` (numpy, float64), and the TIR flag."""
    d = np.asarray(d, np.float64)
    eta = n1 / n2
    tangential_sq = eta**2 * (1 - d[:, axis] ** 2)
    tir = tangential_sq > 1
    out = d * eta[:, None]
    out[:, axis] = np.sign(d[:, axis]) * np.sqrt(np.maximum(1 - tangential_sq, 0))
    out[tir] = d[tir]
    out[tir, axis] = -d[tir, axis]
    return out / np.linalg.norm(out, axis=1)[:, None], tir


def assert_directions_close(actual, expected, axis):
    """Tangential components to 2e-6; the normal one to float precision of
    sqrt(1 − t²), whose error grows as 1/|normal component| at grazing angles."""
    actual, expected = np.atleast_2d(actual), np.atleast_2d(expected)
    tangential = [a for a in range(3) if a != axis]
    np.testing.assert_allclose(actual[:, tangential], expected[:, tangential], atol=2e-6)
    tolerance = 2e-6 + 3e-7 / np.maximum(np.abs(expected[:, axis]), 1e-3)
    assert np.all(np.abs(actual[:, axis] - expected[:, axis]) <= tolerance)


def numpy_of(vector):
    return np.stack([np.array(vector[a]) for a in range(3)], axis=1)


def test_layered_piece_skips_runs_and_refracts_like_snell():
    rng = np.random.default_rng(20)
    values = run_profile(rng, 60)
    lo, hi = np.array([-1.0, -3.0, -1.0]), np.array([1.0, 3.0, 1.0])
    field = LayeredField(values, lo, hi, axis="y")
    count = 4096
    cell_size = 6.0 / 60
    cells = rng.integers(0, 60, count)
    points = np.column_stack([rng.uniform(-1, 1, count), lo[1] + (cells + rng.uniform(0.01, 0.99, count)) * cell_size,
                              rng.uniform(-1, 1, count)])
    directions = random_directions(rng, count)
    cell = mi.Vector3i(0, mi.Int32(cells.astype(np.int32)), 0)
    piece = field.piece(vectors(points, mi.Point3f), vectors(directions), cell)

    # Oracle: walk cell by cell to the first change of index.
    up = directions[:, 1] > 0
    step = np.where(up, 1, -1)
    beyond = cells.copy()
    while True:
        nxt = beyond + step
        moving = (nxt >= 0) & (nxt < 60)
        moving[moving] &= values[nxt[moving]] == values[cells[moving]]
        if not moving.any():
            break
        beyond[moving] = nxt[moving]
    beyond += step  # the first cell with another index (or outside)
    has_face = (beyond >= 0) & (beyond < 60)
    face_y = lo[1] + np.where(up, beyond, beyond + 1) * cell_size
    length = np.where(has_face, (face_y - points[:, 1]) / directions[:, 1], np.inf)
    n2 = values[np.clip(beyond, 0, 59)]
    new_d, tir = snell(directions, 1, values[cells], np.where(has_face, n2, values[cells]))

    np.testing.assert_array_equal(np.isfinite(np.array(piece.length)), has_face)
    np.testing.assert_allclose(np.array(piece.length)[has_face], length[has_face], rtol=1e-5, atol=1e-5)
    clear = np.abs(values[cells] ** 2 * (1 - directions[:, 1] ** 2) / n2**2 - 1) > 1e-5
    np.testing.assert_array_equal(np.array(piece.total_internal_reflection)[clear], (tir & has_face)[clear])
    assert_directions_close(numpy_of(piece.next_direction)[clear & has_face], new_d[clear & has_face], 1)
    next_y = np.array(piece.next_cell[1])
    np.testing.assert_array_equal(next_y[clear], np.where(has_face & ~tir, beyond, cells)[clear])
    np.testing.assert_array_equal(np.array(piece.ior), values[cells].astype(np.float32))


def test_layered_locate_breaks_ties_on_faces_towards_the_direction():
    field = LayeredField([1.0, 1.1, 1.2, 1.3], [0, 0, 0], [1, 4, 1])
    on_faces = mi.Point3f(0.5, mi.Float([1.0, 1.0, 2.0, 2.0, 0.0, 4.0]), 0.5)
    going = mi.Vector3f(0, mi.Float([1, -1, 1, -1, -1, 1]), 0)
    np.testing.assert_array_equal(np.array(field.locate(on_faces, going)[1]), [1, 0, 2, 1, 0, 3])


def brute_force_grid_piece(values, lo, cell_size, point, direction, cell):
    """The first face along a straight ray where the grid's index changes (numpy, one ray)."""
    res = np.array(values.shape[::-1])
    crossings = []
    for a in range(3):
        if direction[a] == 0:
            continue
        planes = lo[a] + np.arange(res[a] + 1) * cell_size[a]
        t = (planes - point[a]) / direction[a]
        for plane_index, t_plane in enumerate(t):
            ahead = plane_index > cell[a] if direction[a] > 0 else plane_index <= cell[a]
            if ahead:
                crossings.append((t_plane, a))
    crossings.sort()
    current = np.array(cell)
    n_here = values[cell[2], cell[1], cell[0]]
    for t_plane, a in crossings:
        nxt = current.copy()
        nxt[a] += 1 if direction[a] > 0 else -1
        if nxt[a] < 0 or nxt[a] >= res[a]:
            return np.inf, None, None
        if values[nxt[2], nxt[1], nxt[0]] != n_here:
            return t_plane, a, nxt
        current = nxt
    return np.inf, None, None


def test_grid_dda_matches_a_brute_force_cell_walk():
    rng = np.random.default_rng(21)
    shape = (7, 9, 8)  # [z, y, x]
    blocks = rng.choice([1.0, 1.2, 1.5], size=(4, 5, 4))
    values = np.kron(blocks, np.ones((2, 2, 2)))[:shape[0], :shape[1], :shape[2]]  # runs of 2 cells
    lo, hi = np.array([-1.0, -2.0, -0.5]), np.array([1.0, 2.5, 1.5])
    field = GridField(values, lo, hi)
    cell_size = (hi - lo) / np.array(shape[::-1])
    count = 1500
    cells = np.column_stack([rng.integers(0, shape[2], count), rng.integers(0, shape[1], count),
                             rng.integers(0, shape[0], count)])
    points = lo + (cells + rng.uniform(0.02, 0.98, (count, 3))) * cell_size
    directions = random_directions(rng, count)
    piece = field.piece(vectors(points, mi.Point3f), vectors(directions),
                        mi.Vector3i(*[mi.Int32(cells[:, a].astype(np.int32)) for a in range(3)]))
    length, next_cell = np.array(piece.length), numpy_of(piece.next_cell)
    tir, new_d = np.array(piece.total_internal_reflection), numpy_of(piece.next_direction)
    faces = 0
    for i in range(count):
        t, axis, beyond = brute_force_grid_piece(values, lo, cell_size, points[i], directions[i], cells[i])
        if not np.isfinite(t):
            assert not np.isfinite(length[i])
            continue
        faces += 1
        np.testing.assert_allclose(length[i], t, rtol=1e-5, atol=1e-5)
        n1 = values[cells[i][2], cells[i][1], cells[i][0]]
        n2 = values[beyond[2], beyond[1], beyond[0]]
        expect_d, expect_tir = snell(directions[i:i + 1], axis, np.array([n1]), np.array([n2]))
        if abs((n1 / n2) ** 2 * (1 - directions[i, axis] ** 2) - 1) < 1e-5:
            continue
        assert tir[i] == expect_tir[0]
        assert_directions_close(new_d[i], expect_d[0], axis)
        # The cell after the face: the one beyond (refraction), or the last of the run (TIR).
        last_of_run = beyond.copy()
        last_of_run[axis] -= 1 if directions[i, axis] > 0 else -1
        np.testing.assert_array_equal(next_cell[i], last_of_run if expect_tir[0] else beyond)
    assert faces > count // 2


def test_a_grid_holding_a_layered_profile_marches_like_the_layered_field():
    rng = np.random.default_rng(22)
    profile = rng.uniform(1.0, 1.4, 30)
    box = ((-2.0, -1.0, -1.5), (2.0, 1.0, 1.5))
    origins = rng.uniform(np.array(box[0]) * 0.95, np.array(box[1]) * 0.95, (512, 3))
    directions = random_directions(rng, 512)
    layered = record(box_scene({"sigma_t": 0.0, "ior_values": profile}, *box), origins, directions, True, 60)
    for shape in ((1, 30, 1), (5, 30, 4)):  # [z, y, x]; a leading 3 would look like a vector to the parser
        grid = np.broadcast_to(profile[None, :, None], shape).copy()
        events = record(box_scene({"sigma_t": 0.0, "ior_grid": grid}, *box), origins, directions, True, 60)
        np.testing.assert_array_equal(events.count, layered.count)
        np.testing.assert_array_equal(events.kind, layered.kind)
        recorded = np.arange(60)[None, :] < layered.count[:, None]
        np.testing.assert_allclose(events.origin[recorded], layered.origin[recorded], atol=2e-4)
        np.testing.assert_allclose(events.direction[recorded], layered.direction[recorded], atol=1e-5)
        np.testing.assert_array_equal(events.ior[recorded], layered.ior[recorded])
    assert np.count_nonzero((layered.kind == FACE) & recorded) > 3000


@pytest.mark.parametrize("kind", ["layered", "grid"])
def test_a_run_of_equal_index_costs_one_piece(kind):
    # 300 layers in three runs: a ray crossing all of them meets exactly two faces.
    profile = np.repeat([1.0, 1.2, 1.0], 100)
    medium = ({"ior_values": profile} if kind == "layered"
              else {"ior_grid": np.broadcast_to(profile[None, :, None], (5, 300, 4)).copy()})
    scene = box_scene({"sigma_t": 0.0, **medium}, (-1, -1, -1), (1, 1, 1))
    rng = np.random.default_rng(23)
    count = 256
    origins = np.column_stack([rng.uniform(-0.3, 0.3, count), np.full(count, -0.999), rng.uniform(-0.3, 0.3, count)])
    directions = np.column_stack([rng.uniform(-0.3, 0.3, count), np.ones(count), rng.uniform(-0.3, 0.3, count)])
    directions /= np.linalg.norm(directions, axis=1)[:, None]
    events = record(scene, origins, directions, True, max_events=10, stop_at=(PASS,))
    np.testing.assert_array_equal(events.count, 3)
    np.testing.assert_array_equal(events.kind[:, :3], np.tile([FACE, FACE, PASS], (count, 1)))
    np.testing.assert_allclose(events.end()[:, :2, 1], np.tile([-1 / 3, 1 / 3], (count, 1)), atol=1e-5)
    np.testing.assert_array_equal(events.pieces, 3)


def test_smooth_grid_of_a_linear_n2_is_the_linear_field():
    gradient, n0 = np.array([0.02, -0.05, 0.01]), 1.2
    lo, hi = np.array([-1.0, -2.0, -1.0]), np.array([3.0, 2.0, 1.0])
    axes = [np.linspace(lo[a], hi[a], count) for a, count in enumerate((5, 6, 4))]
    z, y, x = np.meshgrid(axes[2], axes[1], axes[0], indexing="ij")
    n2_grid = n0**2 + gradient[0] * x + gradient[1] * y + gradient[2] * z
    linear = SmoothField(lo, hi, 0.1, n0=n0, origin=[0, 0, 0], gradient_n2=gradient)
    gridded = SmoothField(lo, hi, 0.1, n2_grid=n2_grid)
    points = vectors(np.random.default_rng(24).uniform(lo, hi, (1000, 3)), mi.Point3f)
    for field in (linear, gridded):
        value, grad = field.n2_and_gradient(points)
        np.testing.assert_allclose(np.array(value), n0**2 + numpy_of(points) @ gradient, rtol=1e-5)
        np.testing.assert_allclose(np.broadcast_to(numpy_of(grad), (1000, 3)), np.broadcast_to(gradient, (1000, 3)), atol=1e-5)


def test_gladstone_dale_index_of_standard_air():
    # ρ = 101325 / (287.05 · 288.15) = 1.2250 kg/m³; n − 1 = 2.26e-4 · ρ.
    n = gladstone_dale_index(288.15, 101325.0)
    assert n == pytest.approx(1.0 + 2.26e-4 * 1.2250, abs=1e-8)
    hot, cold = gladstone_dale_index([320.0, 280.0], 101325.0)
    assert hot < cold  # a hot layer is optically thinner
    for temperature, pressure, name in ((0.0, 1e5, "temperature"), (300.0, -1.0, "pressure"),
                                        (np.nan, 1e5, "temperature")):
        with pytest.raises(ValueError, match=name):
            gladstone_dale_index(temperature, pressure)


@pytest.mark.parametrize("build, name", [
    (lambda: LayeredField([1.0, 0.0, 1.2], [0, 0, 0], [1, 1, 1]), "ior_values"),
    (lambda: LayeredField([1.0, np.nan], [0, 0, 0], [1, 1, 1]), "ior_values"),
    (lambda: LayeredField([], [0, 0, 0], [1, 1, 1]), "ior_values"),
    (lambda: LayeredField([1.0], [0, 0, 0], [1, 1, 1], axis="w"), "ior_axis"),
    (lambda: LayeredField([1.0], [0, 0, 0], [1, 0, 1]), "bbox"),
    (lambda: LayeredField.linear(1.0, 0.9, 0, [0, 0, 0], [1, 1, 1]), "ior_res"),
    (lambda: GridField(np.ones((2, 2)), [0, 0, 0], [1, 1, 1]), "ior_grid"),
    (lambda: GridField(-np.ones((2, 2, 2)), [0, 0, 0], [1, 1, 1]), "ior_grid"),
    (lambda: SmoothField([0, 0, 0], [1, 1, 1], 0.0), "step"),
    (lambda: SmoothField([0, 0, 0], [1, 1, 1], 0.1, gradient_n2=[0, -5, 0]), "gradient_n2"),
    (lambda: SmoothField([0, 0, 0], [1, 1, 1], 0.1, n2_grid=np.ones((2, 2, 1))), "n2_grid"),
])
def test_fields_refuse_bad_input_naming_the_parameter(build, name):
    with pytest.raises(ValueError, match=name):
        build()


def test_layered_index_at_returns_the_value_of_the_cell():
    values = np.linspace(1.0, 1.5, 16)
    field = LayeredField(values, [0, 0, 0], [1, 16, 1])
    points = mi.Point3f(0.5, dr.arange(mi.Float, 16) + 0.5, 0.5)
    np.testing.assert_array_equal(np.array(field.index_at(points)), values.astype(np.float32))
