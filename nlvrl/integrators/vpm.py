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
max_depth         int     32          longest photon path, and most specular bounces of
                                      camera paths
chord_tolerance   float   0.25        camera paths inside the medium are gathered along
                                      chords that stay within this fraction of a pixel
                                      footprint of the curved path, in (0, 4]
seed              int     0           seed of the photon pass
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
``pieces_per_path_mean`` and ``polyline_overflows``, and ``nonfinite_samples``
(camera samples whose radiance was NaN or infinite; they are not hidden).

Example::

    mi.render(scene, integrator=mi.load_dict({'type': 'nlvrl_vpm', 'volume_photons': 200000,
                                              'components': 'volume'}))
"""
import time

import drjit as dr
import mitsuba as mi
import numpy as np

from nlvrl.integrators.camera_path import PathCounters, gather_camera_path, read_chord_tolerance, sensor_of
from nlvrl.integrators.common import render_with_prepass
from nlvrl.integrators.photon_grid import PhotonGrid, locality_order
from nlvrl.integrators.photons import DIRECT, PhotonTargets, trace_photons
from nlvrl.integrators.volpath import read_depth
from nlvrl.media.chords import FootprintTolerance
from nlvrl.media.nonlinear import scene_medium, starts_inside
from nlvrl.media.phase import hg_eval
from nlvrl.params import read_choice, read_integer

PLUGIN_NAME = "nlvrl_vpm"
PLUGIN_KIND = "integrator"
COMPONENTS = ("all", "volume", "single", "multiple", "surface")
CAMERA_RAYS = ("curved", "linear")
RADIUS_UNITS = ("relative", "absolute")


def read_count(props, key, default):
    return read_integer(props, key, default, minimum=0)


def read_radius(props, key, default):
    value = float(props.get(key, default))
    if not (np.isfinite(value) and value > 0):
        raise ValueError(f"{key}: must be finite and > 0, got {value}")
    return value


class PhotonEstimates:
    """Photon maps on the device with the beam and surface estimates.

    Shared by ``nlvrl_vpm`` and ``nlvrl_vrl`` (which takes single scattering
    and surface light from photons). ``volume_mask`` picks the volume photons
    to gather (e.g. only the direct ones); ``surface_after_medium=False``
    leaves out surface photons whose previous vertex was a medium scattering
    (VRLs carry that light).
    """

    def __init__(self, scene, photons, volume_mask, volume_radius, surface_radius, use_surface,
                 surface_after_medium=True):
        box = scene.bbox()
        lo, hi = np.array(box.min), np.array(box.max)
        medium = scene_medium(scene)
        self.albedo = medium.albedo if medium is not None else 0.0
        self.sigma_t = medium.sigma_t if medium is not None else 0.0
        self.g = medium.g if medium is not None else 0.0
        volume = photons.volume.subset(volume_mask)
        # Photon data in grid-cell order: the photons a query visits lie together in memory.
        volume = volume.subset(locality_order(volume.position, volume_radius, lo, hi))
        self.volume_grid = PhotonGrid(volume.position, volume_radius, lo, hi) if volume.count else None
        if self.volume_grid is not None:
            self.volume_direction = _vector_array(volume.direction)
            self.volume_power = _colour_array(volume.power)
        self.volume_norm = 1.0 / (np.pi * volume_radius ** 2)
        self.surface_maps = []
        if use_surface:
            for surface_photons in (photons.global_surface, photons.caustic_surface):
                if not surface_after_medium:
                    surface_photons = surface_photons.subset(~surface_photons.after_medium)
                if surface_photons.count:
                    surface_photons = surface_photons.subset(
                        locality_order(surface_photons.position, surface_radius, lo, hi))
                    grid = PhotonGrid(surface_photons.position, surface_radius, lo, hi)
                    self.surface_maps.append((grid, _vector_array(surface_photons.direction),
                                              _vector_array(surface_photons.normal), _colour_array(surface_photons.power)))
        self.surface_norm = 1.0 / (np.pi * surface_radius ** 2)
        self.surface_radius_sq = surface_radius ** 2
        self.nbytes = sum(m[0].nbytes + 36 * m[0].count for m in self.surface_maps)
        if self.volume_grid is not None:
            self.nbytes += self.volume_grid.nbytes + 24 * self.volume_grid.count

    def beam(self, origin, direction, length, active):
        """In-scattered radiance gathered along one straight camera piece
        (transmittance from the piece's start on)."""
        if self.volume_grid is None:
            return dr.zeros(mi.Spectrum, dr.width(origin))
        toward_camera = -direction

        def visit(index, t, mask):
            photon_dir = dr.gather(mi.Vector3f, self.volume_direction, index, mask)
            power = dr.gather(mi.Spectrum, self.volume_power, index, mask)
            weight = hg_eval(self.g, dr.dot(photon_dir, toward_camera)) * dr.exp(-self.sigma_t * t)
            return power * weight

        total = self.volume_grid.beam_query(origin, direction, length, visit, active)
        # Opaque: renders with other radii reuse the compiled kernel.
        return total * dr.opaque(mi.Float, self.albedo * self.volume_norm)

    def surface(self, si, active):
        """Reflected radiance at a surface point from the surface photon maps
        (Lambertian part of the BSDF)."""
        total = dr.zeros(mi.Spectrum, dr.width(si.p))
        if not self.surface_maps:
            return total
        normal = si.n
        camera_side = si.to_world(si.wi)
        radius_sq = dr.opaque(mi.Float, self.surface_radius_sq)
        for grid, directions, normals, powers in self.surface_maps:
            def visit(index, mask, grid=grid, directions=directions, normals=normals, powers=powers):
                p = dr.gather(mi.Point3f, grid.positions, index, mask)
                n_p = dr.gather(mi.Vector3f, normals, index, mask)
                d_p = dr.gather(mi.Vector3f, directions, index, mask)
                # Same surface, and the photon arrived on the side the camera sees.
                near = (mask & (dr.squared_norm(p - si.p) <= radius_sq) & (dr.dot(n_p, normal) > 0.9)
                        & (dr.dot(d_p, normal) * dr.dot(camera_side, normal) < 0))
                return dr.select(near, dr.gather(mi.Spectrum, powers, index, near), 0.0)

            total += grid.point_query(si.p, visit, active)
        reflectance = si.bsdf().eval_diffuse_reflectance(si, active)
        return total * reflectance * dr.opaque(mi.Float, self.surface_norm / dr.pi)


def _vector_array(values):
    values = np.asarray(values, np.float32)
    out = mi.Vector3f(*(mi.Float(np.ascontiguousarray(values[:, k])) + dr.opaque(mi.Float, 0) for k in range(3)))
    dr.eval(out)
    return out


def _colour_array(values):
    values = np.asarray(values, np.float32)
    out = mi.Spectrum(*(mi.Float(np.ascontiguousarray(values[:, k])) + dr.opaque(mi.Float, 0) for k in range(3)))
    dr.eval(out)
    return out


def wants_volume_photons(components, has_medium):
    """Whether ``components`` take light from volume photons. ``all`` in a scene without a
    medium is its surface part; a volume component there is the photon pass's to refuse."""
    return components in ("volume", "single", "multiple") or (components == "all" and has_medium)


def scene_radius(scene, value, units):
    if units == "absolute":
        return value
    box = scene.bbox()
    return value * float(dr.norm(box.max - box.min))


class VolumetricPhotonMapping(mi.SamplingIntegrator):
    __doc__ = __doc__

    def __init__(self, props):
        super().__init__(props)
        self.volume_photons = read_count(props, "volume_photons", 100_000)
        self.global_photons = read_count(props, "global_photons", 100_000)
        self.caustic_photons = read_count(props, "caustic_photons", 10_000)
        self.volume_radius = read_radius(props, "volume_radius", 0.005)
        self.surface_radius = read_radius(props, "surface_radius", 0.01)
        self.radius_units = read_choice(props, "radius_units", "relative", RADIUS_UNITS)
        self.components = read_choice(props, "components", "all", COMPONENTS)
        self.camera_rays = read_choice(props, "camera_rays", "curved", CAMERA_RAYS)
        self.max_depth = read_depth(props, "max_depth", 32)
        self.seed = read_count(props, "seed", 0)
        self.chord_tolerance = read_chord_tolerance(props)
        if self.components in ("volume", "single", "multiple") and self.volume_photons == 0:
            raise ValueError(f"volume_photons: components={self.components!r} needs volume photons (> 0)")
        if self.components == "surface" and self.global_photons + self.caustic_photons == 0:
            raise ValueError(f"global_photons/caustic_photons: components={self.components!r} needs surface photons")
        self._targets().check_memory()  # refuse at load time, before any tracing
        self.record = {}
        self._estimates = None

    def _targets(self, has_medium=True):
        needs_volume = wants_volume_photons(self.components, has_medium)
        needs_surface = self.components in ("all", "surface")
        return PhotonTargets(volume=self.volume_photons if needs_volume else 0,
                             global_surface=self.global_photons if needs_surface else 0,
                             caustic_surface=self.caustic_photons if needs_surface else 0,
                             max_depth=min(self.max_depth, 1 << 16), seed=self.seed)

    def prepare(self, scene, sensor=0):
        """Trace the photons and build the maps (also called by ``render``)."""
        self._tolerance = FootprintTolerance.along_path(sensor_of(scene, sensor), self.chord_tolerance)
        self._path_counters = PathCounters()
        needs_surface = self.components in ("all", "surface")
        photons = trace_photons(scene, self._targets(scene_medium(scene) is not None))
        start = time.perf_counter()
        direct = (photons.volume.flags & DIRECT) != 0
        mask = {"single": direct, "multiple": ~direct}.get(self.components, np.ones_like(direct))
        self._estimates = PhotonEstimates(
            scene, photons, mask, scene_radius(scene, self.volume_radius, self.radius_units),
            scene_radius(scene, self.surface_radius, self.radius_units), needs_surface)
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
        inside = starts_inside(medium, nl_medium, dr.width(ray.o))
        chord_estimate = None
        if self.components in ("all", "volume", "single", "multiple"):
            def chord_estimate(slot, index, sampler, mask):
                return estimates.beam(slot.origin, slot.direction, slot.length, mask)
        surface = estimates.surface if self.components in ("all", "surface") else None
        radiance, polyline = gather_camera_path(
            scene, nl_medium, ray, inside, sampler, self._tolerance, surface_estimate=surface,
            chord_estimate=chord_estimate, include_emission=self.components in ("all", "surface"),
            follow_field=self.camera_rays == "curved", max_depth=self.max_depth, active=active)
        self._path_counters.add(polyline, radiance, active)
        return radiance, mi.Bool(active), []

    def aov_names(self):
        return []

    def traverse(self, callback):
        pass

    def to_string(self):
        return (f"VolumetricPhotonMapping[volume_photons={self.volume_photons}, components={self.components}, "
                f"camera_rays={self.camera_rays}]")


mi.register_integrator(PLUGIN_NAME, lambda props: VolumetricPhotonMapping(props))
