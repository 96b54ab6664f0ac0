"""Lightcuts over a VRL light tree, in Dr.Jit: one camera piece (query) per lane.

Two traversals, both written as Dr.Jit loops that own the per-lane state and
call back into the integrator for the one thing they cannot know, the
contribution of a single VRL to the lane's query:

    leaf_estimate(vrl_index: mi.UInt32, active: mi.Bool) -> mi.Spectrum

- :func:`lightcut_deterministic` — Lightcuts (Walter et al. 2005) for VRLs
  (Vibert et al. 2019): a cut that starts at the root and splits the node
  with the largest error bound (:mod:`nlvrl.tree.bound`) until every bound is
  below ``error_threshold`` × the cut's current estimate, or the cut holds
  ``max_cut`` nodes. A node's estimate is its representative's contribution
  scaled by Σ Φt(node) / Φt(representative) per channel, clamped to the node's
  bound (the truth lies below the bound, so clamping only removes error).
  Splitting a node re-uses its representative for the child that shares it,
  so every split costs one ``leaf_estimate``.
- :func:`lightcut_stochastic` — stochastic lightcuts (Yuksel 2019) with the
  real-time cut of Lin & Yuksel 2020: a cut of up to ``max_leaves`` nodes
  chosen by largest bound first (it depends on the query only, not on random
  numbers), then one random descent per cut node, choosing a child with
  probability ∝ its importance, and one ``leaf_estimate`` divided by the
  descent's probability. Unbiased with respect to the sum over all VRLs.
  :class:`TreeLightSampler` exposes the same descent pbrt-style, as
  ``sample(query, u) → (vrl, pmf)`` and ``pmf(query, vrl)``.

Child importance (``importance=``): ``'intensity'`` is the thesis's choice
(luminance of Σ Φt); ``'bound'`` (default, after Lin & Yuksel 2020) multiplies
it by the geometric and transmittance factors of the cluster's bound, with the
distance floored at the half-diagonal of the child's box so that a child that
the query passes through keeps a finite weight. ``nlvrl.bench.tree`` and
``tests/test_tree.py`` measure the two; ``'bound'`` has the lower variance.

The tree is a :class:`~nlvrl.tree.device.DeviceLightTree`. The cut lives in a
per-lane max-heap in local memory (:mod:`nlvrl.tree.heap`) keyed by the
bound's luminance; it holds the cut's internal nodes only (leaves are never
split, and sifting them would be wasted work). All
loop state is created at full width (see docs/design.md §3, the local-array
pitfall). ``mode`` is passed to every loop: ``'symbolic'`` (default) or
``'evaluated'`` to debug, as in ``drjit/dda.py``.
"""
import dataclasses
import functools

import drjit as dr
import mitsuba as mi

from ..luminance import luminance
from . import heap as local_heap

IMPORTANCE = ("bound", "intensity")
MODES = ("symbolic", "evaluated")


@dataclasses.dataclass(frozen=True)
class LightcutResult:
    """Per lane: the estimate, the number of nodes in the cut, the ``leaf_estimate`` calls made.

    A dataclass, so ``dr.eval`` traverses it (it does not traverse NamedTuples),
    that unpacks like the tuple ``(estimate, cut_size, leaf_evaluations)``.
    """
    estimate: mi.Color3f
    cut_size: mi.UInt32
    leaf_evaluations: mi.UInt32
    limited: mi.Bool = None     # deterministic: the cut stopped at a limit with a bound still above ε

    def __iter__(self):
        return iter((self.estimate, self.cut_size, self.leaf_evaluations))


@functools.lru_cache(maxsize=None)
def _cut_slot_type(variant):
    """What the deterministic cut keeps per node, for a variant (``dr.alloc_local`` reads its field types)."""
    @dataclasses.dataclass
    class CutSlot:
        node: mi.UInt32
        estimate: mi.Color3f    # the node's share of the cut's estimate
        rep_value: mi.Color3f   # leaf_estimate of the node's representative

    return CutSlot


#: The most internal nodes a deterministic cut keeps (its heap and slots in local memory per
#: lane): a cut of ``max_cut`` nodes needs one per node not a leaf.
CUT_SLOTS = 1024


def _check_mode(mode):
    if mode not in MODES:
        raise ValueError(f"mode: expected one of {MODES}, got {mode!r}")


# ---------------------------------------------------------------- deterministic lightcuts

