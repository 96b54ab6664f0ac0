"""Refractive-index fields over a medium's bounding box.

Each field answers one question for the marcher, :meth:`IndexField.piece`:
starting at ``p`` with direction ``d`` in cell ``cell``, how far does the ray
go straight, and which direction and cell does it have afterwards? Fields are
built from numpy data (validated, copied once to Dr.Jit) and answer with
Dr.Jit arithmetic, so they work inside symbolic loops in any JIT variant.

- :class:`ConstantField`: straight rays, no per-piece work at all.
- :class:`LayeredField`: cells of constant index along one axis (the thesis's
  1×R×1 grids). Runs of equal index are skipped in one step through
  precomputed tables; Snell's law at each face, total internal reflection
  where it says so. n·sin(angle to the layer normal) is conserved exactly.
- :class:`GridField`: a 3-D cell grid (numpy array or Mitsuba ``.vol``). An
  inner DDA walks cells of equal index and stops at the first change, so one
  straight piece costs one scene intersection however many cells it crosses.
- :class:`SmoothField`: n² given analytically (linear in position) or by a
  trilinear grid; the ray equation d/ds(n dx/ds) = ∇n is integrated in the
  parameter dτ = ds/n (x'' = ∇(n²)/2) with classical RK4, each step a chord.

Cell indices are integers carried in the marcher's state (a ``mi.Vector3i``)
rather than recomputed from positions, so a point on a face is never
ambiguous.
"""
import dataclasses
import math

import drjit as dr
import mitsuba as mi
import numpy as np

from nlvrl._device import owned

AXES = {"x": 0, "y": 1, "z": 2}


def _check_index_values(values, name):
    values = np.asarray(values, dtype=np.float64)
    if values.size == 0:
        raise ValueError(f"{name}: the index array is empty; give at least one cell")
    if not np.all(np.isfinite(values)) or np.any(values <= 0):
        bad = values[~(np.isfinite(values) & (values > 0))].ravel()[0]
        raise ValueError(f"{name}: refractive indices must be finite and > 0, got {bad}")
    return values


def _check_bbox(bbox_min, bbox_max):
    lo, hi = np.asarray(bbox_min, float).reshape(3), np.asarray(bbox_max, float).reshape(3)
    if not (np.all(np.isfinite(lo)) and np.all(np.isfinite(hi)) and np.all(hi > lo)):
        raise ValueError(f"bbox: need finite bbox_min < bbox_max on every axis, got {lo.tolist()} and {hi.tolist()}")
    return lo, hi


@dataclasses.dataclass(frozen=True)
class Piece:
    """One straight piece of a ray as the field sees it (surfaces ignored)."""
    direction: mi.Vector3f       # direction of the straight piece
    length: mi.Float             # distance to the next direction change (inf: none)
    next_direction: mi.Vector3f  # direction after that change
    next_cell: mi.Vector3i       # cell after that change
    total_internal_reflection: mi.Bool
    ior: mi.Float                # refractive index along the piece
    face_axis: mi.Int32          # the axis normal to the planar face that ends the piece; -1: none


class IndexField:
    """Interface shared by all fields; ``is_constant`` lets callers skip work."""
    is_constant = False

    def piece(self, p, d, cell):
        raise NotImplementedError

    def locate(self, p, d):
        """The cell holding ``p``, ties on faces broken towards ``d``."""
        return dr.zeros(mi.Vector3i, dr.width(p))

    def index_at(self, p):
        raise NotImplementedError


class ConstantField(IndexField):
    """A single index everywhere: straight rays at straight-ray cost."""
    is_constant = True

    def __init__(self, ior=1.0):
        self.ior = float(_check_index_values([ior], "ior")[0])

    def piece(self, p, d, cell):
        width = dr.width(p)
        return Piece(d, dr.full(mi.Float, dr.inf, width), d, cell, dr.zeros(mi.Bool, width),
                     dr.full(mi.Float, self.ior, width), dr.full(mi.Int32, -1, width))

    def index_at(self, p):
        return dr.full(mi.Float, self.ior, dr.width(p))


