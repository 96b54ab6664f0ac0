"""A binary max-heap per lane in local memory (``dr.alloc_local``), for the lightcuts' cuts.

An entry is one 64-bit word: a non-negative float32 key in the high half and
a 32-bit item in the low half (:func:`entry`). Non-negative floats order as
their bit patterns do, so entries compare as integers, key first (ties by
item), and a sift step moves one word: on the LLVM backend a local-memory
store at a per-lane index is a scalarised scatter, and halving those halved
the heap's share of a lightcut split (``docs/design.md`` §12). Keys ≤ 0 and
NaN are stored as 0, the bottom of the order.

The heap holds entries in ``heap[0:size]``, ``size`` per lane; both
operations are symbolic loops that move entries while the order demands it,
masked by ``active``. ``mode`` (``'symbolic'`` or ``'evaluated'``) is passed
to those loops.
"""
import drjit as dr
import mitsuba as mi


def allocate(capacity):
    """A local array of ``capacity`` entries per lane."""
    return dr.alloc_local(mi.UInt64, int(capacity))


def entry(key, item):
    """The entry of ``key`` (Float; ≤ 0 and NaN become 0) and ``item`` (UInt32)."""
    key = mi.Float(key)
    bits = dr.select(key > 0, dr.reinterpret_array(mi.UInt32, key), 0)
    return (mi.UInt64(bits) << 32) | mi.UInt64(mi.UInt32(item))


def key_of(entry):
    """An entry's key (Float)."""
    return dr.reinterpret_array(mi.Float, mi.UInt32(entry >> 32))


def item_of(entry):
    """An entry's item (UInt32)."""
    return mi.UInt32(entry & 0xFFFFFFFF)


def replace_top(heap, size, item, active, mode):
    """Put the entry ``item`` in place of the maximum of ``heap[0:size]`` and sift it down."""
    slot = dr.zeros(mi.UInt32, dr.width(size))
    capacity = len(heap)

    def body(heap, slot, moving):
        first = 2 * slot + 1
        second = first + 1
        has_first, has_second = moving & (first < size), moving & (second < size)
        entry_first = heap.read(dr.minimum(first, capacity - 1), has_first)
        entry_second = heap.read(dr.minimum(second, capacity - 1), has_second)
        take_second = has_second & (entry_second > entry_first)
        larger = dr.select(take_second, entry_second, entry_first)
        moving = has_first & (larger > item)
        heap.write(larger, slot, moving)
        return heap, dr.select(moving, dr.select(take_second, second, first), slot), moving

    heap, slot, _ = dr.while_loop((heap, slot, mi.Bool(active)), lambda h, s, m: m, body,
                                  labels=("heap", "slot", "moving"), mode=mode)
    heap.write(item, slot, active)
    return heap


def push(heap, size, item, active, mode):
    """Append the entry ``item`` to ``heap[0:size]`` and sift it up; returns the heap and the new size."""
    def body(heap, slot, moving):
        parent = (dr.maximum(slot, 1) - 1) // 2
        above = heap.read(parent, moving)
        moving = moving & (above < item)
        heap.write(above, slot, moving)
        slot = dr.select(moving, parent, slot)
        return heap, slot, moving & (slot > 0)

    heap, slot, _ = dr.while_loop((heap, mi.UInt32(size), active & (size > 0)), lambda h, s, m: m, body,
                                  labels=("heap", "slot", "moving"), mode=mode)
    heap.write(item, slot, active)
    return heap, dr.select(active, size + 1, size)
