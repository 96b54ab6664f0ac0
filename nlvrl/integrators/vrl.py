"""``nlvrl_vrl``: virtual ray lights along curved rays, brute force or by lightcuts.

Parameters
----------
==================  ======  ==========  ================================================
Name                Type    Default     Meaning
==================  ======  ==========  ================================================
vrl_count           int     16000       target number of VRLs from the photon pass
chord_tolerance     float   0.25        curved camera paths and photon paths in the
                                        medium become chords that stay within this
                                        fraction of a pixel footprint of the true path
                                        (:mod:`nlvrl.media.chords`), in (0, 4]
vrl_tolerance       float   (chord_     the same for VRLs alone (photon paths), in
                            tolerance)  (0, 4]
sampling            string  importance  ``importance`` (Novák et al. 2012: v ∝ 1/distance
                                        to the camera line, u equiangular) or ``uniform``
query               string  segment     ``segment``: one query per camera chord (the
                                        thesis's LC); ``atomic``: one cut per camera path,
                                        each VRL of it estimated on a chord it picks by
                                        importance (the thesis's ALC, with its future work)
lightcut            string  none        ``none`` (sum over all VRLs), ``deterministic``
                                        (lightcuts), ``stochastic`` (stochastic lightcuts)
error_threshold     float   0.02        ``deterministic``: refine until every cluster bound
                                        is below this × the estimate
max_cut             int     4096        ``deterministic``: most nodes in a cut, leaves
                                        and internal ones (at most 1024 internal ones,
                                        which take local memory per lane); a cut
                                        stopped at a limit is not held to
                                        ``error_threshold`` (``record['cut_limit_fraction']``
                                        says how often)
max_leaves          int     1           ``stochastic``: leaf evaluations per query
tree_piece_         float   1/32        ``deterministic``: the light tree's leaves are
fraction                                pieces of the VRLs no longer than this fraction of
                                        the VRLs' bounding-box diagonal (0: whole VRLs);
                                        pieces add up to their VRL exactly and their
                                        smaller boxes give smaller cuts
beam_piece_         float   1/32        the photon beams' range tree is built over pieces
fraction                                of the beams no longer than this fraction of their
                                        bounding-box diagonal (0: whole beams); the
                                        estimate is the same (only the piece holding a
                                        beam's point nearest the camera line adds), and
                                        smaller boxes let the walk test fewer beams
tree_method         string  ploc        light-tree build (:func:`nlvrl.tree.build_tree`)
visibility          bool    true        connections see the scene
                                        (:mod:`nlvrl.media.connections`): surfaces block,
                                        the medium's boundary does not, transmittance only
                                        inside the medium; false: every connection is
                                        taken to lie in the medium with nothing between
min_distance_clamp  float   0           floor of the VRL–camera and VRL–surface distance
                                        w in 1/w² (scene units; 0 = off). Bounds the
                                        w → 0 spikes but biases the image darker, the
                                        more the larger the clamp
components          string  all         as ``nlvrl_vpm``: all, volume, single, multiple,
                                        surface
camera_rays         string  curved      ``curved`` or ``linear`` camera rays
single_scattering   string  beams       how the light that VRL connections cannot carry
                                        (single scattering, and light reaching the camera
                                        ray straight from a surface) is estimated:
                                        ``beams``, the VRLs as photon beams
                                        (:mod:`nlvrl.integrators.beams`), or ``photons``,
                                        volume photons as ``nlvrl_vpm``
beam_radius         float   0.005 ×     ``beams``: half-width of the 1-D blur of direct
                            (16000 /    beams (light from an emitter, or from surfaces
                            vrl_count)  with no medium scattering before), in
                            ^(1/5)      ``radius_units``; the default shrinks with the VRL
                                        count so that the estimate is consistent
indirect_beam_      float   see right   the same for indirect beams (light from a surface
radius                                  after a medium scattering): 0.006 × (8000 /
                                        indirect_beam_count)^(1/5) with a budget, 0.025 ×
                                        (16000 / vrl_count)^(1/5) for the VRL set's own
indirect_beam_      int     vrl_count   > 0: the photon pass goes on for indirect beams
count               / 2                 alone until it has this many (more emissions, whose
                                        scatterings weigh by the albedo instead of
                                        absorbing; at most 16× the VRLs' emissions, and
                                        short of the budget the default radius is that of
                                        the beams found); 0: only the VRL set's own (few
                                        where surfaces are rarely met after a scattering)
volume_photons      int     100000      ``photons``: photons for that same light
global_photons,     int     100000,     surface photon maps for surface light not coming
caustic_photons             10000       from the medium (VRLs carry the rest)
volume_radius,      float   0.005,      radii as ``nlvrl_vpm``
surface_radius              0.01
radius_units        string  relative    as ``nlvrl_vpm``
max_depth           int     -1          as ``nlvrl_vpm``: photon path vertices, camera
                                        specular bounces (-1: roulette, and 32 bounces)
rr_depth            int     32          as ``nlvrl_vpm``: the photon path vertex from which
                                        Russian roulette may end the path (from
                                        ``max_depth`` on: off)
seed                int     0           seed of the photon pass and the light tree
memory_limit        float   (free       bytes the render may take (:mod:`nlvrl.memory`:
                            memory)     film, camera samples, photon and VRL records,
                                        trees); refused at load and before the photon
                                        pass beyond it
==================  ======  ==========  ================================================

Every VRL estimate goes through the kernels of
:mod:`nlvrl.integrators.vrl_kernels`. VRL connections carry the light whose
scattering before the camera ray's lies on a VRL in the medium. Light that
reaches a camera ray straight from the emitter (single scattering) or from a
surface is scattered there once, and comes from the VRL set itself, each VRL
read as a photon beam (``single_scattering='beams'``,
:class:`~nlvrl.integrators.beams.PhotonBeams`, found through their own light
tree with boxes grown by ``beam_radius``), or from volume photons with the
code of ``nlvrl_vpm`` (``'photons'``). The VRL's flags say where its light came
from and partition the beams:

- ``single``: from an emitter, or from surfaces with no medium scattering
  before (the laser's beam and its mirror images);
- ``multiple``: from a surface after a medium scattering, plus every VRL
  connection;
- a VRL whose light comes straight from a medium scattering is not a beam:
  its light is the connections' of the VRL before it.

So ``single`` + ``multiple`` = ``volume``, and with ``'photons'``
``components='single'`` equals ``nlvrl_vpm``'s.

Connections between VRL points and camera or surface points are straight, as
in the thesis: in a curved medium this is the method's approximation. They
see the scene as it is (:mod:`nlvrl.media.connections`): surfaces block,
the medium's boundary does not, and only the parts inside the medium
attenuate. Every estimate follows the medium's ``radiance`` model
(:mod:`nlvrl.media.radiance`); a connection carries radiance from its VRL
point, which is exact where basic radiance is uniform (``docs/design.md`` §7).

Curved paths are handled as chords (:mod:`nlvrl.media.chords`). A camera
path is a polyline of chords within ``chord_tolerance`` pixels
(:mod:`nlvrl.integrators.camera_path`), and segment queries run once per
chord. A VRL is a chord of a photon path: the tolerance is the same fraction
of the camera's pixel footprint at the VRL's distance from the camera, so a
VRL's light cannot move in the image by more than that either. Atomic
queries make one cut per camera path, bounded over all its chords
(:class:`~nlvrl.tree.PolylineQuery`); each leaf VRL then picks one chord with
probability ∝ camera weight × ∫ du/w² for the VRL's midpoint and is
estimated there, divided by that probability
(:func:`~nlvrl.integrators.vrl_kernels.vrl_polyline_estimate`): unbiased for
the sum over the chords.

After a render, ``integrator.record`` holds ``trace_s``, ``build_s`` (tree
and maps), ``render_s``, ``total_s``, ``map_bytes``, ``tree_bytes``,
``emissions``, ``vrls``, ``vrls_per_emission``, ``queries`` (camera chords,
or paths for atomic queries), ``chords_per_path_mean``/``_max``,
``pieces_per_path_mean`` and ``polyline_overflows`` (camera polylines),
``paths_cut`` (photon and camera paths the marcher's piece limit ended),
``nonfinite_samples`` (NaN or infinite camera samples, not hidden), ``pair_evaluations`` (VRL–query pairs estimated) and, for
lightcuts, ``mean_cut_size`` and ``mean_leaf_evaluations``, and for
deterministic lightcuts ``cut_limit_fraction``, the fraction of queries whose
cut stopped at ``max_cut`` nodes or at 1024 internal ones with a bound still above
the threshold. With beams it adds ``beams`` and
``indirect_beams`` (counts), ``beam_radius`` and ``indirect_beam_radius``
(scene units), ``beam_queries`` (camera chords), ``beam_nodes_per_query`` and
``beams_per_query`` (tree nodes entered and beams estimated).

Example::

    mi.render(scene, integrator=mi.load_dict({'type': 'nlvrl_vrl', 'vrl_count': 16000,
              'lightcut': 'deterministic', 'components': 'multiple'}))
"""
import time

