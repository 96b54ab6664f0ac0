"""A binary max-heap per lane in local memory (``dr.alloc_local``), for the lightcuts' cuts.

The heap holds :func:`entry_type` PyTrees (a key and an item) in
``heap[0:size]``, ``size`` per lane; both operations are symbolic loops
that move entries while the key order demands it, masked by ``active``.
``mode`` (``'symbolic'`` or ``'evaluated'``) is passed to those loops.
"""
import dataclasses
import functools

import drjit as dr
import mitsuba as mi


@functools.lru_cache(maxsize=None)
def entry_type(variant):
    """The heap entry PyTree of ``variant`` (``dr.alloc_local`` reads its field types)."""
    @dataclasses.dataclass
    class HeapEntry:
        key: mi.Float           # the order: larger keys nearer the top
        item: mi.UInt32         # what the entry stands for (a node, or a slot describing one)

    return HeapEntry


def replace_top(heap, size, item, active, mode):
    """Put ``item`` in place of the maximum of ``heap[0:size]`` and sift it down."""
    slot = dr.zeros(mi.UInt32, dr.width(size))
    capacity = len(heap)

    def body(heap, slot, moving):
        first = 2 * slot + 1
        second = first + 1
        has_first, has_second = moving & (first < size), moving & (second < size)
        key_first = heap.read(dr.minimum(first, capacity - 1), has_first).key
        key_second = heap.read(dr.minimum(second, capacity - 1), has_second).key
        take_second = has_second & (key_second > key_first)
        child = dr.select(take_second, second, first)
        moving = has_first & (dr.select(take_second, key_second, key_first) > item.key)
        heap.write(heap.read(dr.minimum(child, capacity - 1), moving), slot, moving)
        return heap, dr.select(moving, child, slot), moving

    heap, slot, _ = dr.while_loop((heap, slot, mi.Bool(active)), lambda h, s, m: m, body,
                                  labels=("heap", "slot", "moving"), mode=mode)
    heap.write(item, slot, active)
    return heap


def push(heap, size, item, active, mode):
    """Append ``item`` to ``heap[0:size]`` and sift it up; returns the heap and the new size."""
    def body(heap, slot, moving):
        parent = (dr.maximum(slot, 1) - 1) // 2
        above = heap.read(parent, moving)
        moving = moving & (above.key < item.key)
        heap.write(above, slot, moving)
        slot = dr.select(moving, parent, slot)
        return heap, slot, moving & (slot > 0)

    heap, slot, _ = dr.while_loop((heap, mi.UInt32(size), active & (size > 0)), lambda h, s, m: m, body,
                                  labels=("heap", "slot", "moving"), mode=mode)
    heap.write(item, slot, active)
    return heap, dr.select(active, size + 1, size)
