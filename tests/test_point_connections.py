r"""Point-to-point connections through the index field (:mod:`nlvrl.media.point_connections`)
against closed forms and a brute-force scan.

Scenes: a cube [-1, 1]³ of medium (null boundary, σt 0.5), diagonal D = 2√3.

**Constant index** (n 1.3). The connection is the segment: direction (B − A)/d, arc length
d, transmittance e^{−σt d}, J = d². Newton through the AD march, run on the same field,
must give the same J: that checks the forward-mode tangents and the triple product, not
only the shortcut.

**Linear n²**: n²(x) = a + g·(x − x₀), a = 2 at the bottom face, g = (0, 0, −0.95) (n² from
2 down to 0.1 at the top). In the parameter τ (dτ = ds/n) the ray equation is
x'' = ∇n²/2 = g/2, so rays are parabolas

    x(τ) = A + v τ + g τ²/4,    |v| = n(A),    v = n(A) d₀,

(the marcher's RK4 steps are exact on them; its chords are not, so the field's step is the
smallest allowed, 0.1% of D). *Two-point solutions.* x(τ) = B gives v = Δ/τ − gτ/4
(Δ = B − A), and |v|² = n_A² gives, in u = τ²,

    (|g|²/16) u² − (n_A² + Δ·g/2) u + |Δ|² = 0,    n_A² + Δ·g/2 = (n_A² + n_B²)/2 =: m,

    u± = 8 (m ± √(m² − |g|²|Δ|²/4)) / |g|².

Both roots are positive when real: two rays (the direct one and the lob), one where the
discriminant vanishes (the fold caustic), none beyond it. A ray leaves the box where its
parabola rises above z = 1 and then goes straight, never to return (the box is convex): a
solution counts where max z(τ) over [0, τ] is below 1. Pairs within 0.03 of that limit, or
with τ₊/τ₋ < 1.25 (near the fold, where J → 0 and the chords' error in J grows), are left
out; the rest have 0, 1 or 2 connections, and the count must match.

*Jacobian.* Turning d₀ by small angles α₁, α₂ along unit e₁, e₂ ⊥ d₀ moves the point at
fixed τ by n_A τ (α₁e₁ + α₂e₂); the point where the turned ray passes nearest B differs from
it along the ray, which the triple product with the arrival direction t_B drops, so

    J = dA⊥(B)/dΩ(A) = n_A² τ² |(e₁ × e₂)·t_B| = n_A² τ² |d₀ · t_B|,
    t_B = (v + gτ/2)/|v + gτ/2|,

which is d² at g = 0 (τ = d/n). Endpoints must lie within 1e-5 D of B (the default
``connection_tolerance``), directions within 1e-3 rad, J within 1e-3 relative. Power: d²
(the straight weight) differs from J by more than 1e-3 in most pairs, and the lobs exist.

**Layered**: 40 layers along z, n = 1 + 0.2 (1 − e^{−(z+1)/0.4}) (a mirage: the index falls
toward the floor). Every ray from A to B lies in the plane through A, B and the axis, at a
launch angle θ to the axis toward B's side. The brute force marches 1e5 angles per pair
(its own callback on :func:`nlvrl.media.marcher.march`), takes the signed in-plane miss
f(θ), and counts its sign changes where f is continuous (|Δf| < 0.01 D: not a jump between
branches); each root's θ must match one connection within 1e-3 rad and the counts agree.
The field is invariant under rotations about the vertical line through A, and rotating the
launch direction by δφ about it turns the ray rigidly: B moves ρ_B δφ out of the plane
(ρ_B its distance from that line) while dΩ = sin θ dθ dφ, so

    J = |df/dθ| ρ_B / sin θ,

with df/dθ from a linear fit of f over ±10 brute-force samples: the connections' J must
agree within 1e-2 relative (d², the straight weight, is further off in most of them).

**Miss rate** (:func:`~nlvrl.media.point_connections.miss_rate`): points reached from A by
rays in uniform directions, solved for; printed, and held below 5% (smooth) and 2%
(layered). Power: a coarse layered scan (256 angles) without its refinement beside jumps
(the box's side walls cut the layers, ``docs/design.md`` §15) loses roots, and the measure
must see at least 4 more of them.
"""
import dataclasses
import math