def lightcut_deterministic(tree, query, sigma_s, sigma_t, g, leaf_estimate, error_threshold=0.02,
                           max_cut=1024, active=True, mode="symbolic"):
    """Lightcut estimate of the contribution of all VRLs to each lane's query.

    ==================  ==================  ===============================================
    parameter           type                meaning
    ==================  ==================  ===============================================
    ``tree``            DeviceLightTree     the light tree on the device (``from_tree``)
    ``query``           Query or            one camera piece per lane, or a
                        PolylineQuery       camera path's chords (atomic queries)
    ``sigma_s/t``, g    float               homogeneous medium (HG asymmetry g)
    ``leaf_estimate``   callable            (vrl: UInt32, active: Bool) → Spectrum
    ``error_threshold`` float ≥ 0           ε: split while some bound > ε · lum(estimate)
    ``max_cut``         int ≥ 1             cut size limit: leaves and internal nodes
                                            (the internal ones take local memory per
                                            lane, at most :data:`CUT_SLOTS` of them)
    ``active``          Bool                lanes to evaluate
    ``mode``            str                 ``'symbolic'`` or ``'evaluated'`` loops
    ==================  ==================  ===============================================

    Returns a :class:`LightcutResult`. When it is not ``limited`` (the cut reached
    neither ``max_cut`` nodes nor :data:`CUT_SLOTS` internal ones with a bound above
    ε times the estimate), every approximated node's bound is below ε times the
    estimate; since the truth and the (clamped) estimate of a node both lie in
    [0, bound], the total error is at most the sum of those bounds.
    """
    _check_mode(mode)
    if not error_threshold >= 0:
        raise ValueError(f"error_threshold: expected a number ≥ 0, got {error_threshold!r}")
    if int(max_cut) != max_cut or max_cut < 1:
        raise ValueError(f"max_cut: expected an integer ≥ 1, got {max_cut!r}")
    error_threshold = dr.opaque(mi.Float, float(error_threshold), 1)   # sweeps over ε compile once
    width = query.width
    active = mi.Bool(active) & dr.full(mi.Bool, True, width)
    CutSlot = _cut_slot_type(mi.variant())

    def describe(view, rep_value, mask):
        """(bound's luminance, estimate, is leaf) of a node (its :class:`NodeView`) whose
        representative contributes ``rep_value``."""
        _, _, leaf = view.children
        cluster = view.cluster
        intensity = cluster[3]
        bound = query.cluster_bound(*cluster, sigma_s, sigma_t, g, mask)
        rep_intensity = view.rep_intensity
        ratio = dr.select(rep_intensity > 0, intensity / dr.select(rep_intensity > 0, rep_intensity, 1), 0)
        estimate = dr.select(leaf, rep_value, dr.minimum(rep_value * ratio, bound))
        return luminance(bound), estimate, leaf

    # Phase 1: the cut is the root, estimated by its representative. The cut's internal nodes
    # live in slots that never move; the heap orders their (key, slot) pairs. Leaves are never
    # split: their estimates go straight into ``leaf_sum`` and take no slot, so a split writes
    # a slot per internal child only, and sifting moves one word.
    # A split frees its parent's slot when both children are leaves, and needs a new one when
    # both are internal: freed slots are kept on a stack and taken first.
    capacity = min(int(max_cut), CUT_SLOTS)
    root = dr.zeros(mi.UInt32, width)
    heap = local_heap.allocate(capacity)
    slots = dr.alloc_local(CutSlot, capacity)
    free = dr.alloc_local(mi.UInt32, capacity)
    free_count = dr.zeros(mi.UInt32, width)
    next_slot = dr.full(mi.UInt32, 1, width)
    root_view = tree.node(root, active)
    value = leaf_estimate(root_view.rep, active)
    key, estimate, leaf = describe(root_view, value, active)
    heap[root] = local_heap.entry(key, root)
    slots[root] = CutSlot(root, estimate, value)
    heap_size = dr.select(leaf, 0, dr.full(mi.UInt32, 1, width))
    leaf_sum = dr.select(leaf, estimate, dr.zeros(mi.Color3f, width))
    cut_size = dr.full(mi.UInt32, 1, width)
    evaluations = dr.full(mi.UInt32, 1, width)

    def wants_split(top_key, total, heap_size):
        return active & (heap_size > 0) & (top_key > error_threshold * luminance(total))

    def within_limits(heap_size, cut_size):
        return (cut_size < max_cut) & (heap_size < capacity)

    # Phase 2: split the node of largest bound until all bounds are small.
    def body(heap, slots, free, free_count, next_slot, heap_size, cut_size, total, leaf_sum, evaluations, split):
        top = heap.read(root, split)
        top_slot = local_heap.item_of(top)
        parent = slots.read(top_slot, split)
        parent_view = tree.node(parent.node, split)
        a, b, _ = parent_view.children
        view_a, view_b = tree.node(a, split), tree.node(b, split)
        a_shares = view_a.rep == parent_view.rep
        fresh = leaf_estimate(dr.select(a_shares, view_b.rep, view_a.rep), split)
        value_a, value_b = dr.select(a_shares, parent.rep_value, fresh), dr.select(a_shares, fresh, parent.rep_value)
        key_a, estimate_a, leaf_a = describe(view_a, value_a, split)
        key_b, estimate_b, leaf_b = describe(view_b, value_b, split)
        total = dr.select(split, total + estimate_a + estimate_b - parent.estimate, total)
        leaf_sum += dr.select(split & leaf_a, estimate_a, 0) + dr.select(split & leaf_b, estimate_b, 0)
        # An internal a takes its parent's slot; an internal b the parent's where a is a leaf,
        # else a freed one or a fresh one.
        both = ~leaf_a & ~leaf_b
        reuse = free_count > 0
        spare = free.read(dr.maximum(free_count, 1) - 1, split & both & reuse)
        slot_b = dr.select(leaf_a, top_slot, dr.select(reuse, spare, next_slot))
        free.write(top_slot, free_count, split & leaf_a & leaf_b)
        free_count = dr.select(split & leaf_a & leaf_b, free_count + 1,
                               dr.select(split & both & reuse, free_count - 1, free_count))
        next_slot = dr.select(split & both & ~reuse, next_slot + 1, next_slot)
        slots.write(CutSlot(a, estimate_a, value_a), top_slot, split & ~leaf_a)
        slots.write(CutSlot(b, estimate_b, value_b), slot_b, split & ~leaf_b)
        # The larger internal child replaces the top (it sinks less far), the other is
        # pushed (it rises less far); with no internal child the top is popped.
        a_first = ~leaf_a & (leaf_b | (key_a >= key_b))
        entry_a, entry_b = local_heap.entry(key_a, top_slot), local_heap.entry(key_b, slot_b)
        internal = ~leaf_a | ~leaf_b
        last = heap.read(dr.maximum(heap_size, 1) - 1, split)
        heap_size = dr.select(split & ~internal, heap_size - 1, heap_size)
        heap = local_heap.replace_top(heap, heap_size,
                                      dr.select(internal, dr.select(a_first, entry_a, entry_b), last),
                                      split & (heap_size > 0), mode)
        heap, heap_size = local_heap.push(heap, heap_size, dr.select(a_first, entry_b, entry_a),
                                          split & ~leaf_a & ~leaf_b, mode)
        cut_size = dr.select(split, cut_size + 1, cut_size)
        evaluations = dr.select(split, evaluations + 1, evaluations)
        split = wants_split(local_heap.key_of(heap.read(root, split)), total, heap_size) & \
            within_limits(heap_size, cut_size) & split
        return heap, slots, free, free_count, next_slot, heap_size, cut_size, total, leaf_sum, evaluations, split

    heap, slots, _, _, _, heap_size, cut_size, total, leaf_sum, evaluations, _ = dr.while_loop(
        (heap, slots, free, free_count, next_slot, heap_size, cut_size, estimate, leaf_sum, evaluations,
         wants_split(key, estimate, heap_size) & within_limits(heap_size, cut_size)),
        lambda heap, slots, free, free_count, next_slot, heap_size, cut_size, total, leaf_sum, evaluations, split:
        split, body, labels=("heap", "slots", "free", "free_count", "next_slot", "heap_size", "cut_size", "total",
                             "leaf_sum", "evaluations", "split"), mode=mode)
    limited = wants_split(local_heap.key_of(heap.read(root, active & (heap_size > 0))), total, heap_size)

    # Phase 3: sum the cut afresh (the running total only steered the loop): the leaves, and
    # the internal nodes left in the heap.
    def add(heap, slots, index, estimate):
        more = index < heap_size
        slot = local_heap.item_of(heap.read(dr.minimum(index, capacity - 1), more))
        estimate += slots.read(slot, more).estimate
        return heap, slots, index + 1, estimate

    _, _, _, estimate = dr.while_loop((heap, slots, dr.zeros(mi.UInt32, width), leaf_sum),
                                      lambda heap, slots, index, estimate: index < heap_size, add, mode=mode)
    return LightcutResult(dr.select(active, estimate, 0), dr.select(active, cut_size, 0),
                          dr.select(active, evaluations, 0), active & limited)


