"""A dense uniform grid over photons for beam and point radiance estimates.

Built in numpy, queried in Dr.Jit. Cells are at least twice the gathering
radius r and every photon is listed in each cell its r-ball overlaps (at most
eight). Then

- a point query needs only the cell holding the point: every photon within r
  of it is listed there;
- a beam query walks the cells the segment crosses (3-D DDA) and accepts a
  photon only in the cell that holds the photon's projection onto the segment,
  so each photon within r of the segment is counted exactly once.

The grid was chosen over Mitsuba's BVH of photon spheres because a beam query
needs every photon along the segment, which a closest-hit BVH query returns
one intersection at a time.
"""
import dataclasses

import drjit as dr
import mitsuba as mi
import numpy as np

from nlvrl._device import owned

MAX_CELLS = 1 << 22


@dataclasses.dataclass
class _Walk:
    cell: mi.Vector3i
    t_next: mi.Vector3f
    t: mi.Float
    total: mi.Spectrum
    visits: mi.UInt32


def _geometry(radius, bbox_min, bbox_max, max_cells):
    """(origin, cell size, resolution) of the grid over the box grown by ``radius``."""
    lo = np.asarray(bbox_min, float) - radius
    extent = np.asarray(bbox_max, float) + radius - lo
    cell = max(2.0 * radius, float(np.cbrt(np.prod(extent) / max_cells)))
    return lo, cell, np.maximum(np.ceil(extent / cell).astype(np.int64), 1)


def locality_order(positions, radius, bbox_min, bbox_max, max_cells=MAX_CELLS):
    """A permutation of ``positions`` that sorts them by the cell of the grid
    :class:`PhotonGrid` would build: callers that store photon data in this
    order make the photons of a cell neighbours in memory, so a query's
    gathers hit the cache."""
    positions = np.asarray(positions, np.float64).reshape(-1, 3)
    lo, cell, resolution = _geometry(float(radius), bbox_min, bbox_max, max_cells)
    ijk = np.clip(np.floor((positions - lo) / cell).astype(np.int64), 0, resolution - 1)
    return np.argsort((ijk[:, 2] * resolution[1] + ijk[:, 1]) * resolution[0] + ijk[:, 0], kind="stable")