import numpy as np
import pytest

import nlvrl  # noqa: F401  (variant and LLVM set-up before mitsuba)
import drjit as dr
import mitsuba as mi

from nlvrl.media import marcher, point_connections
from nlvrl.media.nonlinear import scene_medium
from nlvrl.media.point_connections import PointConnections, miss_rate, read_settings

DIAGONAL = 2.0 * math.sqrt(3.0)
SIGMA_T = 0.5
N2_BOTTOM, SLOPE = 2.0, 0.95            # n² = 2 − 0.95 (z + 1)
GRADIENT = np.array([0.0, 0.0, -SLOPE])
ORIGIN = np.array([-1.0, -1.0, -1.0])
LAYERS = 40
EDGES = np.linspace(-1.0, 1.0, LAYERS + 1)
LAYER_INDEX = 1.0 + 0.2 * (1.0 - np.exp(-(0.5 * (EDGES[1:] + EDGES[:-1]) + 1.0) / 0.4))


def cube_scene(**field):
    return mi.load_dict({"type": "scene",
                         "fog": {"type": "nlvrl_nonlinear", "sigma_t": SIGMA_T, "bbox_min": [-1, -1, -1],
                                 "bbox_max": [1, 1, 1], **field},
                         "box": {"type": "cube", "bsdf": {"type": "null"}, "interior": {"type": "ref", "id": "fog"}}})


@pytest.fixture(scope="module")
def linear_scene():
    """One scene per field for the file: its kernels compile once (docs/design.md §12)."""
    return cube_scene(ior_type="smooth", ior_n0=math.sqrt(N2_BOTTOM), ior_gradient_n2=GRADIENT.tolist(),
                      ior_step=0.001 * DIAGONAL * 1.01)


@pytest.fixture(scope="module")
def layered_scene():
    return cube_scene(ior_type="layered", ior_axis="z", ior_values=mi.TensorXf(LAYER_INDEX.astype(np.float32)))


def points(array):
    """(3, n) float64 -> Point3f."""
    return mi.Point3f(*(mi.Float(np.ascontiguousarray(row, np.float32)) for row in array))


def columns(value):
    """A Dr.Jit 3-vector as a (3, n) numpy array."""
    return np.array([np.asarray(value[a].numpy(), np.float64) for a in range(3)])


# ---------------------------------------------------------------------------
# Constant index
# ---------------------------------------------------------------------------

def test_constant_index_is_the_straight_segment():
    scene = cube_scene(ior_type="constant", ior=1.3)
    connections = PointConnections(scene, scene_medium(scene))
    rng = np.random.default_rng(11)
    A, B = rng.uniform(-0.9, 0.9, (3, 32)), rng.uniform(-0.9, 0.9, (3, 32))
    A32, B32 = A.astype(np.float32).astype(np.float64), B.astype(np.float32).astype(np.float64)
    d = np.linalg.norm(B32 - A32, axis=0)
    found = connections.connect(points(A), points(B), True)
    assert connections.record["method"] == "straight"
    assert np.all(found.count.numpy() == 1)
    assert np.all(found.pair.numpy() == np.arange(32))
    np.testing.assert_allclose(columns(found.direction), (B32 - A32) / d, atol=1e-6)
    np.testing.assert_allclose(found.jacobian.numpy(), d * d, rtol=1e-5)
    np.testing.assert_allclose(found.arc_length.numpy(), d, rtol=1e-5)
    np.testing.assert_allclose(found.transmittance.numpy(), np.exp(-SIGMA_T * d), rtol=1e-4)

    # The general solver, through the differentiated march, on the same field.
    pairs = 8
    A8, B8 = points(A[:, :pairs]), points(B[:, :pairs])
    active = dr.full(mi.Bool, True, pairs)
    newton = connections._newton(A8, B8, active, active, pairs)
    kept = newton.found.numpy()
    assert np.all(newton.count.numpy() == 1)
    pair = newton.pair.numpy()[kept]
    np.testing.assert_array_equal(np.sort(pair), np.arange(pairs))
    np.testing.assert_allclose(newton.jacobian.numpy()[kept], d[pair] ** 2, rtol=1e-5)
    np.testing.assert_allclose(columns(newton.direction)[:, kept], ((B32 - A32) / d)[:, pair], atol=2e-5)
    # Power: the likeliest slip, J in the ray parameter τ = s/n, is (d/n)²: 41% off.
    assert np.min(np.abs((d[pair] / 1.3) ** 2 / newton.jacobian.numpy()[kept] - 1)) > 0.4


