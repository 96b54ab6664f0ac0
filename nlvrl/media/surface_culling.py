"""Which straight pieces of a path in the medium may meet a surface.

A finely layered or smooth medium cuts a path into thousands of straight
pieces, and most of them provably meet no surface. :class:`SurfaceCulling`
answers "may this piece hit a surface?" from a few axis-aligned boxes that
contain every surface of the scene, so that the marcher intersects only the
pieces that may. Two tests, cheapest first:

- a **ball**: around an earlier point of the path, the distance to the nearest
  box (less a round-off margin) is free of surfaces; while the path has
  travelled less than that since, no piece can meet one;
- the piece's **bounding box**, grown by the margin, meets no surface box.

The answers are conservative: a piece culled here would have found no surface
(``tests/test_marcher.py`` checks that the events are exactly those of
intersecting every piece, and the culling against scene queries).
"""
import drjit as dr
import mitsuba as mi
import numpy as np

MAX_SURFACE_BOXES = 32


def surface_boxes(scene, max_boxes=MAX_SURFACE_BOXES):
    """Axis-aligned boxes that together contain every surface of ``scene``.

    Triangles of a mesh that lie in one axis-aligned plane share a flat box
    (the faces of a cube, the walls of a Cornell box), the other triangles of
    a mesh share one box, and other shapes contribute their bounding box.
    Mesh boxes are computed from the vertices (a merged mesh's ``bbox()`` can
    be stale). Returns a numpy array ``[count, 2, 3]``, or None when there are
    more than ``max_boxes`` (the test would then cost more than it saves).
    """
    boxes = []
    for shape in scene.shapes():
        params = mi.traverse(shape) if shape.is_mesh() else None
        if params is None or "vertex_positions" not in params or "faces" not in params:
            bbox = shape.bbox()
            if not bbox.valid():
                return None
            boxes.append((np.array(bbox.min, float), np.array(bbox.max, float)))
            continue
        vertices = np.array(params["vertex_positions"], float).reshape(-1, 3)
        faces = np.array(params["faces"], np.int64).reshape(-1, 3)
        triangles = vertices[faces]
        lo, hi = triangles.min(axis=1), triangles.max(axis=1)
        tolerance = 1e-6 * max(float(np.abs(vertices).max(initial=0.0)), 1.0)
        flat = hi - lo <= tolerance
        # Group key: the flat axis and the plane's coordinate, or -1 for the rest.
        axis = np.where(flat.any(axis=1), flat.argmax(axis=1), -1)
        plane = np.where(axis >= 0, np.round(np.take_along_axis(lo, np.maximum(axis, 0)[:, None], 1)[:, 0]
                                             / tolerance), 0)
        keys, group = np.unique(np.stack([axis, plane], axis=1), axis=0, return_inverse=True)
        if len(boxes) + len(keys) > max_boxes:
            return None
        group_lo = np.full((len(keys), 3), np.inf)
        group_hi = np.full((len(keys), 3), -np.inf)
        np.minimum.at(group_lo, group.ravel(), lo)
        np.maximum.at(group_hi, group.ravel(), hi)
        boxes.extend(zip(group_lo, group_hi))
    return np.array(boxes).reshape(-1, 2, 3)


class SurfaceCulling:
    """The surface boxes of one scene and the round-off margin around them.

    The marcher keeps one value per lane, ``free``: the path length from the
    lane's position that surely meets no surface (0 after a surface crossing).
    """

    def __init__(self, boxes, margin):
        self.boxes = np.asarray(boxes, float)
        self.margin = float(margin)
        # Opaque corners: kernels do not depend on the geometry (objects moved between
        # renders, or the order in which Mitsuba lists the shapes).
        self._corners = [tuple(tuple(dr.opaque(mi.Float, float(v), 1) for v in corner) for corner in box)
                         for box in self.boxes]
        self._margin = dr.opaque(mi.Float, self.margin, 1)

    @classmethod
    def of_scene(cls, scene, max_boxes=MAX_SURFACE_BOXES):
        """The culling for ``scene``, or None where it has too many boxes to pay."""
        boxes = surface_boxes(scene, max_boxes)
        if boxes is None:
            return None
        scene_box = scene.bbox()
        extent = max(float(dr.max(dr.abs(scene_box.min))), float(dr.max(dr.abs(scene_box.max))), 1.0)
        # Covers round-off in positions and in the intersector.
        return cls(boxes, 1e-4 * extent)

    def distance(self, p):
        """Distance from ``p`` to the nearest box, less the margin (negative near one)."""
        nearest_sq = dr.full(mi.Float, dr.inf, dr.width(p))
        for lo, hi in self._corners:
            gap_sq = mi.Float(0.0)
            for a in range(3):
                gap = dr.maximum(dr.maximum(lo[a] - p[a], p[a] - hi[a]), 0.0)
                gap_sq = dr.fma(gap, gap, gap_sq)
            nearest_sq = dr.minimum(nearest_sq, gap_sq)
        return dr.sqrt(nearest_sq) - self._margin

    def segment_touches(self, p, d, t):
        """Whether the segment p + [0, t]·d, its bounding box grown by the margin, overlaps a box."""
        q = dr.fma(d, dr.minimum(t, dr.largest(mi.Float)), p)
        seg_lo, seg_hi = dr.minimum(p, q) - self._margin, dr.maximum(p, q) + self._margin
        touches = ~dr.isfinite(t)
        for lo, hi in self._corners:
            overlap = mi.Bool(True)
            for a in range(3):
                overlap &= (seg_lo[a] <= hi[a]) & (seg_hi[a] >= lo[a])
            touches |= overlap
        return touches

    def may_hit(self, p, d, t, free, active, mode=None):
        """Whether the piece p + [0, t]·d may meet a surface, and the lanes' new ``free``.

        Inside the ball (``t <= free``) the answer is no, at no cost. Beyond
        it, active lanes renew the ball at ``p`` and test the piece's box.
        Returns ``(may_hit, free)``.
        """
        def renew(p, d, t, free):
            ball = self.distance(p)
            return (t > ball) & self.segment_touches(p, d, t), ball

        def keep(p, d, t, free):
            return dr.zeros(mi.Bool, dr.width(free)), free

        beyond_ball = mi.Bool(active) & (t > free)
        return dr.if_stmt((p, d, t, free), beyond_ball, renew, keep, mode=mode)

    @staticmethod
    def advance(free, travelled, crossed_surface):
        """``free`` after moving ``travelled`` along the path (0 after a surface)."""
        return dr.select(crossed_surface, 0.0, free - travelled)