def _refract_axis(d, axis, n1, n2):
    """Snell's law at a face whose normal is coordinate ``axis``.

    The tangential part of n·d is conserved; when it cannot be the normal
    component flips instead: total internal reflection. The squared normal
    component after the face, times n2², is n2² − n1²·sin²θ1 =
    (n2 − n1)(n2 + n1) + (n1·cos θ1)²: written so, it has no cancellation at
    grazing angles (1 − sin²θ2 would round to multiples of 6e-8, i.e. normal
    components of at least 2.4e-4, and to 0). Where it is 0 the refracted
    ray would run along the face and never leave its layer: it reflects too.
    """
    normal_component = d[axis]
    n1_normal = n1 * normal_component
    n2_normal_sq = dr.fma(n2 - n1, n2 + n1, n1_normal * n1_normal)
    tir = n2_normal_sq <= 0.0
    refracted_normal = dr.copysign(dr.sqrt(dr.maximum(n2_normal_sq, 0.0)) / n2, normal_component)
    eta = n1 / n2
    out = mi.Vector3f(d)
    for a in range(3):
        if a == axis:
            out[a] = dr.select(tir, -normal_component, refracted_normal)
        else:
            out[a] = dr.select(tir, d[a], d[a] * eta)
    return dr.normalize(out), tir


class LayeredField(IndexField):
    """Cells of constant index stacked along one axis of the box.

    Parameters: ``values`` (R per-cell indices, from low to high coordinate),
    ``bbox_min``/``bbox_max``, ``axis`` ('x', 'y' or 'z').
    """

    def __init__(self, values, bbox_min, bbox_max, axis="y"):
        if axis not in AXES:
            raise ValueError(f"ior_axis: must be one of 'x', 'y', 'z', got {axis!r}")
        values = _check_index_values(values, "ior_values").ravel()
        self.axis = AXES[axis]
        self.bbox_min, self.bbox_max = _check_bbox(bbox_min, bbox_max)
        self.resolution = values.size
        self.values_np = values
        self.cell_size = (self.bbox_max[self.axis] - self.bbox_min[self.axis]) / self.resolution
        # For each cell, the nearest face above/below where the index changes
        # (face j lies between cells j-1 and j); -1 when no change lies ahead.
        changes = np.flatnonzero(values[1:] != values[:-1]) + 1
        cells = np.arange(self.resolution)
        padded = np.append(changes, -1)  # index -1 of ``padded`` means "no change ahead"
        up = np.searchsorted(changes, cells + 1, side="left")
        face_up = padded[np.where(up < changes.size, up, -1)]
        down = np.searchsorted(changes, cells, side="right") - 1
        face_down = padded[down]
        # One gather per piece: row 2k + (going up) of ``runs`` holds, for cell
        # k, the coordinate of the face ending its run of equal index (±inf:
        # none), the index beyond it, the index in k, and the cell beyond it.
        runs = np.empty((self.resolution, 2, 4))
        lo = self.bbox_min[self.axis]
        for going_up, face, beyond, no_face in ((0, face_down, face_down - 1, -np.inf),
                                                (1, face_up, face_up, np.inf)):
            has_face = face >= 0
            beyond = np.where(has_face, beyond, cells)
            runs[:, going_up, 0] = np.where(has_face, lo + face * self.cell_size, no_face)
            runs[:, going_up, 1] = values[beyond]
            runs[:, going_up, 2] = values
            runs[:, going_up, 3] = beyond
        self.values = owned(mi.Float, values.astype(np.float32))
        self.runs = owned(mi.Float, runs.astype(np.float32).ravel())
        self.is_constant = changes.size == 0

    @classmethod
    def linear(cls, ior_bottom, ior_top, resolution, bbox_min, bbox_max, axis="y"):
        """The thesis profile: cell k has bottom + (top − bottom)·k/(R − 1)."""
        resolution = int(resolution)
        if resolution < 1:
            raise ValueError(f"ior_res: the number of index cells must be >= 1, got {resolution}")
        _check_index_values([ior_bottom, ior_top], "ior_bottom/ior_top")
        if resolution == 1:
            values = np.array([0.5 * (ior_bottom + ior_top)])
        else:
            values = ior_bottom + (ior_top - ior_bottom) * np.arange(resolution) / (resolution - 1)
        return cls(values, bbox_min, bbox_max, axis)

    def _cell_of(self, p, d):
        axis = self.axis
        c = (p[axis] - float(self.bbox_min[axis])) / float(self.cell_size)
        # On a face, a ray going down belongs to the lower cell.
        k = dr.select(d[axis] < 0, mi.Int32(dr.ceil(c)) - 1, mi.Int32(dr.floor(c)))
        return dr.clip(k, 0, self.resolution - 1)

    def locate(self, p, d):
        cell = dr.zeros(mi.Vector3i, dr.width(p))
        cell[self.axis] = self._cell_of(p, d)
        return cell

    def index_at(self, p):
        cell = self._cell_of(p, mi.Vector3f(1.0))
        return dr.gather(mi.Float, self.values, mi.UInt32(cell))

    def piece(self, p, d, cell):
        axis = self.axis
        k = cell[axis]
        run = dr.gather(mi.Vector4f, self.runs, mi.UInt32(2 * k + mi.Int32(d[axis] > 0)))
        face_coord, n2, n1, beyond = run.x, run.y, run.z, mi.Int32(run.w)
        # ±inf face coordinates (no change ahead) and d[axis] = 0 give a non-finite length.
        distance = (face_coord - p[axis]) / d[axis]
        has_face = dr.isfinite(distance)
        length = dr.select(has_face, dr.maximum(distance, 0.0), dr.inf)
        new_d, tir = _refract_axis(d, axis, n1, n2)
        tir &= has_face
        next_cell = mi.Vector3i(cell)
        next_cell[axis] = dr.select(tir, k, beyond)
        return Piece(d, length, dr.select(has_face, new_d, d), next_cell, tir, n1,
                     dr.full(mi.Int32, axis, dr.width(d)))