import drjit as dr
import mitsuba as mi
import numpy as np

from nlvrl import memory
from nlvrl.integrators._props import PhotonSettings, read_count, read_radius, scene_radius
from nlvrl.integrators.beams import BeamCounters, PhotonBeams
from nlvrl.integrators.camera_path import (PathCounters, gather_camera_path, read_chord_tolerance,
                                           sensor_of)
from nlvrl.integrators.common import render_with_prepass
from nlvrl.integrators.photon_estimates import PhotonEstimates
from nlvrl.integrators.photons import AFTER_MEDIUM, DIRECT, surface_kinds, trace_photons
from nlvrl.integrators.vrl_kernels import (VRLSet, lane_seeds, pair_samples, pair_samples_3d, sum_over_vrls,
                                           vrl_camera_estimate, vrl_camera_sum, vrl_polyline_estimate,
                                           vrl_surface_sum)
from nlvrl.media.chords import FootprintTolerance
from nlvrl.media.connections import straight_connection
from nlvrl.media.nonlinear import scene_medium, starts_inside
from nlvrl.media.radiance import rescales, squared_index
from nlvrl.params import named_factory, read_bool, read_choice, read_float
from nlvrl.tree import (DeviceLightTree, PolylineQuery, Query, build_tree, lightcut_deterministic,
                        lightcut_stochastic, split_segments)
