"""Range queries over a light tree: every VRL whose segment may pass within a
radius of a query segment, one query per lane.

:class:`RangeTree` holds a :class:`~nlvrl.tree.build.LightTree`'s boxes in
depth-first (pre-)order, where a node's left child is the next node and
``skip``, the node after its subtree, is its index plus its subtree's size.
:func:`segment_range_sum` walks it without a stack and without climbing back:
a node whose box, grown by the radius in every axis, the query segment meets
(a slab test) hands over to the next node, any other node to its ``skip``, and
the walk ends past the last node. The grown box holds every VRL within the
radius of the segment: the VRL's nearest point lies in the node's box, and the
segment's nearest point within the radius of it in each axis. At every leaf
entered the caller's ``leaf_estimate(vrl_index, active) -> mi.Spectrum`` is
added.

So a query costs one step per box tested, each step one packet load of the
node's 8-float record (box, skip, leaf), with no local memory. All loop state
is created at full width (``docs/design.md`` §3, the local-array pitfall).
"""
import dataclasses

import drjit as dr
import mitsuba as mi
import numpy as np

from .._device import opaque_count, owned

_RECORD = 8   # floats per node: box min and max, then skip and the leaf's VRL + 1 (0: internal) as int bits


@dataclasses.dataclass(frozen=True)
class RangeTree:
    """A light tree's boxes in depth-first order, for :func:`segment_range_sum` (:meth:`from_tree`)."""
    records: mi.Float
    end: mi.UInt32   # the node count, opaque: walks over trees of every size compile once
    n_nodes: int
    n_vrls: int

    @classmethod
    def from_tree(cls, tree):
        """Lay a numpy :class:`~nlvrl.tree.build.LightTree` out depth-first on the device (owned arrays)."""
        n_nodes = tree.n_nodes
        left, right, depth = tree.left.astype(np.int64), tree.right.astype(np.int64), tree.depth
        internal = np.flatnonzero(left >= 0)
        levels = [internal[depth[internal] == d] for d in range(int(depth.max()) + 1)]
        size = np.ones(n_nodes, np.int64)
        for level in reversed(levels):   # deepest first: subtree sizes
            size[level] = 1 + size[left[level]] + size[right[level]]
        order = np.zeros(n_nodes, np.int64)   # node -> its depth-first index
        for level in levels:              # root first: left child next, the right one after the left subtree
            order[left[level]] = order[level] + 1
            order[right[level]] = order[level] + 1 + size[left[level]]
        records = np.zeros((n_nodes, _RECORD), np.float32)
        records[order, :6] = np.hstack([tree.bbox_min, tree.bbox_max])
        links = records[:, 6:].view(np.int32)
        links[order, 0] = order + size
        links[order, 1] = np.where(left < 0, tree.vrl.astype(np.int64) + 1, 0)
        # Copied as integers: owned() adds a zero, which would flush the links' denormal bits to 0.
        bits = owned(mi.UInt32, records.view(np.uint32).ravel())
        records = dr.reinterpret_array(mi.Float, bits)
        dr.eval(records)
        return cls(records=records, end=opaque_count(mi.UInt32, n_nodes),
                   n_nodes=n_nodes, n_vrls=tree.n_vrls)

    @property
    def nbytes(self):
        return 4 * dr.width(self.records)

    def node(self, node, active=True):
        """(bbox_min, bbox_max, skip, leaf's VRL + 1 or 0) of depth-first ``node``: one packet load."""
        width = max(dr.width(node), dr.width(active))
        record = dr.gather(mi.ArrayXf, self.records, mi.UInt32(node), active, shape=(_RECORD, width))
        return (mi.Point3f(record[0], record[1], record[2]), mi.Point3f(record[3], record[4], record[5]),
                dr.reinterpret_array(mi.UInt32, record[6]), dr.reinterpret_array(mi.UInt32, record[7]))