# ---------------------------------------------------------------- stochastic lightcuts

class TreeLightSampler:
    """Random descent of a light tree for camera-piece queries (pbrt's light-sampler interface).

    ``sample(query, u)`` walks from the root, choosing a child with
    probability ∝ its importance and re-using ``u`` rescaled at every level,
    and returns (VRL index, probability); ``pmf(query, vrl)`` gives the same
    probability by walking from the VRL's leaf up. Importances see the
    medium's σt only (σs and the phase maximum scale every node alike).
    """

    def __init__(self, tree, sigma_t, importance="bound", mode="symbolic"):
        _check_mode(mode)
        if importance not in IMPORTANCE:
            raise ValueError(f"importance: expected one of {IMPORTANCE}, got {importance!r}")
        if not sigma_t >= 0:
            raise ValueError(f"sigma_t: expected a number ≥ 0, got {sigma_t!r}")
        self.tree, self.sigma_t, self.importance, self.mode = tree, float(sigma_t), importance, mode

    def _weights(self, query, node, active):
        """Unnormalised importance of ``node`` and the transmittance reach it was computed for."""
        bmin, bmax, power, intensity, length_max = self.tree.cluster(node, active)
        if self.importance == "intensity":
            return luminance(intensity), dr.zeros(mi.Float, dr.width(node))
        return query.importance(bmin, bmax, power, intensity, length_max, active)

    def child_probability(self, query, a, b, active=True):
        """Probability of choosing child ``a`` over its sibling ``b`` (½ if neither has importance)."""
        w_a, reach_a = self._weights(query, a, active)
        w_b, reach_b = self._weights(query, b, active)
        # Transmittances relative to the nearer child, so that both cannot underflow together.
        near = dr.minimum(reach_a, reach_b)
        w_a = w_a * dr.exp(-self.sigma_t * (reach_a - near))
        w_b = w_b * dr.exp(-self.sigma_t * (reach_b - near))
        total = w_a + w_b
        return dr.select(total > 0, w_a / dr.select(total > 0, total, 1), 0.5)

    def descend(self, query, node, u, sampler=None, active=True):
        """From ``node`` down to a leaf: (leaf node, probability of reaching it from ``node``).

        With ``sampler``, every level draws a fresh ``sampler.next_1d()``
        (exact for any depth); without, ``u`` is rescaled per level (pbrt).
        """
        tree = self.tree
        _, _, leaf = tree.children(node, active)

        def body(node, pmf, u, sampler, descending):
            a, b, _ = tree.children(node, descending)
            p_a = self.child_probability(query, a, b, descending)
            go_a = u < p_a
            pmf = dr.select(descending, pmf * dr.select(go_a, p_a, 1 - p_a), pmf)
            node = dr.select(descending, dr.select(go_a, a, b), node)
            if sampler is None:
                scaled = dr.select(go_a, u / dr.select(go_a, p_a, 1), (u - p_a) / dr.select(go_a, 1, 1 - p_a))
                u = dr.minimum(scaled, dr.one_minus_epsilon(mi.Float))
            else:
                u = dr.select(descending, sampler.next_1d(descending), u)
            _, _, leaf = tree.children(node, descending)
            return node, pmf, u, sampler, descending & ~leaf

        width = dr.width(node)
        state = (mi.UInt32(node), dr.full(mi.Float, 1, width), mi.Float(u) + dr.zeros(mi.Float, width),
                 sampler, mi.Bool(active) & ~leaf)
        node, pmf, _, _, _ = dr.while_loop(state, lambda *s: s[-1], body,
                                           labels=("node", "pmf", "u", "sampler", "descending"), mode=self.mode)
        return node, pmf

    def sample(self, query, u, active=True):
        """A VRL for each lane's query and its probability: (UInt32, Float)."""
        root = dr.zeros(mi.UInt32, query.width)
        leaf, pmf = self.descend(query, root, u, None, active)
        return dr.gather(mi.UInt32, self.tree.vrl, leaf, active), pmf

    def pmf(self, query, vrl_index, active=True):
        """Probability that :meth:`sample` returns ``vrl_index`` for the lane's query."""
        tree = self.tree
        node = dr.gather(mi.UInt32, tree.leaf_node, mi.UInt32(vrl_index), active)

        def body(node, pmf, climbing):
            parent = tree.parent(node, climbing)
            a, b, _ = tree.children(parent, climbing)
            p_a = self.child_probability(query, a, b, climbing)
            pmf = dr.select(climbing, pmf * dr.select(node == a, p_a, 1 - p_a), pmf)
            node = dr.select(climbing, parent, node)
            return node, pmf, climbing & (node != 0)

        width = max(dr.width(node), query.width)
        state = (node + dr.zeros(mi.UInt32, width), dr.full(mi.Float, 1, width), mi.Bool(active) & (node != 0))
        _, pmf, _ = dr.while_loop(state, lambda *s: s[-1], body, labels=("node", "pmf", "climbing"),
                                  mode=self.mode)
        return dr.select(active, pmf, 0)