# ---------------------------------------------------------------------------
# Linear n²: parabolas in closed form
# ---------------------------------------------------------------------------

def n2_at(x):
    return N2_BOTTOM + (x - ORIGIN) @ GRADIENT


def closed_form(A, B):
    """The parabolas from A to B inside the box: [(τ, v)], and whether the pair is clear of
    the box's top and of the fold (module docstring)."""
    delta = B - A
    m = 0.5 * (n2_at(A) + n2_at(B))
    gg = GRADIENT @ GRADIENT
    disc = m * m - gg * (delta @ delta) / 4.0
    if disc < 0:
        return [], True
    solutions, clear = [], True
    taus = [math.sqrt(8.0 * (m + sign * math.sqrt(disc)) / gg) for sign in (-1.0, 1.0)]
    if taus[1] / taus[0] < 1.25:
        clear = False
    for tau in taus:
        v = delta / tau - GRADIENT * tau / 4.0
        apex = -2.0 * v[2] / GRADIENT[2]
        top = max(A[2], B[2], A[2] + v[2] * apex + GRADIENT[2] * apex * apex / 4.0 if 0 < apex < tau else -np.inf)
        if abs(top - 1.0) < 0.03:
            clear = False
        if top < 1.0:
            solutions.append((tau, v))
    return solutions, clear


def closed_form_jacobian(A, tau, v):
    n_a2 = n2_at(A)
    arrival = v + GRADIENT * tau / 2.0
    arrival /= np.linalg.norm(arrival)
    return n_a2 * tau * tau * abs(v / math.sqrt(n_a2) @ arrival)


def test_linear_n2_every_parabola_found(linear_scene):
    scene = linear_scene
    connections = PointConnections(scene, scene_medium(scene))
    rng = np.random.default_rng(5)
    As, Bs, truth = [], [], []
    while len(As) < 48:
        # float32 ends: the closed form is solved for the points the solver gets.
        A = rng.uniform(-0.9, 0.9, 3).astype(np.float32).astype(np.float64)
        B = rng.uniform(-0.9, 0.9, 3).astype(np.float32).astype(np.float64)
        solutions, clear = closed_form(A, B)
        if clear:
            As.append(A), Bs.append(B), truth.append(solutions)
    A, B = np.array(As).T, np.array(Bs).T
    expected = np.array([len(t) for t in truth])
    assert np.sum(expected == 2) >= 4 and np.sum(expected == 0) >= 2, np.bincount(expected)

    found = connections.connect(points(A), points(B), True)
    count = found.count.numpy()
    np.testing.assert_array_equal(count, expected)
    kept = found.found.numpy()
    pair = found.pair.numpy()[kept]
    direction = columns(found.direction)[:, kept]
    jacobian = found.jacobian.numpy()[kept]
    endpoint = columns(found.endpoint)[:, kept]
    assert np.max(np.linalg.norm(endpoint - B[:, pair], axis=0)) <= 1e-5 * DIAGONAL
    errors, straight_errors, matched = [], [], set()
    for i, p in enumerate(pair):
        n_a = math.sqrt(n2_at(A[:, p]))
        angles = [np.linalg.norm(v / n_a - direction[:, i]) for _, v in truth[p]]
        k = int(np.argmin(angles))
        assert angles[k] < 1e-3, (p, angles)
        assert (p, k) not in matched   # distinct solutions, each once
        matched.add((p, k))
        exact = closed_form_jacobian(A[:, p], *truth[p][k])
        errors.append(jacobian[i] / exact - 1.0)
        straight_errors.append(np.sum((B[:, p] - A[:, p]) ** 2) / exact - 1.0)
    errors, straight_errors = np.abs(errors), np.abs(straight_errors)
    print(f"linear n²: {len(pair)} connections over {len(expected)} pairs ({np.sum(expected == 2)} with two), "
          f"max |J/J_exact − 1| {errors.max():.2e}")
    assert errors.max() < 1e-3
    assert np.mean(straight_errors > 1e-3) > 0.9