from nlvrl.tree.build import METHODS as TREE_METHODS
from nlvrl.tree.ranges import RangeResult

PLUGIN_NAME = "nlvrl_vrl"
PLUGIN_KIND = "integrator"
SAMPLING = ("importance", "uniform")
QUERIES = ("segment", "atomic")
LIGHTCUTS = ("none", "deterministic", "stochastic")
SINGLE_SCATTERING = ("beams", "photons")
# Default beam radii (relative) at a reference count (docs/design.md §11):
# direct beams hold the crisp features (a laser and its mirror images), at the
# VRL count; indirect ones have scattered diffusely: the VRL set's own few, at
# the VRL count, or a budget of their own, at that budget.
DIRECT_BEAM_RADIUS = (0.005, 16_000)
VRL_SET_INDIRECT_BEAM_RADIUS = (0.025, 16_000)
OWN_INDIRECT_BEAM_RADIUS = (0.006, 8_000)


def default_beam_radius(radius_at, count):
    """r0 × (N0 / count)^(1/5) for ``radius_at = (r0, N0)``.

    Bias O(r²) against variance ∝ 1/(N r) balance at r ∝ N^(−1/5): the estimate is
    consistent as the count grows (:mod:`nlvrl.integrators.beams`)."""
    radius, reference = radius_at
    return radius * (reference / max(count, 1)) ** 0.2


def _flight_class_keys(components):
    """The radius keys of the flight classes ``components`` uses (see :func:`_flight_classes`)."""
    if components == "surface":
        return ()
    return {"single": ("beam_radius",), "multiple": ("indirect_beam_radius",)}.get(
        components, ("beam_radius", "indirect_beam_radius"))


