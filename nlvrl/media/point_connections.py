r"""Point-to-point connections through the index field: every curved ray from A that reaches B.

A straight connection (:mod:`nlvrl.media.connections`) joins two points by the segment
between them. In a medium whose index varies, light goes from A to B along the rays of
the field, and there may be none, one or several of them (a mirage has two: the direct
ray and the one that turns above the hot layer). :class:`PointConnections` finds them,
for many pairs at once (one lane per pair and candidate, no Python loop over rays), and
gives each what an estimator needs (the weight is derived in ``docs/design.md`` §15):

- its launch direction at A and its direction of arrival at B;
- its arc length, and its optical depth σt ℓ over the parts inside the medium, as the
  straight connection counts them; a ray blocked by a surface with a BSDF before it
  reaches B is no connection;
- the radiance model's index factor (:mod:`nlvrl.media.radiance`): 1/ñ²(B), B being the
  light's end, as for a straight connection; the ray is a ray of the model, so under
  ``plain`` it conserves L and under ``basic`` L/n², and it needs nothing more;
- the ray-tube Jacobian J = dA⊥(B)/dΩ(A), the area the rays of a solid angle dΩ at A
  sweep at B, measured across the ray. It replaces d² (J = d² for a straight ray), so a
  connection weighs 1/J where a straight one weighs 1/d².

The rays are the renderer's: each candidate is traced by :func:`nlvrl.media.marcher.march`
(no scattering, every piece reported), which refracts or reflects at index faces and steps
the ray equation as every integrator's paths do, crosses null surfaces straight and stops
at the first surface with a BSDF. A ray's miss is its closest approach to B over its
pieces (each piece straight: the closest point is a projection); the ray reaches B when
the miss is at most ``connection_tolerance`` × the scene's bounding-box diagonal. The
Jacobian comes from forward-mode differentiation through that march (the AD variants,
``llvm_ad_rgb`` or ``cuda_ad_rgb``): the launch direction is perturbed along the two axes
of a frame around it, dr.forward carries the perturbations to the closest point p, and
J = |(∂p/∂α₁ × ∂p/∂α₂) · t_B| (t_B the arriving direction: the triple product measures the
area across the ray, so the closest point's slide along the ray drops out).

Per field type:

- **Constant index** (or no medium): the straight segment, exactly; J = d² and the
  visibility and transmittance of :func:`~nlvrl.media.connections.straight_connection`.
- **Layered**: a ray keeps its plane through the layer axis, so every connection lies in
  the plane through A and B that contains the axis, and leaves A toward B's side of the
  axis (n sin θ to the axis is conserved, so the ray never turns back across it). The
  launch angle θ to the axis is scanned at ``connection_scan`` angles uniform over [0, π],
  the straight direction, and both sides of every critical angle (n_A sin θ = an index
  value of the field, where a face starts reflecting the ray totally). The signed miss
  (the closest point's offset from B across the ray, in the plane) changes sign at every
  root between neighbouring angles. Beside a jump of the miss two roots may share an
  interval whose ends agree in sign, so the :data:`REFINED_INTERVALS` intervals per pair
  whose change departs most from their neighbours' (relative to their distance from zero)
  get :data:`REFINED` angles more each. Each bracket is refined by the Illinois variant of
  regula falsi for up to ``connection_iterations`` marches. The ray family breaks into
  branches (rays that enter the medium in the same layer and turn at the same faces before
  their closest point to B), and the miss jumps at a branch's edge: every shot carries its
  branch's label, an interval whose ends differ in label is bisected on it
  (:data:`EDGE_BISECTIONS` times, :data:`EDGE_ROUNDS` rounds) and both final ends join the
  scan, and brackets are only taken between angles of one branch, so a root beside an edge
  has one (``docs/design.md`` §16). A root whose ray crosses a side
  wall of the medium (normal ⊥ the axis) leaves the plane by the marcher's spawn offset
  there (~1e-4 of the scene's extent); those within :data:`POLISH_DIAGONALS` are polished
  by the Newton steps below. Missed: two roots closer than the (refined) scan's spacing
  (near a fold caustic, where J → 0), roots within 2^-EDGE_BISECTIONS of a scan step of an
  edge, and whole branches narrower than a step whose interval holds more edges than the
  rounds resolve. A wall that cuts the layers makes such edges: the boundary does not
  refract, so a ray that enters or leaves through the wall just above a face and one just
  below it differ by that face's refraction (``docs/design.md`` §15, §16).
- **Smooth and grid**: Newton on the two launch angles. Its starts: a scan of
  :data:`PLANE_SCAN` angles over the circle in the plane through A, B and ∇n²(A) (for a
  linear n² every connection lies in it: a parabola), each sign change of the in-plane miss
  giving one start at its secant root; and ``connection_starts`` more around the straight
  direction (itself, then a Fibonacci spiral over the sphere). Each iteration marches once
  with tangents; the 2×2 system is the closest point's offset from B across the ray and its
  derivatives, and a step turns the direction by at most :data:`MAX_TURN` radians. Starts
  that reach the tolerance are kept, duplicates of an earlier start's root dropped (directions
  within :data:`DUPLICATE_SPREAD` × the tolerance / √J whose difference the ray tube maps to
  within :data:`DUPLICATE_MISS` tolerances across the ray, :meth:`PointConnections._drop_duplicates`).

Misses. A connection the solver does not find is light the estimator loses: the estimate
is biased low by the missed roots' share (§15). :meth:`PointConnections.connect` counts the
brackets and starts that ended unconverged; :func:`miss_rate` measures the share of
connections missed directly, by solving for points known to lie on rays from A.

Parameters (``props``, a mapping, read with :mod:`nlvrl.params`; each refused by name
outside its range):

=======================  =====  =======  ================================================
Name                     Type   Default  Meaning
=======================  =====  =======  ================================================
connection_tolerance     float  1e-5     the miss at which a ray reaches B, as a fraction
                                         of the scene's bounding-box diagonal, in
                                         (0, 0.01]
connection_iterations    int    24       refinement marches of a bracket (layered) or
                                         Newton steps of a start (smooth, grid), in
                                         [1, 200]
connection_starts        int    8        Newton starts per pair around the straight
                                         direction (smooth, grid), besides the plane
                                         scan's, in [1, 64]
connection_scan          int    1024     launch angles scanned per pair over [0, π] in
                                         the layer plane (layered), in [8, 8192]
=======================  =====  =======  ================================================

Example::

    connections = PointConnections(scene, medium, {'connection_starts': 12})
    found = connections.connect(A, B, inside_A)
    weight = found.transmittance * found.index_factor / found.jacobian   # where found.found
"""
import dataclasses
import math

import drjit as dr
import mitsuba as mi
import numpy as np

from nlvrl._device import owned
from nlvrl.media import marcher, mirrors, radiance
from nlvrl.media.connections import straight_connection
from nlvrl.media.fields import GridField, LayeredField
from nlvrl.params import read_float, read_integer

#: The critical angles' samples lie this many radians either side (float32 launch angles
#: resolve it; the marcher's TIR test is exact to ~1e-7 in n sin θ).
CRITICAL_SIDE = 1e-6
#: Parameters: (default, minimum, maximum).
TOLERANCE = (1e-5, 0.0, 1e-2)
ITERATIONS = (24, 1, 200)
STARTS = (8, 1, 64)
SCAN = (1024, 8, 8192)
#: Launch angles of the plane scan that seeds Newton (smooth, grid fields).
PLANE_SCAN = 128
#: The layered scan is refined in this many intervals per pair, by this many angles each.
REFINED_INTERVALS = 8
REFINED = 31
#: Regula falsi stops where the in-plane miss is below this many tolerances.
SETTLED = 0.1
#: A layered root whose ray misses B by less than this many diagonals after regula falsi
#: is polished by Newton on both angles.
POLISH_DIAGONALS = 0.01
#: The most a Newton step turns the launch direction, in radians.
MAX_TURN = 0.25
#: The spacing of the central differences of n² that aim the starts, in diagonals.
GRADIENT_SPACING = 0.02
#: A Newton start stops when its backtracked step is below this, in radians.
MIN_TURN = 1e-6
#: Two converged starts are one root when their directions differ by less than this
#: many tolerances over √J (the spread of directions that all reach B within it).
DUPLICATE_SPREAD = 100.0
#: ... and, where their ray tubes are known, whose directions' difference the tube maps to
#: less than this many tolerances at B.
DUPLICATE_MISS = 10.0
#: A ray is followed for |B − A| plus this many scene diagonals of arc length.
ARC_DIAGONALS = 2.0
#: The layered scan bisects each interval whose ends lie on different branches this many
#: times (docs/design.md §16), in up to this many rounds, and no interval narrower than
#: EDGE_RESOLUTION radians (float32 launch angles near π/2 resolve ~1e-7).
EDGE_BISECTIONS = 10
EDGE_ROUNDS = 3
EDGE_RESOLUTION = 4e-7
#: ... and this many times where only the layer a ray from outside enters differs (each step a
#: straight ray to the medium, no march).
ENTRY_BISECTIONS = 16
#: The fields of a scan's branch label (:meth:`_Closest.branch`).
BRANCH_KEYS = ("entry", "turns", "turned")


