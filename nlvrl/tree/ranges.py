"""Range queries over a light tree: every VRL whose segment may pass within a
radius of a query segment, one query per lane.

:func:`segment_range_sum` walks the tree without a stack: it follows the
parent links of :class:`~nlvrl.tree.device.DeviceLightTree`. A node is
entered when the query segment meets its box grown by the radius in every
axis (a slab test), which holds for every VRL within the radius of the
segment: the VRL's nearest point lies in the node's box, and the segment's
nearest point within the radius of it in each axis. At every leaf entered the
caller's ``leaf_estimate(vrl_index, active) -> mi.Spectrum`` is added.

Every step enters or leaves one node, so a query costs about twice the nodes
it enters, with no local memory. All loop state is created at full width
(``docs/design.md`` §3, the local-array pitfall).
"""
import dataclasses

import drjit as dr
import mitsuba as mi

_DOWN, _UP = 0, 1   # entering a node from its parent; leaving it for the next one


@dataclasses.dataclass
class _Walk:
    node: mi.UInt32
    heading: mi.UInt32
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
    ``tree``          DeviceLightTree  the VRLs (or beams) to search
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
    walk = _Walk(node=dr.zeros(mi.UInt32, width), heading=dr.full(mi.UInt32, _DOWN, width),
                 total=dr.zeros(mi.Spectrum, width), entered=dr.zeros(mi.UInt32, width),
                 leaves=dr.zeros(mi.UInt32, width),
                 alive=dr.full(mi.Bool, True, width) & mi.Bool(active) & (tree.n_vrls > 0))

    def step(walk):
        node = walk.node
        entering = walk.alive & (walk.heading == _DOWN)
        bmin, bmax = tree.box(node, entering)
        meets = entering & segment_meets_box(origin, direction, length, bmin - grow, bmax + grow, entering)
        left, _, is_leaf = tree.children(node, walk.alive)
        at_leaf = meets & is_leaf
        walk.total += leaf_estimate(dr.gather(mi.UInt32, tree.vrl, node, at_leaf), at_leaf)
        walk.entered += mi.UInt32(meets)
        walk.leaves += mi.UInt32(at_leaf)
        descend = meets & ~is_leaf

        # A node that is done hands over to its right sibling, or to its
        # parent, which is then done too; the root being done ends the walk.
        done = walk.alive & ~descend
        parent = tree.parent(node, done)
        sibling_left, sibling_right, _ = tree.children(parent, done)
        is_left_child = (node != 0) & (sibling_left == node)
        to_sibling = done & is_left_child
        to_parent = done & ~is_left_child & (node != 0)
        walk.alive &= ~(done & (node == 0))
        walk.node = dr.select(descend, left, dr.select(to_sibling, sibling_right,
                                                       dr.select(to_parent, parent, node)))
        walk.heading = mi.UInt32(dr.select(descend | to_sibling, _DOWN, _UP))
        return (walk,)

    (walk,) = dr.while_loop((walk,), lambda walk: walk.alive, step, labels=("walk",), mode=mode)
    return RangeResult(walk.total, walk.entered, walk.leaves)