class GridField(IndexField):
    """A 3-D grid of constant-index cells, ``values[z, y, x]`` (Mitsuba's layout)."""

    def __init__(self, values, bbox_min, bbox_max, max_cells_per_piece=None):
        values = np.asarray(values, dtype=np.float64)
        if values.ndim == 4 and values.shape[-1] == 1:
            values = values[..., 0]
        if values.ndim != 3:
            raise ValueError(f"ior_grid: expected a 3-D array [z, y, x], got shape {values.shape}")
        _check_index_values(values, "ior_grid")
        self.bbox_min, self.bbox_max = _check_bbox(bbox_min, bbox_max)
        self.shape_zyx = values.shape
        self.resolution_xyz = np.array(values.shape[::-1])
        self.cell_size = (self.bbox_max - self.bbox_min) / self.resolution_xyz
        self.values_np = values
        self.values = owned(mi.Float, values.astype(np.float32).ravel())
        self.is_constant = bool(np.all(values == values.flat[0]))
        self.max_cells = int(max_cells_per_piece or self.resolution_xyz.sum() + 3)

    @classmethod
    def from_volume_file(cls, path, bbox_min, bbox_max):
        """Load a Mitsuba ``.vol`` grid file (single channel) as the index."""
        grid = mi.VolumeGrid(str(path))
        return cls(np.array(grid)[..., 0] if np.array(grid).ndim == 4 else np.array(grid), bbox_min, bbox_max)

    def _linear(self, cell):
        nx, ny, _ = (int(v) for v in self.resolution_xyz)
        return mi.UInt32((cell[2] * ny + cell[1]) * nx + cell[0])

    def locate(self, p, d):
        cell = dr.zeros(mi.Vector3i, dr.width(p))
        for a in range(3):
            c = (p[a] - float(self.bbox_min[a])) / float(self.cell_size[a])
            k = dr.select(d[a] < 0, mi.Int32(dr.ceil(c)) - 1, mi.Int32(dr.floor(c)))
            cell[a] = dr.clip(k, 0, int(self.resolution_xyz[a]) - 1)
        return cell

    def index_at(self, p):
        return dr.gather(mi.Float, self.values, self._linear(self.locate(p, mi.Vector3f(1.0))))

    def piece(self, p, d, cell):
        lo, size, res = self.bbox_min, self.cell_size, self.resolution_xyz
        width = dr.width(p)
        n_here = dr.gather(mi.Float, self.values, self._linear(cell))
        step = mi.Vector3i(0)
        t_next = mi.Vector3f(dr.inf)
        t_delta = mi.Vector3f(dr.inf)
        for a in range(3):
            positive = d[a] > 0
            step[a] = dr.select(positive, 1, dr.select(d[a] < 0, -1, 0))
            boundary = float(lo[a]) + mi.Float(cell[a] + dr.select(positive, 1, 0)) * float(size[a])
            t_next[a] = dr.select(d[a] != 0, dr.maximum((boundary - p[a]) / d[a], 0.0), dr.inf)
            t_delta[a] = dr.select(d[a] != 0, float(size[a]) / dr.abs(d[a]), dr.inf)

        def look_across(cur, t_next):
            """The nearest face of cell ``cur``: its axis and distance, the cell beyond, its index."""
            axis = dr.select((t_next[0] <= t_next[1]) & (t_next[0] <= t_next[2]), 0,
                             dr.select(t_next[1] <= t_next[2], 1, 2))
            t_cross = dr.select(axis == 0, t_next[0], dr.select(axis == 1, t_next[1], t_next[2]))
            nxt = mi.Vector3i(cur)
            inside = dr.isfinite(t_cross)
            for a in range(3):
                nxt[a] = dr.select(axis == a, cur[a] + step[a], cur[a])
                inside &= (nxt[a] >= 0) & (nxt[a] < int(res[a]))
            n_there = dr.gather(mi.Float, self.values, self._linear(dr.select(inside, nxt, cur)), inside)
            return axis, t_cross, nxt, inside, n_there

        def cross(cur, t_next, axis, nxt, advance):
            for a in range(3):
                moved = advance & (axis == a)
                cur[a] = dr.select(moved, nxt[a], cur[a])
                t_next[a] = dr.select(moved, t_next[a] + t_delta[a], t_next[a])
            return cur, t_next

        # The first face decides most pieces of a finely varying grid: no loop.
        axis, t_cross, nxt, inside, n_there = look_across(cell, t_next)
        change = inside & (n_there != n_here)
        t_face = dr.select(change, t_cross, dr.inf)
        n_next = dr.select(change, n_there, n_here)
        searching = inside & ~change
        cur, t_next = cross(mi.Vector3i(cell), t_next, axis, nxt, searching)

        # Otherwise walk cells of equal index; stop at the first face with a
        # change or at the box boundary (beyond it the scene geometry takes over).
        def walk(cur, t_next, t_face, face_axis, n_next, searching):
            def body(cur, t_next, t_face, face_axis, n_next, searching, steps):
                axis, t_cross, nxt, inside, n_there = look_across(cur, t_next)
                change = searching & inside & (n_there != n_here)
                t_face = dr.select(change, t_cross, t_face)
                face_axis = dr.select(change, axis, face_axis)
                n_next = dr.select(change, n_there, n_next)
                searching &= inside & ~change
                cur, t_next = cross(cur, t_next, axis, nxt, searching)
                return cur, t_next, t_face, face_axis, n_next, searching, steps + 1

            state = dr.while_loop((cur, t_next, t_face, face_axis, n_next, searching, dr.zeros(mi.UInt32, width)),
                                  lambda *s: s[5] & (s[6] < self.max_cells), body)
            return state[:5]

        def found(cur, t_next, t_face, face_axis, n_next, searching):
            return cur, t_next, t_face, face_axis, n_next

        cur, t_next, t_face, face_axis, n_next = dr.if_stmt(
            (cur, t_next, t_face, mi.Int32(axis), n_next, searching), searching, walk, found)

        has_face = dr.isfinite(t_face)
        new_d = mi.Vector3f(d)
        tir = dr.zeros(mi.Bool, width)
        for a in range(3):
            d_a, tir_a = _refract_axis(d, a, n_here, n_next)
            on_axis = has_face & (face_axis == a)
            new_d = dr.select(on_axis, d_a, new_d)
            tir |= on_axis & tir_a
        next_cell = mi.Vector3i(cur)
        for a in range(3):
            crossed = has_face & ~tir & (face_axis == a)
            next_cell[a] = dr.select(crossed, cur[a] + step[a], cur[a])
        return Piece(d, t_face, new_d, next_cell, tir, n_here, face_axis)


