"""``nlvrl_vpm``: volumetric photon mapping along curved rays.

Parameters
----------
================  ======  ==========  ==================================================
Name              Type    Default     Meaning
================  ======  ==========  ==================================================
volume_photons    int     100000      target number of volume photons
global_photons    int     100000      target number of global surface photons
caustic_photons   int     10000       target number of caustic surface photons
volume_radius     float   0.005       beam-estimate radius
surface_radius    float   0.01        surface-estimate radius
radius_units      string  relative    ``relative``: radii are fractions of the scene's
                                      bounding-box diagonal; ``absolute``: scene units
components        string  all         ``all`` (= ``volume`` + ``surface``; a photon count
                                      of 0 leaves its part out), ``volume`` (= ``single``
                                      + ``multiple``), ``single`` (photons at their path's
                                      first medium collision), ``multiple`` (the other
                                      volume photons), ``surface`` (surface maps and
                                      directly seen emitters)
camera_rays       string  curved      ``curved`` follows the index field; ``linear``
                                      sends camera rays straight (the thesis's option)
max_depth         int     -1          most vertices (scatterings, surfaces) of a photon
                                      path, and most specular bounces of camera paths;
                                      -1: photon paths end by Russian roulette (at most
                                      65536 vertices), camera paths after 32 bounces
rr_depth          int     32          the photon path vertex from which Russian roulette
                                      may end the path (shorter paths are analog), >= 1
                                      (from ``max_depth`` on: off)
chord_tolerance   float   0.25        camera paths inside the medium are gathered along
                                      chords that stay within this fraction of a pixel
                                      footprint of the curved path, in (0, 4]
seed              int     0           seed of the photon pass
memory_limit      float   (free       bytes the render may take (:mod:`nlvrl.memory`:
                          memory)     film, camera samples, photon maps); refused at
                                      load and before the photon pass beyond it
================  ======  ==========  ==================================================

Photons come from the shared pass (:mod:`nlvrl.integrators.photons`).
Camera rays march through the medium without scattering
(:mod:`nlvrl.integrators.camera_path`); along each chord of the curved path
inside it (:mod:`nlvrl.media.chords`) the beam radiance estimate (Jarosz et
al. 2008) adds
Σ α f(θ_p) Φ_p e^{−σt t_p} / (π r²) over the volume photons within r of the
chord (α the albedo: photons are stored at collisions, sampled ∝ σt).
Specular surfaces are followed; at other surfaces the global and caustic
maps give Σ ρ/π Φ_p / (π R²) (Lambertian reflectance ρ of the BSDF), and
directly seen emitters add their radiance. Single scattering uses the
photons flagged ``direct``, multiple scattering the others, so the two parts
sum to the whole. Photon powers and camera weights follow the medium's
``radiance`` model (:mod:`nlvrl.media.radiance`).

After a render, ``integrator.record`` holds ``trace_s``, ``build_s``,
``render_s``, ``total_s``, ``map_bytes``, ``emissions``, photon counts, and
the camera polylines' ``chords_per_path_mean``, ``chords_per_path_max``,
``pieces_per_path_mean`` and ``polyline_overflows``, ``paths_cut`` (photon and
camera paths the marcher's piece limit ended), and ``nonfinite_samples``
(camera samples whose radiance was NaN or infinite; they are not hidden).

Example::

    mi.render(scene, integrator=mi.load_dict({'type': 'nlvrl_vpm', 'volume_photons': 200000,
                                              'components': 'volume'}))
"""
import time

import drjit as dr
import mitsuba as mi
import numpy as np

from nlvrl import memory
from nlvrl.integrators._props import PhotonSettings
from nlvrl.integrators.camera_path import PathCounters, gather_camera_path, read_chord_tolerance, sensor_of
from nlvrl.integrators.common import render_with_prepass
from nlvrl.integrators.photon_estimates import PhotonEstimates
from nlvrl.integrators.photons import DIRECT, trace_photons
from nlvrl.media.chords import FootprintTolerance
from nlvrl.media.nonlinear import scene_medium, starts_inside
from nlvrl.params import named_factory