@dataclasses.dataclass
class Connections:
    """The candidates of a :meth:`PointConnections.connect` call, one lane each.

    A pair has :attr:`count` connections: its candidates with ``found`` set. The other
    fields are meaningful where ``found`` is set."""
    pair: mi.UInt32            # the pair (index into A, B) of each candidate
    found: mi.Bool             # a distinct ray from A that reaches B unblocked
    direction: mi.Vector3f     # the launch direction at A
    arrival: mi.Vector3f       # the ray's direction where it passes B
    endpoint: mi.Point3f       # the ray's point nearest B
    miss: mi.Float             # |endpoint − B|
    arc_length: mi.Float       # arc length from A to the endpoint
    optical_depth: mi.Float    # σt × the arc length inside the medium
    transmittance: mi.Float    # exp(−optical_depth)
    index_factor: mi.Float     # the radiance model's 1/ñ²(B) (1 at constant index)
    jacobian: mi.Float         # dA⊥(B)/dΩ(A): replaces d²
    throughput: mi.Spectrum    # the planar mirrors' reflectances on the way (1 without)
    count: mi.UInt32           # per pair: connections found
    unconverged: mi.UInt32     # per pair: brackets or starts that ended above the tolerance


@dataclasses.dataclass
class _Closest:
    """A shot's state: the ray's point nearest B so far (the march's user state)."""
    distance: mi.Float         # its distance to B
    point: mi.Point3f          # the point
    direction: mi.Vector3f     # the ray's direction there
    arc: mi.Float              # arc length from A to it
    optical_depth: mi.Float    # σt × medium length from A to it
    inside: mi.Bool            # whether it lies in the medium
    travelled: mi.Float        # arc length of the pieces marched so far
    throughput: mi.Spectrum    # the reflectances of the mirrors reflected in before it
    reflected: mi.Spectrum     # the same for the pieces marched so far
    # The branch of the ray family the closest point lies on (a layered field's rays jump
    # from one branch to the next, docs/design.md §16): the index where the ray last entered
    # the medium before it, and the turns (total internal reflections, mirrors) before it,
    # counted and their indices summed. The same fields without "at_" run along the march.
    at_entry: mi.Float
    at_turns: mi.UInt32
    at_turned: mi.Float
    entry: mi.Float
    turns: mi.UInt32
    turned: mi.Float
    was_inside: mi.Bool

    def branch(self):
        """The closest point's branch label (:func:`_same_branch` compares two)."""
        return self.at_entry, self.at_turns, self.at_turned


def _same_branch(a, b):
    """Whether two branch labels (:meth:`_Closest.branch`, per lane) are one branch."""
    return (a[0] == b[0]) & (a[1] == b[1]) & (a[2] == b[2])


def _neighbours_alike(scan):
    """(same entry, same turns): numpy (pairs, angles − 1), whether each scan angle's ray and
    the next one's entered the medium in the same layer, and turned at the same faces."""
    entry, turns, turned = (scan[key] for key in BRANCH_KEYS)
    return entry[:, 1:] == entry[:, :-1], (turns[:, 1:] == turns[:, :-1]) & (turned[:, 1:] == turned[:, :-1])


def _axis_vector(axis):
    """The unit vector of coordinate ``axis`` (0, 1, 2) per lane; 0 where it is -1."""
    return mi.Vector3f(*(dr.select(axis == a, 1.0, 0.0) for a in range(3)))


@dataclasses.dataclass
class _RayTangents:
    """Derivatives of a marched ray for two perturbations of its launch direction, carried
    from piece to piece (the shot's second user state): where every piece ends at a plane (an
    index face normal to an axis, a flat surface), the end point's derivative is the plane's
    intersection's, and the next direction's is Snell's law's at that face (or the
    reflection's) differentiated. A piece is closed when the next event arrives, which
    brings the next piece's index and direction."""
    origin_1: mi.Vector3f      # ∂(piece origin)/∂t₁
    direction_1: mi.Vector3f   # ∂(piece direction)/∂t₁
    origin_2: mi.Vector3f
    direction_2: mi.Vector3f
    nearest_1: mi.Vector3f     # ∂(closest point)/∂t₁, across the ray
    nearest_2: mi.Vector3f
    started: mi.Bool           # a piece has been opened
    direction: mi.Vector3f     # the open piece's direction, length, index
    length: mi.Float
    ior: mi.Float
    normal: mi.Vector3f        # the plane that ends it
    turns: mi.Bool             # it ends in a reflection (total, or at a mirror)
    refracts: mi.Bool          # it ends at an index face that refracts

    @staticmethod
    def start(tangent_1, tangent_2):
        width = dr.width(tangent_1)
        zero = dr.zeros(mi.Vector3f, width)
        return _RayTangents(origin_1=dr.zeros(mi.Vector3f, width), direction_1=mi.Vector3f(tangent_1),
                            origin_2=dr.zeros(mi.Vector3f, width), direction_2=mi.Vector3f(tangent_2),
                            nearest_1=zero, nearest_2=dr.zeros(mi.Vector3f, width),
                            started=dr.zeros(mi.Bool, width), direction=dr.zeros(mi.Vector3f, width),
                            length=dr.zeros(mi.Float, width), ior=dr.ones(mi.Float, width),
                            normal=dr.zeros(mi.Vector3f, width), turns=dr.zeros(mi.Bool, width),
                            refracts=dr.zeros(mi.Bool, width))

    def open(self, event, length, mirror):
        """Remember the piece of ``event`` (its plane: the face's axis, or the surface's normal)."""
        face = event.kind == marcher.FACE
        self.started = mi.Bool(True) | self.started
        self.direction, self.length, self.ior = mi.Vector3f(event.direction), mi.Float(length), mi.Float(event.ior)
        self.normal = dr.select(face, _axis_vector(event.face_axis), mi.Vector3f(event.si.n))
        self.turns = (face & event.reflects) | mirror
        self.refracts = face & ~event.reflects

    def close_previous(self, event):
        """The derivatives at the start of ``event``'s piece, from the open one's."""
        d, n = self.direction, self.normal
        d_n = dr.dot(d, n)
        eta = self.ior / event.ior
        out = event.direction
        for k in (1, 2):
            origin, direction = getattr(self, f"origin_{k}"), getattr(self, f"direction_{k}")
            end = dr.fma(direction, self.length, origin)
            end = dr.fma(d, -dr.dot(end, n) / dr.select(d_n != 0, d_n, 1.0), end)
            reflected = direction - 2.0 * dr.dot(direction, n) * n
            # Snell at a face normal to n: the tangential part scales by η, the normal part
            # follows from n₂² out_n² = n₂² − n₁² (1 − d_n²).
            normal_part = eta * eta * d_n * dr.dot(direction, n) / dr.select(dr.dot(out, n) != 0, dr.dot(out, n), 1.0)
            refracted = eta * (direction - dr.dot(direction, n) * n) + normal_part * n
            bent = dr.select(self.turns, reflected, dr.select(self.refracts, refracted, direction))
            setattr(self, f"origin_{k}", dr.select(self.started, end, origin))
            setattr(self, f"direction_{k}", dr.select(self.started, bent, direction))

    def keep_nearest(self, nearer, t):
        """The closest point's derivatives where the point moved to this piece (at ``t``)."""
        self.nearest_1 = dr.select(nearer, dr.fma(self.direction_1, t, self.origin_1), self.nearest_1)
        self.nearest_2 = dr.select(nearer, dr.fma(self.direction_2, t, self.origin_2), self.nearest_2)


def read_settings(props):
    """(tolerance, iterations, starts, scan) from ``props`` (module docstring), each
    validated with a ValueError naming the parameter and its range."""
    tolerance = read_float(props, "connection_tolerance", TOLERANCE[0], minimum=TOLERANCE[1],
                           maximum=TOLERANCE[2], exclusive_minimum=True)
    return (tolerance, *read_counts(props, (("connection_iterations", ITERATIONS), ("connection_starts", STARTS),
                                            ("connection_scan", SCAN))))


