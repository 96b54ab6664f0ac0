"""The camera side of ``nlvrl_vpm`` and ``nlvrl_vrl``: a camera path as a polyline of chords.

:func:`gather_camera_path` marches each camera ray without scattering,
follows specular surfaces, and turns the straight pieces it crosses inside
the medium into chords (:mod:`nlvrl.media.chords`) whose tolerance is
``chord_tolerance`` × the pixel footprint at that distance along the path, so
the image of anything gathered along a chord moves by less than that
fraction of a pixel. Each lane keeps its chords, with the camera weight at
their start (throughput × transmittance), in a :class:`CameraPolyline` of
:data:`POLYLINE_CAPACITY` slots in local memory. A chord that finds the
polyline full is merged into its last slot (the segment from that slot's
start to the chord's end, lengths added) and counted as an overflow.

After the march the in-scattered light is gathered per chord
(``chord_estimate``, the segment queries) or once for the whole polyline
(``path_estimate``, the atomic queries).
"""
import dataclasses
import functools

import drjit as dr
import mitsuba as mi

from nlvrl._device import medium_pointer
from nlvrl.media import chords, marcher
from nlvrl.media.radiance import camera_weight, crossing_factor, initial_weight, squared_index
from nlvrl.params import read_float

POLYLINE_CAPACITY = 24  # chords kept per camera path (the mirage needs up to 23 at its full 1024×512)


@functools.lru_cache(maxsize=None)
def _slot_type(variant):
    """The polyline slot type of a variant (``dr.alloc_local`` reads its field types)."""
    @dataclasses.dataclass
    class ChordSlot:
        origin: mi.Point3f
        direction: mi.Vector3f
        length: mi.Float        # arc length
        weight: mi.Spectrum     # camera throughput × transmittance at the chord's start
    return ChordSlot


@dataclasses.dataclass
class CameraPolyline:
    """The chords of each lane's camera path in the medium."""
    slots: object               # dr.Local of ChordSlot, POLYLINE_CAPACITY entries
    count: mi.UInt32            # slots in use
    overflows: mi.UInt32        # chords merged into the last slot because the polyline was full
    pieces: mi.UInt32           # the marcher's straight pieces that the chords replace

    @staticmethod
    def empty(width):
        slots = dr.alloc_local(_slot_type(mi.variant()), POLYLINE_CAPACITY)
        return CameraPolyline(slots, dr.zeros(mi.UInt32, width), dr.zeros(mi.UInt32, width),
                              dr.zeros(mi.UInt32, width))

    def append(self, chord, weight):
        """Store ``chord`` (lanes where ``chord.valid``) with its start weight."""
        ChordSlot = _slot_type(mi.variant())
        full = chord.valid & (self.count >= POLYLINE_CAPACITY)
        last = self.slots.read(mi.UInt32(POLYLINE_CAPACITY - 1), full)
        end = dr.fma(chord.direction, chord.length, chord.origin)
        merged = dr.normalize(end - last.origin)
        slot = ChordSlot(origin=dr.select(full, last.origin, chord.origin),
                         direction=dr.select(full, merged, chord.direction),
                         length=dr.select(full, last.length + chord.length, chord.length),
                         weight=dr.select(full, last.weight, weight))
        self.slots.write(slot, dr.minimum(self.count, POLYLINE_CAPACITY - 1), chord.valid)
        self.count = dr.select(chord.valid & ~full, self.count + 1, self.count)
        self.overflows = dr.select(full, self.overflows + 1, self.overflows)

    def read(self, index, active=True):
        return self.slots.read(dr.minimum(mi.UInt32(index), POLYLINE_CAPACITY - 1), active)


@dataclasses.dataclass
class CameraPathState:
    radiance: mi.Spectrum
    throughput: mi.Spectrum
    travelled: mi.Float         # path length from the camera to the current piece
    index_weight: mi.Float      # the camera path's w of nlvrl.media.radiance (1 unless it carries one)
    chords: chords.ChordState
    polyline: CameraPolyline


MAX_CHORD_TOLERANCE = 4.0  # pixels; beyond this the image would visibly shift