def _flight_classes(flags, components):
    """(radius key, mask) of the flights that carry ``components``' light to a camera ray straight
    from an emitter or a surface (photons at their end, or beams): the direct ones for
    ``single``, those from a surface after a medium scattering for ``multiple``, both for the
    volume. Light straight from a medium scattering is the VRL connections'."""
    direct = (flags & DIRECT) != 0
    from_surface = (flags & AFTER_MEDIUM) == 0
    masks = {"beam_radius": direct, "indirect_beam_radius": from_surface & ~direct}
    return [(key, masks[key]) for key in _flight_class_keys(components)]


def _from_light_mask(flags, components):
    """The volume photons of :func:`_flight_classes`, as one mask."""
    mask = np.zeros(len(flags), bool)
    for _, flights in _flight_classes(flags, components):
        mask |= flights
    return mask


#: Default ``tree_piece_fraction``: at 1/32 of the diagonal the laser tank's deterministic cuts
#: (16k VRLs, 128², linear rays) shrink from 458 to 268 nodes, and their camera pass's CPU time
#: by 1.4×, at a lower error against brute force (docs/design.md §12).
TREE_PIECE_FRACTION = 1 / 32
#: Default ``beam_piece_fraction``: the laser's beam walk tests 437 nodes per camera chord instead
#: of 745, and estimates 109 beams instead of 241 (docs/design.md §12).
BEAM_PIECE_FRACTION = 1 / 32
MAX_LOCAL_ARRAY = 65535     # Dr.Jit's limit on a local array's entries ("limited to 65536" refuses 65536)
SURFACE_QUERY = 0xFFFFFFFF  # query_seed key of a path's surface query (chords count from 0)


def query_seed(lane_seed, key):
    """Pair-number seed of one VRL query of a camera path: the path's seed mixed with
    ``key``, the chord's number along the path. With one seed per path, the chords of
    a curved path would draw the same numbers for each VRL, so their estimates would
    be correlated and the sum over chords would average less noise away."""
    return lane_seed ^ ((mi.UInt32(key) + 1) * 0x9E3779B9)