def read_counts(props, specs):
    """The integers ``specs`` names, ((key, (default, minimum, maximum)), …), from ``props``:
    a ValueError names the first out of its range."""
    counts = []
    for key, (default, low, high) in specs:
        value = props.get(key, default)
        try:
            counted = read_integer(props, key, default, minimum=low)
        except ValueError:
            counted = None
        if counted is None or counted > high:
            raise ValueError(f"{key}: must be an integer in [{low}, {high}], got {value!r}")
        counts.append(counted)
    return counts


def _take(value, index):
    """``value[index]``, a scalar array or a 3-vector gathered component by component."""
    if dr.size_v(type(value)) == 3:
        return type(value)(*(dr.gather(dr.value_t(type(value)), value[a], index) for a in range(3)))
    return dr.gather(type(value), value, index)


def newton_step(point, arrival, target, dp1, dp2, e1, e2):
    """(step, turn): the Newton step on the launch angles (along e₁, e₂) that takes the closest
    ``point`` of a ray arriving along ``arrival`` to ``target``, from its offset across the ray
    against the derivatives ∂p/∂α₁, ∂p/∂α₂; the step turns by at most :data:`MAX_TURN`, and
    ``turn`` is its unclamped size (not finite where the derivatives are degenerate)."""
    f1, f2 = _frame(arrival)
    offset = point - target
    m11, m12, m21, m22 = dr.dot(f1, dp1), dr.dot(f1, dp2), dr.dot(f2, dp1), dr.dot(f2, dp2)
    r1, r2 = dr.dot(f1, offset), dr.dot(f2, offset)
    det = m11 * m22 - m12 * m21
    a1, a2 = -(m22 * r1 - m12 * r2) / det, -(m11 * r2 - m21 * r1) / det
    turn = dr.sqrt(a1 * a1 + a2 * a2)
    return dr.select(turn > MAX_TURN, MAX_TURN / turn, 1.0) * (a1 * e1 + a2 * e2), turn


def _same_ray(apart, tube, arrival, spread, tolerance):
    """Whether two launch directions ``apart`` (their difference) lie within ``spread`` and the
    ray tube ``tube`` (∂p/∂α₁, ∂p/∂α₂, e₁, e₂ of one of them) maps their difference to less than
    :data:`DUPLICATE_MISS` tolerances across the ray (``arrival`` its direction at B): the
    closest point's slide along the ray is no miss (a ray that grazes the faces of a layered
    field slides far for a small turn)."""
    dp1, dp2, e1, e2 = tube
    moved = dp1 * dr.dot(apart, e1) + dp2 * dr.dot(apart, e2)
    moved = dr.fma(arrival, -dr.dot(moved, arrival), moved)
    return (dr.norm(apart) < spread) & (dr.norm(moved) < DUPLICATE_MISS * tolerance)


def miss_summary(connections, found, origin, sampled, target, inside, made):
    """The miss rate's dict (:func:`miss_rate`) and the missed lanes: a lane of ``made`` (a
    ray from ``origin`` along ``sampled`` through ``target``) is missed when no connection of
    ``found`` for it is that ray: one whose launch direction the sampled ray's own tube maps
    to within :data:`DUPLICATE_MISS` tolerances across the ray at ``target`` (and within
    :data:`DUPLICATE_SPREAD` tolerances / √J), the duplicates' test. A root of a neighbouring
    branch of a layered field passes the spread alone (docs/design.md §16)."""
    shot, *tube = connections._shoot_with_tangents(origin, sampled, target, inside, made)
    pair = found.pair
    tolerance = connections._tolerance
    spread = DUPLICATE_SPREAD * tolerance / dr.sqrt(dr.maximum(found.jacobian, 1e-30))
    same = _same_ray(found.direction - _take(sampled, pair), [_take(value, pair) for value in tube],
                     _take(shot.direction, pair), spread, tolerance)
    hits = dr.zeros(mi.UInt32, dr.width(made))
    dr.scatter_add(hits, mi.UInt32(1), pair, found.found & same)
    missed_lanes = made & (hits == 0)
    pairs = int(dr.sum(mi.UInt32(made))[0])
    missed = int(dr.sum(mi.UInt32(missed_lanes))[0])
    rate = missed / pairs if pairs else 0.0
    return {"pairs": pairs, "missed": missed, "miss_rate": rate,
            "standard_error": math.sqrt(rate * (1.0 - rate) / pairs) if pairs else 0.0}, missed_lanes


def _frame(direction):
    """Two unit vectors completing ``direction`` to an orthonormal frame."""
    return mi.coordinate_system(mi.Vector3f(direction))


def _starts(straight, count, index):
    """Start ``index`` (0 … count − 1) of a pair: a Fibonacci spiral over the sphere around
    the straight direction (cos of the angle to it from 1 down to −1), start 0 the straight
    direction itself."""
    k = mi.Float(index)
    e1, e2 = _frame(straight)
    cos_angle = 1.0 - 2.0 * k / max(count - 1, 1)
    sin_angle = dr.safe_sqrt(1.0 - cos_angle * cos_angle)
    azimuth = k * (math.pi * (3.0 - math.sqrt(5.0)))
    return dr.normalize(cos_angle * straight + sin_angle * (dr.cos(azimuth) * e1 + dr.sin(azimuth) * e2))


def _transposed(image, origin, vector):
    """Lᵀ v for the linear part L of the affine map ``image`` (``origin`` = image(0)), from the
    images of the axes: (Lᵀ v)_k = L e_k · v."""
    columns = []
    for k in range(3):
        unit = mi.Point3f(0.0)
        unit[k] = 1.0
        columns.append(dr.dot(image(unit) - origin, vector))
    return mi.Vector3f(*columns)


def _signed_miss(shot, normal, target):
    """The closest point's offset from ``target`` across the ray, within the plane of
    ``normal``: it changes sign where the ray passes ``target``."""
    return dr.dot(shot.point - target, dr.cross(normal, shot.direction))


def _uphill(field, A, straight, spacing):
    """−∇n² at A by central differences over ``spacing`` (the trend of a grid's cells too),
    made ⊥ ``straight`` and unit; any unit vector ⊥ ``straight`` where it vanishes."""
    gradient = mi.Vector3f(0.0)
    for a in range(3):
        offset = mi.Vector3f(0.0)
        offset[a] = spacing
        up, down = field.index_at(A + offset), field.index_at(A - offset)
        gradient[a] = (up * up - down * down) / (2.0 * spacing)
    across = dr.dot(gradient, straight) * straight - gradient
    length = dr.norm(across)
    return dr.select(length > 0, across / dr.maximum(length, 1e-30), _frame(straight)[0])


