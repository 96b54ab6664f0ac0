r"""Curved connections from a pinhole camera to many points, seeded by one table of camera rays.

A light tracer connects every photon vertex to the camera. :class:`~nlvrl.media.point_connections.PointConnections`
finds the rays between two arbitrary points by scanning launch directions pair by pair, hundreds of
marches a pair. Here one end is always the pinhole C, so the scan is made once per render:
:class:`CameraConnections` traces a table of camera rays and inverts it for every point.

**The table.** ``camera_table`` × (as many in proportion to the film's height) rays leave C through
the nodes of a regular grid over the film, u_i = i/(U − 1), v_j = j/(V − 1) (Mitsuba's own
``sample_ray`` turns them into directions), and are marched as the connections march them (no
scattering, every piece, through null surfaces and ``mirror_bounces`` planar mirrors, ending at any
other surface with a BSDF). Past a mirror a ray's knots are unfolded (mapped back across the
mirrors it reflected in) and labelled with the mirror sequence, so the table stays a family of
unbroken rays, and a point is looked up at its apparent position through each sequence. Each
ray's position is kept at ``camera_table_knots`` knots of arc length, uniform from the scene's bounding box's nearest point to its farthest corner plus
:data:`~nlvrl.media.point_connections.ARC_DIAGONALS` diagonals (the connections' own reach). A
piece records the first and the last knot it crosses, and the knots between them lie on it, so
they are interpolated exactly; a ray that ends on a surface keeps its end point as its last knot,
and holds it for the knots past it (so the cells reach the surface).

**The inversion.** Four neighbouring rays and two neighbouring knots make a cell (a curved
hexahedron of the ray family). Every ray from C that reaches a point x passes through x inside
some cell, at film coordinates between the cell's rays: so each cell that contains x, under the
trilinear map of its eight corners, gives a seed, the film position (i + a)/(U − 1),
(j + b)/(V − 1) at x's trilinear coordinates (a, b, c). The cells are binned in a uniform grid of
voxels (the size of the median cell), so a point tests only the cells of its voxel. Newton on
the two launch angles (with the tangents the march carries where faces are planes, forward-mode
AD elsewhere: :meth:`~nlvrl.media.point_connections.PointConnections._shoot_with_tangents`)
takes each seed to the exact ray, with its arc length,
transmittance, mirror reflectances and the Jacobian J = dA⊥(x)/dΩ(C); seeds of one root from
neighbouring cells are one connection.

What it misses (``docs/design.md`` §16): a root in a cell whose rays part (a *torn* cell, wider
than :data:`TEAR` × the median cell at its knot: its rays split at a surface's edge or between
refraction and total reflection), two roots in one cell (closer than the table's spacing: near a
fold caustic where J → 0, and in finely layered fields where rays turn, one narrow branch per
turning face), and rays longer than the table's reach. In a layered field each point is also
connected by the per-pair layered scan over its seeds' launch angles (:meth:`CameraConnections.connect`),
which resolves those branches: one scan per mirror sequence, around that sequence's seeds, in
the plane its rays lie in once unfolded across its mirrors (those parallel or perpendicular to
the layer axis map the field onto itself). :func:`camera_miss_rate` measures the share missed
on the camera's own rays: 0 at constant index, 0.04% in the laser tank (0.5–0.7% in the other
shipped layered fields by the laxer test before 2026-12-25), 4–7% in smooth and grid ones (§16).

Parameters (``props``, read with :mod:`nlvrl.params`; each refused by name outside its range):

=================== ===== ======= ==========================================================
Name                Type  Default Meaning
=================== ===== ======= ==========================================================
camera_table        int   128     table rays along the film's width, in [8, 1024]
camera_table_knots  int   384     knots of arc length per table ray, in [8, 4096]
(connection_*)                    the Newton refinement's and the layered scan's settings,
                                  as :class:`~nlvrl.media.point_connections.PointConnections`
=================== ===== ======= ==========================================================

Example::

    camera = CameraConnections(scene, medium, sensor, {'camera_table': 96}, mirror_bounces=2)
    found = camera.connect(points)
    uv, importance = camera.importance(found.direction)      # the pixel, and W there
    weight = found.transmittance * found.throughput * importance / found.jacobian   # where found.found
"""
import dataclasses
import time

import drjit as dr
import mitsuba as mi
import numpy as np

from nlvrl._device import owned
from nlvrl.media import marcher, mirrors
from nlvrl.media.nonlinear import starts_inside
from nlvrl.media.point_connections import (ARC_DIAGONALS, MIN_TURN, PointConnections, _point_at, _take,
                                           miss_summary, newton_step, onward, read_counts)
from nlvrl.params import read_integer

#: Parameters: (default, minimum, maximum).
TABLE = (128, 8, 1024)
KNOTS = (384, 8, 4096)
#: A cell wider than this many times the median cell at its knot is torn (its rays part).
TEAR = 8.0
#: Slack of the trilinear coordinates of a cell that holds a point (seeds of a root on a face
#: of two cells are one connection after Newton).
CELL_SLACK = 0.02
#: Iterations of the trilinear inversion (Newton on the cell's map, from its centre).
TRILINEAR_ITERATIONS = 6
#: A seed's ray is searched for its point within this many knots of arc length of the seed's.
ARC_WINDOW = 2.0
#: Layered fields: a point's scan covers its seeds' launch angles and this many table rows
#: either side.
SCAN_ROWS = 16.0
#: The most voxels of the cell grid.
MAX_VOXELS = 1 << 23
#: Points connected per call by :func:`camera_measure`.
MEASURE_CHUNK = 5000


def _reorder(found, order):
    """``found`` (:class:`Connections`) with its candidates in ``order`` (per-pair fields kept)."""
    return dataclasses.replace(found, **{field.name: _take(getattr(found, field.name), order)
                                         for field in dataclasses.fields(found)
                                         if field.name not in ("count", "unconverged")})


def _put(target, value, index, active):
    """``target[index] = value`` where ``active`` (a scalar array or a 3-vector, in place)."""
    if dr.size_v(type(target)) == 3:
        for a in range(3):
            dr.scatter(target[a], value[a], index, active)
    else:
        dr.scatter(target, value, index, active)


def read_table_settings(props):
    """(rays along the film's width, knots per ray) from ``props``, each validated by name."""
    return tuple(read_counts(props, (("camera_table", TABLE), ("camera_table_knots", KNOTS))))


