"""Helpers shared by the marcher tests: scenes of one medium box, and a
callback that records every event of every ray into numpy arrays."""
import dataclasses

import numpy as np

import nlvrl  # noqa: F401  (variant set-up before mitsuba)
import drjit as dr
import mitsuba as mi

from nlvrl.media import marcher
from nlvrl.media.nonlinear import scene_medium


TENSOR_KEYS = ("ior_values", "ior_grid", "ior_n2_grid")


def box_scene(medium, box_min=(-1, -1, -1), box_max=(1, 1, 1), shapes=None):
    """A scene holding only a null-BSDF box filled with ``medium`` (a dict), plus ``shapes``.

    Arrays and lists under ``TENSOR_KEYS`` become ``mi.TensorXf`` properties."""
    box_min, box_max = np.asarray(box_min, float), np.asarray(box_max, float)
    centre, half = (box_min + box_max) / 2, (box_max - box_min) / 2
    medium = {key: mi.TensorXf(np.asarray(value, np.float32)) if key in TENSOR_KEYS and not isinstance(value, mi.TensorXf)
              else value for key, value in medium.items()}
    scene = {"type": "scene",
             "medium": {"type": "nlvrl_nonlinear", "bbox_min": box_min.tolist(), "bbox_max": box_max.tolist(),
                        **medium},
             "boundary": {"type": "cube", "bsdf": {"type": "null"}, "interior": {"type": "ref", "id": "medium"},
                          "to_world": mi.ScalarTransform4f().translate(centre.tolist()).scale(half.tolist())}}
    scene.update(shapes or {})
    return mi.load_dict(scene)


def vectors(array, vector_type=mi.Vector3f):
    """A Dr.Jit 3-vector owning a copy of the numpy array ``[n, 3]``."""
    array = np.asarray(array, np.float32)
    return vector_type(*[mi.Float(np.ascontiguousarray(array[:, a])) + dr.opaque(mi.Float, 0) for a in range(3)])


def random_directions(rng, count):
    d = rng.normal(size=(count, 3))
    return d / np.linalg.norm(d, axis=1)[:, None]


@dataclasses.dataclass
class Events:
    """Every event of every ray, ``[ray, event]`` (``[ray, event, 3]`` for vectors)."""
    count: np.ndarray       # events per ray
    kind: np.ndarray
    origin: np.ndarray
    direction: np.ndarray
    length: np.ndarray
    ior: np.ndarray
    inside: np.ndarray
    normal: np.ndarray      # the surface normal (SURFACE and PASS events)
    optical_depth: np.ndarray      # before the piece
    optical_depth_end: np.ndarray  # at its end
    pieces: np.ndarray      # the marcher's piece count per ray

    def end(self):
        """End point of each piece (origin for ESCAPE)."""
        length = np.where(np.isfinite(self.length), self.length, 0.0)
        return self.origin + self.direction * length[..., None]


@dataclasses.dataclass
class _Recorder:
    count: mi.UInt32  # events recorded so far for this ray


def record(scene, origins, directions, inside, max_events, seed=0, sample_scattering=True,
           stop_at=(), mode=None, max_pieces=100_000, report_faces=True):
    """March rays and record their events; surfaces reflect like mirrors.

    Rays stop after ``max_events`` events, at ESCAPE, or at an event whose kind
    is in ``stop_at``. FACE events are recorded unless ``report_faces`` is False.
    """
    medium = scene_medium(scene)
    origins, directions = vectors(origins, mi.Point3f), vectors(directions)
    n = dr.width(origins)
    size = n * max_events
    lane = dr.arange(mi.UInt32, n)
    buffers = {"kind": dr.zeros(mi.UInt32, size), "length": dr.zeros(mi.Float, size),
               "ior": dr.zeros(mi.Float, size), "inside": dr.zeros(mi.UInt32, size),
               "optical_depth": dr.zeros(mi.Float, size), "optical_depth_end": dr.zeros(mi.Float, size)}
    for name in ("origin", "direction", "normal"):
        buffers[name] = [dr.zeros(mi.Float, size) for _ in range(3)]

    def on_event(event, state, sampler):
        slot = lane * max_events + state.count
        store = state.count < max_events
        dr.scatter(buffers["kind"], event.kind, slot, store)
        dr.scatter(buffers["length"], event.length, slot, store)
        dr.scatter(buffers["ior"], event.ior, slot, store)
        dr.scatter(buffers["inside"], mi.UInt32(event.inside), slot, store)
        dr.scatter(buffers["optical_depth"], event.optical_depth, slot, store)
        dr.scatter(buffers["optical_depth_end"], event.optical_depth_end, slot, store)
        for a in range(3):
            dr.scatter(buffers["origin"][a], event.origin[a], slot, store)
            dr.scatter(buffers["direction"][a], event.direction[a], slot, store)
            dr.scatter(buffers["normal"][a], event.si.n[a], slot, store)
        state.count += 1
        keep = state.count < max_events
        for kind in stop_at:
            keep &= event.kind != kind
        n_surface = event.si.n
        mirrored = event.direction - 2.0 * dr.dot(event.direction, n_surface) * n_surface
        return state, mirrored, keep

    sampler = mi.load_dict({"type": "independent"})
    sampler.seed(seed, n)
    state, march_state = marcher.march(scene, medium, origins, directions, dr.full(mi.Bool, bool(inside), n)
                                       if isinstance(inside, bool) else mi.Bool(inside), sampler, on_event,
                                       _Recorder(dr.zeros(mi.UInt32, n)), sample_scattering=sample_scattering,
                                       report_faces=report_faces, mode=mode,
                                       max_pieces=max_pieces)
    dr.eval(state, march_state, buffers)

    def grid(values):
        return np.array(values).reshape(n, max_events)

    def grid3(values):
        return np.stack([grid(v) for v in values], axis=-1)

    return Events(count=np.minimum(np.array(state.count), max_events), kind=grid(buffers["kind"]),
                  origin=grid3(buffers["origin"]), direction=grid3(buffers["direction"]),
                  length=grid(buffers["length"]), ior=grid(buffers["ior"]),
                  inside=grid(buffers["inside"]).astype(bool), normal=grid3(buffers["normal"]),
                  optical_depth=grid(buffers["optical_depth"]),
                  optical_depth_end=grid(buffers["optical_depth_end"]), pieces=np.array(march_state.pieces))


def ray_box_exit(origins, directions, box_min, box_max):
    """Distance from points inside an axis-aligned box to its boundary along each direction."""
    with np.errstate(divide="ignore"):
        t_hi = (np.asarray(box_max) - origins) / directions
        t_lo = (np.asarray(box_min) - origins) / directions
    return np.where(directions > 0, t_hi, np.where(directions < 0, t_lo, np.inf)).min(axis=1)


SCATTER, SURFACE, PASS, FACE, ESCAPE = (marcher.SCATTER, marcher.SURFACE, marcher.PASS, marcher.FACE,
                                        marcher.ESCAPE)
