"""The photon-tracing pass shared by ``nlvrl_vpm`` and ``nlvrl_vrl``.

Photons leave the scene's emitters (as ``scene.sample_emitter_ray``, in a fixed order: area
lights, ``nlvrl_laser``, environment maps — which pick a direction, then an
origin on a disc covering the scene), follow curved paths through
:func:`nlvrl.media.marcher.march`, and in one pass store, up to target counts:

- volume photons at medium scattering events, flagged ``direct`` (the path's
  first medium interaction: these give single scattering), ``caustic`` (only
  specular surfaces came before) and ``after_medium`` (the previous vertex was
  a medium scattering);
- surface photons at non-specular surfaces, split into the caustic map
  (≥ 1 specular surface and nothing else before) and the global map (the rest);
- virtual ray lights: the paths inside the medium, from where they enter it
  or scatter to where the path actually ended them (scattering, surface,
  boundary) — so the VRL's transmittance is already in its sampled length —
  as chords of the curved path (:mod:`nlvrl.media.chords`) within
  ``vrl_tolerance`` of it, so a VRL is not shattered into one piece per index
  face. Without a tolerance every index face that bends the path ends a VRL.

Stored powers are flux per emission: each map's powers are divided by the
number of emissions it took to fill it. In a medium whose index varies they
also carry the radiance model's index weights (:mod:`nlvrl.media.radiance`):
photon powers are divided by ñ² where they are stored and, under ``plain``,
multiplied by the light path's weight w, as VRL powers are. Paths are analog: scattering
survives with probability equal to the albedo, surfaces by their reflectance,
so a path's power keeps the level of its emitted power. From the ``rr_depth``-th
vertex (scattering or surface, mirrors included) on, Russian roulette ends paths
too: after the vertex's own records, a path survives with probability
q = min(max component of its power over its emitted power, :data:`RR_MAX_SURVIVAL`)
and its power is divided by q. Every record after that vertex (photons, the VRLs
of the flights that follow, the vertices of :func:`trace_vertices`) carries the
divided power, so its expected power is the analog one: unbiased. Analog powers
keep that ratio at 1 or above, so q is 0.95 in practice, and a path that passes
k roulettes carries 0.95^−k. Light that nothing absorbs (a furnace whose total
internal reflection traps it) is then not cut at ``max_depth``, which is only a
safety cap (:data:`DEPTH_CAP`). Everything is vectorised over photons in
batches; no Python code runs per photon.

Every emission draws its random numbers from its own stream, keyed by
(``seed``, emission number), so a photon path does not depend on how the
emissions were batched: with one seed, a map holds the same records whichever
other maps are traced along (``nlvrl_vpm``'s ``volume`` and ``surface``
components add up to ``all`` exactly), and in the same order (sorted by
emission, then by value), so renders are deterministic for a seed. One
exception: once the indirect beams are the only open map, the batches that go
on for them weigh medium scattering by the albedo instead of absorbing paths
(:func:`_weighs_scattering`), so that map's later emissions depend on when the
others closed; it stays unbiased and deterministic for a seed and targets.

:func:`trace_vertices` runs the same paths for a fixed number of emissions and
fills no map: at every medium scattering and non-specular surface vertex it
hands a :class:`PhotonVertex` to a callback, which computes a record of its own
(``nlvrl_lighttrace``: the vertex's connection to the camera). The paths, and
their random streams, are those of :func:`trace_photons` for the same seed.
"""
import dataclasses
import math
import time

import drjit as dr
import mitsuba as mi
import numpy as np

from nlvrl import memory
from nlvrl._device import medium_pointer
from nlvrl.media import chords, marcher
from nlvrl.media.nonlinear import scene_medium
from nlvrl.media.phase import hg_sample
from nlvrl.media.radiance import crossing_factor, initial_weight, light_weight, squared_index

# Flags of volume photons.
DIRECT, CAUSTIC, AFTER_MEDIUM = 1, 2, 4
# Record layouts (float32 columns); every record ends with its emission's lane
# in the batch, so a map can be cut at a whole number of emissions.
FLOATS_PER_VOLUME_PHOTON = 9 + 1 + 1  # position, direction, power, flags, lane
FLOATS_PER_SURFACE_PHOTON = 13 + 1    # position, direction, power, normal, after_medium, lane
FLOATS_PER_VRL = 10 + 1 + 1           # origin, direction, length, power, flags, lane
STRIDES = {"volume": FLOATS_PER_VOLUME_PHOTON, "global": FLOATS_PER_SURFACE_PHOTON,
           "caustic": FLOATS_PER_SURFACE_PHOTON, "vrls": FLOATS_PER_VRL, "indirect_beams": FLOATS_PER_VRL}
#: Maps of chords of photon flights (VRLs, and the indirect beams alone).
CHORD_MAPS = ("vrls", "indirect_beams")
# A batch whose records would need more device memory than this is split.
MAX_BATCH_BUFFER_BYTES = 1 << 30
#: The default and largest ``max_depth``: a safety cap on a path's vertices (roulette ends paths).
DEPTH_CAP = 1 << 16
#: The most a path survives Russian roulette with, as Mitsuba's volpath: 1 would never end a
#: path that nothing absorbs.
RR_MAX_SURVIVAL = 0.95
#: The default ``rr_depth``: the roulette takes over where the old cap of 32 vertices cut
#: paths, and shorter paths stay analog. From the 5th vertex it spread the furnace's VRL
#: images 2.3x as much per pixel (docs/design.md §10), and gained no time on the laser.
RR_DEPTH = 32