class PointConnections:
    """Curved connections between points A and B, per lane (module docstring).

    Parameters
    ----------
    scene : mi.Scene
    medium : NonlinearMedium or None
        The scene's ``nlvrl_nonlinear`` medium (:func:`nlvrl.media.nonlinear.scene_medium`).
    props : mapping, optional
        ``connection_tolerance``, ``connection_iterations``, ``connection_starts``,
        ``connection_scan`` (module docstring's table).
    mirror_bounces : int
        Reflections in the scene's planar mirrors (:func:`nlvrl.media.mirrors.planar_mirrors`)
        a ray may take on its way (0: a mirror ends it, as any surface with a BSDF);
        ``throughput`` holds their reflectances. The camera connections
        (:mod:`nlvrl.media.camera_connections`) follow them; :meth:`connect`'s scans assume
        none (the layered scan's plane would turn at a mirror).

    After each :meth:`connect`, ``record`` holds ``pairs``, ``candidates`` (lanes
    solved), ``connections`` (found), ``unconverged`` and ``method`` (``straight``,
    ``layered scan`` or ``newton``).
    """

    def __init__(self, scene, medium, props=None, mirror_bounces=0):
        self.tolerance, self.iterations, self.starts, self.scan = read_settings(props or {})
        self.scene, self.medium = scene, medium
        field = medium.field if medium is not None else None
        self.straight = field is None or field.is_constant
        self.layered = isinstance(field, LayeredField) and not self.straight
        self.mirror_bounces = int(mirror_bounces)
        found = mirrors.planar_mirrors(scene) if self.mirror_bounces else []
        self.planar_mirrors = found
        self._mirror_labels = mirrors.face_labels(found)
        self._is_mirror = mirrors.on_mirror(found, self._mirror_labels) if found else None
        if not self.straight and not dr.is_diff_v(mi.Float):
            raise ValueError(f"variant: curved point connections differentiate the march and need an AD "
                             f"variant (llvm_ad_rgb, cuda_ad_rgb), got {mi.variant()}")
        box = scene.bbox()
        self.diagonal = float(dr.norm(box.max - box.min))
        self._tolerance = dr.opaque(mi.Float, self.tolerance * self.diagonal)
        self._arc_margin = dr.opaque(mi.Float, ARC_DIAGONALS * self.diagonal)
        self._polish_miss = dr.opaque(mi.Float, POLISH_DIAGONALS * self.diagonal)
        self._gradient_spacing = dr.opaque(mi.Float, GRADIENT_SPACING * self.diagonal)
        self._on_axis = dr.opaque(mi.Float, 1e-7 * self.diagonal)
        self._sigma_t = float(medium.sigma_t) if medium is not None else 0.0
        self._rescales = radiance.rescales(medium)
        self._sampler = mi.load_dict({"type": "independent"})
        self.record = {}

    # -- one shot: march from A along a direction, keep the point nearest B ------------

    def _shoot(self, origin, direction, target, inside, active, arc_window=None, tangents=None):
        """:class:`_Closest` of the rays from ``origin`` along ``direction``: marched (no
        scattering, every piece) until they pass ``target`` within the tolerance, meet a
        surface with a BSDF, escape, or run |target − origin| + ARC_DIAGONALS diagonals.
        ``arc_window`` (low, high), per lane: only the arc lengths in it are searched for the
        point nearest the target, and the march stops at ``high``. ``tangents`` (t₁, t₂),
        derivatives of the launch direction: returns (state, ∂p/∂t₁, ∂p/∂t₂) too, the closest
        point's derivatives across the ray carried piece by piece (:class:`_RayTangents`;
        fields whose faces are planes only)."""
        width = dr.width(direction)
        tolerance, sigma_t = self._tolerance, self._sigma_t
        if arc_window is None:
            low_arc, max_arc = mi.Float(0.0), dr.norm(target - origin) + self._arc_margin
        else:
            low_arc, max_arc = arc_window
        is_mirror = self._is_mirror
        bounces = dr.opaque(mi.UInt32, self.mirror_bounces)

        def on_event(event, state, sampler):
            s, ray = state if tangents is not None else (state, None)
            o, d = event.origin, event.direction
            if ray is not None:
                ray.close_previous(event)
            entering = event.inside & ~s.was_inside
            s.entry = dr.select(entering, event.ior, s.entry)
            s.was_inside = mi.Bool(event.inside)
            finite = dr.isfinite(event.length)
            length = dr.select(finite, event.length, max_arc)
            along = dr.dot(target - o, d)
            first, last = dr.maximum(low_arc - s.travelled, 0.0), dr.minimum(max_arc - s.travelled, length)
            t = dr.clip(along, first, last)
            point = dr.fma(d, t, o)
            distance = dr.norm(point - target)
            nearer = (distance < s.distance) & (first <= last)
            s.distance = dr.select(nearer, distance, s.distance)
            s.point = dr.select(nearer, point, s.point)
            s.direction = dr.select(nearer, d, s.direction)
            s.arc = dr.select(nearer, s.travelled + t, s.arc)
            depth = event.optical_depth + dr.select(event.inside, sigma_t * t, 0.0) if sigma_t > 0 else 0.0
            s.optical_depth = dr.select(nearer, depth, s.optical_depth)
            s.inside = dr.select(nearer, event.inside, s.inside)
            s.throughput = dr.select(nearer, s.reflected, s.throughput)
            s.at_entry = dr.select(nearer, s.entry, s.at_entry)
            s.at_turns = dr.select(nearer, s.turns, s.at_turns)
            s.at_turned = dr.select(nearer, s.turned, s.at_turned)
            s.travelled += dr.select(finite, event.length, 0.0)
            # Stop once B is passed within the tolerance (its projection not beyond the piece).
            passed = (s.distance <= tolerance) & (along < length)
            going = (event.kind == marcher.FACE) | (event.kind == marcher.PASS)
            reflects = mi.Bool(False)
            if is_mirror is not None:
                # A planar mirror reflects the ray (the point nearest B so far is kept).
                reflects, reflectance, d = mirrors.mirror_reflection(is_mirror, event, bounces, ~passed)
                s.reflected *= reflectance
                going |= reflects
            turning = reflects | ((event.kind == marcher.FACE) & event.reflects)
            s.turns = dr.select(turning, s.turns + 1, s.turns)
            s.turned = dr.select(turning, s.turned + event.ior, s.turned)
            if ray is not None:
                ray.keep_nearest(nearer, t)
                ray.open(event, length, reflects)
            going &= ~passed & (s.travelled < max_arc)
            return (s, ray) if ray is not None else s, d, going

        state = _Closest(distance=dr.full(mi.Float, dr.inf, width), point=dr.zeros(mi.Point3f, width),
                         direction=mi.Vector3f(direction), arc=dr.zeros(mi.Float, width),
                         optical_depth=dr.zeros(mi.Float, width), inside=dr.zeros(mi.Bool, width),
                         travelled=dr.zeros(mi.Float, width), throughput=dr.ones(mi.Spectrum, width),
                         reflected=dr.ones(mi.Spectrum, width), at_entry=dr.zeros(mi.Float, width),
                         at_turns=dr.zeros(mi.UInt32, width), at_turned=dr.zeros(mi.Float, width),
                         entry=dr.zeros(mi.Float, width), turns=dr.zeros(mi.UInt32, width),
                         turned=dr.zeros(mi.Float, width), was_inside=mi.Bool(inside) | dr.zeros(mi.Bool, width))
        if tangents is not None:
            state = (state, _RayTangents.start(*tangents))
        self._sampler.seed(0, width)
        state, _ = marcher.march(self.scene, self.medium, origin, direction, inside, self._sampler, on_event, state,
                                 sample_scattering=False, report_faces=True, active=active)
        if tangents is None:
            return state
        return state[0], state[1].nearest_1, state[1].nearest_2

    @property
    def planar_faces(self):
        """Whether every piece of a ray here ends at a plane (constant, layered or grid index):
        then :meth:`_shoot` carries the tangents itself, else forward-mode AD does."""
        field = self.medium.field if self.medium is not None else None
        return field is None or field.is_constant or isinstance(field, (LayeredField, GridField))

    def _shoot_with_tangents(self, origin, direction, target, inside, active, arc_window=None):
        """(:class:`_Closest`, ∂p/∂α₁, ∂p/∂α₂, e₁, e₂): the shot and the derivatives of its
        closest point p (across the ray) for the launch direction normalize(d + α₁e₁ + α₂e₂)
        at α = 0. Carried piece by piece where the faces are planes (:meth:`planar_faces`),
        else by forward-mode AD, the two tangents in one march of twice the lanes."""
        width = dr.width(direction)
        e1, e2 = _frame(direction)
        if self.planar_faces:
            shot, dp1, dp2 = self._shoot(origin, direction, target, inside, active, arc_window=arc_window,
                                         tangents=(e1, e2))
            return shot, dp1, dp2, e1, e2
        lanes = dr.arange(mi.UInt32, 2 * width)
        half = dr.opaque(mi.UInt32, width, 1)
        second = lanes >= half
        source = dr.select(second, lanes - half, lanes)

        def doubled(value):
            return _take(value, source)

        alpha = dr.zeros(mi.Float, 2 * width)
        dr.enable_grad(alpha)
        axis = dr.select(second, doubled(e2), doubled(e1))
        launch = dr.normalize(doubled(mi.Vector3f(direction)) + alpha * axis)
        window = None if arc_window is None else tuple(doubled(bound + dr.zeros(mi.Float, width))
                                                        for bound in arc_window)
        shot = self._shoot(doubled(mi.Point3f(origin)), launch, doubled(mi.Point3f(target)),
                           doubled(mi.Bool(inside) | dr.zeros(mi.Bool, width)),
                           doubled(mi.Bool(active) | dr.zeros(mi.Bool, width)), arc_window=window)
        dr.forward_from(alpha)
        tangent = dr.grad(shot.point)
        shot = dr.detach(shot)
        first_half = dr.arange(mi.UInt32, width)
        pick = dataclasses.replace(shot, **{f.name: _take(getattr(shot, f.name), first_half)
                                            for f in dataclasses.fields(shot)})
        return pick, _take(mi.Vector3f(tangent), first_half), _take(mi.Vector3f(tangent), first_half + half), e1, e2

    def _finish(self, pair, origin, direction, target, inside, active, pairs):
        """(:class:`Connections`, tangents) of the candidates (launch ``direction``), from one
        shot with tangents: reached, arc length, depth, index factor and Jacobian; the
        tangents (∂p/∂α₁, ∂p/∂α₂, e₁, e₂) are the duplicates' test's (:meth:`_drop_duplicates`)."""
        shot, dp1, dp2, e1, e2 = self._shoot_with_tangents(origin, direction, target, inside, active)
        jacobian = dr.abs(dr.dot(dr.cross(dp1, dp2), shot.direction))
        found = mi.Bool(active) & (shot.distance <= self._tolerance) & (jacobian > 0)
        return self._connections(pair, found, direction, shot.direction, shot.point, shot.distance, shot.arc,
                                 shot.optical_depth, shot.inside, jacobian, pairs=pairs,
                                 throughput=shot.throughput), (dp1, dp2, e1, e2)

    def _connections(self, pair, found, direction, arrival, endpoint, miss, arc, depth, inside_b, jacobian,
                     pairs, throughput=None):
        index_factor = (1.0 / radiance.squared_index(self.medium, endpoint, inside_b) if self._rescales
                        else dr.ones(mi.Float, dr.width(miss)))
        count = dr.zeros(mi.UInt32, pairs)
        dr.scatter_add(count, mi.UInt32(1), pair, found)
        return Connections(pair=pair, found=found, direction=direction, arrival=arrival, endpoint=endpoint,
                           miss=miss, arc_length=arc, optical_depth=depth, transmittance=dr.exp(-depth),
                           index_factor=index_factor, jacobian=jacobian,
                           throughput=dr.ones(mi.Spectrum, dr.width(miss)) if throughput is None else throughput,
                           count=count, unconverged=dr.zeros(mi.UInt32, pairs))

    # -- the solvers -----------------------------------------------------------------

    def connect(self, A, B, inside, active=True, window=None, image=None):
        """Every ray from A to B (:class:`Connections`).

        Parameters
        ----------
        A, B : mi.Point3f
            The pairs' ends, one lane per pair; B is the light's end (its ñ² divides).
        inside : mi.Bool
            Whether each A lies in the medium (as :func:`~nlvrl.media.marcher.march` takes it).
        active : mi.Bool
            Pairs to connect; the others get no connection.
        window : pair of numpy arrays, optional
            Layered fields: per pair, the launch angles to the layer axis (radians, low and
            high) the scan covers, its ``connection_scan`` angles uniform in it instead of
            over [0, π] (the camera connections' scan around their seeds).
        image : callable, optional
            Layered fields: the rays past a sequence of planar mirrors, each parallel or
            perpendicular to the layer axis, which maps the field onto itself. ``image`` maps
            a point to its apparent position through the sequence (an affine map with an
            orthogonal linear part, as :meth:`~nlvrl.media.mirrors.MirrorImage.device_apparent`).
            The scan then searches the plane through A, the image of B and the axis: unfolded
            across the mirrors, the rays that reach B past them are in it (``docs/design.md`` §16).
        """
        A, B = mi.Point3f(A), mi.Point3f(B)
        pairs = dr.width(A)
        active = mi.Bool(active) & (dr.norm(B - A) > 0) & dr.full(mi.Bool, True, pairs)
        inside = mi.Bool(inside) | dr.zeros(mi.Bool, pairs)
        if self.straight:
            found, method = self._straight(A, B, inside, active, pairs), "straight"
        elif self.layered:
            found, method = self._layered(A, B, inside, active, pairs, window, image), "layered scan"
        else:
            found, method = self._newton(A, B, inside, active, pairs), "newton"
        dr.eval(found)
        self.record = {"method": method, "pairs": pairs, "candidates": dr.width(found.found),
                       "connections": int(dr.sum(mi.UInt32(found.found))[0]) if dr.width(found.found) else 0,
                       "unconverged": int(dr.sum(found.unconverged)[0]) if pairs else 0}
        return found

    def _straight(self, A, B, inside, active, pairs):
        """The segment: J = d², visibility and transmittance of the straight connection."""
        diff = B - A
        distance = dr.norm(diff)
        direction = diff / dr.maximum(distance, 1e-30)
        if self.medium is not None:
            weight = straight_connection(self.scene, self.medium, index_factor=False)(A, B, active, inside)
        else:
            ray = mi.Ray3f(A, direction)
            ray.maxt = distance * (1.0 - 1e-4)
            weight = dr.select(active & ~self.scene.ray_test(ray, active), 1.0, 0.0)
        found = active & (weight > 0)
        depth = dr.select(found, -dr.log(dr.maximum(weight, 1e-38)), 0.0)
        return self._connections(dr.arange(mi.UInt32, pairs), found, direction, direction, B,
                                 dr.zeros(mi.Float, pairs), distance, depth, inside, distance * distance,
                                 pairs=pairs)

    def _scan_angles(self, theta_straight, A, inside, pairs, window=None):
        """(θ, valid, angles per pair): each pair's scan, sorted, pair-major. ``connection_scan``
        angles uniform over [0, π], the straight direction θ_s, and both sides of every critical
        angle: where n_A sin θ equals an index value of the field, a face starts or stops
        reflecting the ray, its path jumps, and the angles between two critical ones hold one
        branch (rays through the same faces), on which the miss is continuous
        (``docs/design.md`` §15). A pair has fewer critical angles than the field has values
        (only values below n_A give one); its row is padded at the end with invalid angles.
        A outside the medium gets no critical angles: its rays' invariant is the index where
        they enter, which the entry point decides. With a ``window`` (low, high) per pair the
        uniform angles and the rest lie in it."""
        uniform = np.linspace(0.0, np.pi, self.scan)[None, :].repeat(pairs, axis=0)
        if window is not None:
            low, high = (np.clip(np.asarray(bound, np.float64), 0.0, np.pi)[:, None] for bound in window)
            uniform = low + (high - low) * np.linspace(0.0, 1.0, self.scan)[None, :]
        straight = np.asarray(theta_straight.numpy(), np.float64)[:, None]
        n_a = np.asarray(dr.select(inside, self.medium.field.index_at(A), 0.0).numpy(), np.float64)[:, None]
        values = np.unique(self.medium.field.values_np)[None, :]
        ratio = values / np.maximum(n_a, 1e-30)
        critical = np.where((ratio < 1.0) & (n_a > 0), np.arcsin(np.clip(ratio, 0.0, 1.0)), np.nan)
        sides = [critical - CRITICAL_SIDE, critical + CRITICAL_SIDE]
        angles = np.concatenate([uniform, straight, *sides, *(np.pi - side for side in sides)], axis=1)
        if window is not None:
            angles = np.where((angles >= low) & (angles <= high), angles, np.nan)
        angles = np.sort(angles, axis=1)   # NaN last
        # Columns that no pair uses carry no angle: dropped.
        used = np.any(np.isfinite(angles), axis=0)
        angles = angles[:, used]
        valid = np.isfinite(angles)
        angles = np.where(valid, np.clip(angles, 0.0, np.pi), np.pi)
        return (owned(mi.Float, angles.astype(np.float32).ravel()),
                owned(mi.UInt32, valid.ravel().astype(np.uint32)) > 0,
                angles.shape[1])

    @staticmethod
    def _merge_scan(scan, extra, wanted):
        """``scan`` (a dict of (pairs, angles) numpy arrays: θ, f, distance and the branch
        label) with the ``extra`` angles' columns (``wanted``: those shot), sorted by θ per pair
        (angles not shot sort last, past every bracket)."""
        merged = {key: np.concatenate([scan[key], extra[key]], axis=1) for key in scan}
        merged["theta"] = np.concatenate([scan["theta"], np.where(wanted, extra["theta"], np.inf)], axis=1)
        order = np.argsort(merged["theta"], axis=1, kind="stable")
        merged = {key: np.take_along_axis(value, order, axis=1) for key, value in merged.items()}
        merged["theta"] = np.minimum(merged["theta"], np.pi)
        return merged

    def _refine_scan(self, scan, pairs, scan_misses):
        """The scan with :data:`REFINED` more angles in each of the :data:`REFINED_INTERVALS`
        intervals per pair where a root may hide beside a jump: those whose change of the miss
        departs from its neighbours' (a jump, or a fold) by more than the interval's distance
        from zero."""
        th, fs = scan["theta"], scan["f"]
        columns = th.shape[1]
        change = np.diff(fs, axis=1)
        neighbours = np.full_like(change, np.nan)
        neighbours[:, 1:-1] = 0.5 * (change[:, :-2] + change[:, 2:])
        departure = np.abs(change - neighbours)
        nearest_zero = np.minimum(np.abs(fs[:, :-1]), np.abs(fs[:, 1:]))
        score = np.nan_to_num(departure / np.maximum(nearest_zero, 1e-30), nan=0.0)
        count = min(REFINED_INTERVALS, columns - 1)
        if count == 0:
            return scan
        chosen = np.argpartition(-score, count - 1, axis=1)[:, :count]
        rows = np.arange(pairs)[:, None]
        fraction = np.arange(1, REFINED + 1) / (REFINED + 1.0)
        lo, hi = th[rows, chosen], th[rows, chosen + 1]
        extra = (lo[:, :, None] + (hi - lo)[:, :, None] * fraction).reshape(pairs, -1)
        wanted = np.repeat(score[rows, chosen] > 1.0, REFINED, axis=1)
        shot = scan_misses(owned(mi.Float, extra.astype(np.float32).ravel()),
                           owned(mi.UInt32, wanted.ravel().astype(np.uint32)) > 0, extra.shape[1])
        return self._merge_scan(scan, {"theta": extra, **shot}, wanted)

    def _split_branches(self, scan, pairs, shoot_angles, entry_index, outside):
        """The scan with the edges of the ray family's branches located (docs/design.md §16):
        where neighbouring angles' rays lie on different branches (:func:`_same_branch`), the
        miss jumps between them, and a root of the branch beside the jump may lie in the
        interval, the miss's sign at its ends telling nothing of it. Each such interval is
        bisected on the branch label and both final ends join the scan: then every branch's
        part of the scan ends within 2^-bisections of an interval of its edge, and a root there
        has a bracket. Where only the layer the ray enters differs, from an A outside the
        medium (numpy ``outside`` per pair), the bisection needs no march: ``entry_index(pair,
        θ)`` (the index where the straight ray from A meets the medium) decides it, for
        :data:`ENTRY_BISECTIONS` steps; elsewhere each of :data:`EDGE_BISECTIONS` steps marches.
        An interval may hold several edges: :data:`EDGE_ROUNDS` rounds bisect the ones left."""
        for _ in range(EDGE_ROUNDS):
            th = scan["theta"]
            resolution = np.diff(th, axis=1) > EDGE_RESOLUTION
            entry = scan["entry"]
            same_entry, same_turns = _neighbours_alike(scan)
            edges = ~(same_turns & same_entry) & resolution & np.isfinite(scan["f"][:, 1:]) & \
                np.isfinite(scan["f"][:, :-1])
            pair, column = np.nonzero(edges)
            if pair.size == 0:
                break
            # Both ends entered the medium before their closest points, in different layers.
            entered = (entry[pair, column] > 0) & (entry[pair, column + 1] > 0)
            by_entry = owned(mi.UInt32, (same_turns[pair, column] & entered & outside[pair]).astype(np.uint32)) > 0
            lo, hi = owned(mi.Float, th[pair, column].astype(np.float32)), \
                owned(mi.Float, th[pair, column + 1].astype(np.float32))
            lanes = owned(mi.UInt32, pair.astype(np.uint32))
            lo_label = tuple(owned(type_, scan[key][pair, column].astype(dtype))
                             for key, type_, dtype in zip(BRANCH_KEYS, (mi.Float, mi.UInt32, mi.Float),
                                                          (np.float32, np.uint32, np.float32)))
            lo_entry = entry_index(lanes, lo)
            for step in range(max(ENTRY_BISECTIONS, EDGE_BISECTIONS)):
                mid = 0.5 * (lo + hi)
                marching = step < EDGE_BISECTIONS
                same = entry_index(lanes, mid) == lo_entry
                moving = mi.Bool(by_entry) if step < ENTRY_BISECTIONS else mi.Bool(False)
                if marching:
                    shot = shoot_angles(lanes, mid, ~by_entry)
                    same = dr.select(by_entry, same, _same_branch(shot.branch(), lo_label))
                    moving |= ~by_entry
                lo, hi = dr.select(moving & same, mid, lo), dr.select(moving & ~same, mid, hi)
                dr.eval(lo, hi)
            # Each edge's rank in its pair (np.nonzero is row-major) picks its two columns.
            slot = np.arange(pair.size) - np.searchsorted(pair, pair)
            width = 2 * (int(slot.max()) + 1)
            extra = {key: np.full((pairs, width), np.nan) for key in scan}
            for k, end in enumerate((lo, hi)):
                shot = shoot_angles(lanes, end)
                values = {"theta": end, "f": shot.f, "distance": shot.distance, **dict(zip(BRANCH_KEYS, shot.branch()))}
                dr.eval(values)
                for key, value in values.items():
                    extra[key][pair, 2 * slot + k] = np.asarray(value.numpy(), np.float64)
            scan = self._merge_scan(scan, extra, np.isfinite(extra["theta"]))
        return scan

    def _layered(self, A, B, inside, active, pairs, window=None, image=None):
        """Scan the launch angle in the plane through A, B (or ``image(B)``, see :meth:`connect`)
        and the layer axis (over [0, π] or each pair's ``window``); refine every sign change of
        the signed miss (module docstring)."""
        axis = mi.Vector3f(0.0)
        axis[self.medium.field.axis] = 1.0
        diff = (B if image is None else image(B)) - A
        height = dr.dot(diff, axis)
        across = diff - height * axis
        rho = dr.norm(across)
        # B on the axis through A: any plane through the axis holds the vertical rays.
        fallback = _frame(axis)[0]
        side = dr.select(rho > self._on_axis, across / dr.maximum(rho, 1e-30), fallback)
        normal = dr.cross(axis, side)
        if image is not None:
            # The last leg runs in the plane's mirror image: the miss is measured across that
            # plane (the image's linear part is orthogonal; a reflection only flips its sign).
            origin = image(mi.Point3f(0.0))
            normal = dr.normalize(_transposed(image, origin, normal))
        theta_straight = dr.atan2(rho, height)

        def launch(theta, lanes_axis, lanes_side):
            return dr.cos(theta) * lanes_axis + dr.sin(theta) * lanes_side

        def shoot_angles(pair, theta, valid=True):
            shooting = mi.Bool(valid) & _take(active, pair)
            shot = self._shoot(_take(A, pair), launch(theta, dr.zeros(mi.Vector3f, dr.width(pair)) + axis,
                                                        _take(side, pair)), _take(B, pair), _take(inside, pair), shooting)
            shot.f = dr.select(shooting, _signed_miss(shot, _take(normal, pair), _take(B, pair)), dr.nan)
            shot.distance = dr.select(shooting, shot.distance, dr.inf)
            return shot

        def entry_index(pair, theta):
            # The index where the straight ray from A first meets a surface (the medium's
            # boundary, for an A outside it): the layer it enters decides its branch.
            ray = mi.Ray3f(_take(A, pair), launch(theta, dr.zeros(mi.Vector3f, dr.width(pair)) + axis,
                                                   _take(side, pair)))
            hit = self.scene.ray_intersect(ray)
            return dr.select(hit.is_valid(), self.medium.field.index_at(hit.p), 0.0)

        def scan_misses(theta, valid, per_pair):
            # Opaque: the angles per pair vary with the pairs (the critical angles, the windows),
            # and as a literal each count would compile the march again.
            pair = dr.arange(mi.UInt32, pairs * per_pair) // dr.opaque(mi.UInt32, per_pair, 1)
            shot = shoot_angles(pair, theta, valid)
            values = {"f": shot.f, "distance": shot.distance, **dict(zip(BRANCH_KEYS, shot.branch()))}
            dr.eval(values)
            return {key: np.asarray(value.numpy(), np.float64).reshape(pairs, per_pair)
                    for key, value in values.items()}

        theta, valid, scan = self._scan_angles(theta_straight, A, inside, pairs, window)
        table = {"theta": np.asarray(theta.numpy(), np.float64).reshape(pairs, scan),
                 **scan_misses(theta, valid, scan)}
        table = self._refine_scan(table, pairs, scan_misses)
        table = self._split_branches(table, pairs, shoot_angles, entry_index,
                                     ~np.asarray(mi.Bool(inside | dr.zeros(mi.Bool, pairs)).numpy(), bool))
        scan = table["theta"].shape[1]
        theta, f, distance = (owned(mi.Float, table[key].astype(np.float32).ravel())
                              for key in ("theta", "f", "distance"))
        # Brackets: neighbouring angles on one branch whose misses differ in sign (across a
        # branch's edge the miss jumps, and the edge itself is no root).
        same_entry, same_turns = _neighbours_alike(table)
        one_branch = np.zeros(table["theta"].shape, bool)
        one_branch[:, :-1] = same_entry & same_turns
        columns = dr.opaque(mi.UInt32, scan, 1)
        left = dr.arange(mi.UInt32, pairs * scan)
        left_pair = left // columns
        right = dr.minimum(left + 1, dr.opaque(mi.UInt32, pairs * scan - 1, 1))
        f_left, f_right = dr.gather(mi.Float, f, left), dr.gather(mi.Float, f, right)
        changes = ((left - left_pair * columns) < columns - 1) & dr.gather(mi.Bool, active, left_pair) & \
            ((f_left < 0) != (f_right < 0)) & dr.isfinite(f_left) & dr.isfinite(f_right) & \
            (owned(mi.UInt32, one_branch.ravel().astype(np.uint32)) > 0)
        brackets = dr.compress(changes)
        count = dr.width(brackets)
        if count == 0:
            empty = dr.zeros(mi.UInt32, 0)
            return self._connections(empty, dr.zeros(mi.Bool, 0), dr.zeros(mi.Vector3f, 0), dr.zeros(mi.Vector3f, 0),
                                     dr.zeros(mi.Point3f, 0), dr.zeros(mi.Float, 0), dr.zeros(mi.Float, 0),
                                     dr.zeros(mi.Float, 0), dr.zeros(mi.Bool, 0), dr.zeros(mi.Float, 0), pairs=pairs)
        pair_b = brackets // columns
        lo, hi = dr.gather(mi.Float, theta, brackets), dr.gather(mi.Float, theta, brackets + 1)
        f_lo, f_hi = dr.gather(mi.Float, f, brackets), dr.gather(mi.Float, f, brackets + 1)
        d_lo, d_hi = dr.gather(mi.Float, distance, brackets), dr.gather(mi.Float, distance, brackets + 1)
        A_b, B_b, inside_b = _take(A, pair_b), _take(B, pair_b), _take(inside, pair_b)
        axis_b, side_b = dr.zeros(mi.Vector3f, count) + axis, _take(side, pair_b)
        best = dr.select(d_lo < d_hi, lo, hi)
        best_distance = dr.minimum(d_lo, d_hi)
        refining = best_distance > self._tolerance
        for _ in range(self.iterations):
            # Illinois regula falsi: the secant through the ends; where the same end stays,
            # its value is halved, so the bracket shrinks from both sides.
            step = f_hi * (hi - lo) / (f_hi - f_lo)
            mid = dr.select(dr.isfinite(step), hi - step, 0.5 * (lo + hi))
            mid = dr.clip(mid, dr.minimum(lo, hi), dr.maximum(lo, hi))
            shot = shoot_angles(pair_b, mid, refining)
            f_mid = dr.select(dr.isfinite(shot.f), shot.f, dr.copysign(dr.largest(mi.Float), f_hi))
            keeps_lo = (f_mid < 0) == (f_hi < 0)
            lo, f_lo = (dr.select(refining, dr.select(keeps_lo, lo, hi), lo),
                        dr.select(refining, dr.select(keeps_lo, 0.5 * f_lo, f_hi), f_lo))
            hi, f_hi = dr.select(refining, mid, hi), dr.select(refining, f_mid, f_hi)
            nearer = refining & (shot.distance < best_distance)
            best = dr.select(nearer, mid, best)
            best_distance = dr.select(nearer, shot.distance, best_distance)
            # In-plane miss solved but B still missed: the ray left the plane (below).
            refining &= (best_distance > self._tolerance) & (dr.abs(f_mid) > SETTLED * self._tolerance)
            dr.eval(lo, hi, f_lo, f_hi, best, best_distance, refining)
            if not dr.any(refining)[0]:
                break
        direction = launch(best, axis_b, side_b)
        # A ray that crosses a side of the medium's box leaves its plane there (the marcher
        # spawns it off the surface along the normal, ~1e-4 of the scene's extent): a few
        # Newton steps on both angles take it the rest of the way.
        polish = (best_distance > self._tolerance) & (best_distance < self._polish_miss)
        polished = bool(dr.any(polish)[0])
        if polished:
            direction = self._solve(A_b, B_b, inside_b, polish, direction)
        found, tangents = self._finish(pair_b, A_b, direction, B_b, inside_b, dr.full(mi.Bool, True, count), pairs)
        if polished:
            self._drop_duplicates(found, pair_b, np.bincount(pair_b.numpy(), minlength=pairs), pairs, tangents)
        # Most unconverged brackets hold a jump of the miss, no root (module docstring). The
        # count's size, the pairs', is a literal of the reduction: the march is evaluated first.
        dr.eval(found)
        dr.scatter_add(found.unconverged, mi.UInt32(1), pair_b, ~found.found)
        return found

    def _plane_starts(self, A, B, inside, active, pairs):
        """(pair, direction) of the Newton starts a scan in the plane through A, B and ∇n²(A)
        finds: ``connection_scan`` launch angles over the circle, and the secant root of every
        sign change of the signed miss between neighbours. For a linear n² every ray from A
        to B lies in that plane (a parabola in it); elsewhere the plane holds a start near
        each root that the field bends little out of it."""
        scan = PLANE_SCAN
        straight = dr.normalize(B - A)
        uphill = _uphill(self.medium.field, A, straight, self._gradient_spacing)
        normal = dr.cross(straight, uphill)
        spacing = 2.0 * math.pi / scan
        lanes = dr.arange(mi.UInt32, pairs * scan)
        pair = lanes // scan
        phi = mi.Float(lanes - pair * scan) * spacing - math.pi
        straight_s, uphill_s = _take(straight, pair), _take(uphill, pair)
        shot = self._shoot(_take(A, pair), dr.cos(phi) * straight_s + dr.sin(phi) * uphill_s, _take(B, pair),
                           _take(inside, pair), _take(active, pair))
        f = dr.select(_take(active, pair), _signed_miss(shot, _take(normal, pair), _take(B, pair)), dr.nan)
        dr.eval(f)
        # Neighbours around the circle: the last angle's right neighbour is the first.
        right = dr.select(lanes - pair * scan == scan - 1, lanes + 1 - scan, lanes + 1)
        f_right = dr.gather(mi.Float, f, right)
        changes = ((f < 0) != (f_right < 0)) & dr.isfinite(f) & dr.isfinite(f_right)
        brackets = dr.compress(changes)
        pair_b = brackets // scan
        f_lo, f_hi = dr.gather(mi.Float, f, brackets), dr.gather(mi.Float, f_right, brackets)
        lo = dr.gather(mi.Float, phi, brackets)
        root = lo + spacing * dr.clip(f_lo / (f_lo - f_hi), 0.0, 1.0)
        return pair_b, dr.cos(root) * _take(straight, pair_b) + dr.sin(root) * _take(uphill, pair_b)

    def _newton(self, A, B, inside, active, pairs):
        """Newton on the two launch angles, from the plane scan's starts and ``starts`` more
        per pair around the straight direction; duplicates dropped."""
        pair_p, direction_p = self._plane_starts(A, B, inside, active, pairs)
        fixed = dr.arange(mi.UInt32, pairs * self.starts)
        pair_f = fixed // self.starts
        direction_f = _starts(dr.normalize(_take(B, pair_f) - _take(A, pair_f)), self.starts,
                              fixed - pair_f * self.starts)
        # Lanes sorted by pair (the duplicates' test compares neighbours of one pair).
        pair_np = np.concatenate([pair_f.numpy(), pair_p.numpy()]).astype(np.uint32)
        order = owned(mi.UInt32, np.argsort(pair_np, kind="stable").astype(np.uint32))
        per_pair = np.bincount(pair_np, minlength=pairs)
        pair = dr.gather(mi.UInt32, owned(mi.UInt32, pair_np), order)
        joined = mi.Vector3f(*(dr.concat([direction_f[a], direction_p[a]]) for a in range(3)))
        return self.solve_from(pair, per_pair, _take(joined, order), A, B, inside, active)

    def solve_from(self, pair, per_pair, direction, A, B, inside, active):
        """:class:`Connections` of Newton started from ``direction`` (one lane per start, of
        pair ``pair``, sorted by pair; ``per_pair`` (numpy) counts each pair's starts), the
        duplicates dropped. ``A``, ``B``, ``inside``, ``active``: one lane per pair."""
        pairs = dr.width(B)
        A_s, B_s = _take(mi.Point3f(A) + dr.zeros(mi.Point3f, pairs), pair), _take(B, pair)
        inside_s = dr.gather(mi.Bool, mi.Bool(inside) | dr.zeros(mi.Bool, pairs), pair)
        active_s = dr.gather(mi.Bool, mi.Bool(active) & dr.full(mi.Bool, True, pairs), pair)
        direction = self._solve(A_s, B_s, inside_s, active_s, direction)
        found, tangents = self._finish(pair, A_s, direction, B_s, inside_s, active_s, pairs)
        unconverged = dr.zeros(mi.UInt32, pairs)
        dr.scatter_add(unconverged, mi.UInt32(1), pair, active_s & ~found.found)
        self._drop_duplicates(found, pair, per_pair, pairs, tangents)
        found.unconverged = unconverged
        return found

    def _solve(self, A, B, inside, solving, direction):
        """Newton on the two launch angles from ``direction`` where ``solving``: the launch
        direction that reaches B (within the tolerance) or the nearest one found. A trial that
        does not come nearer B than the best direction so far halves the step taken from it."""
        best, best_miss = mi.Vector3f(direction), dr.full(mi.Float, dr.inf, dr.width(direction))
        step = dr.zeros(mi.Vector3f, dr.width(direction))
        solving = mi.Bool(solving)
        for _ in range(self.iterations):
            shot, dp1, dp2, e1, e2 = self._shoot_with_tangents(A, direction, B, inside, solving)
            nearer = solving & (shot.distance < best_miss)
            best = dr.select(nearer, direction, best)
            best_miss = dr.select(nearer, shot.distance, best_miss)
            solving &= best_miss > self._tolerance
            newton, turn = newton_step(shot.point, shot.direction, B, dp1, dp2, e1, e2)
            step = dr.select(nearer, newton, 0.5 * step)
            solving &= dr.isfinite(turn) | ~nearer
            solving &= dr.norm(step) > MIN_TURN
            direction = dr.select(solving, dr.normalize(best + step), best)
            dr.eval(direction, best, best_miss, step, solving)
            if not dr.any(solving)[0]:
                break
        return direction

    def _drop_duplicates(self, found, pair, per_pair, pairs, tangents):
        """Unsets ``found.found`` where a candidate's root is an earlier candidate's of the same
        pair, and sets ``found.count``. The candidates are sorted by pair; ``per_pair`` (numpy)
        counts them. ``tangents`` (∂p/∂α₁, ∂p/∂α₂, e₁, e₂ per candidate,
        :meth:`_shoot_with_tangents`): two candidates are one root where their launch
        directions lie within :data:`DUPLICATE_SPREAD` tolerances / √J and the ray tube maps
        their difference to less than :data:`DUPLICATE_MISS` tolerances across the ray: roots
        of neighbouring branches may lie closer in direction than the spread, never that close
        at B."""
        width = dr.width(pair)
        first = np.concatenate([[0], np.cumsum(per_pair)[:-1]]).astype(np.uint32)
        spread = DUPLICATE_SPREAD * self._tolerance / dr.sqrt(dr.maximum(found.jacobian, 1e-30))
        lane = dr.arange(mi.UInt32, width)
        rank = lane - dr.gather(mi.UInt32, owned(mi.UInt32, first), pair)
        dr.eval(rank, spread)

        # Each candidate against every earlier one of its pair, in a symbolic loop: unrolled in
        # Python, the comparisons would make a kernel as long as the most candidates a pair has
        # (hundreds through a closed furnace's mirrors), compiled anew for every count.
        def compare(earlier, duplicate):
            other = lane - earlier
            same = _same_ray(_take(found.direction, other) - found.direction, tangents, found.arrival, spread,
                             self._tolerance)
            duplicate |= dr.gather(mi.Bool, found.found, other) & same
            return earlier + 1, duplicate

        _, duplicate = dr.while_loop((dr.ones(mi.UInt32, width), dr.zeros(mi.Bool, width)),
                                     lambda earlier, duplicate: earlier <= rank, compare,
                                     labels=("earlier", "duplicate"))
        found.found &= ~duplicate
        count = dr.zeros(mi.UInt32, pairs)
        dr.scatter_add(count, mi.UInt32(1), pair, found.found)
        found.count = count