PLUGIN_NAME = "nlvrl_vpm"
PLUGIN_KIND = "integrator"


class VolumetricPhotonMapping(mi.SamplingIntegrator):
    __doc__ = __doc__

    def __init__(self, props):
        super().__init__(props)
        self.photons = PhotonSettings.from_props(props)
        self.chord_tolerance = read_chord_tolerance(props)
        components = self.photons.components
        if components.volume_only and self.photons.volume_photons == 0:
            raise ValueError(f"volume_photons: components={components.name!r} needs volume photons (> 0)")
        if components.name == "surface" and self.photons.global_photons + self.photons.caustic_photons == 0:
            raise ValueError(f"global_photons/caustic_photons: components={components.name!r} needs surface photons")
        self.memory_limit = self.photons.memory_limit
        # Refused at load, before any tracing.
        memory.check(self.photons.targets(has_medium=True).memory_items(), self.memory_limit, PLUGIN_NAME)
        self.record = {}
        self._estimates = None

    def memory_items(self, scene, sensor):
        """The photon maps' :mod:`nlvrl.memory` items (``render`` adds the film's)."""
        return self.photons.targets(scene_medium(scene) is not None).memory_items()

    def prepare(self, scene, sensor=0):
        """Trace the photons and build the maps (also called by ``render``)."""
        self._tolerance = FootprintTolerance.along_path(sensor_of(scene, sensor), self.chord_tolerance)
        self._path_counters = PathCounters()
        components = self.photons.components
        photons = trace_photons(scene, self.photons.targets(scene_medium(scene) is not None))
        start = time.perf_counter()
        direct = (photons.volume.flags & DIRECT) != 0
        mask = {"single": direct, "multiple": ~direct}.get(components.name, np.ones_like(direct))
        self._estimates = PhotonEstimates(scene, photons, mask, *self.photons.radii(scene), components.surface)
        build_s = time.perf_counter() - start
        self.record = {"trace_s": photons.trace_s, "build_s": build_s, "map_bytes": self._estimates.nbytes,
                       "emissions": photons.emissions, "photons": photons.volume.count,
                       "volume_photons": photons.volume.count, "global_photons": photons.global_surface.count,
                       "caustic_photons": photons.caustic_surface.count}
        return photons

    def render(self, scene, sensor=0, seed=0, spp=0, develop=True, evaluate=True):
        return render_with_prepass(self, scene, sensor, seed, spp, develop, evaluate)

    def after_camera_pass(self):
        self.record.update(self._path_counters.summary())

    def sample(self, scene, sampler, ray, medium=None, active=True):
        if self._estimates is None:
            raise RuntimeError("nlvrl_vpm: call render() (or prepare) before sampling")
        nl_medium = scene_medium(scene)
        estimates = self._estimates
        components = self.photons.components
        inside = starts_inside(medium, nl_medium, dr.width(ray.o))
        chord_estimate = None
        if components.volume:
            def chord_estimate(slot, index, sampler, mask):
                return estimates.beam(slot.origin, slot.direction, slot.length, mask)
        surface = estimates.surface if components.surface else None
        radiance, polyline = gather_camera_path(
            scene, nl_medium, ray, inside, sampler, self._tolerance, surface_estimate=surface,
            chord_estimate=chord_estimate, include_emission=components.surface,
            follow_field=self.photons.camera_rays == "curved", max_depth=self.photons.camera_depth, active=active)
        self._path_counters.add(polyline, radiance, active)
        return radiance, mi.Bool(active), []

    def aov_names(self):
        return []

    def traverse(self, callback):
        pass

    def to_string(self):
        return (f"VolumetricPhotonMapping[volume_photons={self.photons.volume_photons}, "
                f"components={self.photons.components.name}, camera_rays={self.photons.camera_rays}]")


mi.register_integrator(PLUGIN_NAME, named_factory(PLUGIN_NAME, VolumetricPhotonMapping))