class VirtualRayLights(mi.SamplingIntegrator):
    __doc__ = __doc__

    def __init__(self, props):
        super().__init__(props)
        self.vrl_count = read_count(props, "vrl_count", 16_000)
        self.chord_tolerance = read_chord_tolerance(props)
        self.vrl_tolerance = read_chord_tolerance(props, "vrl_tolerance", self.chord_tolerance)
        self.sampling = read_choice(props, "sampling", "importance", SAMPLING)
        self.query = read_choice(props, "query", "segment", QUERIES)
        self.lightcut = read_choice(props, "lightcut", "none", LIGHTCUTS)
        self.error_threshold = read_float(props, "error_threshold", 0.02, minimum=0.0)
        self.max_cut = read_count(props, "max_cut", 4096)
        self.max_leaves = read_count(props, "max_leaves", 1)
        for key in ("max_cut", "max_leaves"):
            if not 1 <= getattr(self, key) <= MAX_LOCAL_ARRAY:
                raise ValueError(f"{key}: must be in [1, {MAX_LOCAL_ARRAY}] (it sizes a per-lane array, which "
                                 f"Dr.Jit limits to {MAX_LOCAL_ARRAY} entries), got {getattr(self, key)}")
        self.tree_method = read_choice(props, "tree_method", "ploc", TREE_METHODS)
        self.tree_piece_fraction = read_float(props, "tree_piece_fraction", TREE_PIECE_FRACTION, minimum=0.0,
                                              maximum=1.0)
        self.beam_piece_fraction = read_float(props, "beam_piece_fraction", BEAM_PIECE_FRACTION, minimum=0.0,
                                              maximum=1.0)
        self.visibility = read_bool(props, "visibility", True)
        self.min_distance_clamp = read_float(props, "min_distance_clamp", 0.0, minimum=0.0)
        self.photons = PhotonSettings.from_props(props)
        self.single_scattering = read_choice(props, "single_scattering", "beams", SINGLE_SCATTERING)
        self.indirect_beam_count = read_count(props, "indirect_beam_count", self.vrl_count // 2)
        indirect = ((OWN_INDIRECT_BEAM_RADIUS, self.indirect_beam_count) if self.indirect_beam_count
                    else (VRL_SET_INDIRECT_BEAM_RADIUS, self.vrl_count))
        defaults = {"beam_radius": default_beam_radius(DIRECT_BEAM_RADIUS, self.vrl_count),
                    "indirect_beam_radius": default_beam_radius(*indirect)}
        self._radii_given = {key for key in defaults if key in props}
        self.beam_radii = {key: read_radius(props, key, value) for key, value in defaults.items()}
        needs_vrls = self.photons.components.name != "single" or self.single_scattering == "beams"
        if needs_vrls and self.vrl_count == 0:
            raise ValueError(f"vrl_count: components={self.photons.components.name!r} with "
                             f"single_scattering={self.single_scattering!r} needs VRLs (> 0)")
        if (self.photons.components.name == "single" and self.single_scattering == "photons"
                and self.photons.volume_photons == 0):
            raise ValueError("volume_photons: components='single' with single_scattering='photons' needs volume "
                             "photons (> 0)")
        self.memory_limit = self.photons.memory_limit
        # Refused at load, before any tracing: the records and trees a medium scene would take.
        beams = self.single_scattering == "beams"
        memory.check(self._memory_items(self.photons.targets(
            has_medium=True, volume=not beams, vrls=self.vrl_count,
            indirect_beams=self.indirect_beam_count if beams else 0)), self.memory_limit, PLUGIN_NAME)
        self.record = {}
        self._prepared = None

    # ------------------------------------------------------------------ pre-pass
    def _targets(self, scene, sensor=None):
        """(photon targets, whether VRLs are used, whether indirect beams have a budget of their own);
        without ``sensor``, targets without the VRLs' chord tolerance (for their memory only)."""
        # Without a medium, 'all' and 'surface' take no VRLs (volume components are refused).
        components = self.photons.components
        has_medium = scene_medium(scene) is not None
        beams = self.single_scattering == "beams"
        uses_vrls = (components.name in ("volume", "multiple") or (components.surface and has_medium)
                     or (components.name == "single" and beams))
        # Without a surface, light cannot leave one after a scattering (no warning: the VRL set has none either).
        own_indirect = (beams and has_medium and self.indirect_beam_count > 0 and any(surface_kinds(scene))
                        and "indirect_beam_radius" in _flight_class_keys(components.name))
        targets = self.photons.targets(has_medium, volume=not beams, vrls=self.vrl_count if uses_vrls else 0,
                                       indirect_beams=self.indirect_beam_count if own_indirect else 0,
                                       vrl_tolerance=(FootprintTolerance.around(sensor, self.vrl_tolerance)
                                                      if sensor is not None else None))
        return targets, uses_vrls, own_indirect

    def _memory_items(self, targets):
        """:mod:`nlvrl.memory` items of ``targets`` and the trees over its VRLs: the lightcuts'
        and the beams' (their classes partition the VRLs and the indirect beams)."""
        trees = (targets.vrls if self.lightcut != "none" else 0) + (
            targets.vrls + targets.indirect_beams if self.single_scattering == "beams" else 0)
        return targets.memory_items() + [("vrl_count", f"light trees ({trees} leaves)",
                                          trees * memory.TREE_BYTES_PER_VRL)]

    def memory_items(self, scene, sensor):
        """The records' and trees' :mod:`nlvrl.memory` items (``render`` adds the film's)."""
        return self._memory_items(self._targets(scene)[0])

    def prepare(self, scene, sensor=0):
        """Trace photons and VRLs, build the photon maps and the light tree."""
        sensor = sensor_of(scene, sensor)
        self._tolerance = FootprintTolerance.along_path(sensor, self.chord_tolerance)
        self._path_counters = PathCounters()
        components = self.photons.components
        has_medium = scene_medium(scene) is not None
        beams = self.single_scattering == "beams"
        targets, uses_vrls, own_indirect = self._targets(scene, sensor)
        photons = trace_photons(scene, targets)
        start = time.perf_counter()
        volume_mask = _from_light_mask(photons.volume.flags, components.name)
        estimates = PhotonEstimates(scene, photons, volume_mask, *self.photons.radii(scene), components.surface,
                                    surface_after_medium=False)
        self._beams = []
        if beams and components.volume and has_medium:
            def beam_records(key, mask):
                if key == "indirect_beam_radius" and own_indirect:
                    return photons.indirect_beams
                return photons.vrls.subset(mask)
            def beam_radius(key, records):
                radius = self.beam_radii[key]
                if (key == "indirect_beam_radius" and own_indirect and key not in self._radii_given
                        and records.count < self.indirect_beam_count):
                    # The pass stopped short of the budget (flights it rarely makes): the
                    # default radius is that of the beams it has.
                    radius = default_beam_radius(OWN_INDIRECT_BEAM_RADIUS, records.count)
                return scene_radius(scene, radius, self.photons.radius_units)
            self._beams = []
            for key, mask in _flight_classes(photons.vrls.flags, components.name):
                records = beam_records(key, mask)
                self._beams.append(PhotonBeams(records, beam_radius(key, records), self.tree_method,
                                               self.photons.seed, self._tree_pieces("beam_piece_fraction")))
            self._beam_counters = BeamCounters.zeros()
        vrls = tree = None
        tree_bytes = 0
        if uses_vrls and photons.vrls.count:
            v = photons.vrls
            vrls = tree_vrls = VRLSet.from_numpy(v.origin, v.direction, v.length, v.power)
            if self.lightcut != "none":
                leaves = (v.origin, v.direction, v.length, v.power)
                pieces = self._tree_pieces("tree_piece_fraction")
                if self.lightcut == "deterministic" and pieces is not None:
                    leaves = pieces(*leaves)
                    tree_vrls = VRLSet.from_numpy(*leaves)
                host_tree = build_tree(*leaves, method=self.tree_method, seed=self.photons.seed)
                tree = DeviceLightTree.from_tree(host_tree)
                tree_bytes = tree.nbytes + (tree_vrls.nbytes if tree_vrls is not vrls else 0)
        build_s = time.perf_counter() - start
        self._prepared = (estimates, vrls, tree, tree_vrls if tree is not None else None)
        # Queries, cut nodes, leaf evaluations, cuts that reached max_cut.
        self._counters = [dr.zeros(mi.UInt32, 1) for _ in range(4)]
        vrl_bytes = vrls.nbytes if vrls is not None else 0
        beam_bytes = sum(b.nbytes for b in self._beams)
        self.record = {"trace_s": photons.trace_s, "build_s": build_s,
                       "map_bytes": estimates.nbytes + vrl_bytes + tree_bytes + beam_bytes, "tree_bytes": tree_bytes,
                       "emissions": photons.emissions, "vrls": vrls.count if vrls is not None else 0,
                       "vrls_per_emission": (photons.vrls.count / photons.emissions_per_map["vrls"]
                                             if photons.emissions_per_map["vrls"] else 0.0),
                       "photons": photons.volume.count, "tree_leaves": tree.n_vrls if tree is not None else 0}
        for key, beam_set in zip(_flight_class_keys(components.name), self._beams):
            name = key.replace("_radius", "s")
            self.record.update({name: beam_set.count, key: beam_set.radius, f"{name}_pieces": beam_set.pieces})
        return photons

    def _tree_pieces(self, key):
        """``(origin, direction, length, power) -> pieces``: segments cut for a light tree
        (:func:`~nlvrl.tree.split_segments`) at the fraction ``key`` names of their bounding
        box's diagonal, within the memory budget; None where that fraction is 0."""
        fraction = getattr(self, key)
        if not fraction > 0:
            return None

        def cut(origin, direction, length, power):
            ends = np.concatenate([origin, origin + direction * length[:, None]])
            diagonal = float(np.linalg.norm(ends.max(axis=0) - ends.min(axis=0)))
            *pieces, _ = split_segments(origin, direction, length, power, fraction * diagonal)
            count = len(pieces[2])
            memory.check([(key, f"light tree over {count} pieces", count * memory.TREE_BYTES_PER_VRL)],
                         self.memory_limit, PLUGIN_NAME)
            return pieces
        return cut

    def render(self, scene, sensor=0, seed=0, spp=0, develop=True, evaluate=True):
        return render_with_prepass(self, scene, sensor, seed, spp, develop, evaluate)

    def after_camera_pass(self):
        """Query and cut statistics from the counters the camera pass filled."""
        dr.eval(self._counters)
        queries, cut_nodes, leaves, limited = (int(c[0]) for c in self._counters)
        self.record["queries"] = queries
        if self.lightcut != "none" and queries:
            self.record["mean_cut_size"] = cut_nodes / queries
            self.record["mean_leaf_evaluations"] = leaves / queries
        if self.lightcut == "deterministic" and queries:
            self.record["cut_limit_fraction"] = limited / queries
        self.record["pair_evaluations"] = leaves if self.lightcut != "none" else queries * self.record["vrls"]
        if self._beams:
            self.record.update(self._beam_counters.summary())
        self.record.update(self._path_counters.summary())

    # ------------------------------------------------------------------ camera pass
    def _cut(self, medium, tree, query, leaf_estimate, sampler, active):
        """Lightcut of ``query`` (a chord or a whole polyline), counted in the record."""
        _, cut_nodes, leaves, limited = self._counters
        σs, σt, g = medium.sigma_s, medium.sigma_t, medium.g
        if self.lightcut == "deterministic":
            result = lightcut_deterministic(tree, query, σs, σt, g, leaf_estimate, self.error_threshold,
                                            self.max_cut, active)
            dr.scatter_add(limited, mi.UInt32(result.limited), mi.UInt32(0), active)
        else:
            result = lightcut_stochastic(tree, query, σs, σt, g, leaf_estimate, sampler, self.max_leaves,
                                         active=active)
        dr.scatter_add(cut_nodes, result.cut_size, mi.UInt32(0), active)
        dr.scatter_add(leaves, result.leaf_evaluations, mi.UInt32(0), active)
        return mi.Spectrum(result.estimate)

    def _chord_query(self, medium, connection, vrls, tree, lane_seed, sampler, origin, direction, length, active):
        """Radiance from all VRLs into one camera chord per lane (segment queries)."""
        σs, σt, g = medium.sigma_s, medium.sigma_t, medium.g
        dr.scatter_inc(self._counters[0], mi.UInt32(0), active)
        if tree is None:
            return vrl_camera_sum(origin, direction, length, vrls, σs, σt, g, lane_seed, self.sampling,
                                  connection, active, self.min_distance_clamp)

        def leaf_estimate(vrl_index, mask):
            y, ωl, t, Φ = vrls.gather(vrl_index, mask)
            estimate, _, _ = vrl_camera_estimate(origin, direction, length, y, ωl, t, Φ, σs, σt, g,
                                                 pair_samples(lane_seed, vrl_index), self.sampling, mask,
                                                 self.min_distance_clamp, connection)
            return estimate

        return self._cut(medium, tree, Query(mi.Point3f(origin), mi.Vector3f(direction), mi.Float(length)),
                         leaf_estimate, sampler, active)

    def _path_query(self, medium, connection, vrls, tree, lane_seed, sampler, polyline, active):
        """Radiance from all VRLs into a whole camera polyline, weights included (atomic queries)."""
        σs, σt, g = medium.sigma_s, medium.sigma_t, medium.g
        dr.scatter_inc(self._counters[0], mi.UInt32(0), active)

        def pair(y, ωl, t, samples, mask):
            return vrl_polyline_estimate(polyline, y, ωl, t, σs, σt, g, samples, self.sampling, connection,
                                         mask, self.min_distance_clamp)
        if tree is None:
            return sum_over_vrls(dr.width(polyline.count), vrls, lane_seed, pair, pair_samples_3d, active)

        def leaf_estimate(vrl_index, mask):
            y, ωl, t, Φ = vrls.gather(vrl_index, mask)
            return Φ * pair(y, ωl, t, pair_samples_3d(lane_seed, vrl_index), mask)

        return self._cut(medium, tree, PolylineQuery(polyline, σt), leaf_estimate, sampler, active)

    def sample(self, scene, sampler, ray, medium=None, active=True):
        if self._prepared is None:
            raise RuntimeError("nlvrl_vrl: call render() (or prepare) before sampling")
        estimates, vrls, tree, tree_vrls = self._prepared
        # A cut's leaves index the tree's own VRL list (pieces of the VRLs, or the VRLs).
        query_vrls = tree_vrls if tree is not None else vrls
        nl_medium = scene_medium(scene)
        width = dr.width(ray.o)
        inside = starts_inside(medium, nl_medium, width)
        lane_seed = lane_seeds(sampler, width)
        components = self.photons.components
        has_vrls = vrls is not None and nl_medium is not None

        connection = straight_connection(scene, nl_medium, self.visibility) if has_vrls else None
        queries_vrls = has_vrls and components.name != "single"

        beam_sets = self._beams
        if beam_sets:
            σs, σt, g = nl_medium.sigma_s, nl_medium.sigma_t, nl_medium.g
            beam_index = ((lambda point: squared_index(nl_medium, point, True)) if rescales(nl_medium) else None)

        def chord_estimate(slot, index, sampler, mask):
            if beam_sets:
                results = [beam_set.chord(slot.origin, slot.direction, slot.length, σs, σt, g, beam_index, mask)
                           for beam_set in beam_sets]
                total = sum((r.estimate for r in results[1:]), results[0].estimate)
                self._beam_counters.add(RangeResult(total, sum(r.entered for r in results),
                                                    sum(r.leaves for r in results)), mask)
            else:
                total = estimates.beam(slot.origin, slot.direction, slot.length, mask)
            if queries_vrls and self.query == "segment":
                total += self._chord_query(nl_medium, connection, query_vrls, tree, query_seed(lane_seed, index), sampler,
                                           slot.origin, slot.direction, slot.length, mask)
            return total

        path_estimate = None
        if queries_vrls and self.query == "atomic":
            def path_estimate(polyline, sampler, mask):
                return self._path_query(nl_medium, connection, query_vrls, tree, lane_seed, sampler, polyline, mask)

        surface = None
        if components.surface:
            def surface(si, mask):
                total = estimates.surface(si, mask)
                if has_vrls:
                    # The Lambertian part of the BSDF, as the photon estimate uses. Only VRL
                    # points on the side of the surface that the camera sees light it (the
                    # kernel's |n·ωi| is two-sided, the BSDF is not).
                    camera_side = dr.dot(si.to_world(si.wi), si.n)
                    # Connections end just off the surface on V's side (si.spawn_ray_to
                    # inside this nested loop makes Dr.Jit 1.5 emit invalid LLVM IR).
                    offset = si.n * (1e-4 * scene_radius(scene, 1.0, "relative"))

                    def surface_connection(V, X, pair_mask):
                        towards_v = dr.dot(V - X, si.n)
                        facing = pair_mask & (towards_v * camera_side > 0)
                        end = X + dr.select(towards_v > 0, offset, -offset)
                        weight = (connection(V, end, facing) if connection is not None
                                  else dr.exp(-nl_medium.sigma_t * dr.norm(end - V)))
                        return dr.select(facing, weight, 0.0)
                    incident = vrl_surface_sum(si.p, si.n, vrls, nl_medium.sigma_s, nl_medium.sigma_t, nl_medium.g,
                                               query_seed(lane_seed, SURFACE_QUERY), self.sampling, None, mask,
                                               self.min_distance_clamp, connection=surface_connection)
                    total += incident * si.bsdf().eval_diffuse_reflectance(si, mask) / dr.pi
                return total

        radiance, polyline = gather_camera_path(
            scene, nl_medium, ray, inside, sampler, self._tolerance, surface_estimate=surface,
            chord_estimate=chord_estimate if components.volume else None, path_estimate=path_estimate,
            include_emission=components.surface, follow_field=self.photons.camera_rays == "curved",
            max_depth=self.photons.camera_depth, active=active)
        self._path_counters.add(polyline, radiance, active)
        return radiance, mi.Bool(active), []

    def aov_names(self):
        return []

    def traverse(self, callback):
        pass

    def to_string(self):
        return (f"VirtualRayLights[vrl_count={self.vrl_count}, sampling={self.sampling}, query={self.query}, "
                f"lightcut={self.lightcut}, components={self.photons.components.name}, "
                f"camera_rays={self.photons.camera_rays}]")


mi.register_integrator(PLUGIN_NAME, named_factory(PLUGIN_NAME, VirtualRayLights))
