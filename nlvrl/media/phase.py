"""Henyey–Greenstein phase function in one convention for every nlvrl kernel.

``cos_theta`` is the cosine of the scattering angle: the dot product of the
light's propagation direction before and after scattering (so g > 0 scatters
forward, towards cos_theta = 1). g = 0 is the isotropic phase 1/(4π).
Works on Python floats, numpy arrays and Dr.Jit arrays alike.
"""
import math

import drjit as dr
import numpy as np


def hg_eval(g, cos_theta):
    """p(cos θ) = (1 − g²) / (4π (1 + g² − 2g cos θ)^{3/2})."""
    denom = 1.0 + g * g - 2.0 * g * cos_theta
    if dr.is_array_v(denom):
        return (1.0 - g * g) * dr.rsqrt(denom) / (4.0 * dr.pi * denom)
    return (1.0 - g * g) / (4.0 * math.pi * denom * np.sqrt(denom))


def hg_max(g):
    """The maximum of the phase function over all angles (at cos θ = sign(g))."""
    g = abs(float(g))
    return (1.0 + g) / (4.0 * math.pi * (1.0 - g) ** 2)


def phase_g(phase):
    """The asymmetry g of a Mitsuba phase plugin (``isotropic`` → 0, ``hg`` → its g).

    Raises ValueError for any other phase plugin: every nlvrl kernel assumes HG.
    """
    import mitsuba as mi
    name = phase.class_().name() if hasattr(phase, "class_") else type(phase).__name__
    text = str(phase)
    if "Isotropic" in name or text.startswith("IsotropicPhaseFunction"):
        return 0.0
    params = mi.traverse(phase)
    for key in params.keys():
        if key.endswith("g"):
            return float(dr.ravel(params[key])[0])
    raise ValueError(f"phase: nlvrl supports the 'isotropic' and 'hg' phase plugins, got {text.splitlines()[0]}")


def hg_sample(g, direction, sample):
    """Sample an outgoing propagation direction about ``direction`` (Dr.Jit).

    ``sample`` is a ``mi.Point2f`` in [0, 1)². Returns ``(direction_out, pdf)``
    with the pdf per unit solid angle, equal to :func:`hg_eval`.
    """
    import mitsuba as mi
    g = float(g)
    if abs(g) < 1e-4:
        cos_theta = 1.0 - 2.0 * sample.x
    else:
        ratio = (1.0 - g * g) / (1.0 - g + 2.0 * g * sample.x)
        cos_theta = (1.0 + g * g - ratio * ratio) / (2.0 * g)
    cos_theta = dr.clip(cos_theta, -1.0, 1.0)
    sin_theta = dr.safe_sqrt(1.0 - cos_theta * cos_theta)
    sin_phi, cos_phi = dr.sincos(2.0 * dr.pi * sample.y)
    local = mi.Vector3f(sin_theta * cos_phi, sin_theta * sin_phi, cos_theta)
    out = mi.Frame3f(direction).to_world(local)
    return out, hg_eval(g, cos_theta)
