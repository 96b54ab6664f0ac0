"""Rec. 709 luminance: the one scalar "intensity" of a linear-RGB quantity.

A leaf module (numpy only), so the light tree's numpy build, its Dr.Jit
bounds, the laser emitter and the experiments' scores share one set of
weights without importing each other.
"""
import numpy as np

#: Rec. 709 luminance weights of linear RGB; ``rgb @ LUMINANCE`` for numpy arrays (channels last).
LUMINANCE = np.array([0.2126, 0.7152, 0.0722])

# Python floats: numpy scalars would promote Dr.Jit arithmetic to Float64.
_RED, _GREEN, _BLUE = (float(weight) for weight in LUMINANCE)


def luminance(rgb):
    """Luminance of an RGB value indexed by channel: a Dr.Jit ``Color3f``/``Spectrum`` (any width)."""
    return _RED * rgb[0] + _GREEN * rgb[1] + _BLUE * rgb[2]
