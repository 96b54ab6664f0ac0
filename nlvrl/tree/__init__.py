"""Light tree over virtual ray lights: numpy build, Dr.Jit bounds and lightcut traversals.

- :func:`build_tree` → :class:`LightTree` (numpy only, :mod:`nlvrl.tree.build`);
  ``LightTree.upload()`` → :class:`DeviceLightTree`;
- :func:`cluster_bound` and its pieces (:mod:`nlvrl.tree.bound`);
- :func:`lightcut_deterministic`, :func:`lightcut_stochastic` and the
  pbrt-style :class:`TreeLightSampler` (:mod:`nlvrl.tree.traverse`).
"""
from .build import LUMINANCE, LightTree, build_tree
from .bound import (PolylineQuery, Query, cluster_bound, geometric_bound, luminance,
                    point_box_distance, segment_box_distance)
from .traverse import (DeviceLightTree, LightcutResult, TreeLightSampler, lightcut_deterministic,
                       lightcut_stochastic)

__all__ = ["LUMINANCE", "LightTree", "build_tree", "PolylineQuery", "Query", "cluster_bound",
           "geometric_bound", "luminance", "point_box_distance", "segment_box_distance", "DeviceLightTree",
           "LightcutResult", "TreeLightSampler", "lightcut_deterministic", "lightcut_stochastic"]