class SmoothField(IndexField):
    """A smooth index field; rays follow the ray equation, integrated by RK4.

    n² is either linear, n²(x) = n0² + g·(x − x0) (``gradient_n2`` = g), whose
    exact rays are parabolas x(τ) = x0 + n0 d0 τ + g τ²/4, or trilinear in a
    grid of n² samples at cell corners (``n2_grid[z, y, x]``). ``step`` is the
    arc length of each chord.
    """

    def __init__(self, bbox_min, bbox_max, step, n0=1.0, origin=None, gradient_n2=None, n2_grid=None):
        self.bbox_min, self.bbox_max = _check_bbox(bbox_min, bbox_max)
        if not (math.isfinite(step) and step > 0):
            raise ValueError(f"step: the ray-equation step must be finite and > 0, got {step}")
        self.step = float(step)
        if n2_grid is not None:
            grid = np.asarray(n2_grid, float)
            if grid.ndim != 3 or min(grid.shape) < 2:
                raise ValueError(f"n2_grid: need a 3-D array [z, y, x] with >= 2 samples per axis, got {grid.shape}")
            _check_index_values(np.sqrt(np.maximum(grid, 0)) * (grid > 0) + (grid <= 0) * -1, "n2_grid")
            self.grid_shape_zyx = grid.shape
            self.n2 = owned(mi.Float, grid.astype(np.float32).ravel())
            self.gradient = None
        else:
            _check_index_values([n0], "n0")
            self.n0 = float(n0)
            self.origin = np.asarray(origin if origin is not None else self.bbox_min, float)
            self.gradient = np.asarray(gradient_n2 if gradient_n2 is not None else (0, 0, 0), float)
            corners = np.array(np.meshgrid(*zip(self.bbox_min, self.bbox_max))).reshape(3, -1).T
            n2_corners = self.n0 ** 2 + (corners - self.origin) @ self.gradient
            if np.any(n2_corners <= 0):
                raise ValueError("gradient_n2: n² becomes <= 0 inside the box; reduce the gradient")
        self.is_constant = self.gradient is not None and not np.any(self.gradient)

    def n2_and_gradient(self, x):
        """n²(x) and ∇n²(x)."""
        if self.gradient is not None:
            g = mi.Vector3f(*(float(v) for v in self.gradient))
            o = mi.Point3f(*(float(v) for v in self.origin))
            return self.n0 ** 2 + dr.dot(g, x - o), g
        nz, ny, nx = self.grid_shape_zyx
        res = (nx, ny, nz)
        f = [dr.clip((x[a] - float(self.bbox_min[a])) / float(self.bbox_max[a] - self.bbox_min[a]) * (res[a] - 1),
                     0.0, res[a] - 1.0001) for a in range(3)]
        i = [mi.Int32(dr.floor(v)) for v in f]
        w = [f[a] - mi.Float(i[a]) for a in range(3)]
        value = mi.Float(0.0)
        grad = mi.Vector3f(0.0)
        for corner in range(8):
            bits = [(corner >> a) & 1 for a in range(3)]
            index = mi.UInt32(((i[2] + bits[2]) * ny + (i[1] + bits[1])) * nx + (i[0] + bits[0]))
            sample = dr.gather(mi.Float, self.n2, index)
            weights = [w[a] if bits[a] else 1.0 - w[a] for a in range(3)]
            value += sample * weights[0] * weights[1] * weights[2]
            for a in range(3):
                others = [weights[b] for b in range(3) if b != a]
                sign = 1.0 if bits[a] else -1.0
                grad[a] += sample * sign * others[0] * others[1] * (res[a] - 1) / float(self.bbox_max[a] - self.bbox_min[a])
        return value, grad

    def index_at(self, p):
        return dr.sqrt(dr.maximum(self.n2_and_gradient(p)[0], 1e-12))

    def piece(self, p, d, cell):
        # One RK4 step of x'' = ∇(n²)/2 in τ = ∫ ds/n, with dτ = step/n.
        n2, _ = self.n2_and_gradient(p)
        n = dr.sqrt(n2)
        dtau = self.step / n
        v0 = n * d

        def accel(x):
            return 0.5 * self.n2_and_gradient(x)[1]

        k1x, k1v = v0, accel(p)
        k2x, k2v = v0 + 0.5 * dtau * k1v, accel(p + 0.5 * dtau * k1x)
        k3x, k3v = v0 + 0.5 * dtau * k2v, accel(p + 0.5 * dtau * k2x)
        k4x, k4v = v0 + dtau * k3v, accel(p + dtau * k3x)
        x1 = p + dtau / 6.0 * (k1x + 2 * k2x + 2 * k3x + k4x)
        v1 = v0 + dtau / 6.0 * (k1v + 2 * k2v + 2 * k3v + k4v)
        chord = x1 - p
        length = dr.norm(chord)
        direction = dr.select(length > 0, chord / length, d)
        # The chord ends at no planar face: the direction turns by the step.
        return Piece(direction, length, dr.normalize(v1), cell, dr.zeros(mi.Bool, dr.width(p)), n,
                     dr.full(mi.Int32, -1, dr.width(p)))


def gladstone_dale_index(temperature, pressure, gladstone_dale_constant=2.26e-4, gas_constant=287.05):
    """Index of air from temperature [K] and pressure [Pa] (Gladstone–Dale law).

    n − 1 = K ρ with ρ = p / (R T) the ideal-gas density [kg/m³] and K the
    Gladstone–Dale constant [m³/kg] (2.26e-4 for air in visible light).
    Works on numpy arrays, e.g. a height profile for :class:`LayeredField`.
    """
    temperature = np.asarray(temperature, float)
    pressure = np.asarray(pressure, float)
    if np.any(~np.isfinite(temperature)) or np.any(temperature <= 0):
        raise ValueError("temperature: must be finite and > 0 kelvin")
    if np.any(~np.isfinite(pressure)) or np.any(pressure < 0):
        raise ValueError("pressure: must be finite and >= 0 pascal")
    return 1.0 + gladstone_dale_constant * pressure / (gas_constant * temperature)
