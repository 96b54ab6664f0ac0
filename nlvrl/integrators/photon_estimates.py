"""Photon maps on the device and their estimates, shared by ``nlvrl_vpm`` and ``nlvrl_vrl``.

The beam radiance estimate (Jarosz et al. 2008) along one straight camera
chord, and the surface estimate of the global and caustic maps, both over a
:class:`~nlvrl.integrators.photon_grid.PhotonGrid`. The stored powers already
hold the radiance model's index weights (:mod:`nlvrl.integrators.photons`).
"""
import drjit as dr
import mitsuba as mi
import numpy as np

from nlvrl._device import owned
from nlvrl.integrators.photon_grid import PhotonGrid, locality_order
from nlvrl.media.nonlinear import scene_medium
from nlvrl.media.phase import hg_eval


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
            self.volume_direction = _vectors(volume.direction)
            self.volume_power = _colours(volume.power)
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
                    self.surface_maps.append((grid, _vectors(surface_photons.direction),
                                              _vectors(surface_photons.normal), _colours(surface_photons.power)))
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


def _vectors(values):
    return owned(mi.Vector3f, np.asarray(values, np.float32).T)


def _colours(values):
    return owned(mi.Spectrum, np.asarray(values, np.float32).T)
