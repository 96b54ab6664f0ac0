"""Rays marched through a scene's nlvrl medium without scattering: camera rays, TIR counts, paths.

Tools for looking at the curved rays themselves (the TIR stability study and
the curved-rays notebook); each runs :func:`nlvrl.media.marcher.march` with
``sample_scattering=False`` and an event callback of its own.

- :func:`pixel_rays`: one camera ray through the centre of every pixel;
- :func:`count_tir`: total internal reflections at cell faces per ray;
- :func:`trace_paths`: each ray's path as a NaN-padded polyline.
"""
import dataclasses

import drjit as dr
import mitsuba as mi
import numpy as np

from nlvrl._device import medium_pointer
from nlvrl.media import marcher
from nlvrl.media.nonlinear import scene_medium


def pixel_rays(scene, resolution=None):
    """One camera ray through the centre of every pixel (row-major), and
    whether each starts inside the scene's nlvrl medium."""
    sensor = scene.sensors()[0]
    width, height = resolution or sensor.film().crop_size()
    index = dr.arange(mi.UInt32, width * height)
    position = mi.Point2f((mi.Float(index % width) + 0.5) / width, (mi.Float(index // width) + 0.5) / height)
    rays, _ = sensor.sample_ray(0.0, 0.5, position, mi.Point2f(0.5))
    medium = scene_medium(scene)
    starts_inside = medium is not None and sensor.get_medium() is not None and \
        sensor.get_medium() == medium_pointer(medium)
    return rays, dr.full(mi.Bool, bool(starts_inside), width * height)


@dataclasses.dataclass
class TirState:
    previous_kind: mi.UInt32          # event that ended the previous piece
    previous_direction: mi.Vector3f   # direction of the previous piece
    tir: mi.UInt32                    # TIR reflections so far


def _reflected(a, b):
    # Refraction keeps the sign of every component (Snell scales the
    # tangential ones and keeps the normal's side); reflection flips one.
    return (a.x * b.x < 0) | (a.y * b.y < 0) | (a.z * b.z < 0)


def count_tir(scene, origins, directions, inside, stop_at_surface=True):
    """TIR reflections at cell faces along each ray (no scattering), as a numpy array.

    A FACE event followed by a piece whose direction has a flipped component
    is a total internal reflection. Rays stop at the first non-null surface
    (``stop_at_surface``) or when they leave the scene.
    """
    width = dr.width(origins)
    sampler = mi.load_dict({"type": "independent"})
    sampler.seed(0, width)

    def on_event(event, state, sampler):
        flipped = (state.previous_kind == marcher.FACE) & _reflected(state.previous_direction, event.direction)
        state.tir = dr.select(flipped, state.tir + 1, state.tir)
        state.previous_kind = mi.UInt32(event.kind)
        state.previous_direction = mi.Vector3f(event.direction)
        keep = (event.kind != marcher.SURFACE) if stop_at_surface else mi.Bool(True)
        return state, event.direction, keep

    state = TirState(previous_kind=dr.full(mi.UInt32, marcher.ESCAPE, width),
                     previous_direction=mi.Vector3f(directions), tir=dr.zeros(mi.UInt32, width))
    state, _ = marcher.march(scene, scene_medium(scene), origins, directions, inside, sampler, on_event, state,
                             sample_scattering=False, report_faces=True)
    return np.array(state.tir)


@dataclasses.dataclass
class PathState:
    vertex: mi.UInt32   # vertices written for this ray


def trace_paths(scene, origins, directions, inside=False, max_vertices=4096, escape_length=100.0,
                bounce=True):
    """Curved ray paths as polylines: a numpy array (rays, max_vertices, 3),
    NaN after each path's end.

    Rays are marched without scattering. At a non-null surface the path
    goes on in the BSDF-sampled direction (mirrors reflect) if ``bounce``,
    else it ends there; an escaping ray gets a last vertex ``escape_length``
    further on. Paths longer than ``max_vertices`` are cut.
    """
    width = dr.width(origins)
    vertices = dr.full(mi.Float, dr.nan, width * max_vertices * 3)
    ray_index = dr.arange(mi.UInt32, width)
    sampler = mi.load_dict({"type": "independent"})
    sampler.seed(0, width)
    context = mi.BSDFContext()

    def write(state, point, active):
        slot = (ray_index * max_vertices + state.vertex) * 3
        active &= state.vertex < max_vertices
        for axis in range(3):
            dr.scatter(vertices, point[axis], slot + axis, active)
        state.vertex = dr.select(active, state.vertex + 1, state.vertex)

    def on_event(event, state, sampler):
        write(state, event.origin, mi.Bool(True))
        escaped = event.kind == marcher.ESCAPE
        stopped = (event.kind == marcher.SURFACE) & (not bounce)
        write(state, event.origin + event.direction * escape_length, escaped)
        write(state, event.si.p, stopped)
        surface = event.kind == marcher.SURFACE
        sample, _ = event.si.bsdf().sample(context, event.si, sampler.next_1d(surface), sampler.next_2d(surface),
                                           surface)
        keep = (~stopped) & (state.vertex < max_vertices)
        return state, event.si.to_world(sample.wo), keep

    state = PathState(vertex=dr.zeros(mi.UInt32, width))
    marcher.march(scene, scene_medium(scene), mi.Point3f(origins), mi.Vector3f(directions),
                  dr.full(mi.Bool, bool(inside), width) if isinstance(inside, bool) else inside,
                  sampler, on_event, state, sample_scattering=False, report_faces=True)
    return np.array(vertices).reshape(width, max_vertices, 3)