@dataclasses.dataclass(frozen=True)
class PhotonTargets:
    """How many records the pass should store (0: none of that kind)."""
    volume: int = 0
    global_surface: int = 0
    caustic_surface: int = 0
    vrls: int = 0
    indirect_beams: int = 0       # VRL records of flights from a surface after a medium scattering, alone
    vrl_tolerance: object = None  # chords.FootprintTolerance (or a callable like it); None: exact pieces
    max_depth: int = DEPTH_CAP    # most vertices (scatterings, surfaces) of a path
    rr_depth: int = RR_DEPTH      # the vertex from which Russian roulette may end a path
    seed: int = 0
    max_emissions: int = 1 << 26
    memory_limit: object = None   # bytes (None: nlvrl.memory.limit_bytes)

    def __post_init__(self):
        for name in ("volume", "global_surface", "caustic_surface", "vrls", "indirect_beams"):
            value = getattr(self, name)
            if int(value) != value or value < 0:
                raise ValueError(f"{name}: photon/VRL counts must be integers >= 0, got {value}")
        if self.volume + self.global_surface + self.caustic_surface + self.vrls + self.indirect_beams == 0:
            raise ValueError("photon targets: all counts are zero; ask for at least one photon or VRL")
        if self.vrl_tolerance is not None and not callable(self.vrl_tolerance):
            raise ValueError(f"vrl_tolerance: expected None or a chord tolerance, got {self.vrl_tolerance!r}")
        _check_depths(self.max_depth, self.rr_depth)
        if int(self.seed) != self.seed or not 0 <= self.seed < 2**32:
            raise ValueError(f"seed: must be an integer in [0, 2^32), got {self.seed}")

    def memory_items(self):
        """The records' bytes, host and device copies (float32), as :func:`nlvrl.memory.check`
        items named by the integrators' parameters."""
        maps = (("volume_photons", "volume photons", self.volume, FLOATS_PER_VOLUME_PHOTON),
                ("global_photons", "global photons", self.global_surface, FLOATS_PER_SURFACE_PHOTON),
                ("caustic_photons", "caustic photons", self.caustic_surface, FLOATS_PER_SURFACE_PHOTON),
                ("vrl_count", "VRLs", self.vrls, FLOATS_PER_VRL),
                ("indirect_beam_count", "indirect beams", self.indirect_beams, FLOATS_PER_VRL))
        return [(key, f"{what} ({count})", 2 * 4 * floats * count) for key, what, count, floats in maps]

    def estimated_bytes(self):
        """Host + device bytes the stored records will take (float32)."""
        return sum(item[2] for item in self.memory_items())

    def check_memory(self):
        """Raise :class:`~nlvrl.memory.MemoryBudgetError`, with the estimate, when the records
        would not fit in ``memory_limit`` (:func:`nlvrl.memory.check`)."""
        memory.check(self.memory_items(), self.memory_limit)


@dataclasses.dataclass(frozen=True)
class VolumePhotons:
    position: np.ndarray   # (n, 3)
    direction: np.ndarray  # (n, 3) propagation direction on arrival
    power: np.ndarray      # (n, 3) flux per emission
    flags: np.ndarray      # (n,) DIRECT | CAUSTIC | AFTER_MEDIUM bits

    @property
    def count(self):
        return len(self.position)

    def subset(self, mask):
        return VolumePhotons(self.position[mask], self.direction[mask], self.power[mask], self.flags[mask])


@dataclasses.dataclass(frozen=True)
class SurfacePhotons:
    position: np.ndarray
    direction: np.ndarray
    power: np.ndarray
    normal: np.ndarray
    after_medium: np.ndarray  # (n,) bool: the previous vertex was a medium scattering

    def subset(self, mask):
        return SurfacePhotons(self.position[mask], self.direction[mask], self.power[mask], self.normal[mask],
                              self.after_medium[mask])

    @property
    def count(self):
        return len(self.position)


@dataclasses.dataclass(frozen=True)
class VRLRecords:
    origin: np.ndarray     # (n, 3)
    direction: np.ndarray  # (n, 3) unit
    length: np.ndarray     # (n,)
    power: np.ndarray      # (n, 3) flux per emission at the origin
    flags: np.ndarray      # (n,) where its light came from: DIRECT | CAUSTIC | AFTER_MEDIUM bits,
                           # as a volume photon at its end would have them

    @property
    def count(self):
        return len(self.origin)

    def subset(self, mask):
        return VRLRecords(self.origin[mask], self.direction[mask], self.length[mask], self.power[mask],
                          self.flags[mask])


@dataclasses.dataclass(frozen=True)
class PhotonPassResult:
    volume: VolumePhotons
    global_surface: SurfacePhotons
    caustic_surface: SurfacePhotons
    vrls: VRLRecords
    indirect_beams: VRLRecords  # empty unless targets.indirect_beams
    emissions: int          # photons emitted in all
    emissions_per_map: dict  # emissions it took to fill each map
    trace_s: float
    nbytes: int


@dataclasses.dataclass
class PhotonVertex:
    """A vertex of a photon path, as :func:`trace_vertices` hands it to its callback
    (one lane per path; the lanes at no vertex have both masks False)."""
    scatter: mi.Bool            # a medium scattering
    surface: mi.Bool            # a non-specular surface (a BSDF with a smooth lobe)
    position: mi.Point3f        # the scattering point, or the surface point
    direction: mi.Vector3f      # the propagation direction on arrival
    power: mi.Spectrum          # flux of the path (not divided by the emissions) with the
                                # weights of a photon stored here: w and 1/ñ² (module docstring)
    flags: mi.UInt32            # DIRECT | CAUSTIC | AFTER_MEDIUM, as a volume photon here
    si: mi.SurfaceInteraction3f  # the surface (surface vertices)
    inside: mi.Bool             # whether the path arrived through the medium