def test_smooth_miss_rate(linear_scene):
    scene = linear_scene
    connections = PointConnections(scene, scene_medium(scene))
    rng = np.random.default_rng(8)
    rate = miss_rate(connections, points(rng.uniform(-0.9, 0.9, (3, 8))), True, 16, seed=3)
    print(f"smooth miss rate: {rate}")
    assert rate["pairs"] >= 100
    assert rate["miss_rate"] < 0.05


# ---------------------------------------------------------------------------
# Layered: a brute-force scan of the launch angle
# ---------------------------------------------------------------------------

@dataclasses.dataclass
class Nearest:
    distance: mi.Float
    point: mi.Point3f
    direction: mi.Vector3f


def brute_force_misses(scene, A, B, theta):
    """f(θ) (pairs × angles): the signed in-plane miss of the marched ray at each angle,
    and each pair's side vector and distance from A's vertical line."""
    pairs, count = A.shape[1], theta.size
    axis = np.array([0.0, 0.0, 1.0])
    across = B - A
    across[2] = 0.0
    rho = np.linalg.norm(across, axis=0)
    side = across / rho
    normal = np.cross(axis, side.T).T
    pair = np.repeat(np.arange(pairs), count)
    angles = np.tile(theta, pairs)
    direction = np.cos(angles) * axis[:, None] + np.sin(angles) * side[:, pair]
    target = points(B[:, pair])
    lanes = pairs * count

    def on_event(event, state, sampler):
        length = dr.select(dr.isfinite(event.length), event.length, 10.0)
        t = dr.clip(dr.dot(target - event.origin, event.direction), 0.0, length)
        point = dr.fma(event.direction, t, event.origin)
        distance = dr.norm(point - target)
        nearer = distance < state.distance
        state.distance = dr.select(nearer, distance, state.distance)
        state.point = dr.select(nearer, point, state.point)
        state.direction = dr.select(nearer, event.direction, state.direction)
        return state, event.direction, (event.kind == marcher.FACE) | (event.kind == marcher.PASS)

    sampler = mi.load_dict({"type": "independent"})
    sampler.seed(0, lanes)
    state = Nearest(dr.full(mi.Float, dr.inf, lanes), dr.zeros(mi.Point3f, lanes), dr.zeros(mi.Vector3f, lanes))
    state, _ = marcher.march(scene, scene_medium(scene), points(A[:, pair]), mi.Vector3f(points(direction)),
                             dr.full(mi.Bool, True, lanes), sampler, on_event, state, sample_scattering=False,
                             report_faces=True)
    offset = columns(state.point) - B[:, pair]
    f = np.einsum("ij,ij->j", offset, np.cross(normal[:, pair].T, columns(state.direction).T).T)
    return f.reshape(pairs, count), side, rho


