"""Light tree over virtual ray lights: numpy build, Dr.Jit bounds and lightcut traversals.

- :func:`build_tree` → :class:`LightTree` (numpy only, :mod:`nlvrl.tree.build`), over VRLs or
  the pieces :func:`split_segments` cuts them into;
- :meth:`DeviceLightTree.from_tree` copies it to the device (:mod:`nlvrl.tree.device`);
- :func:`cluster_bound` and its pieces (:mod:`nlvrl.tree.bound`);
- :func:`lightcut_deterministic`, :func:`lightcut_stochastic` and the
  pbrt-style :class:`TreeLightSampler` (:mod:`nlvrl.tree.lightcuts`), whose
  cuts live in a per-lane heap (:mod:`nlvrl.tree.heap`).

Luminance, the scalar these rank clusters by, is :mod:`nlvrl.luminance`.
"""
from .build import LightTree, build_tree, split_segments
from .bound import PolylineQuery, Query, cluster_bound, geometric_bound, point_box_distance, segment_box_distance
from .device import DeviceLightTree
from .lightcuts import LightcutResult, TreeLightSampler, lightcut_deterministic, lightcut_stochastic

__all__ = ["LightTree", "build_tree", "split_segments", "PolylineQuery", "Query", "cluster_bound", "geometric_bound",
           "point_box_distance", "segment_box_distance", "DeviceLightTree", "LightcutResult", "TreeLightSampler",
           "lightcut_deterministic", "lightcut_stochastic"]