def miss_rate(connections, A, inside, samples, seed=0, toward=None):
    """The share of connections the solver misses, measured on points known to be reached:
    rays leave each A in uniform directions (or, with ``toward``, aimed at points uniform in
    that box), B is the marched ray's point at a uniform arc length in (0, one scene
    diagonal) (rays that end before it, at a surface or by escaping, make no pair), and a
    pair is missed when no connection found is that ray (:func:`miss_summary`). It is the missed share of the measure dΩ(A) ds
    (weighted by the aiming density with ``toward``) over the rays' first diagonal.

    Parameters
    ----------
    connections : PointConnections
    A : mi.Point3f
        Start points; each gets ``samples`` rays.
    inside : mi.Bool
        Whether each A lies in the medium.
    samples : int
        Rays per start point, >= 1.
    seed : int
        The directions' and arc lengths' random stream.
    toward : pair of 3-sequences, optional
        A box (min, max) to aim the rays at: a camera outside the medium toward it.

    Returns a dict: ``pairs`` (rays that made a point B), ``missed``, ``miss_rate`` and its
    binomial ``standard_error``.
    """
    samples = read_integer({"samples": samples}, "samples", 1, minimum=1)
    A = mi.Point3f(A)
    starts = dr.width(A)
    start = dr.arange(mi.UInt32, starts * samples) // samples
    sampler = mi.load_dict({"type": "independent"})
    sampler.seed(seed, starts * samples)
    origin = _take(A, start)
    if toward is None:
        direction = mi.warp.square_to_uniform_sphere(sampler.next_2d())
    else:
        low, high = (mi.Point3f(*(dr.opaque(mi.Float, float(c)) for c in corner)) for corner in toward)
        aim = low + (high - low) * mi.Vector3f(sampler.next_1d(), sampler.next_1d(), sampler.next_1d())
        direction = dr.normalize(aim - origin)
    arc = sampler.next_1d() * dr.opaque(mi.Float, connections.diagonal)
    inside = dr.gather(mi.Bool, mi.Bool(inside) | dr.zeros(mi.Bool, starts), start)
    target = _point_at(connections, origin, direction, inside, arc)
    made = dr.isfinite(target.x)
    found = connections.connect(origin, target, inside, made)
    return miss_summary(connections, found, origin, direction, target, inside, made)[0]