def read_chord_tolerance(props, key="chord_tolerance", default=chords.DEFAULT_CHORD_TOLERANCE):
    """A chord tolerance from plugin properties: a fraction of a pixel, in (0, 4]."""
    value = read_float(props, key, default)
    if not (0.0 < value <= MAX_CHORD_TOLERANCE):
        raise ValueError(f"{key}: must be in (0, {MAX_CHORD_TOLERANCE:g}] pixels (the tube around a curved "
                         f"camera path that its chords stay in), got {value}")
    return value


def sensor_of(scene, sensor):
    """The sensor ``render`` was given: an index into ``scene.sensors()`` or a sensor."""
    if isinstance(sensor, mi.Sensor):
        return sensor
    sensors = scene.sensors()
    if not 0 <= int(sensor) < len(sensors):
        raise ValueError(f"sensor: index {sensor} out of range; the scene has {len(sensors)} sensor(s)")
    return sensors[int(sensor)]


def gather_camera_path(scene, medium, ray, inside, sampler, tolerance, surface_estimate=None,
                       chord_estimate=None, path_estimate=None, include_emission=True, follow_field=True,
                       max_depth=32, active=True):
    """March camera rays without scattering, following specular surfaces.

    ==================  ==============================================================
    Parameter           Meaning
    ==================  ==============================================================
    ``tolerance``       chord tube radius: a :class:`~nlvrl.media.chords.FootprintTolerance`
    ``surface_estimate``  ``(si, active) -> Spectrum``: reflected radiance at a
                        non-specular surface, where the path ends
    ``chord_estimate``  ``(slot, index, sampler, active) -> Spectrum``: in-scattered
                        radiance along one chord (``slot``: origin, direction, arc
                        length; transmittance from its start on); ``index`` numbers
                        the path's chords
    ``path_estimate``   ``(polyline, sampler, active) -> Spectrum``: in-scattered
                        radiance along the whole polyline, slot weights included
    ``include_emission``  add the radiance of emitters the path meets
    ``follow_field``    False: straight camera rays (the thesis's linear rays)
    ``max_depth``       most specular bounces
    ==================  ==============================================================

    Under the ``basic`` radiance model the camera path carries the index weight w
    of :mod:`nlvrl.media.radiance`: it multiplies the chord weights and the surface
    estimates (whose photons and connections hold the 1/ñ²), and directly seen
    emitters get w/ñ² at their point.

    Returns ``(radiance, polyline)``. Non-finite radiance is returned as it is
    (never hidden); :class:`PathCounters` counts it.
    """
    bsdf_context = mi.BSDFContext()
    width = dr.width(ray.o)
    active = mi.Bool(active) & dr.full(mi.Bool, True, width)
    index_weight = camera_weight(medium)
    medium_ptr = medium_pointer(medium) if medium is not None else None
    # Opaque: renders with another max_depth reuse the compiled kernels.
    max_depth = dr.opaque(mi.UInt32, int(max_depth))

    def on_event(event, state, sampler):
        # Chords: the weight at a chord's start is the throughput and the index
        # weight (unchanged since, as surfaces end chords) times the transmittance
        # of the path before it.
        state.chords, before, at, _ = chords.advance(state.chords, event, tolerance, state.travelled)
        for chord in (before, at):
            state.polyline.append(chord, state.throughput * (state.index_weight * dr.exp(-chord.optical_depth)))
        finite_length = dr.select(dr.isfinite(event.length), event.length, 0.0)
        state.travelled += finite_length
        state.polyline.pieces += mi.UInt32(event.inside & (finite_length > 0))

        surface = event.kind == marcher.SURFACE
        escape = event.kind == marcher.ESCAPE
        si = event.si
        camera_tr_end = state.throughput * (state.index_weight * dr.exp(-event.optical_depth_end))
        if include_emission:
            emitter = si.emitter(scene, surface | escape)
            emitted = emitter.eval(si, surface | escape)
            if index_weight is not None:
                emitted /= squared_index(medium, dr.select(surface, si.p, event.origin), event.inside)
            state.radiance += camera_tr_end * emitted
        bsdf = si.bsdf()
        specular = surface & ~mi.has_flag(bsdf.flags(), mi.BSDFFlags.Smooth)
        diffuse = surface & ~specular
        if surface_estimate is not None:
            state.radiance += dr.select(diffuse, camera_tr_end * surface_estimate(si, diffuse), 0.0)
        bs, weight = bsdf.sample(bsdf_context, si, sampler.next_1d(specular), sampler.next_2d(specular), specular)
        state.throughput = dr.select(specular, state.throughput * weight, state.throughput)
        next_dir = si.to_world(bs.wo)
        if index_weight is not None:
            state.index_weight *= crossing_factor(
                index_weight, medium, medium_ptr, event, dr.select(event.kind == marcher.PASS, event.direction, next_dir))
        keep = ~surface | (specular & (event.depth + 1 < max_depth) & dr.any(weight > 0))
        return state, next_dir, keep

    state = CameraPathState(radiance=dr.zeros(mi.Spectrum, width), throughput=dr.ones(mi.Spectrum, width),
                            travelled=dr.zeros(mi.Float, width),
                            index_weight=initial_weight(index_weight, medium, ray.o, inside),
                            chords=chords.ChordState.empty(width),
                            polyline=CameraPolyline.empty(width))
    state, _ = marcher.march(scene, medium, ray.o, ray.d, inside, sampler, on_event, state,
                             sample_scattering=False, follow_field=follow_field, report_faces=True,
                             active=active)
    radiance, polyline = state.radiance, state.polyline

    # Segment queries: one per chord.
    if chord_estimate is not None:
        def gather_chord(index, radiance, sampler):
            more = active & (index < polyline.count)
            slot = polyline.read(index, more)
            radiance += dr.select(more, slot.weight * chord_estimate(slot, index, sampler, more), 0.0)
            return index + 1, radiance, sampler

        _, radiance, _ = dr.while_loop((dr.zeros(mi.UInt32, width), radiance, sampler),
                                       lambda index, radiance, sampler: active & (index < polyline.count),
                                       gather_chord, labels=("index", "radiance", "sampler"))
    # Atomic queries: one for the whole polyline.
    if path_estimate is not None:
        along = active & (polyline.count > 0)
        radiance += dr.select(along, path_estimate(polyline, sampler, along), 0.0)
    return radiance, polyline


