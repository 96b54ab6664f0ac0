"""Numpy data copied into Dr.Jit arrays that own their memory, and values that
reach kernels as variables rather than literals."""
import drjit as dr
import mitsuba as mi
import numpy as np


def owned(dtype, array):
    """``array`` as an evaluated Dr.Jit ``dtype`` with memory of its own.

    ``dtype(numpy)`` may alias the numpy buffer, so later writes to the array
    would show through, and aliases defeat the kernel cache (docs/design.md
    §3); adding an opaque zero forces the copy (from an aligned buffer,
    :func:`_aligned`). A vector type (``Point3f``,
    ``Spectrum``: ``array`` of shape (3, n)) is built from its rows one by one:
    built from the whole 2-D array, Dr.Jit gathers its rows at offsets n and 2n
    that it writes into the kernel, which then compiles anew for every n.
    """
    array = np.asarray(array)
    if dr.size_v(dtype) > 1 and array.ndim == 2:
        component = dr.value_t(dtype)
        value = dtype(*(component(_aligned(row)) + dr.opaque(component, 0) for row in array))
    else:
        value = dtype(_aligned(array)) + dr.opaque(dtype, 0)
    dr.eval(value)
    return value


_ALIGNMENT = 64


def _aligned(array):
    """A contiguous copy of ``array`` at a 64-byte aligned address. The kernel that
    copies numpy memory is specialised on the address's alignment, so numpy's own
    (16 bytes, or more by chance) would compile it again from one render to the next."""
    buffer = np.empty(array.nbytes + _ALIGNMENT, np.uint8)
    start = -buffer.ctypes.data % _ALIGNMENT
    copy = buffer[start:start + array.nbytes].view(array.dtype).reshape(array.shape)
    copy[...] = array
    return copy


def opaque_count(dtype, value):
    """``value`` (a count, a size, an offset) as a one-element opaque ``dtype``: the
    kernels that read it take it as a parameter and compile once for every value."""
    return dr.opaque(dtype, int(value), 1)


def medium_pointer(medium):
    """``mi.MediumPtr(medium)`` as an opaque variable. As a literal, the medium's
    registry ID is written into every kernel that compares with it, and each scene
    loaded while another is alive gives its medium a new ID: the same scene
    loaded again would compile every such kernel again."""
    pointer = mi.MediumPtr(medium)
    dr.make_opaque(pointer)
    return pointer