@dataclasses.dataclass(frozen=True)
class _VertexMap:
    """The records that a :func:`trace_vertices` callback computes: ``stride`` floats each
    (the emission's lane follows), room for ``capacity`` of them in a batch."""
    on_vertex: object
    stride: int
    capacity: int


@dataclasses.dataclass(frozen=True)
class _PassSettings:
    """What :func:`_trace_batch` reads of the targets, for a pass that fills no map."""
    seed: int
    max_depth: int
    rr_depth: int
    vrl_tolerance: object = None


def _weighs_scattering(open_maps):
    """Whether a batch weighs a path's first medium scattering by the albedo instead of ending
    the path with probability 1 - albedo: where the indirect beams are the only open map. The
    expected power at every later vertex is the same (unbiased), and each emission gives
    1 / albedo times the flights from a surface after a scattering (docs/design.md §11). The
    other maps keep analog paths (powers near the emitted power, which the light tree's bounds
    and the photon density like)."""
    return bool(open_maps.get("indirect_beams")) and not any(
        is_open for name, is_open in open_maps.items() if name != "indirect_beams")


def _check_depths(max_depth, rr_depth):
    """Both depths count a path's vertices; an rr_depth of max_depth or more turns roulette off."""
    for name, value in (("max_depth", max_depth), ("rr_depth", rr_depth)):
        valid = (not isinstance(value, bool) and isinstance(value, (int, float)) and math.isfinite(value)
                 and int(value) == value and 1 <= value < 2**31)
        if not valid:
            raise ValueError(f"{name}: must be an integer in [1, 2^31), got {value}")


def _empty(shape_tail):
    return np.zeros((0,) + shape_tail, np.float32)


@dataclasses.dataclass
class _PathState:
    power: mi.Spectrum
    medium_events: mi.UInt32
    diffuse_seen: mi.Bool
    specular_seen: mi.Bool
    previous_medium: mi.Bool
    vrl_chords: chords.ChordState
    vrl_power: mi.Spectrum
    vrl_flags: mi.Float         # the open VRL's flags (DIRECT | CAUSTIC | AFTER_MEDIUM)
    index_weight: mi.Float      # the light path's w of nlvrl.media.radiance (1 unless it carries one)


class _Buffer:
    """Flat device buffers with atomic fill counters, for records of ``stride`` floats.

    ``streams`` buffers of ``capacity`` records each: a loop body may append
    once per stream (a second atomic increment of one counter in the same
    symbolic loop is refused), and :meth:`read` returns them together.
    """

    def __init__(self, capacity, stride, streams=1):
        self.capacity, self.stride = int(capacity), stride
        self.data = [dr.zeros(mi.Float, max(self.capacity, 1) * stride) for _ in range(streams)]
        self.counters = [dr.zeros(mi.UInt32, 1) for _ in range(streams)]
        # Opaque, so batches of other sizes reuse the compiled kernel.
        self.limit = dr.opaque(mi.UInt32, self.capacity)

    def append(self, values, active, stream=0):
        slot = dr.scatter_inc(self.counters[stream], mi.UInt32(0), active)
        fits = active & (slot < self.limit)
        for k, value in enumerate(values):
            dr.scatter(self.data[stream], value, slot * self.stride + k, fits)

    def read(self):
        """(records as a numpy array, or None when they did not fit; records wanted)."""
        dr.eval(self.data, self.counters)
        counts = [int(counter[0]) for counter in self.counters]
        if max(counts) > self.capacity:
            return None, sum(counts)
        return np.concatenate([np.array(data)[: count * self.stride].reshape(count, self.stride)
                               for data, count in zip(self.data, counts)]), sum(counts)


@dataclasses.dataclass
class _EmissionSampler:
    """Per-emission random streams with the interface the marcher uses
    (``next_1d``/``next_2d``); a PyTree, so it can join loop state."""
    rng: mi.PCG32

    @staticmethod
    def seeded(seed, first_emission, count):
        # Opaque offsets: every batch reuses one compiled kernel.
        emission = dr.arange(mi.UInt32, count) + dr.opaque(mi.UInt32, first_emission)
        v0, v1 = mi.sample_tea_32(dr.opaque(mi.UInt32, seed) + dr.zeros(mi.UInt32, count), emission)
        rng = mi.PCG32(count)
        rng.seed((mi.UInt64(v0) << 32) | mi.UInt64(v1), mi.UInt64(emission))
        return _EmissionSampler(rng)

    def next_1d(self, active=True):
        return mi.Float(self.rng.next_float32(mi.Bool(active)))

    def next_2d(self, active=True):
        return mi.Point2f(self.next_1d(active), self.next_1d(active))


def _flatten(*vectors):
    out = []
    for v in vectors:
        if dr.size_v(v) == 3:
            out += [v[0], v[1], v[2]]
        else:
            out.append(mi.Float(v))
    return out