class PathCounters:
    """Device counters of the camera pass's polylines, for an integrator's ``record``."""

    def __init__(self):
        self.paths, self.chords, self.longest, self.overflows, self.pieces, self.nonfinite = (
            dr.zeros(mi.UInt32, 1) for _ in range(6))

    def add(self, polyline, radiance, active):
        zero = dr.zeros(mi.UInt32, dr.width(polyline.count))
        dr.scatter_add(self.paths, zero + 1, zero, active)
        dr.scatter_add(self.nonfinite, zero + 1, zero, mi.Bool(active) & ~dr.all(dr.isfinite(radiance)))
        dr.scatter_add(self.chords, polyline.count, zero, active)
        dr.scatter_add(self.overflows, polyline.overflows, zero, active)
        dr.scatter_add(self.pieces, polyline.pieces, zero, active)
        dr.scatter_reduce(dr.ReduceOp.Max, self.longest, polyline.count, zero, active)

    def summary(self):
        """``chords_per_path_mean``, ``chords_per_path_max``, ``polyline_overflows``,
        ``pieces_per_path_mean`` (the marcher's straight pieces in the medium, which
        queries per piece would have cost) and ``nonfinite_samples`` (camera paths whose
        radiance was NaN or infinite: a bug to report, not a value to hide)."""
        dr.eval(self.paths, self.chords, self.longest, self.overflows, self.pieces, self.nonfinite)
        paths = int(self.paths[0])
        return {"chords_per_path_mean": int(self.chords[0]) / paths if paths else 0.0,
                "pieces_per_path_mean": int(self.pieces[0]) / paths if paths else 0.0,
                "chords_per_path_max": int(self.longest[0]), "polyline_overflows": int(self.overflows[0]),
                "nonfinite_samples": int(self.nonfinite[0])}