@dataclasses.dataclass
class _TableRay:
    """A table ray's march state: its arc length so far, the mirrors it reflected in (a code)
    and the affine map x ↦ M x + t that unfolds them (M by rows)."""
    travelled: mi.Float
    code: mi.UInt32
    row_0: mi.Vector3f
    row_1: mi.Vector3f
    row_2: mi.Vector3f
    shift: mi.Vector3f

    @staticmethod
    def start(width):
        rows = [dr.zeros(mi.Vector3f, width) for _ in range(3)]
        for a in range(3):
            rows[a][a] = dr.ones(mi.Float, width)
        return _TableRay(travelled=dr.zeros(mi.Float, width), code=dr.zeros(mi.UInt32, width), row_0=rows[0],
                         row_1=rows[1], row_2=rows[2], shift=dr.zeros(mi.Vector3f, width))

    def unfold(self, point):
        p = mi.Vector3f(point)
        return mi.Point3f(dr.dot(self.row_0, p), dr.dot(self.row_1, p), dr.dot(self.row_2, p)) + self.shift

    def reflect(self, active, normal, offset):
        """Compose the map with the reflection across the plane n·x = offset (where ``active``):
        M' = M (I − 2nnᵀ), t' = t + 2 offset M n."""
        along = [dr.dot(row, normal) for row in (self.row_0, self.row_1, self.row_2)]
        self.row_0 = dr.select(active, self.row_0 - 2.0 * along[0] * normal, self.row_0)
        self.row_1 = dr.select(active, self.row_1 - 2.0 * along[1] * normal, self.row_1)
        self.row_2 = dr.select(active, self.row_2 - 2.0 * along[2] * normal, self.row_2)
        self.shift = dr.select(active, self.shift + 2.0 * offset * mi.Vector3f(*along), self.shift)


