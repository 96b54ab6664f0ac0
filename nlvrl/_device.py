"""Numpy data copied into Dr.Jit arrays that own their memory."""
import drjit as dr
import numpy as np


def owned(dtype, array):
    """``array`` as an evaluated Dr.Jit ``dtype`` with memory of its own.

    ``dtype(numpy)`` may alias the numpy buffer, so later writes to the array
    would show through, and aliases defeat the kernel cache (docs/design.md
    §3); adding an opaque zero forces the copy.
    """
    value = dtype(np.ascontiguousarray(array)) + dr.opaque(dtype, 0)
    dr.eval(value)
    return value