def trace_photons(scene, targets, progress=None):
    """Run the photon pass until every target is met; see the module docstring.

    ``progress`` (optional) is called with the number of emissions so far.
    A map the scene cannot fill stays empty, with a warning in Mitsuba's log:
    found before tracing where the BSDFs say so (no specular surface: no
    caustic map; no non-specular one: no global or caustic map), else after
    :data:`EMPTY_MAP_EMISSIONS` emissions that stored nothing in it. A surface map
    that fills far slower than the others stops, with a warning, at
    :data:`RARE_SURFACE_MAP_EMISSIONS` × the emissions of the maps already full. Raises
    ValueError for a scene without emitters, MemoryError when the targets
    would not fit in memory (the estimate is in the message).
    """
    if not scene.emitters():
        raise ValueError("scene: the photon pass needs at least one emitter")
    targets.check_memory()
    medium = scene_medium(scene)
    if medium is None and (targets.volume or targets.vrls or targets.indirect_beams):
        raise ValueError("scene: volume photons and VRLs need an nlvrl_nonlinear medium, and this scene has "
                         "none; set those counts to 0")
    wanted = _what_the_scene_can_store(scene, {"volume": targets.volume, "global": targets.global_surface,
                                               "caustic": targets.caustic_surface, "vrls": targets.vrls,
                                               "indirect_beams": targets.indirect_beams})
    stored = {name: [] for name in wanted}
    counts = {name: 0 for name in wanted}
    emissions_per_map = {name: 0 for name in wanted}
    emissions, batch_size = 0, 1 << 10
    # The indirect beams' emissions and records in batches that weigh scattering (their rate
    # differs from the analog batches').
    weighted = {"emissions": 0, "records": 0}
    retry_capacity = {}
    start = time.perf_counter()

    while any(counts[n] < wanted[n] for n in wanted):
        if emissions >= targets.max_emissions:
            raise RuntimeError(f"photon pass: {emissions} emissions did not fill the maps "
                               f"({counts} of {wanted}); does light reach the medium/surfaces?")
        for name in wanted:
            if counts[name] == 0 < wanted[name] and emissions >= EMPTY_MAP_EMISSIONS:
                # Only tracing could tell: light never reaches what this map records.
                _warn_empty(name, f"{emissions} emissions stored none (does light reach the "
                                  f"{'surfaces' if name in ('global', 'caustic') else 'medium'}?)")
                wanted[name] = 0
        if not any(counts[n] < wanted[n] for n in wanted):
            break
        open_maps = {n: counts[n] < wanted[n] for n in wanted}
        # Buffers sized from the store rates seen so far (generous: overflow only costs a
        # retry). Photons are bounded by max_depth per emission (a bound that only a small
        # cap makes tight: past rr_depth, roulette ends a path within 1/(1 - RR_MAX_SURVIVAL)
        # vertices on average);
        # VRLs are not bounded (one per index face crossed without a chord tolerance).
        capacity = {}
        for n in wanted:
            estimate = 3 * batch_size * counts[n] / emissions if emissions else batch_size * 64
            capacity[n] = int(max(1 << 14, estimate)) if open_maps[n] else 0
            if n not in CHORD_MAPS:
                capacity[n] = min(capacity[n], batch_size * targets.max_depth)
            capacity[n] = max(capacity[n], retry_capacity.get(n, 0))
        records, produced = _trace_batch(scene, medium, targets, open_maps, capacity, batch_size, emissions)
        if records is None:
            # A buffer overflowed: trace the same emissions again (same random
            # streams) with room for what they stored, or half of them if that
            # is too much memory.
            if 4 * sum(produced[n] * STRIDES[n] for n in produced) > MAX_BATCH_BUFFER_BYTES and batch_size > 64:
                batch_size, retry_capacity = max(batch_size // 2, 64), {}
            else:
                retry_capacity = {n: produced[n] + produced[n] // 4 + 1 for n in produced}
            continue
        retry_capacity = {}
        emissions += batch_size
        if _weighs_scattering(open_maps):
            weighted["emissions"] += batch_size
            weighted["records"] += len(records["indirect_beams"])
        for name, rows in records.items():
            if open_maps[name]:
                # Keep the records of the first L emissions that reach the target:
                # a map made of whole emissions stays unbiased.
                lanes = rows[:, -1].astype(np.int64)
                per_lane = np.bincount(lanes, minlength=batch_size)
                needed = wanted[name] - counts[name]
                cumulative = np.cumsum(per_lane)
                used = batch_size if cumulative[-1] < needed else int(np.searchsorted(cumulative, needed)) + 1
                rows = rows[lanes < used]
                rows = rows[_emission_order(rows)]
                stored[name].append(rows)
                counts[name] += len(rows)
                emissions_per_map[name] = emissions - batch_size + used
        # The indirect beams continue the VRLs' flights; where they are rare they stop at
        # INDIRECT_BEAM_EMISSIONS × the VRLs' emissions (whole emissions: still unbiased).
        if (wanted.get("indirect_beams", 0) > counts.get("indirect_beams", 0) and wanted.get("vrls")
                and counts["vrls"] >= wanted["vrls"]
                and emissions >= INDIRECT_BEAM_EMISSIONS * emissions_per_map["vrls"]):
            wanted["indirect_beams"] = counts["indirect_beams"]
        # A surface map that fills far slower than the maps already full (caustics seen only
        # through a rare path) stops at RARE_SURFACE_MAP_EMISSIONS × their emissions, with a
        # warning: its photons are whole emissions, so its estimate stays unbiased, only sparser.
        full = [emissions_per_map[n] for n in wanted if 0 < wanted[n] <= counts[n]]
        for name in ("global", "caustic"):
            if (full and counts.get(name, 0) < wanted.get(name, 0)
                    and emissions >= RARE_SURFACE_MAP_EMISSIONS * max(full)):
                mi.Log(mi.LogLevel.Warn, f"photon pass: the {name} map stops at {counts[name]} of "
                                         f"{MAP_PARAMETERS[name]}={wanted[name]} after {emissions} emissions, "
                                         f"{RARE_SURFACE_MAP_EMISSIONS}x what the other maps needed")
                wanted[name] = counts[name]
        if progress is not None:
            progress(emissions)
        # Aim the next batch at the open map that fills first, from the rates seen so far. A
        # batch aimed at a slow map (the indirect beams) would trace every faster map's records
        # for all its emissions, to throw most away (the VRLs' chords for 18x the emissions
        # they need: 2.2 s of the laser's 2.3 s pass), and emissions cost half as much once
        # those maps are closed. Batching does not change a map (one stream per emission).
        emissions_needed = [(wanted[n] - counts[n]) * emissions / counts[n] for n in wanted
                            if open_maps[n] and 0 < counts[n] < wanted[n]]
        if _weighs_scattering({n: counts[n] < wanted[n] for n in wanted}) and counts["indirect_beams"]:
            # The next batch weighs scattering: aimed by the weighted batches' rate or, before
            # the first, half of what the analog rate over the albedo asks.
            remaining = wanted["indirect_beams"] - counts["indirect_beams"]
            if weighted["records"]:
                emissions_needed = [remaining * weighted["emissions"] / weighted["records"]]
            else:
                emissions_needed = [remaining * emissions * max(medium.albedo, 1e-3) / counts["indirect_beams"] / 2]
        if emissions_needed:
            batch_size = int(np.clip(min(emissions_needed) * 1.1, 1 << 10, 1 << 18))
        else:
            batch_size = min(batch_size * 4, 1 << 18)

    def stack(name, width):
        return np.concatenate(stored[name], axis=0) if stored[name] else _empty((width,))

    def scale(name):
        return 1.0 / emissions_per_map[name] if emissions_per_map[name] else 0.0

    vol = stack("volume", FLOATS_PER_VOLUME_PHOTON)
    volume = VolumePhotons(vol[:, 0:3], vol[:, 3:6], vol[:, 6:9] * scale("volume"), vol[:, 9].astype(np.uint32))

    def surface(name):
        rows = stack(name, FLOATS_PER_SURFACE_PHOTON)
        return SurfacePhotons(rows[:, 0:3], rows[:, 3:6], rows[:, 6:9] * scale(name), rows[:, 9:12], rows[:, 12] > 0.5)

    def chords_of(name):
        rows = stack(name, FLOATS_PER_VRL)
        return VRLRecords(rows[:, 0:3], rows[:, 3:6], rows[:, 6], rows[:, 7:10] * scale(name),
                          rows[:, 10].astype(np.uint32))

    vrls, indirect_beams = chords_of("vrls"), chords_of("indirect_beams")
    global_surface, caustic_surface = surface("global"), surface("caustic")
    nbytes = sum(a.nbytes for rec in (volume, global_surface, caustic_surface, vrls, indirect_beams)
                 for a in dataclasses.astuple(rec))
    return PhotonPassResult(volume, global_surface, caustic_surface, vrls, indirect_beams, emissions,
                            emissions_per_map, time.perf_counter() - start, nbytes)


def _trace_batch(scene, medium, targets, open_maps, capacity, batch_size, first_emission,
                 vertices=None):
    """Trace emissions ``first_emission`` … ``+ batch_size``. Returns (numpy
    records per open map, or None if a buffer overflowed; records stored per open map).
    ``vertices`` (a :class:`_VertexMap`) adds the map ``"vertices"`` of its callback's records."""
    albedo = medium.albedo if medium is not None else 0.0
    g = medium.g if medium is not None else 0.0
    medium_ptr = medium_pointer(medium) if medium is not None else None
    # VRLs: an event may close two chords (one it could not join, one it ends).
    buffers = {name: _Buffer(capacity[name], stride, 2 if name in CHORD_MAPS else 1)
               for name, stride in STRIDES.items()}
    vertex_buffer = _Buffer(vertices.capacity, vertices.stride + 1) if vertices is not None else None
    sampler = _EmissionSampler.seeded(targets.seed, first_emission, batch_size)
    ray, weight = _sample_emitter_ray(scene, sampler.next_1d(), sampler.next_2d(), sampler.next_2d())
    if medium is not None:
        inside = _emitted_inside(scene, medium_ptr, ray)
    else:
        inside = dr.zeros(mi.Bool, batch_size)
    lane = mi.Float(dr.arange(mi.UInt32, batch_size))
    vrl_tolerance = targets.vrl_tolerance if targets.vrl_tolerance is not None else _exact_pieces
    traces_chords = any(open_maps[name] for name in CHORD_MAPS)
    weighs_scattering = _weighs_scattering(open_maps)
    # Opaque: renders with other depths reuse the compiled kernels.
    max_depth = dr.opaque(mi.UInt32, int(targets.max_depth))
    rr_depth = dr.opaque(mi.UInt32, int(targets.rr_depth))
    # Photons carry flux: adjoint BSDFs (no 1/η² radiance scaling at refraction).
    bsdf_context = mi.BSDFContext(mi.TransportMode.Importance)
    light_index = light_weight(medium)

    def at_store(path, point, inside):
        """A photon's stored power: flux, w and 1/ñ² where it is stored."""
        if light_index is None:
            return path.power
        return path.power * (path.index_weight / squared_index(medium, point, inside))

    def flight_flags(path):
        """Where the light of this flight came from (the vertices before it)."""
        return (dr.select(path.medium_events == 0, DIRECT, 0)
                | dr.select(path.specular_seen & ~path.diffuse_seen & (path.medium_events == 0), CAUSTIC, 0)
                | dr.select(path.previous_medium, AFTER_MEDIUM, 0))

    def is_indirect(flags):
        """Flights from a surface after a medium scattering: neither DIRECT nor AFTER_MEDIUM."""
        return (mi.UInt32(flags) & (DIRECT | AFTER_MEDIUM)) == 0

    def follow_chords(event, path, sampler):
        """Virtual ray lights: the chords of the path in the medium, with the power and the
        flags at their start (chords of one flight share them); then the event itself."""
        path.vrl_chords, before, at, opened = chords.advance(path.vrl_chords, event, vrl_tolerance)
        flags = flight_flags(path)

        def store_vrl(chord, stream):
            record = _flatten(chord.origin, chord.direction, chord.length, path.vrl_power, path.vrl_flags, lane)
            if open_maps["vrls"]:
                buffers["vrls"].append(record, chord.valid, stream)
            if open_maps["indirect_beams"]:
                buffers["indirect_beams"].append(record, chord.valid & is_indirect(path.vrl_flags), stream)
        store_vrl(before, 0)   # with the power at its start
        path.vrl_power = dr.select(opened, path.power * path.index_weight, path.vrl_power)
        path.vrl_flags = dr.select(opened, mi.Float(flags), path.vrl_flags)
        store_vrl(at, 1)       # a chord opened here has today's power

        # A FACE event only bends the chords: the rest is skipped where a whole packet of
        # lanes is at a face (most events of a layered field), as the marcher skips it for
        # the other maps. Every random number is drawn under its event's mask, so the
        # streams are the same. The sampler is returned so that its state leaves the branch.
        return dr.if_stmt((event, path, sampler), event.kind != marcher.FACE, interact, pass_face)

    def on_event(event, path, sampler):
        if not traces_chords:
            path, next_dir, keep, _ = interact(event, path, sampler)
            return path, next_dir, keep
        if open_maps["vrls"]:
            path, next_dir, keep, after = follow_chords(event, path, sampler)
        else:
            # The pass goes on for the indirect beams alone: at a FACE event of any other
            # flight nothing is stored, and the chord it bends is closed, unstored, by the
            # flight's last event (never a FACE), before the next flight opens its own.
            follows = (event.kind != marcher.FACE) | is_indirect(flight_flags(path))
            path, next_dir, keep, after = dr.if_stmt((event, path, sampler), follows, follow_chords, pass_face)
        sampler.rng = after.rng
        return path, next_dir, keep

    def pass_face(event, path, sampler):
        return path, mi.Vector3f(event.direction), dr.ones(mi.Bool, dr.width(event.kind)), sampler

    def interact(event, path, sampler):
        """A scattering, a surface or the medium's boundary: photons, survival and the next direction."""
        kind = event.kind
        end = event.origin + event.direction * dr.select(dr.isfinite(event.length), event.length, 0.0)
        flags = flight_flags(path)
        # Volume photons at medium scattering; the albedo decides survival.
        scatter = kind == marcher.SCATTER
        if open_maps["volume"]:
            buffers["volume"].append(_flatten(end, event.direction, at_store(path, end, True), mi.Float(flags), lane),
                                     scatter)
        phase_dir, _ = hg_sample(g, event.direction, sampler.next_2d(scatter))
        survives_scatter = sampler.next_1d(scatter) < albedo
        if weighs_scattering:
            # The first scattering only: later ones stay analog, so that every flight after it
            # carries the same power (weighing them all gave powers of albedo^k, and 8000
            # beams the noise of 4300).
            first = scatter & (path.medium_events == 0)
            survives_scatter |= first
            path.power = dr.select(first, path.power * albedo, path.power)
        path.medium_events = dr.select(scatter, path.medium_events + 1, path.medium_events)

        # Surface photons at non-specular surfaces, then BSDF sampling.
        surface = kind == marcher.SURFACE
        si = event.si
        bsdf = si.bsdf()
        specular_only = ~mi.has_flag(bsdf.flags(), mi.BSDFFlags.Smooth)
        store_surface = surface & ~specular_only
        is_caustic = path.specular_seen & ~path.diffuse_seen & (path.medium_events == 0)
        surface_record = _flatten(si.p, event.direction, at_store(path, si.p, event.inside), si.n,
                                  dr.select(path.previous_medium, 1.0, 0.0), lane)
        if open_maps["caustic"]:
            buffers["caustic"].append(surface_record, store_surface & is_caustic)
        if open_maps["global"]:
            buffers["global"].append(surface_record, store_surface & ~is_caustic)
        if vertex_buffer is not None:
            # Before the BSDF sampling and the survival: the power and the flags on arrival.
            vertex = PhotonVertex(scatter=scatter, surface=store_surface, position=dr.select(scatter, end, si.p),
                                  direction=mi.Vector3f(event.direction),
                                  power=dr.select(scatter, at_store(path, end, True),
                                                  at_store(path, si.p, event.inside)),
                                  flags=mi.UInt32(flags), si=si, inside=scatter | event.inside)
            values, keep_record = vertices.on_vertex(vertex)
            vertex_buffer.append(list(values) + [lane], keep_record & (scatter | store_surface))
        bs, bsdf_weight = bsdf.sample(bsdf_context, si, sampler.next_1d(surface), sampler.next_2d(surface), surface)
        # Photons carry importance-free flux: absorb by the reflectance, keep the power level.
        reflect_prob = dr.minimum(dr.max(bsdf_weight), 1.0)
        survives_surface = (sampler.next_1d(surface) < reflect_prob) & (bs.pdf > 0)
        path.power = dr.select(surface, path.power * bsdf_weight / dr.maximum(reflect_prob, 1e-8), path.power)
        sampled_delta = mi.has_flag(bs.sampled_type, mi.BSDFFlags.Delta)
        path.specular_seen |= surface & sampled_delta
        path.diffuse_seen |= surface & ~sampled_delta
        path.previous_medium = dr.select(scatter, True, dr.select(surface, False, path.previous_medium))

        next_dir = dr.select(scatter, phase_dir, si.to_world(bs.wo))
        if light_index is not None:
            path.index_weight *= crossing_factor(light_index, medium, medium_ptr, event,
                                                 dr.select(kind == marcher.PASS, event.direction, next_dir))
        bounced = scatter | surface
        keep = ((~scatter | survives_scatter) & (~surface | survives_surface)
                & (~bounced | (event.depth + 1 < max_depth)))

        # Russian roulette, after this vertex's records, on the power relative to the emitted
        # power (the index weight w left out, so that a path is the same under both radiance
        # models): the chords that open at the next piece, and the photons further on, get
        # the divided power. Drawn under its mask, so each emission's stream stays its own.
        roulette = keep & bounced & (event.depth + 1 >= rr_depth)
        survival = dr.minimum(dr.max(dr.select(weight > 0, path.power / weight, 0.0)), RR_MAX_SURVIVAL)
        keep &= ~roulette | (sampler.next_1d(roulette) < survival)
        path.power = dr.select(roulette, path.power / dr.maximum(survival, 1e-8), path.power)
        return path, next_dir, keep, sampler

    path = _PathState(power=mi.Spectrum(weight), medium_events=dr.zeros(mi.UInt32, batch_size),
                      diffuse_seen=dr.zeros(mi.Bool, batch_size), specular_seen=dr.zeros(mi.Bool, batch_size),
                      previous_medium=dr.zeros(mi.Bool, batch_size), vrl_chords=chords.ChordState.empty(batch_size),
                      vrl_power=dr.zeros(mi.Spectrum, batch_size), vrl_flags=dr.zeros(mi.Float, batch_size),
                      index_weight=initial_weight(light_index, medium, ray.o, inside))
    # VRL chords follow every piece; the other maps need no FACE event.
    marcher.march(scene, medium, ray.o, ray.d, inside, sampler, on_event, path, report_faces=traces_chords)
    records, stored = {}, {}
    for name, buffer in buffers.items():
        if open_maps[name]:
            records[name], stored[name] = buffer.read()
    if vertex_buffer is not None:
        records["vertices"], stored["vertices"] = vertex_buffer.read()
    if any(rows is None for rows in records.values()):
        return None, stored
    return records, stored


#: Records a batch of :func:`trace_vertices` aims at (its buffer: this × the stride × 4 bytes).
VERTEX_BATCH_RECORDS = 1 << 21


def trace_vertices(scene, on_vertex, stride, emissions, seed=0, max_depth=DEPTH_CAP, rr_depth=RR_DEPTH,
                   progress=None):
    """Trace exactly ``emissions`` photon paths, those of :func:`trace_photons` for ``seed``,
    and yield, batch by batch, the records their callback computed.

    ``on_vertex(vertex) -> (values, keep)`` runs inside the pass at every medium scattering
    and non-specular surface vertex (a :class:`PhotonVertex`; it must draw no random
    numbers, so the paths stay those of the seed); ``values`` are ``stride`` Floats, kept
    where ``keep``. Each batch yields ``(first_emission, count, rows)``: a float32 array of
    one row per kept record, its ``stride`` values then the emission's lane in the batch,
    in the order of emission and, within one, of the path (so a sum over the rows is a
    function of the seed). Batches are sized from the records per emission seen so far, at
    about :data:`VERTEX_BATCH_RECORDS`, so memory stays bounded; a buffer that overflows
    traces its batch again (same random streams) with the room it needed.
    ``progress`` (optional) is called with the emissions done after each batch.
    """
    if not scene.emitters():
        raise ValueError("scene: the photon pass needs at least one emitter")
    if int(emissions) != emissions or emissions < 1:
        raise ValueError(f"emissions: must be an integer >= 1, got {emissions}")
    if int(seed) != seed or not 0 <= seed < 2**32:
        raise ValueError(f"seed: must be an integer in [0, 2^32), got {seed}")
    _check_depths(max_depth, rr_depth)
    medium = scene_medium(scene)
    settings = _PassSettings(seed=int(seed), max_depth=int(max_depth), rr_depth=int(rr_depth))
    no_maps, no_room = {name: False for name in STRIDES}, {name: 0 for name in STRIDES}
    done, rows_so_far, batch_size = 0, 0, 1 << 12
    while done < emissions:
        count = min(batch_size, int(emissions) - done)
        per_emission = rows_so_far / done if done else 16.0
        capacity = int(max(1 << 14, 2 * count * per_emission))
        while True:
            records, stored = _trace_batch(scene, medium, settings, no_maps, no_room, count,
                                           done, vertices=_VertexMap(on_vertex, int(stride), capacity))
            if records is not None:
                break
            capacity = stored["vertices"] + stored["vertices"] // 4 + 1
        rows = records["vertices"]
        # The device appends through an atomic counter: across lanes in no fixed order, but
        # within a lane in the path's order. A stable sort by lane makes the order the seed's.
        rows = rows[np.argsort(rows[:, -1], kind="stable")]
        done += count
        rows_so_far += len(rows)
        yield done - count, count, rows
        if progress is not None:
            progress(done)
        batch_size = int(np.clip(VERTEX_BATCH_RECORDS * done / max(rows_so_far, 1), 1 << 10, 1 << 18))


#: Emissions after which a map that has stored nothing is left empty.
EMPTY_MAP_EMISSIONS = 1 << 16
#: The most emissions a surface map may take, as a multiple of those of the maps already full.
#: A map that needs more lies where little light goes (a scene of mirrors whose only diffuse
#: surface is the light itself took 19M emissions and 11 s for the default 100k photons,
#: against 0.4M for the volume map; with this limit, 5.8M).
RARE_SURFACE_MAP_EMISSIONS = 16
#: The most emissions the indirect-beam map may take, as a multiple of the VRL map's. The laser
#: needs 2.6x with weighted scattering; a medium cube over a diffuse floor took 32x for the
#: default 8000 (its flights rarely come back from the floor).
INDIRECT_BEAM_EMISSIONS = 16
#: The integrator parameter behind each map, for messages.
MAP_PARAMETERS = {"volume": "volume_photons", "global": "global_photons", "caustic": "caustic_photons",
                  "vrls": "vrl_count", "indirect_beams": "indirect_beam_count"}


def _emission_order(rows):
    """The permutation that sorts a batch's records by emission (the last column), then by
    all their values. The device appends records through atomic counters, in an order that
    changes from run to run; sorted, a map is a function of the seed alone (so are the
    renders that use it, e.g. the pair random numbers a VRL's index picks)."""
    keys = tuple(rows[:, k] for k in reversed(range(rows.shape[1] - 1)))
    return np.lexsort(keys + (rows[:, -1],))


def _warn_empty(name, reason):
    mi.Log(mi.LogLevel.Warn, f"photon pass: the {name} map stays empty ({MAP_PARAMETERS[name]} ignored): {reason}")


def surface_kinds(scene):
    """(specular, non_specular): whether ``scene`` has a delta surface, and one that is not
    (null BSDFs, medium boundaries, are neither)."""
    specular = non_specular = False
    for shape in scene.shapes():
        flags = shape.bsdf().flags()
        if mi.has_flag(flags, mi.BSDFFlags.Null):
            continue
        specular |= mi.has_flag(flags, mi.BSDFFlags.Delta)
        non_specular |= mi.has_flag(flags, mi.BSDFFlags.Smooth)
    return specular, non_specular


def _what_the_scene_can_store(scene, wanted):
    """``wanted`` with the surface maps that the scene's BSDFs rule out set to 0 (with a warning).

    Caustic photons need a specular (delta) surface and a non-specular one to
    land on; global photons need a non-specular surface. Null BSDFs (medium
    boundaries) are neither.
    """
    specular, non_specular = surface_kinds(scene)
    wanted = dict(wanted)
    if wanted["caustic"] and not (specular and non_specular):
        _warn_empty("caustic", "the scene has no specular surface" if not specular
                    else "the scene has no non-specular surface for caustics to land on")
        wanted["caustic"] = 0
    if wanted["global"] and not non_specular:
        _warn_empty("global", "the scene has no non-specular surface")
        wanted["global"] = 0
    if wanted["indirect_beams"] and not (specular or non_specular):
        _warn_empty("indirect_beams", "the scene has no surface for light to leave after a scattering")
        wanted["indirect_beams"] = 0
    return wanted


def _exact_pieces(vertex, path_distance):
    """A zero tolerance: only collinear pieces share a chord."""
    return dr.zeros(mi.Float, dr.width(vertex))


def _emitter_order_key(emitter):
    """A key that orders a scene's emitters the same way on every load: the id of the
    emitter's shape (an area light) or its own, then its description."""
    shape = emitter.get_shape()
    return (shape.id() if shape is not None else emitter.id(), str(emitter))


def _sample_emitter_ray(scene, u_emitter, u_position, u_direction):
    """``scene.sample_emitter_ray``, with the emitter picked uniformly from the scene's
    emitters in a fixed order. Mitsuba lists them in an order that changes from one load
    of a scene to the next, so its own pick gave a multi-emitter scene other photons,
    and another image, for the same seed each time it was loaded."""
    emitters = sorted(scene.emitters(), key=_emitter_order_key)
    count = len(emitters)
    scaled = u_emitter * count
    index = dr.minimum(mi.UInt32(scaled), count - 1)
    emitter = dr.gather(mi.EmitterPtr, mi.EmitterPtr(emitters), index)
    # The pick's leftover fraction is the wavelength sample, as in Mitsuba's own.
    ray, weight = emitter.sample_ray(0.0, scaled - mi.Float(index), u_position, u_direction, True)
    return ray, weight * count


def _emitted_inside(scene, medium_ptr, ray):
    """Whether emitted rays start in the medium: the side of the first surface
    they meet that faces back along the ray belongs to the medium."""
    si = scene.ray_intersect(ray)
    return si.is_valid() & (si.target_medium(-ray.d) == medium_ptr)