@dataclasses.dataclass
class _Walk:
    node: mi.UInt32
    total: mi.Spectrum
    entered: mi.UInt32   # nodes whose grown box the segment met
    leaves: mi.UInt32    # leaf_estimate calls
    alive: mi.Bool


@dataclasses.dataclass(frozen=True)
class RangeResult:
    """Per lane: the summed leaf estimates, the nodes entered and the leaves estimated."""
    estimate: mi.Spectrum
    entered: mi.UInt32
    leaves: mi.UInt32


def segment_meets_box(origin, direction, length, bmin, bmax, active=True):
    """Whether the segment origin + [0, length]·direction meets the box [bmin, bmax] (slab test)."""
    t_near = dr.zeros(mi.Float, dr.width(origin))
    t_far = mi.Float(length)
    meets = mi.Bool(active)
    for axis in range(3):
        d, o = direction[axis], origin[axis]
        flat = dr.abs(d) < 1e-30
        inv = 1.0 / dr.select(flat, 1.0, d)
        t0, t1 = (bmin[axis] - o) * inv, (bmax[axis] - o) * inv
        t_near = dr.select(flat, t_near, dr.maximum(t_near, dr.minimum(t0, t1)))
        t_far = dr.select(flat, t_far, dr.minimum(t_far, dr.maximum(t0, t1)))
        meets &= ~flat | ((o >= bmin[axis]) & (o <= bmax[axis]))
    return meets & (t_near <= t_far)


def segment_range_sum(tree, origin, direction, length, radius, leaf_estimate, active=True, mode=None):
    """Σ ``leaf_estimate`` over the leaves whose box, grown by ``radius``, the segment meets.

    ================  ===============  ==============================================
    Parameter         Type             Meaning
    ================  ===============  ==============================================
    ``tree``          RangeTree        the VRLs (or beams) to search
    ``origin``        mi.Point3f       query segment start, per lane
    ``direction``     mi.Vector3f      its unit direction
    ``length``        mi.Float         its length (finite)
    ``radius``        float or Float   how far from the segment a VRL may pass
    ``leaf_estimate`` callable         ``(vrl_index, active) -> mi.Spectrum``
    ``mode``          None or str      Dr.Jit loop mode ('evaluated' to debug)
    ================  ===============  ==============================================

    Returns a :class:`RangeResult`.
    """
    width = max(dr.width(origin), dr.width(direction), dr.width(length))
    origin, direction, length = mi.Point3f(origin), mi.Vector3f(direction), mi.Float(length)
    grow = mi.Vector3f(radius)
    walk = _Walk(node=dr.zeros(mi.UInt32, width), total=dr.zeros(mi.Spectrum, width),
                 entered=dr.zeros(mi.UInt32, width), leaves=dr.zeros(mi.UInt32, width),
                 alive=dr.full(mi.Bool, True, width) & mi.Bool(active) & (tree.end > 0))

    def step(walk):
        bmin, bmax, skip, leaf_vrl = tree.node(walk.node, walk.alive)
        meets = walk.alive & segment_meets_box(origin, direction, length, bmin - grow, bmax + grow, walk.alive)
        is_leaf = leaf_vrl > 0
        at_leaf = meets & is_leaf
        # A branch, not a masked sum: on the LLVM backend a packet whose lanes all pass
        # no leaf skips the estimate (most steps test boxes only).
        walk.total = dr.if_stmt((walk.total, leaf_vrl, at_leaf), at_leaf,
                                lambda total, leaf_vrl, at_leaf: total + leaf_estimate(leaf_vrl - 1, at_leaf),
                                lambda total, leaf_vrl, at_leaf: total, mode=mode)
        walk.entered += mi.UInt32(meets)
        walk.leaves += mi.UInt32(at_leaf)
        walk.node = dr.select(meets & ~is_leaf, walk.node + 1, skip)
        walk.alive &= walk.node < tree.end
        return (walk,)

    (walk,) = dr.while_loop((walk,), lambda walk: walk.alive, step, labels=("walk",), mode=mode)
    return RangeResult(walk.total, walk.entered, walk.leaves)