@dataclasses.dataclass
class _Walk:
    point: mi.Point3f     # the point at the wanted arc length (NaN until reached)
    travelled: mi.Float   # arc length of the pieces so far


def onward(connections, event, bounces):
    """(going, next direction) of a plain walk along a connection's ray: on through index faces
    and null surfaces, reflected by the planar mirrors as ``connections`` follows them
    (``bounces``: its opaque bound), ended by any other surface."""
    going = (event.kind == marcher.FACE) | (event.kind == marcher.PASS)
    direction = event.direction
    if connections._is_mirror is not None:
        reflects, _, direction = mirrors.mirror_reflection(connections._is_mirror, event, bounces, True)
        going |= reflects
    return going, direction


def _point_at(connections, origin, direction, inside, arc):
    """The point at arc length ``arc`` along the marched rays (NaN where they end before), through
    the planar mirrors as ``connections`` follows them."""
    width = dr.width(arc)

    bounces = dr.opaque(mi.UInt32, connections.mirror_bounces)

    def on_event(event, s, sampler):
        finite = dr.isfinite(event.length)
        length = dr.select(finite, event.length, dr.inf)
        here = ~dr.isfinite(s.point.x) & (s.travelled + length >= arc)
        s.point = dr.select(here, dr.fma(event.direction, arc - s.travelled, event.origin), s.point)
        s.travelled += dr.select(finite, event.length, 0.0)
        going, d = onward(connections, event, bounces)
        return s, d, going & ~dr.isfinite(s.point.x)

    state = _Walk(point=dr.full(mi.Point3f, dr.nan, width), travelled=dr.zeros(mi.Float, width))
    connections._sampler.seed(0, width)
    state, _ = marcher.march(connections.scene, connections.medium, origin, direction, inside, connections._sampler,
                             on_event, state, sample_scattering=False, report_faces=True)
    return state.point