def lightcut_stochastic(tree, query, sigma_s, sigma_t, g, leaf_estimate, sampler, max_leaves=1,
                        importance="bound", active=True, mode="symbolic"):
    """Stochastic lightcut estimate (Yuksel 2019; Lin & Yuksel 2020), unbiased w.r.t. all VRLs.

    ==================  ==================  ===============================================
    parameter           type                meaning
    ==================  ==================  ===============================================
    ``tree``            DeviceLightTree     the light tree on the device (``from_tree``)
    ``query``           Query or            one camera piece per lane, or a
                        PolylineQuery       camera path's chords (atomic queries)
    ``sigma_s/t``, g    float               homogeneous medium (HG asymmetry g)
    ``leaf_estimate``   callable            (vrl: UInt32, active: Bool) → Spectrum
    ``sampler``         mi.Sampler          one ``next_1d()`` per tree level descended
    ``max_leaves``      int ≥ 1             leaf evaluations (cut size) per lane
    ``importance``      str                 ``'bound'`` (default) or ``'intensity'``
    ``active``          Bool                lanes to evaluate
    ``mode``            str                 ``'symbolic'`` or ``'evaluated'`` loops
    ==================  ==================  ===============================================

    The cut is the first ``max_leaves`` nodes of a largest-bound-first split
    of the root (deterministic per query), each cut node then contributes one
    leaf sampled within it by :class:`TreeLightSampler`: the estimate is
    Σ_cut leaf_estimate(leaf) / P(leaf | cut node). Returns a :class:`LightcutResult`.
    """
    if int(max_leaves) != max_leaves or max_leaves < 1:
        raise ValueError(f"max_leaves: expected an integer ≥ 1, got {max_leaves!r}")
    descent = TreeLightSampler(tree, sigma_t, importance, mode)
    width = query.width
    active = mi.Bool(active) & dr.full(mi.Bool, True, width)

    def cut_node(node, mask):
        view = tree.node(node, mask)
        _, _, leaf = view.children
        key = luminance(query.cluster_bound(*view.cluster, sigma_s, sigma_t, g, mask))
        return local_heap.entry(dr.select(leaf, 0.0, key), node)   # leaves (key 0) are never split

    # Phase 1: the cut, by largest bound first (independent of the random numbers).
    root = dr.zeros(mi.UInt32, width)
    heap = local_heap.allocate(max_leaves)
    first = cut_node(root, active)
    heap[root] = first
    size = dr.full(mi.UInt32, 1, width)

    def body(heap, size, split):
        top = heap.read(root, split)
        a, b, _ = tree.children(local_heap.item_of(top), split)
        heap = local_heap.replace_top(heap, size, cut_node(a, split), split, mode)
        heap, size = local_heap.push(heap, size, cut_node(b, split), split, mode)
        return heap, size, split & (size < max_leaves) & (local_heap.key_of(heap.read(root, split)) > 0)

    heap, size, _ = dr.while_loop((heap, size, active & (size < max_leaves) & (local_heap.key_of(first) > 0)),
                                  lambda heap, size, split: split, body,
                                  labels=("heap", "size", "split"), mode=mode)

    # Phase 2: one random leaf per cut node, weighted by 1 / its probability.
    def sample_one(heap, slot, estimate, sampler):
        more = active & (slot < size)
        start = local_heap.item_of(heap.read(dr.minimum(slot, max_leaves - 1), more))
        leaf, pmf = descent.descend(query, start, sampler.next_1d(more), sampler, more)
        value = leaf_estimate(dr.gather(mi.UInt32, tree.vrl, leaf, more), more)
        estimate = dr.select(more, estimate + value / pmf, estimate)
        return heap, slot + 1, estimate, sampler

    _, _, estimate, _ = dr.while_loop(
        (heap, dr.zeros(mi.UInt32, width), dr.zeros(mi.Color3f, width), sampler),
        lambda heap, slot, estimate, sampler: active & (slot < size), sample_one,
        labels=("heap", "slot", "estimate", "sampler"), mode=mode)
    size = dr.select(active, size, 0)
    return LightcutResult(estimate, size, size)
