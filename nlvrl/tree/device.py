"""The light tree as Dr.Jit arrays: the node layout every traversal step reads."""
import dataclasses

import drjit as dr
import mitsuba as mi
import numpy as np

from .._device import owned

_RECORD = 16   # floats per node record: one 64-byte cache line
_LINKS = 4     # ints per node: left, right, parent, representative


@dataclasses.dataclass(frozen=True)
class DeviceLightTree:
    """A :class:`~nlvrl.tree.build.LightTree` as Dr.Jit arrays of the current variant (:meth:`from_tree`).

    A traversal step reads a node's box, sums and links together, so they are
    interleaved per node (array of structures) rather than kept as the build's
    separate arrays: ``records`` holds 16 floats per node (box min and max,
    Σ Φ, Σ Φt, longest length, and Φt of the representative), ``links`` 4 ints
    (left, right, parent: −1 where absent; the representative VRL). Per VRL:
    ``leaf_node``; per node: ``vrl`` (a leaf's VRL, 0 for internal nodes).
    """
    records: mi.Float
    links: mi.Int32
    vrl: mi.UInt32
    leaf_node: mi.UInt32
    n_nodes: int
    n_vrls: int
    max_depth: int

    @classmethod
    def from_tree(cls, tree):
        """Copy a numpy :class:`~nlvrl.tree.build.LightTree` to the device (owned arrays)."""
        records = np.zeros((tree.n_nodes, _RECORD), np.float32)
        rep_intensity = tree.intensity[tree.leaf_node[tree.rep]]
        records[:, :13] = np.hstack([tree.bbox_min, tree.bbox_max, tree.power, tree.intensity,
                                     tree.length_max[:, None]])
        records[:, 13:16] = rep_intensity
        links = np.stack([tree.left, tree.right, tree.parent, tree.rep], axis=1)
        return cls(records=owned(mi.Float, records.ravel()), links=owned(mi.Int32, links.ravel()),
                   vrl=owned(mi.UInt32, np.maximum(tree.vrl, 0)), leaf_node=owned(mi.UInt32, tree.leaf_node),
                   n_nodes=tree.n_nodes, n_vrls=tree.n_vrls, max_depth=tree.max_depth)

    @property
    def nbytes(self):
        return 4 * (dr.width(self.records) + dr.width(self.links) + dr.width(self.vrl) + dr.width(self.leaf_node))

    def node(self, node, active=True):
        """Everything a traversal step reads about ``node``: a :class:`NodeView` from two
        packet loads (one 64-byte record, one 16-byte link row) instead of twenty gathers.
        The accessors below read through it, so every traversal gets the packet loads."""
        width = max(dr.width(node), dr.width(active))
        record = dr.gather(mi.ArrayXf, self.records, mi.UInt32(node), active, shape=(_RECORD, width))
        links = dr.gather(mi.ArrayXi, self.links, mi.UInt32(node), active, shape=(_LINKS, width))
        return NodeView(record, links)

    def children(self, node, active=True):
        """(left, right, is_leaf) of ``node``; children are meaningless for leaves."""
        return self.node(node, active).children

    def parent(self, node, active=True):
        """Parent of ``node`` (0 for the root, whose own index is 0)."""
        return self.node(node, active).parent

    def rep(self, node, active=True):
        """Representative VRL of ``node``."""
        return self.node(node, active).rep

    def box(self, node, active=True):
        """(bbox_min, bbox_max) of ``node``."""
        return self.node(node, active).cluster[:2]

    def cluster(self, node, active=True):
        """(bbox_min, bbox_max, Σ Φ, Σ Φt, longest length) of ``node``."""
        return self.node(node, active).cluster

    def rep_intensity(self, node, active=True):
        """Φ t of the representative of ``node`` (RGB)."""
        return self.node(node, active).rep_intensity

    def bound(self, query, node, sigma_s, sigma_t, g, active=True, tight=True):
        """:func:`~nlvrl.tree.bound.cluster_bound` of ``node`` for ``query`` (RGB)."""
        return query.cluster_bound(*self.cluster(node, active), sigma_s, sigma_t, g, active, tight)


class NodeView:
    """One node's record and links as read by :meth:`DeviceLightTree.node` (fields in
    :class:`DeviceLightTree`'s layout)."""

    def __init__(self, record, links):
        self._record, self._links = record, links

    def _triple(self, dtype, offset):
        return dtype(self._record[offset], self._record[offset + 1], self._record[offset + 2])

    @property
    def children(self):
        """(left, right, is_leaf), as :meth:`DeviceLightTree.children`."""
        left, right = self._links[0], self._links[1]
        return mi.UInt32(dr.maximum(left, 0)), mi.UInt32(dr.maximum(right, 0)), left < 0

    @property
    def parent(self):
        """Parent (0 for the root, whose own index is 0)."""
        return mi.UInt32(dr.maximum(self._links[2], 0))

    @property
    def rep(self):
        """Representative VRL."""
        return mi.UInt32(self._links[3])

    @property
    def cluster(self):
        """(bbox_min, bbox_max, Σ Φ, Σ Φt, longest length), as :meth:`DeviceLightTree.cluster`."""
        return (self._triple(mi.Point3f, 0), self._triple(mi.Point3f, 3), self._triple(mi.Color3f, 6),
                self._triple(mi.Color3f, 9), mi.Float(self._record[12]))

    @property
    def rep_intensity(self):
        """Φ t of the representative (RGB)."""
        return self._triple(mi.Color3f, 13)