def test_layered_matches_brute_force_scan(layered_scene):
    scene = layered_scene
    connections = PointConnections(scene, scene_medium(scene))
    rng = np.random.default_rng(1)
    pairs = 16
    A = rng.uniform(-0.9, 0.9, (3, pairs))
    B = rng.uniform(-0.9, 0.9, (3, pairs))
    A[2], B[2] = rng.uniform(-0.8, 0.2, pairs), rng.uniform(-0.8, 0.2, pairs)   # where the mirage is
    A, B = A.astype(np.float32).astype(np.float64), B.astype(np.float32).astype(np.float64)
    found = connections.connect(points(A), points(B), True)
    theta = np.linspace(0.0, np.pi, 100_000)
    f, side, rho = brute_force_misses(scene, A, B, theta)
    step = theta[1] - theta[0]
    kept = found.found.numpy()
    pair, direction = found.pair.numpy()[kept], columns(found.direction)[:, kept]
    jacobian = found.jacobian.numpy()[kept]
    solved = np.arctan2(np.einsum("ij,ij->j", direction, side[:, pair]), direction[2])
    counts, fit = np.zeros(pairs, int), []
    for p in range(pairs):
        left, right = f[p, :-1], f[p, 1:]
        changes = np.flatnonzero((np.sign(left) != np.sign(right)) & (np.abs(left - right) < 0.01 * DIAGONAL))
        counts[p] = changes.size
        roots = theta[changes] - left[changes] * step / (right[changes] - left[changes])
        mine = np.flatnonzero(pair == p)
        for root, at in zip(roots, changes):
            nearest = mine[np.argmin(np.abs(solved[mine] - root))] if mine.size else None
            assert nearest is not None and abs(solved[nearest] - root) < 1e-3, (p, roots, solved[mine])
            window = slice(at - 10, at + 12)
            if at >= 10 and at + 12 <= theta.size and np.all(np.abs(np.diff(f[p, window])) < 1e-3 * DIAGONAL):
                slope = np.polyfit(theta[window], f[p, window], 1)[0]
                fit.append((jacobian[nearest], abs(slope) * rho[p] / math.sin(root),
                            np.sum((B[:, p] - A[:, p]) ** 2)))
    np.testing.assert_array_equal(found.count.numpy(), counts)
    assert np.sum(counts >= 2) >= 3, counts   # the mirage's second rays are among them
    fit = np.array(fit)
    relative = np.abs(fit[:, 0] / fit[:, 1] - 1.0)
    print(f"layered: {counts.sum()} connections over {pairs} pairs (counts {np.bincount(counts).tolist()}), "
          f"{len(fit)} Jacobians against the brute force's, max relative error {relative.max():.2e}")
    assert len(fit) >= counts.sum() - 2
    assert relative.max() < 1e-2
    # Power: the straight weight d² is off by more than that in most connections.
    assert np.mean(np.abs(fit[:, 2] / fit[:, 1] - 1.0) > 1e-2) > 0.7


def test_layered_miss_rate(layered_scene, monkeypatch):
    scene = layered_scene
    rng = np.random.default_rng(2)
    starts = points(rng.uniform(-0.9, 0.9, (3, 8)))
    rate = miss_rate(PointConnections(scene, scene_medium(scene)), starts, True, 32, seed=1)
    # Power: a coarse scan (256 angles) without the refinement beside jumps loses roots, and
    # the measure must see them.
    monkeypatch.setattr(point_connections, "REFINED_INTERVALS", 0)
    unrefined = miss_rate(PointConnections(scene, scene_medium(scene), {"connection_scan": 256}), starts, True,
                          32, seed=1)
    print(f"layered miss rate: {rate}; 256 angles without the refinement: {unrefined}")
    assert rate["pairs"] >= 200 and unrefined["pairs"] == rate["pairs"]
    assert rate["miss_rate"] < 0.02
    assert unrefined["missed"] >= rate["missed"] + 4


# ---------------------------------------------------------------------------
# Bad input
# ---------------------------------------------------------------------------

@pytest.mark.parametrize("key, value, allowed", [
    ("connection_tolerance", float("nan"), "(0, 0.01]"),
    ("connection_tolerance", 0.0, "(0, 0.01]"),
    ("connection_tolerance", -1e-5, "(0, 0.01]"),
    ("connection_tolerance", 0.5, "(0, 0.01]"),
    ("connection_tolerance", "1e-5", "(0, 0.01]"),
    ("connection_iterations", 0, "[1, 200]"),
    ("connection_iterations", -3, "[1, 200]"),
    ("connection_iterations", 201, "[1, 200]"),
    ("connection_iterations", 2.5, "[1, 200]"),
    ("connection_iterations", float("nan"), "[1, 200]"),
    ("connection_starts", 0, "[1, 64]"),
    ("connection_starts", 65, "[1, 64]"),
    ("connection_starts", True, "[1, 64]"),
    ("connection_scan", 7, "[8, 8192]"),
    ("connection_scan", 8193, "[8, 8192]"),
    ("connection_scan", float("inf"), "[8, 8192]"),
])
def test_bad_settings_refused_by_name(key, value, allowed):
    with pytest.raises(ValueError) as error:
        read_settings({key: value})
    assert str(error.value).startswith(f"{key}: ") and allowed in str(error.value)


def test_settings_in_range_accepted():
    assert read_settings({}) == (1e-5, 24, 8, 1024)
    assert read_settings({"connection_tolerance": 0.01, "connection_iterations": 200, "connection_starts": 1,
                          "connection_scan": 8}) == (0.01, 200, 1, 8)