class CameraConnections:
    """Curved rays from a pinhole ``sensor`` to points (module docstring).

    Parameters
    ----------
    scene : mi.Scene
    medium : NonlinearMedium or None
    sensor : mi.Sensor
        Mitsuba's ``perspective`` camera.
    props : mapping, optional
        ``camera_table``, ``camera_table_knots`` and the ``connection_*`` settings.
    mirror_bounces : int
        Reflections in planar mirrors a connection may take.

    ``record`` holds ``table_rays``, ``cells`` (cells binned), ``torn_cells``, ``table_s`` (the
    table's build) and, after each :meth:`connect`, ``seeds`` and ``connections``.
    """

    def __init__(self, scene, medium, sensor, props=None, mirror_bounces=0):
        props = props or {}
        self.table_width, self.knots = read_table_settings(props)
        if not dr.is_diff_v(mi.Float):
            raise ValueError(f"variant: curved camera connections differentiate the march and need an AD "
                             f"variant (llvm_ad_rgb, cuda_ad_rgb), got {mi.variant()}")
        self.solver = PointConnections(scene, medium, props, mirror_bounces=mirror_bounces)
        self.scene, self.medium, self.sensor = scene, medium, sensor
        transform = sensor.world_transform()
        self.camera = np.array(transform.translation(), np.float64).ravel()
        self.forward = np.array(dr.normalize(transform @ mi.Vector3f(0, 0, 1)), np.float64).ravel()
        # A Python bool: marches write their state into the arrays they are given.
        self.inside = bool(starts_inside(sensor.get_medium(), medium, 1)[0])
        width, height = (int(v) for v in sensor.film().crop_size())
        self.table_height = max(2, int(round(self.table_width * height / width)))
        self.record = {}
        self._build()

    # -- the table -------------------------------------------------------------------

    def film_directions(self, u, v):
        """The directions of the camera's rays through film positions (u, v) ∈ [0, 1]²."""
        rays, _ = self.sensor.sample_ray(0.0, 0.5, mi.Point2f(u, v), mi.Point2f(0.5))
        return mi.Vector3f(rays.d)

    def _arc_range(self):
        """(first knot's arc, knot spacing): from the scene box's nearest point to its farthest
        corner plus the connections' reach beyond it."""
        box = self.scene.bbox()
        low, high = np.array(box.min, np.float64).ravel(), np.array(box.max, np.float64).ravel()
        nearest = np.linalg.norm(self.camera - np.clip(self.camera, low, high))
        corners = np.array([[x, y, z] for x in (low[0], high[0]) for y in (low[1], high[1])
                            for z in (low[2], high[2])])
        farthest = np.max(np.linalg.norm(corners - self.camera, axis=1)) + ARC_DIAGONALS * self.solver.diagonal
        return nearest, (farthest - nearest) / (self.knots - 1)

    def _trace_table(self, first_arc, spacing):
        """The table: (knots, labels), (rays, knots, 3) float32 positions, NaN where a ray has
        none, and (rays, knots) mirror-sequence codes. Past a planar mirror a ray's knots are
        *unfolded*: mapped back across the mirrors it reflected in (the apparent positions of
        :class:`~nlvrl.media.mirrors.MirrorImage`), so the table stays a family of unbroken
        rays; the code says which mirrors, in the camera's order (:meth:`sequence_code`)."""
        U, V, K = self.table_width, self.table_height, self.knots
        lanes = dr.arange(mi.UInt32, U * V)
        row_length = dr.opaque(mi.UInt32, U, 1)
        j = lanes // row_length
        i = lanes - j * row_length
        u = mi.Float(i) / dr.opaque(mi.Float, U - 1, 1)
        v = mi.Float(j) / dr.opaque(mi.Float, V - 1, 1)
        direction = self.film_directions(u, v)
        knots = dr.full(mi.Float, dr.nan, 3 * U * V * K)
        labels = dr.zeros(mi.UInt32, U * V * K)
        first, step = dr.opaque(mi.Float, first_arc, 1), dr.opaque(mi.Float, spacing, 1)
        last_knot = dr.opaque(mi.Float, K - 1, 1)
        knot_count = dr.opaque(mi.UInt32, K, 1)
        reach = first + last_knot * step
        solver = self.solver
        is_mirror, bounces = solver._is_mirror, dr.opaque(mi.UInt32, solver.mirror_bounces)
        planes = [(mirrors.on_mirror([m], solver._mirror_labels), dr.opaque(mi.Vector3f, [float(c) for c in m.normal]),
                   dr.opaque(mi.Float, float(m.offset))) for m in solver.planar_mirrors]
        base = dr.opaque(mi.UInt32, len(planes) + 1, 1)

        def put(s, index, point, active):
            slot = lanes * knot_count + mi.UInt32(index)
            unfolded = s.unfold(point)
            for a in range(3):
                dr.scatter(knots, unfolded[a], slot * 3 + a, active)
            dr.scatter(labels, s.code, slot, active)

        def on_event(event, s, sampler):
            o, d = event.origin, event.direction
            finite = dr.isfinite(event.length)
            length = dr.select(finite, event.length, reach - s.travelled)
            start, end = s.travelled, s.travelled + length
            k_first = dr.maximum(dr.ceil((start - first) / step), 0.0)
            k_last = dr.minimum(dr.floor((end - first) / step), last_knot)
            crosses = (k_first <= k_last) & (length > 0)
            put(s, k_first, dr.fma(d, first + k_first * step - start, o), crosses)
            put(s, k_last, dr.fma(d, first + k_last * step - start, o), crosses)
            going = (event.kind == marcher.FACE) | (event.kind == marcher.PASS)
            if is_mirror is not None:
                reflects, _, d = mirrors.mirror_reflection(is_mirror, event, bounces, True)
                going |= reflects
                si = mi.SurfaceInteraction3f(event.si)
                for index, (on_plane, normal, offset) in enumerate(planes):
                    here = reflects & on_plane(si, reflects)
                    s.reflect(here, normal, offset)
                    s.code = dr.select(here, s.code * base + index + 1, s.code)
            # A ray that ends on a surface keeps the surface point as its last knot: in the
            # slot after the last crossed one, or in it where that knot lies within half a step.
            ends = (event.kind == marcher.SURFACE) & ~going
            after = dr.select(end - (first + k_last * step) < 0.5 * step, k_last, k_last + 1.0)
            put(s, dr.maximum(after, 0.0), dr.fma(event.direction, length, o),
                ends & (end >= first) & (after <= last_knot))
            s.travelled = end
            return s, d, going & (end < reach)

        sampler = mi.load_dict({"type": "independent"})
        sampler.seed(0, U * V)
        origin = mi.Point3f(*(dr.opaque(mi.Float, float(c), 1) for c in self.camera))
        marcher.march(self.scene, self.medium, origin + dr.zeros(mi.Point3f, U * V), direction,
                      dr.full(mi.Bool, self.inside, U * V), sampler, on_event, _TableRay.start(U * V),
                      sample_scattering=False, report_faces=True)
        return knots.numpy().reshape(U * V, K, 3), labels.numpy().reshape(U * V, K)

    def sequences(self):
        """(code, apparent transform or None) of every mirror sequence a connection may take:
        the direct one (code 0), then :func:`~nlvrl.media.mirrors.mirror_sequences`."""
        found = self.solver.planar_mirrors
        result = [(0, None)]
        for sequence in mirrors.mirror_sequences(len(found), self.solver.mirror_bounces) if found else []:
            code = 0
            for index in reversed(sequence):     # the camera's side first
                code = code * (len(found) + 1) + index + 1
            result.append((code, mirrors.MirrorImage.of([found[k] for k in sequence], self.camera)))
        return result

    def _scan_planes(self):
        """The mirror sequences the layered scan (:meth:`_scan`) can search: [(code, image)],
        ``image`` the sequence's :class:`~nlvrl.media.mirrors.MirrorImage`, or None where its
        plane is the direct rays' one. A sequence whose mirrors are each parallel or
        perpendicular to the layer axis maps the layered field onto itself, so unfolded across
        its mirrors its rays to x lie in the plane through C, the axis and x's apparent position;
        mirrors perpendicular to the axis keep that plane the direct one. Other sequences are
        left to the table alone."""
        if not self.solver.layered:
            return []
        axis = self.medium.field.axis
        across = [a for a in range(3) if a != axis]
        # The direct plane within float32 rounding of the mirrors' normals (scene-scale offsets).
        scale = np.array([1.0, 1.0, 1.0, max(self.solver.diagonal, 1.0)]) * 1e-6
        planes = []
        for code, image in self._sequences:
            if image is None:
                planes.append((code, None))
            elif all(abs(abs(mirror.normal[axis]) - 1.0) < 1e-6 or abs(mirror.normal[axis]) < 1e-6
                     for mirror in image.mirrors):
                direct = np.all(np.abs(image.apparent[across] - np.eye(4)[across]) <= scale)
                planes.append((code, None if direct else image))
        return planes

    @staticmethod
    def _hold_ends(knots, labels):
        """A ray that ended on a surface stays at its end point for the knots past it (in place),
        so the cells between it and neighbours that end a knot later still hold the points next
        to the surface (else those cells have a corner without a position and no point near an
        end surface gets a seed: a quarter of the curved Cornell box's camera rays within 0.02 of
        its walls were missed)."""
        rays, count = knots.shape[:2]
        valid = np.isfinite(knots[..., 0])
        last = np.where(valid.any(axis=1), count - 1 - np.argmax(valid[:, ::-1], axis=1), -1)
        ray, knot = np.nonzero((np.arange(count)[None, :] > last[:, None]) & (last[:, None] >= 0))
        knots[ray, knot] = knots[ray, last[ray]]
        labels[ray, knot] = labels[ray, last[ray]]

    @staticmethod
    def _interpolate_gaps(knots, labels):
        """Fills the knots between a piece's first and last (they lie on it, past the same
        mirrors), in place."""
        rays, count = knots.shape[:2]
        valid = np.isfinite(knots[..., 0])
        index = np.broadcast_to(np.arange(count), (rays, count))
        before = np.maximum.accumulate(np.where(valid, index, -1), axis=1)
        after = np.minimum.accumulate(np.where(valid, index, count)[:, ::-1], axis=1)[:, ::-1]
        gap = ~valid & (before >= 0) & (after < count)
        ray, knot = np.nonzero(gap)
        lo, hi = before[ray, knot], after[ray, knot]
        t = ((knot - lo) / (hi - lo))[:, None]
        knots[ray, knot] = knots[ray, lo] + t * (knots[ray, hi] - knots[ray, lo])
        labels[ray, knot] = labels[ray, lo]

    def _build(self):
        """Traces the table and bins its cells in a voxel grid (module docstring)."""
        start = time.perf_counter()
        first_arc, spacing = self._arc_range()
        U, V, K = self.table_width, self.table_height, self.knots
        knots, labels = self._trace_table(first_arc, spacing)
        self._interpolate_gaps(knots, labels)
        self._hold_ends(knots, labels)
        grid = knots.reshape(V, U, K, 3)
        label_grid = labels.reshape(V, U, K)
        # The eight corners' extent per cell (j, i, k), reduced one axis at a time; fmin and
        # fmax pass over NaN, and cells with a NaN corner are not kept.
        def pairwise(values, reduce):
            values = reduce(values[:, :, :-1], values[:, :, 1:])
            values = reduce(values[:, :-1], values[:, 1:])
            return reduce(values[:-1], values[1:])
        low, high = pairwise(grid, np.fmin), pairwise(grid, np.fmax)
        # Unfolded, the rays run on through the mirrors: a cell whose corners passed different
        # mirrors (at most two sequences) holds the points of either.
        finite = pairwise(np.isfinite(grid[..., 0]), np.logical_and)
        label_low, label_high = pairwise(label_grid, np.minimum), pairwise(label_grid, np.maximum)
        # Each mirror sequence's cells lie in the image of the scene's box through its mirrors.
        box = self.scene.bbox()
        box_low, box_high = np.array(box.min, np.float64).ravel(), np.array(box.max, np.float64).ravel()
        margin = 1e-4 * self.solver.diagonal
        corners = np.array([[x, y, z] for x in (box_low[0], box_high[0]) for y in (box_low[1], box_high[1])
                            for z in (box_low[2], box_high[2])])
        self._sequences = self.sequences()
        codes = np.array([code for code, _ in self._sequences], np.int64)
        self._scan_planes_of = self._scan_planes()
        regions = np.array([[corners.min(0), corners.max(0)] if image is None else
                            [image.apparent_positions(corners).min(0), image.apparent_positions(corners).max(0)]
                            for _, image in self._sequences])
        order_codes = np.argsort(codes)

        def in_region(label):
            which = order_codes[np.clip(np.searchsorted(codes[order_codes], label), 0, len(codes) - 1)]
            region_low, region_high = regions[which, 0] - margin, regions[which, 1] + margin
            return (codes[which] == label) & np.all(high >= region_low, axis=-1) & \
                np.all(low <= region_high, axis=-1)
        in_box = finite & (in_region(label_low) | in_region(label_high))
        extent = np.where(in_box, np.max(high - low, axis=-1), np.nan)
        typical = np.full(K - 1, np.inf)
        per_knot = np.moveaxis(extent, 2, 0).reshape(K - 1, -1)
        occupied = np.any(np.isfinite(per_knot), axis=1)
        typical[occupied] = np.nanmedian(per_knot[occupied], axis=1)
        torn = in_box & (extent > TEAR * typical[None, None, :])
        kept = in_box & ~torn
        cell = np.flatnonzero(kept)
        cell_low, cell_high = low.reshape(-1, 3)[cell], high.reshape(-1, 3)[cell]
        # Voxels of the median cell's size, no more than MAX_VOXELS over the boxes' images.
        grid_low, grid_high = regions[:, 0].min(0) - margin, regions[:, 1].max(0) + margin
        size = grid_high - grid_low
        voxel = max(float(np.median(np.max(cell_high - cell_low, axis=1))) if len(cell) else 1.0,
                    float(np.prod(size) / MAX_VOXELS) ** (1.0 / 3.0), 1e-6 * self.solver.diagonal)
        shape = np.maximum(np.ceil(size / voxel).astype(np.int64), 1)
        origin = grid_low
        first_voxel = np.clip(np.floor((cell_low - origin) / voxel).astype(np.int64), 0, shape - 1)
        last_voxel = np.clip(np.floor((cell_high - origin) / voxel).astype(np.int64), 0, shape - 1)
        span = last_voxel - first_voxel + 1
        per_cell = np.prod(span, axis=1)
        owner = np.repeat(np.arange(len(cell)), per_cell)
        rank = np.arange(len(owner)) - np.repeat(np.cumsum(per_cell) - per_cell, per_cell)
        sx, sy = span[owner, 0], span[owner, 1]
        offset = np.stack([rank % sx, (rank // sx) % sy, rank // (sx * sy)], axis=1)
        at = first_voxel[owner] + offset
        voxel_id = (at[:, 2] * shape[1] + at[:, 1]) * shape[0] + at[:, 0]
        order = np.argsort(voxel_id)
        starts = np.zeros(int(np.prod(shape)) + 1, np.int64)
        np.cumsum(np.bincount(voxel_id, minlength=int(np.prod(shape))), out=starts[1:])
        self._knots = owned(mi.Float, np.ascontiguousarray(knots.ravel()))
        binned = cell[owner[order]]
        self._cell_labels = (owned(mi.UInt32, label_low.ravel()[binned].astype(np.uint32)),
                             owned(mi.UInt32, label_high.ravel()[binned].astype(np.uint32)))
        self._voxel_starts = owned(mi.UInt32, starts.astype(np.uint32))
        self._voxel_cells = owned(mi.UInt32, binned.astype(np.uint32))
        self._voxel_starts_np = starts
        self._grid = (origin, voxel, shape)
        self._arc = (first_arc, spacing)
        self.record = {"table_rays": U * V, "cells": int(len(cell)), "torn_cells": int(torn.sum()),
                       "voxels": int(np.prod(shape)), "cell_voxels": int(len(owner)),
                       "table_s": time.perf_counter() - start}

    # -- the inversion ---------------------------------------------------------------

    def _candidates(self, points):
        """(point, entry, code, apparent point) of every cell binned in the voxel of each point's
        apparent position through each mirror sequence, sorted by point: ``entry`` indexes the
        voxels' cell list, and the cell must carry ``code``."""
        origin, voxel, shape = self._grid
        p = np.asarray(points.numpy(), np.float64).reshape(3, -1).T
        parts = []
        for code, image in self._sequences:
            seen = p if image is None else image.apparent_positions(p)
            at = np.floor((seen - origin) / voxel).astype(np.int64)
            inside = np.all((at >= 0) & (at < shape), axis=1) & np.all(np.isfinite(seen), axis=1)
            at = np.clip(at, 0, shape - 1)
            voxel_id = (at[:, 2] * shape[1] + at[:, 1]) * shape[0] + at[:, 0]
            begin = self._voxel_starts_np[voxel_id]
            count = np.where(inside, self._voxel_starts_np[voxel_id + 1] - begin, 0)
            point = np.repeat(np.arange(len(p)), count)
            entry = np.repeat(begin, count) + (np.arange(len(point)) - np.repeat(np.cumsum(count) - count, count))
            parts.append((point, entry, np.full(len(point), code), seen[point]))
        point, entry, code, seen = (np.concatenate(column) for column in zip(*parts))
        order = np.argsort(point, kind="stable")
        return (owned(mi.UInt32, point[order].astype(np.uint32)), owned(mi.UInt32, entry[order].astype(np.uint32)),
                owned(mi.UInt32, code[order].astype(np.uint32)),
                owned(mi.Point3f, np.ascontiguousarray(seen[order].T.astype(np.float32))))

    def _seeds(self, points):
        """(point, film u, film v, arc length, mirror sequence code) of the cells that hold each
        point (module docstring), the arc length being the table's at the point."""
        U, V, K = self.table_width, self.table_height, self.knots
        point, entry, code, x = self._candidates(points)
        if dr.width(point) == 0:
            return point, mi.Float(), mi.Float(), mi.Float(), mi.UInt32()
        cell = dr.gather(mi.UInt32, self._voxel_cells, entry)
        cells_k, cells_i = dr.opaque(mi.UInt32, K - 1, 1), dr.opaque(mi.UInt32, U - 1, 1)
        k = cell % cells_k
        rest = cell // cells_k
        i = rest % cells_i
        j = rest // cells_i
        row, per_ray = dr.opaque(mi.UInt32, U, 1), dr.opaque(mi.UInt32, K, 1)

        def corner(dj, di, dk):
            slot = (((j + dj) * row + i + di) * per_ray + k + dk) * 3
            return mi.Point3f(*(dr.gather(mi.Float, self._knots, slot + a) for a in range(3)))

        c = {(dj, di, dk): corner(dj, di, dk) for dj in (0, 1) for di in (0, 1) for dk in (0, 1)}
        a = b = t = mi.Float(0.5) + dr.zeros(mi.Float, dr.width(point))
        for _ in range(TRILINEAR_ITERATIONS):
            # The trilinear map P(a, b, t) (a along i, b along j, t along the knots) and its columns.
            def lerp(w, p, q):
                return dr.fma(w, q - p, p)
            edge_t = {(dj, di): (c[dj, di, 0], c[dj, di, 1]) for dj in (0, 1) for di in (0, 1)}
            along = {key: lerp(t, *ends) for key, ends in edge_t.items()}
            d_along = {key: ends[1] - ends[0] for key, ends in edge_t.items()}
            low_j, high_j = lerp(a, along[0, 0], along[0, 1]), lerp(a, along[1, 0], along[1, 1])
            p = lerp(b, low_j, high_j)
            dp_da = lerp(b, along[0, 1] - along[0, 0], along[1, 1] - along[1, 0])
            dp_db = high_j - low_j
            dp_dt = lerp(b, lerp(a, d_along[0, 0], d_along[0, 1]), lerp(a, d_along[1, 0], d_along[1, 1]))
            r = x - p
            det = dr.dot(dp_da, dr.cross(dp_db, dp_dt))
            safe = dr.select(dr.abs(det) > 0, det, 1.0)
            a += dr.dot(r, dr.cross(dp_db, dp_dt)) / safe
            b += dr.dot(dp_da, dr.cross(r, dp_dt)) / safe
            t += dr.dot(dp_da, dr.cross(dp_db, r)) / safe
            a, b, t = (dr.clip(w, -0.5, 1.5) for w in (a, b, t))
        low, high = -CELL_SLACK, 1.0 + CELL_SLACK
        holds = (a >= low) & (a <= high) & (b >= low) & (b <= high) & (t >= low) & (t <= high) & (det != 0) & \
            ((dr.gather(mi.UInt32, self._cell_labels[0], entry) == code) |
             (dr.gather(mi.UInt32, self._cell_labels[1], entry) == code))
        kept = dr.compress(holds)
        u = (mi.Float(dr.gather(mi.UInt32, i, kept)) + dr.clip(dr.gather(mi.Float, a, kept), 0, 1)) / \
            dr.opaque(mi.Float, U - 1, 1)
        v = (mi.Float(dr.gather(mi.UInt32, j, kept)) + dr.clip(dr.gather(mi.Float, b, kept), 0, 1)) / \
            dr.opaque(mi.Float, V - 1, 1)
        first_arc, spacing = self._arc
        arc = dr.opaque(mi.Float, first_arc, 1) + dr.opaque(mi.Float, spacing, 1) * (
            mi.Float(dr.gather(mi.UInt32, k, kept)) + dr.gather(mi.Float, t, kept))
        return dr.gather(mi.UInt32, point, kept), u, v, arc, dr.gather(mi.UInt32, code, kept)

    def connect(self, points, active=True):
        """:class:`~nlvrl.media.point_connections.Connections` from the camera to ``points``
        (mi.Point3f, one lane each: ``pair`` indexes them), ``found`` set on the distinct rays.

        In a layered field the rays that turn split into one narrow branch per turning face,
        more than a table row holds (``docs/design.md`` §16): every point with a seed is also
        connected by the per-pair layered scan, over its seeds' launch angles (:meth:`_scan`),
        and those rays join the table's (duplicates dropped)."""
        points = mi.Point3f(points)
        count = dr.width(points)
        active = mi.Bool(active) | dr.zeros(mi.Bool, count)
        point, u, v, arc, code = self._seeds(points)
        seeds = dr.width(point)
        seeded = dr.gather(mi.Bool, active, point) if seeds else mi.Bool()
        found = self._refine(point, self.film_directions(u, v) if seeds else mi.Vector3f(), arc, points, seeded,
                             count)
        scanned = 0
        if seeds:
            # One scan per mirror sequence, in its plane, around the launch angles of its own
            # seeds (other sequences' seeds would widen and thin the window).
            seed_codes, seed_points, wanted = code.numpy(), point.numpy(), active.numpy()
            for sequence, image in self._scan_planes_of:
                in_plane = seed_codes == sequence
                flagged = np.zeros(count, bool)
                flagged[seed_points[in_plane]] = True
                flagged &= wanted
                if flagged.any():
                    scanned += int(flagged.sum())
                    in_plane_seeds = owned(mi.UInt32, np.flatnonzero(in_plane).astype(np.uint32))
                    found = self._join(found, self._scan(points, np.flatnonzero(flagged), seed_points[in_plane],
                                                         dr.gather(mi.Float, u, in_plane_seeds),
                                                         dr.gather(mi.Float, v, in_plane_seeds), image))
        self._near_clip(found)
        order = np.argsort(found.pair.numpy(), kind="stable")
        found = _reorder(found, owned(mi.UInt32, order.astype(np.uint32)))
        per_point = np.bincount(found.pair.numpy().astype(np.int64), minlength=count)
        self.solver._drop_duplicates(found, found.pair, per_point, count, tangents=self._tube(found, points))
        self.record.update(seeds=seeds, scanned=scanned,
                           connections=int(dr.sum(mi.UInt32(found.found))[0]) if dr.width(found.found) else 0,
                           unconverged=int(dr.sum(found.unconverged)[0]) if count else 0)
        return found

    def _tube(self, found, points):
        """(∂p/∂α₁, ∂p/∂α₂, e₁, e₂) of each candidate's ray at its point: the duplicates' test
        (the narrow branches of a layered field put distinct roots within the direction spread
        that one root's seeds reach)."""
        width = dr.width(found.pair)
        target = mi.Point3f(*(dr.gather(mi.Float, points[a], found.pair) for a in range(3)))
        camera = mi.Point3f(*(float(c) for c in self.camera)) + dr.zeros(mi.Point3f, width)
        window = dr.opaque(mi.Float, ARC_WINDOW * self._arc[1], 1)
        _, dp1, dp2, e1, e2 = self.solver._shoot_with_tangents(
            camera, found.direction, target, dr.full(mi.Bool, self.inside, width), mi.Bool(found.found),
            arc_window=(dr.maximum(found.arc_length - window, 0.0), found.arc_length + window))
        return dp1, dp2, e1, e2

    def _scan(self, points, which, seed_point, u, v, image=None):
        """The per-pair layered solver's connections from the camera to ``points[which]``,
        their ``pair`` the points' own indices, in the plane of the mirror sequence ``image``
        (a :class:`~nlvrl.media.mirrors.MirrorImage`; None: the direct rays'). Each point's scan
        covers the launch angles to the layer axis of its seeds (``seed_point``, film ``u``,
        ``v``), widened by :data:`SCAN_ROWS` table rows either side: a narrow window, so its
        angles resolve the branches that the table's rows do not."""
        subset = owned(mi.UInt32, which.astype(np.uint32))
        targets = mi.Point3f(*(dr.gather(mi.Float, points[a], subset) for a in range(3)))
        camera = mi.Point3f(*(float(c) for c in self.camera)) + dr.zeros(mi.Point3f, len(which))
        axis = np.zeros(3)
        axis[self.medium.field.axis] = 1.0
        angle = np.arccos(np.clip(self.film_directions(u, v).numpy().T @ axis, -1.0, 1.0))
        low, high = np.full(dr.width(points), np.inf), np.full(dr.width(points), -np.inf)
        np.minimum.at(low, seed_point, angle)
        np.maximum.at(high, seed_point, angle)
        # A table row's angle: the film's vertical field over its rows (rays to the film's corners).
        corners = self.film_directions(mi.Float(0.0, 0.0), mi.Float(0.0, 1.0)).numpy().T
        row = np.arccos(np.clip(corners[0] @ corners[1], -1.0, 1.0)) / (self.table_height - 1)
        window = (low[which] - SCAN_ROWS * row, high[which] + SCAN_ROWS * row)
        scanned = self.solver.connect(camera, targets, dr.full(mi.Bool, self.inside, len(which)), window=window,
                                      image=None if image is None else image.device_apparent())
        scanned.pair = dr.gather(mi.UInt32, subset, scanned.pair)
        unconverged = dr.zeros(mi.UInt32, dr.width(points))
        dr.scatter_add(unconverged, scanned.unconverged, subset)
        scanned.unconverged = unconverged
        return scanned

    @staticmethod
    def _join(a, b):
        """The candidates of two :class:`Connections` of the same points, one after the other
        (gathered at an opaque offset: ``dr.concat`` writes the first one's size into the kernel,
        which then compiles anew for every count)."""
        first, second = dr.width(a.pair), dr.width(b.pair)
        fields = {}
        index = dr.arange(mi.UInt32, first + second)
        offset = dr.opaque(mi.UInt32, first, 1)
        from_b = index >= offset
        for field in dataclasses.fields(a):
            if field.name in ("count", "unconverged"):
                continue
            x, y = getattr(a, field.name), getattr(b, field.name)
            if not (first and second):
                fields[field.name] = x if second == 0 else y
                continue
            fields[field.name] = dr.select(from_b, dr.gather(type(x), y, index - offset, from_b),
                                           dr.gather(type(x), x, index, ~from_b))
        return dataclasses.replace(a, **fields, unconverged=a.unconverged + b.unconverged)

    def _near_clip(self, found):
        """Camera rays start at the near-clip plane: a connection shorter is none, and a camera
        inside the medium sees no medium before it (in place)."""
        near = self.near_distance(found.direction)
        found.found &= found.arc_length > near
        if self.inside and self.solver._sigma_t > 0:
            found.optical_depth = dr.maximum(found.optical_depth - self.solver._sigma_t * near, 0.0)
            found.transmittance = dr.exp(-found.optical_depth)

    def _refine(self, pair, direction, arc, points, active, count):
        """Newton on the launch angles from each seed ``direction`` toward its point, with the
        march's tangents (``PointConnections._shoot_with_tangents``); a trial that does not come
        nearer than the best so far halves the step from it. Only the seeds not yet converged are
        marched again, and only within :data:`ARC_WINDOW` knots of the seed's ``arc``: the
        passage of the ray by the point that the seed's cell holds (a ray that comes back, or
        reflects, passes by again; that passage is another cell's seed). Returns the seeds'
        :class:`Connections` (duplicates not yet dropped)."""
        solver = self.solver
        seeds = dr.width(pair)
        B = mi.Point3f(*(dr.gather(mi.Float, points[a], pair) for a in range(3))) if seeds else mi.Point3f()
        fields = {"found": dr.zeros(mi.Bool, seeds), "direction": dr.zeros(mi.Vector3f, seeds),
                  "arrival": dr.zeros(mi.Vector3f, seeds), "endpoint": dr.zeros(mi.Point3f, seeds),
                  "miss": dr.full(mi.Float, dr.inf, seeds), "arc": dr.zeros(mi.Float, seeds),
                  "depth": dr.zeros(mi.Float, seeds), "inside_b": dr.zeros(mi.Bool, seeds),
                  "jacobian": dr.zeros(mi.Float, seeds), "throughput": dr.zeros(mi.Spectrum, seeds)}
        best, best_miss = mi.Vector3f(direction), dr.full(mi.Float, dr.inf, seeds)
        step, trial = dr.zeros(mi.Vector3f, seeds), mi.Vector3f(direction)
        lanes = dr.compress(mi.Bool(active)) if seeds else mi.UInt32()
        camera = mi.Point3f(*(dr.opaque(mi.Float, float(c), 1) for c in self.camera))
        window = dr.opaque(mi.Float, ARC_WINDOW * self._arc[1], 1)
        for _ in range(solver.iterations):
            m = dr.width(lanes)
            if m == 0:
                break
            d = _take(trial, lanes)
            target = _take(B, lanes)
            seed_arc = dr.gather(mi.Float, arc, lanes)
            shot, dp1, dp2, e1, e2 = solver._shoot_with_tangents(
                camera + dr.zeros(mi.Point3f, m), d, target, dr.full(mi.Bool, self.inside, m),
                dr.full(mi.Bool, True, m), arc_window=(dr.maximum(seed_arc - window, 0.0), seed_arc + window))
            p0, arrival, miss = shot.point, shot.direction, shot.distance
            jacobian = dr.abs(dr.dot(dr.cross(dp1, dp2), arrival))
            reached = (miss <= solver._tolerance) & (jacobian > 0)
            for name, value in (("found", mi.Bool(True)), ("direction", d), ("arrival", arrival),
                                ("endpoint", p0), ("miss", miss), ("arc", shot.arc),
                                ("depth", shot.optical_depth), ("inside_b", shot.inside), ("jacobian", jacobian),
                                ("throughput", shot.throughput)):
                _put(fields[name], value, lanes, reached)
            newton, turn = newton_step(p0, arrival, target, dp1, dp2, e1, e2)
            nearer = miss < dr.gather(mi.Float, best_miss, lanes)
            was_best, was_step = _take(best, lanes), _take(step, lanes)
            new_best = dr.select(nearer, d, was_best)
            new_step = dr.select(nearer, newton, 0.5 * was_step)
            going = ~reached & (dr.isfinite(turn) | ~nearer) & (dr.norm(new_step) > MIN_TURN)
            _put(best, new_best, lanes, True)
            _put(step, new_step, lanes, True)
            dr.scatter(best_miss, dr.minimum(miss, dr.gather(mi.Float, best_miss, lanes)), lanes)
            _put(trial, dr.normalize(new_best + new_step), lanes, going)
            dr.eval(fields, best, best_miss, step, trial, going)
            lanes = dr.gather(mi.UInt32, lanes, dr.compress(going))
        found = solver._connections(pair, fields["found"], fields["direction"], fields["arrival"],
                                    fields["endpoint"], fields["miss"], fields["arc"], fields["depth"],
                                    fields["inside_b"], fields["jacobian"], pairs=count,
                                    throughput=fields["throughput"])
        dr.scatter_add(found.unconverged, mi.UInt32(1), pair, mi.Bool(active) & ~found.found)
        return found

    def importance(self, direction):
        """(film position in pixels, importance W_e) of the camera's ray along ``direction``
        (Mitsuba's ``sample_direction`` at unit distance, so no 1/d² in it)."""
        it = dr.zeros(mi.Interaction3f, dr.width(direction))
        it.p = mi.Point3f(*(dr.opaque(mi.Float, float(c), 1) for c in self.camera)) + direction
        ds, importance = self.sensor.sample_direction(it, dr.zeros(mi.Point2f, dr.width(direction)), True)
        return ds.uv, dr.select(ds.pdf > 0, importance, 0.0)

    def near_distance(self, direction):
        """Arc length from the pinhole to the near-clip plane along ``direction``."""
        forward = mi.Vector3f(*(dr.opaque(mi.Float, float(c), 1) for c in self.forward))
        return dr.opaque(mi.Float, self.sensor.near_clip(), 1) / dr.maximum(dr.dot(direction, forward), 1e-30)




def camera_miss_rate(camera, samples, seed=0, details=False, film_rows=(0.0, 1.0)):
    """The share of connections :class:`CameraConnections` misses, measured on points known to
    be reached: film positions uniform over the film, the camera's ray marched (through the
    planar mirrors as the connections are) to an arc length uniform over one scene diagonal
    from the scene's box's nearest point (rays that end before it, or points outside the box,
    make no pair), and a pair missed when no connection found is that ray
    (:func:`~nlvrl.media.point_connections.miss_summary`: the ray's tube maps their launch
    directions' difference to within a few tolerances at the point). It is the missed share of the measure dΩ ds that a light tracer's vertices
    sample, over the rays' first diagonal in the scene.

    ``film_rows`` (low, high) in [0, 1] restricts the film positions to a band of rows (top: 0).

    Returns a dict: ``pairs``, ``missed``, ``miss_rate``, its binomial ``standard_error``; with
    ``details``, ``samples`` too: numpy arrays of each sample's ``point``, ``arc``, ``made`` and
    ``missed``.
    """
    samples = read_integer({"samples": samples}, "samples", 1, minimum=1)
    sampler = mi.load_dict({"type": "independent"})
    sampler.seed(seed, samples)
    low, high = (dr.opaque(mi.Float, float(bound), 1) for bound in film_rows)
    direction = camera.film_directions(sampler.next_1d(), low + (high - low) * sampler.next_1d())
    first_arc, _ = camera._arc
    arc = dr.opaque(mi.Float, first_arc, 1) + sampler.next_1d() * dr.opaque(mi.Float, camera.solver.diagonal, 1)
    origin = mi.Point3f(*(dr.opaque(mi.Float, float(c), 1) for c in camera.camera)) + dr.zeros(mi.Point3f, samples)
    dr.eval(direction, arc)     # the sampler's state must not enter the march's loop
    target = _point_at(camera.solver, origin, direction, dr.full(mi.Bool, camera.inside, samples), arc)
    box = camera.scene.bbox()
    made = dr.isfinite(target.x) & dr.all((target >= box.min) & (target <= box.max))
    found = camera.connect(dr.select(made, target, 0.0), made)
    result, missed = miss_summary(camera.solver, found, origin, direction, dr.select(made, target, 0.0),
                                  dr.full(mi.Bool, camera.inside, samples), made)
    if details:
        result["samples"] = {"point": target.numpy().T, "arc": arc.numpy(), "made": made.numpy(),
                             "missed": missed.numpy()}
    return result


@dataclasses.dataclass
class _Measure:
    integral: mi.Float      # ∫ T ds over the ray's pieces in the medium and the region so far
    travelled: mi.Float     # arc length marched


def _slab(origin, direction, length, low, high):
    """(t₀, t₁): the part of the piece origin + t·direction, t ∈ [0, length], inside the box."""
    t0, t1 = mi.Float(0.0), mi.Float(length)
    for a in range(3):
        inverse = 1.0 / direction[a]
        near, far = (low[a] - origin[a]) * inverse, (high[a] - origin[a]) * inverse
        flat = direction[a] == 0
        inside = (origin[a] >= low[a]) & (origin[a] <= high[a])
        near = dr.select(flat, dr.select(inside, -dr.inf, dr.inf), near)
        far = dr.select(flat, dr.select(inside, dr.inf, -dr.inf), far)
        t0, t1 = dr.maximum(t0, dr.minimum(near, far)), dr.minimum(t1, dr.maximum(near, far))
    return t0, t1


def camera_measure(camera, points, rays, region=None, seed=0, bands=((0.0, 1.0),)):
    """The volume-measure identity of the connections (``docs/design.md`` §16), by bands of film
    rows: for points x uniform in ``region`` (a box (low, high) inside the medium; default the
    scene's box), (V/N) Σ over each point's connections of W_e T / J estimates ∫ dV Σ W_e T / J,
    which the change of variables dV = J dω ds turns into ∫ dω W_e ∫ ds T over the camera's
    rays where they lie in the medium and the region: a plain march of ``rays`` camera rays
    (film positions uniform, through the planar mirrors as the connections go, to the table's
    reach) estimates that. A connection missed, one counted twice or a wrong J shows as a
    difference; no photon, phase function or index weight enters either side.

    Parameters: ``points`` and ``rays`` (ints >= 1), ``bands`` ((low, high) film-row fractions,
    top 0). Returns a dict of numpy arrays over the bands: ``connected`` and ``marched`` with
    their Monte Carlo ``connected_error`` and ``marched_error``, and ``z``, their difference
    over its error."""
    points = read_integer({"points": points}, "points", 1, minimum=1)
    rays = read_integer({"rays": rays}, "rays", 1, minimum=1)
    box = camera.scene.bbox()
    low, high = (np.asarray(corner, np.float64) for corner in (region or (box.min, box.max)))
    band_low, band_high = (np.array([band[k] for band in bands], np.float64) for k in (0, 1))
    solver = camera.solver
    first, spacing = camera._arc
    reach = dr.opaque(mi.Float, first + (camera.knots - 1) * spacing, 1)
    sigma_t = dr.opaque(mi.Float, solver._sigma_t, 1)
    low_d, high_d = (mi.Point3f(*(dr.opaque(mi.Float, float(c), 1) for c in corner)) for corner in (low, high))
    bounces = dr.opaque(mi.UInt32, solver.mirror_bounces)

    def on_event(event, s, sampler):
        finite = dr.isfinite(event.length)
        length = dr.minimum(dr.select(finite, event.length, 0.0), dr.maximum(reach - s.travelled, 0.0))
        t0, t1 = _slab(event.origin, event.direction, length, low_d, high_d)
        kept = event.inside & finite & (t1 > t0)
        attenuated = dr.exp(-event.optical_depth) * (dr.exp(-sigma_t * t0) - dr.exp(-sigma_t * t1)) / sigma_t
        s.integral += dr.select(kept, dr.select(sigma_t > 0, attenuated, t1 - t0), 0.0)
        s.travelled += length
        going, direction = onward(solver, event, bounces)
        return s, direction, going & (s.travelled < reach)

    sampler = mi.load_dict({"type": "independent"})
    sampler.seed(seed, rays)
    u, v = sampler.next_1d(), sampler.next_1d()
    direction = camera.film_directions(u, v)
    dr.eval(u, v, direction)      # the sampler's state must not enter the march's loop
    origin = mi.Point3f(*(dr.opaque(mi.Float, float(c), 1) for c in camera.camera)) + dr.zeros(mi.Point3f, rays)
    state, _ = marcher.march(camera.scene, camera.medium, origin, direction, dr.full(mi.Bool, camera.inside, rays),
                             sampler, on_event, _Measure(dr.zeros(mi.Float, rays), dr.zeros(mi.Float, rays)),
                             sample_scattering=False, report_faces=True)
    integral, row = state.integral.numpy().astype(np.float64), v.numpy().astype(np.float64)
    in_band = (row[None] >= band_low[:, None]) & (row[None] < band_high[:, None])
    per_ray = np.where(in_band, integral[None], 0.0)
    marched, marched_error = per_ray.mean(axis=1), per_ray.std(axis=1) / np.sqrt(rays)

    rng = np.random.default_rng(seed)
    volume = float(np.prod(high - low))
    height = float(camera.sensor.film().crop_size()[1])
    per_point = np.zeros((len(bands), points))
    for start in range(0, points, MEASURE_CHUNK):
        count = min(MEASURE_CHUNK, points - start)
        chunk = low + (high - low) * rng.random((count, 3))
        found = camera.connect(owned(mi.Point3f, np.ascontiguousarray(chunk.T.astype(np.float32))))
        made = dr.compress(found.found)
        if dr.width(made) == 0:
            continue
        uv, importance = camera.importance(_take(found.direction, made))
        weight = (importance[0] * dr.gather(mi.Float, found.transmittance, made) *
                  _take(found.throughput, made)[0] / dr.gather(mi.Float, found.jacobian, made)).numpy()
        pair = dr.gather(mi.UInt32, found.pair, made).numpy().astype(np.int64)
        landed = uv.y.numpy().astype(np.float64) / height
        for band in range(len(bands)):
            here = (landed >= band_low[band]) & (landed < band_high[band])
            per_point[band, start:start + count] += np.bincount(pair[here], weights=weight[here], minlength=count)
    per_point *= volume
    connected, connected_error = per_point.mean(axis=1), per_point.std(axis=1) / np.sqrt(points)
    error = np.hypot(connected_error, marched_error)
    return {"connected": connected, "connected_error": connected_error, "marched": marched,
            "marched_error": marched_error, "z": (connected - marched) / np.where(error > 0, error, np.inf)}
