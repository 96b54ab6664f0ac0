"""The ``nlvrl_laser`` emitter: an ideal collimated beam.

Parameters
----------
==========  ======  ===========  ==============================================
Name        Type    Default      Meaning
==========  ======  ===========  ==============================================
origin      point   (0, 0, 0)    where the beam starts
direction   vector  (0, 0, 1)    beam direction (normalised here)
power       float   1.0          radiant flux of the beam [W]
color       rgb     —            linear sRGB colour of the flux (its luminance is
                                 normalised to 1, so ``power`` sets brightness)
wavelength  float   —            instead of ``color``: a wavelength in nm,
                                 converted with colour-science (360–780 nm)
==========  ======  ===========  ==============================================

The beam has zero width: it has a delta position and a delta direction, so
camera rays never hit it and it is only seen through what it scatters.
Photon tracing (``sample_ray``) emits every photon from ``origin`` along
``direction`` with the full power. Default colour: 532 nm green.

Example::

    {'type': 'nlvrl_laser', 'origin': [-810, 154.9, -149.9],
     'direction': [0.9, -0.1, 0], 'power': 1.0, 'wavelength': 532}
"""
import math

import drjit as dr
import mitsuba as mi
import numpy as np

from nlvrl.luminance import LUMINANCE
from nlvrl.params import named_factory, read_float

PLUGIN_NAME = "nlvrl_laser"
PLUGIN_KIND = "emitter"


def wavelength_to_rgb(wavelength_nm):
    """Linear sRGB colour of a monochromatic wavelength, luminance 1, gamut-clipped."""
    import colour
    wavelength_nm = float(wavelength_nm)
    if not (math.isfinite(wavelength_nm) and 360.0 <= wavelength_nm <= 780.0):
        raise ValueError(f"{PLUGIN_NAME}: 'wavelength' must be in [360, 780] nm, got {wavelength_nm}")
    xyz = colour.wavelength_to_XYZ(wavelength_nm)
    rgb = np.clip(colour.XYZ_to_sRGB(xyz, apply_cctf_encoding=False), 0.0, None)
    return _unit_luminance(rgb, "wavelength")


def _unit_luminance(rgb, key):
    rgb = np.asarray(rgb, float).reshape(3)
    luminance = float(LUMINANCE @ rgb)
    if not np.all(np.isfinite(rgb)) or np.any(rgb < 0) or luminance <= 0:
        raise ValueError(f"{PLUGIN_NAME}: '{key}' must give a non-negative colour with luminance > 0, got {rgb.tolist()}")
    return rgb / luminance


class Laser(mi.Emitter):
    __doc__ = __doc__

    def __init__(self, props):
        super().__init__(props)
        self.origin = np.array(props.get("origin", mi.ScalarPoint3f(0, 0, 0)), float)
        if not np.all(np.isfinite(self.origin)):
            raise ValueError(f"{PLUGIN_NAME}: 'origin' must be a finite point, got {self.origin.tolist()}")
        direction = np.array(props.get("direction", mi.ScalarVector3f(0, 0, 1)), float)
        norm = float(np.linalg.norm(direction))
        if not (math.isfinite(norm) and norm > 0):
            raise ValueError(f"{PLUGIN_NAME}: 'direction' must be a non-zero finite vector, got {direction.tolist()}")
        self.direction = direction / norm
        power = read_float(props, "power", 1.0, minimum=0.0)
        if "color" in props.keys() and "wavelength" in props.keys():
            raise ValueError(f"{PLUGIN_NAME}: give either 'color' or 'wavelength', not both")
        if "color" in props.keys():
            rgb = _unit_luminance(np.array(props["color"], float).reshape(-1)[:3]
                                  if np.size(np.array(props["color"], float)) >= 3
                                  else np.repeat(float(np.array(props["color"], float).reshape(-1)[0]), 3), "color")
        else:
            rgb = wavelength_to_rgb(props.get("wavelength", 532.0))
        self.flux_rgb = power * rgb
        self.m_flags = mi.EmitterFlags.DeltaPosition | mi.EmitterFlags.DeltaDirection

    def sample_ray(self, time, wavelength_sample, spatial_sample, directional_sample, active=True):
        width = dr.width(spatial_sample)
        # Opaque: a laser moved, turned or dimmed between renders reuses the photon pass's kernels.
        origin = dr.opaque(mi.Point3f, [float(v) for v in self.origin], 1)
        direction = dr.opaque(mi.Vector3f, [float(v) for v in self.direction], 1)
        flux = dr.opaque(mi.Spectrum, [float(v) for v in self.flux_rgb], 1)
        ray = mi.Ray3f(origin + dr.zeros(mi.Point3f, width), direction + dr.zeros(mi.Vector3f, width),
                       dr.zeros(mi.Float, width) + time)
        return ray, dr.select(active, flux, 0.0)

    def sample_direction(self, it, sample, active=True):
        # A collimated beam reaches no point by a connection: zero-weight sample.
        ds = dr.zeros(mi.DirectionSample3f, dr.width(sample))
        ds.delta = True
        return ds, dr.zeros(mi.Spectrum, dr.width(sample))

    def pdf_direction(self, it, ds, active=True):
        return dr.zeros(mi.Float, dr.width(ds.pdf))

    def eval_direction(self, it, ds, active=True):
        return dr.zeros(mi.Spectrum, dr.width(ds.pdf))

    def eval(self, si, active=True):
        return dr.zeros(mi.Spectrum, dr.width(si.t))

    def sample_position(self, time, sample, active=True):
        ps = dr.zeros(mi.PositionSample3f, dr.width(sample))
        ps.p = mi.Point3f(*(float(v) for v in self.origin))
        ps.delta = True
        ps.pdf = 1.0
        return ps, dr.full(mi.Float, 1.0, dr.width(sample))

    def bbox(self):
        return mi.ScalarBoundingBox3f(mi.ScalarPoint3f(*self.origin))

    def traverse(self, callback):
        pass

    def parameters_changed(self, keys):
        pass

    def to_string(self):
        return f"Laser[origin={self.origin.tolist()}, direction={self.direction.tolist()}, flux_rgb={self.flux_rgb.tolist()}]"


mi.register_emitter(PLUGIN_NAME, named_factory(PLUGIN_NAME, Laser))