class PhotonGrid:
    """Photon positions in a grid over ``bbox``; ``radius`` is the gather radius.

    The grid covers the box grown by the radius; photons farther outside can
    never be within the radius of a query in the box and are left out.
    """

    def __init__(self, positions, radius, bbox_min, bbox_max, max_cells=MAX_CELLS):
        positions = np.asarray(positions, np.float64).reshape(-1, 3)
        if not (np.isfinite(radius) and radius > 0):
            raise ValueError(f"radius: the gather radius must be finite and > 0, got {radius}")
        self.radius = float(radius)
        lo, cell, self.resolution = _geometry(self.radius, bbox_min, bbox_max, max_cells)
        self.cell_size = cell
        self.bbox_min, self.bbox_max = lo, lo + self.resolution * cell
        self.count = len(positions)

        # Each photon in every cell its ball overlaps (the 2×2×2 block from lo to hi).
        listed = np.flatnonzero(np.all((positions >= self.bbox_min) & (positions <= self.bbox_max), axis=1))
        inside = positions[listed]
        first = np.clip(np.floor((inside - self.radius - lo) / cell).astype(np.int64), 0, self.resolution - 1)
        last = np.clip(np.floor((inside + self.radius - lo) / cell).astype(np.int64), 0, self.resolution - 1)
        cells, owners = [], []
        for offset in np.ndindex(2, 2, 2):
            candidate = first + np.array(offset)
            keep = np.all(candidate <= last, axis=1)
            cells.append(self._linear_np(candidate[keep]))
            owners.append(listed[keep])
        cells, owners = np.concatenate(cells), np.concatenate(owners)
        order = np.argsort(cells, kind="stable")
        n_cells = int(np.prod(self.resolution))
        starts = np.concatenate([[0], np.cumsum(np.bincount(cells, minlength=n_cells))])
        self.cell_start = owned(mi.UInt32, starts.astype(np.uint32))
        self.entries = owned(mi.UInt32, owners[order].astype(np.uint32))
        self.positions = mi.Point3f(*(owned(mi.Float, positions[:, k].astype(np.float32)) for k in range(3)))
        self.nbytes = 4 * (n_cells + 1 + len(order) + 3 * self.count)
        # The grid's shape as opaque values: queries on grids of any radius or
        # extent share one compiled kernel.
        self._lo = mi.Point3f(*(dr.opaque(mi.Float, float(v)) for v in self.bbox_min))
        self._hi = mi.Point3f(*(dr.opaque(mi.Float, float(v)) for v in self.bbox_max))
        self._size = dr.opaque(mi.Float, self.cell_size)
        self._res = mi.Vector3i(*(dr.opaque(mi.Int32, int(v)) for v in self.resolution))
        self._radius_sq = dr.opaque(mi.Float, self.radius * self.radius)
        self._max_visits = dr.opaque(mi.UInt32, int(self.resolution.sum()) + 3)

    def _linear_np(self, ijk):
        nx, ny, _ = self.resolution
        return (ijk[:, 2] * ny + ijk[:, 1]) * nx + ijk[:, 0]

    def _linear(self, cell):
        return mi.UInt32((cell[2] * self._res[1] + cell[1]) * self._res[0] + cell[0])

    def _cell_of(self, p):
        cell = mi.Vector3i(0)
        for a in range(3):
            k = mi.Int32(dr.floor((p[a] - self._lo[a]) / self._size))
            cell[a] = dr.clip(k, 0, self._res[a] - 1)
        return cell

    def _for_each_in_cell(self, linear_cell, visit, total, active):
        """Sum ``visit(photon_index, active)`` over the photons listed in a cell."""
        begin = dr.gather(mi.UInt32, self.cell_start, linear_cell, active)
        end = dr.gather(mi.UInt32, self.cell_start, linear_cell + 1, active)
        j = dr.select(active, begin, end)

        def body(j, total):
            index = dr.gather(mi.UInt32, self.entries, j)
            total += visit(index, mi.Bool(True))
            return j + 1, total

        j, total = dr.while_loop((j, total), lambda j, total: j < end, body)
        return total

    def point_query(self, p, visit, active=True):
        """Σ ``visit(i, active)`` over photons i in the cell of ``p`` (the caller tests distance)."""
        if self.count == 0:
            return dr.zeros(mi.Spectrum, dr.width(p))
        total = dr.zeros(mi.Spectrum, dr.width(p))
        return self._for_each_in_cell(self._linear(self._cell_of(p)), visit, total, mi.Bool(active))

    def beam_query(self, origin, direction, length, visit, active=True):
        """Σ ``visit(i, t, active)`` over photons within ``radius`` of the segment,
        each counted once; ``t`` is the photon's projection on the segment."""
        width = dr.width(origin)
        if self.count == 0:
            return dr.zeros(mi.Spectrum, width)
        box = mi.BoundingBox3f(self._lo, self._hi)
        hit, t_enter, t_exit = box.ray_intersect(mi.Ray3f(origin, direction))
        t_start = dr.maximum(t_enter, 0.0)
        t_end = dr.minimum(t_exit, length)
        active = mi.Bool(active) & hit & (t_start < t_end)
        radius_sq = self._radius_sq
        size = self._size
        start_point = origin + direction * t_start
        step, t_delta = mi.Vector3i(0), mi.Vector3f(dr.inf)
        walk = _Walk(cell=self._cell_of(start_point), t_next=mi.Vector3f(dr.inf), t=mi.Float(t_start),
                     total=dr.zeros(mi.Spectrum, width), visits=dr.zeros(mi.UInt32, width))
        for a in range(3):
            positive = direction[a] > 0
            step[a] = dr.select(positive, 1, dr.select(direction[a] < 0, -1, 0))
            boundary = self._lo[a] + mi.Float(walk.cell[a] + dr.select(positive, 1, 0)) * size
            walk.t_next[a] = dr.select(direction[a] != 0, (boundary - origin[a]) / direction[a], dr.inf)
            t_delta[a] = dr.select(direction[a] != 0, size / dr.abs(direction[a]), dr.inf)
        max_visits = self._max_visits

        def body(walk):
            linear = self._linear(walk.cell)
            current = mi.Vector3i(walk.cell)

            def visit_photon(index, mask):
                p = dr.gather(mi.Point3f, self.positions, index, mask)
                t = dr.dot(p - origin, direction)
                offset = p - (origin + direction * t)
                near = mask & (t >= 0) & (t <= length) & (dr.squared_norm(offset) <= radius_sq)
                # Count the photon only where its projection lies: exactly once.
                own = near & dr.all(self._cell_of(origin + direction * t) == current)
                return dr.select(own, visit(index, t, own), 0.0)

            walk.total = self._for_each_in_cell(linear, visit_photon, walk.total, mi.Bool(True))
            axis = dr.select((walk.t_next[0] <= walk.t_next[1]) & (walk.t_next[0] <= walk.t_next[2]), 0,
                             dr.select(walk.t_next[1] <= walk.t_next[2], 1, 2))
            for a in range(3):
                moved = axis == a
                walk.t = dr.select(moved, walk.t_next[a], walk.t)
                walk.cell[a] = dr.select(moved, walk.cell[a] + step[a], walk.cell[a])
                walk.t_next[a] = dr.select(moved, walk.t_next[a] + t_delta[a], walk.t_next[a])
            walk.visits += 1
            return (walk,)

        def cond(walk):
            inside = dr.all((walk.cell >= 0) & (walk.cell < self._res))
            return active & inside & (walk.t < t_end) & (walk.visits < max_visits)

        (walk,) = dr.while_loop((walk,), cond, body)
        return walk.total
