"""``nlvrl_lighttrace``: a light tracer with linear or curved camera rays, through planar mirrors.

Parameters
----------
===========  ======  ========  =======================================================
Name         Type    Default   Meaning
===========  ======  ========  =======================================================
emissions    int     1000000   photon paths traced from the emitters, >= 1
components   string  all       as ``nlvrl_vpm``: ``all`` (= ``volume`` + ``surface``),
                               ``volume`` (= ``single`` + ``multiple``), ``single``
                               (medium vertices that are their path's first medium
                               interaction), ``multiple`` (the other medium
                               vertices), ``surface`` (surface vertices, and
                               emitters the camera sees)
camera_rays  string  linear    ``linear`` (straight connections to the pinhole, the
                               thesis's linear camera rays) or ``curved`` (connections
                               through the index field, :mod:`nlvrl.media.camera_connections`;
                               an AD variant)
camera_      int     128       ``curved``: camera rays of the connections' table along
table                          the film's width, in [8, 1024]
camera_      int     384       ``curved``: knots of arc length per table ray, in
table_knots                    [8, 4096]
connection_  float   1e-5      ``curved``: the miss at which a connection reaches its
tolerance                      vertex, a fraction of the scene's diagonal, in (0, 0.01]
connection_  int     24        ``curved``: Newton steps per seed, in [1, 200]
iterations
connection_  int     1024      ``curved``, layered fields: launch angles each vertex's
scan                           scan takes around its seeds, in [8, 8192]
max_depth    int     -1        most vertices (scatterings and surfaces) of a photon
                               path, -1: 65536 (paths end by absorption, escape,
                               Russian roulette or the marcher's piece bound, so no
                               light is cut)
rr_depth     int     32        the photon path vertex from which Russian roulette
                               may end the path, >= 1 (from ``max_depth`` on: off)
mirror_      int     2         most reflections in the scene's planar mirrors on a
bounces                        connection to the camera, in [0, 8]: every vertex also
                               connects to the pinhole's images in each ordered
                               sequence of 1 … this many mirrors (successive ones
                               distinct), and the camera pass reflects at them as
                               often; 0: straight connections only
seed         int     0         seed of the photon paths (those of ``nlvrl_vpm`` and
                               ``nlvrl_vrl`` for the same seed)
progress     bool    true      a tqdm bar of the emissions (shown after 2 s)
memory_      float   (avail-   bytes the render may take (:mod:`nlvrl.memory`):
limit                able)     the film, the camera pass's samples and a batch's
                               connection records
===========  ======  ========  =======================================================

Photon paths leave every emitter, the ``nlvrl_laser`` included, through the
shared photon pass and marcher (:func:`nlvrl.integrators.photons.trace_vertices`):
curved through the index field, analog (scattering survives with the albedo,
surfaces with their reflectance). Each medium scattering vertex and each
non-specular surface vertex connects straight to the pinhole and splats into
the pixel it projects to, with the weight derived in ``docs/design.md`` §14:

    Φ · (w/ñ²)(x) · w_cam · [α f_p(ω, ω_c) or f_s(ω_i, ω_c) cos] · V · e^{−σt ℓ}
      · W_e(x) / d² · (pixels in the film) / emissions,

the photon's power with the radiance model's index weights (those of a photon
stored at x, :mod:`nlvrl.media.radiance`, and the camera's w_cam, ñ²(camera)
under ``basic``), the phase function or the adjoint BSDF toward the camera,
visibility and the transmittance of the segment's parts inside the medium
(:mod:`nlvrl.media.connections`), and the importance of Mitsuba's perspective
camera (``sensor.sample_direction``), which is normalised over the whole film.

**Through planar mirrors** (the method of images, :mod:`nlvrl.media.mirrors`):
the scene's planar mirrors are found at render (a delta-reflection BSDF on a
``rectangle`` or on the planes of a mesh). For each sequence m_1 … m_k of them
(m_1 nearest the vertex), a vertex x also connects straight to the pinhole's
image c_1 = R_{m_1} ⋯ R_{m_k} c. Leg i heads for the image c_i of the mirrors
left; its first non-null surface must be m_i (within its extent), and each leg
gets visibility and the transmittance inside the medium as a straight
connection does. The weight takes each mirror's reflectance at its incidence
(its BSDF's delta lobe, the Fresnel term with it) and the phase function or BSDF
toward the first leg; the pixel and W_e/d² come from the real camera at the
apparent position R_{m_k} ⋯ R_{m_1} x, whose distance d is the unfolded path's.
The index weights are the straight connection's: a mirror reflection keeps the
side of the boundary and the index, so it adds no factor in either model.

What it renders: the light that reaches the camera on a straight line from
its last non-specular vertex, directly or through up to ``mirror_bounces``
planar mirrors. Emitters that the camera sees (area lights, environment maps),
which no photon vertex carries, come from a camera pass of its own (the
render's ``spp``, straight rays that reflect at the same planar mirrors, as
often, the transmittance inside the medium) and belong to the ``surface``
component. Light that reaches the camera through another specular surface (a
curved mirror, a glass sphere in view), or through more mirror reflections, is
not rendered: a straight connection cannot end on a delta lobe. In a medium whose
index varies, the straight camera rays are the method's approximation, as in
the thesis's linear model; it is exact where basic radiance is uniform
(``docs/design.md`` §7) and where the camera's lines of sight stay in constant
index.

**Curved camera rays** (``camera_rays='curved'``, ``docs/design.md`` §16): each vertex
connects to the pinhole along the rays of the index field that reach it
(:class:`nlvrl.media.camera_connections.CameraConnections`: a table of camera rays seeds
Newton on the launch direction), directly or through up to ``mirror_bounces`` planar
mirrors, with the weight above in which the curved ray's transmittance inside the medium,
its mirrors' reflectances and 1/J (J = dA⊥/dΩ, the ray tube's area at the vertex per solid
angle at the camera) replace the straight ones and 1/d², landing in the pixel its launch
direction goes through. The camera pass follows the field too. The estimate is unbiased
where every connection is found; a connection not found is light lost, so the image is
low by the share of the camera's rays the connections miss. Each render measures that
share (``connection_miss_rate`` and ``connection_miss_error`` in the record, on 16k points
of the camera's own rays) and warns above 1%: at constant index it is 0 (through mirrors
too); a finely layered field splits the camera's rays into branches, one per layer they
enter and per face they turn at (0.04% of the laser's rays missed, by the test that a
connection be the ray itself; 0.66% of the curved Cornell box's and 0.54% of the closed
furnace's past its mirror walls by the laxer test before 2026-12-25), and smooth and grid
fields lose 4–7% (``docs/design.md`` §16).

The sensor must be Mitsuba's ``perspective`` camera with a box filter (a
splat lands in one pixel), in an RGB variant. The paths are batched
(:data:`nlvrl.integrators.photons.VERTEX_BATCH_RECORDS` records a batch),
and the splats are summed in float64 on the host in the seed's order: the
image is deterministic for a seed. No emission count reaches a kernel, so
renders with another ``emissions`` or seed compile nothing.

After a render, ``integrator.record`` holds ``trace_s`` (the photon paths and
their connections), ``build_s`` (0), ``render_s`` (projection, splatting and
the camera pass), ``total_s``, ``emissions``, ``connections`` (connections
made, straight or through mirrors), ``splats`` (those landing in the film),
``mirror_images`` (the mirror sequences, 0 without planar mirrors),
``nonfinite_samples`` (NaN or infinite splats and camera samples: counted,
not hidden), ``paths_cut`` (paths the marcher ended at its piece limit),
``camera_rays`` and, for curved ones, ``table_s``, ``table_rays``, ``torn_cells``,
``seeds``, ``unconverged``, ``connection_miss_rate`` and ``connection_miss_error``,
``kernels_compiled`` and ``compile_s``. The scene's emitters and the memory
budget are checked first, as for the other integrators.

Example::

    image = mi.render(scene, integrator=mi.load_dict({'type': 'nlvrl_lighttrace', 'emissions': 4_000_000,
                                                      'components': 'multiple'}))
"""
import sys
import time
import warnings

import drjit as dr
import mitsuba as mi
import numpy as np
from tqdm import tqdm

from nlvrl import memory
from nlvrl._device import medium_pointer, owned
from nlvrl.integrators._props import Components, read_depth, read_positive_int
from nlvrl.integrators.camera_path import sensor_of
from nlvrl.integrators.common import CompileMeter, camera_pass, camera_pass_items, check_scene, count_nonfinite
from nlvrl.integrators.photons import DEPTH_CAP, DIRECT, RR_DEPTH, VERTEX_BATCH_RECORDS, trace_vertices
from nlvrl.media import marcher, mirrors
from nlvrl.media.camera_connections import CameraConnections, camera_miss_rate, read_table_settings
from nlvrl.media.connections import first_surface, straight_connection
from nlvrl.media.marcher import PathsCut
from nlvrl.media.nonlinear import scene_medium, starts_inside
from nlvrl.media.phase import hg_eval
from nlvrl.media.point_connections import _take, read_settings
from nlvrl.media.radiance import camera_weight, initial_weight, squared_index
from nlvrl.params import named_factory, read_bool, read_choice, read_integer

PLUGIN_NAME = "nlvrl_lighttrace"
PLUGIN_KIND = "integrator"
CAMERA_RAYS = ("linear", "curved")
#: Floats of a connection record per connection: its splat weight before the importance.
CONNECTION_FLOATS = 3
#: The fraction of a shadow ray (no medium) short of the near-clip plane.
SHADOW_MARGIN = 1e-4
#: Slack of the view cone's cosine (the film's corner rays in float32).
CONE_MARGIN = 1e-4
#: The most mirror reflections of a camera connection (sequences grow as M (M − 1)^(k − 1)).
MAX_MIRROR_BOUNCES = 8
#: The connections' parameters (``camera_rays='curved'``) the integrator passes on.
CONNECTION_KEYS = ("camera_table", "camera_table_knots", "connection_tolerance", "connection_iterations",
                   "connection_scan")
#: Camera rays of the miss-rate measure of each curved render, and the rate above which it warns.
MISS_SAMPLES = 1 << 14
MISS_WARNING = 0.01
#: Floats of a vertex record for curved camera rays (:meth:`LightTracer._vertex_record`).
CURVED_RECORD_FLOATS = 10
#: Vertices connected through the field at once (their seeds and cells stay in memory).
CURVED_CHUNK = 1 << 18
#: A surface vertex's surface is found again from this far back along the photon's arrival
#: (in scene diagonals).
SURFACE_REFIND = 1e-4


def record_floats(images):
    """Floats of a connection record: the vertex (3), then the straight connection's and each
    mirror image's weights."""
    return 3 + CONNECTION_FLOATS * (1 + len(images))


def _accumulate(image, uv, importance, values):
    """Add ``values`` (numpy, n × 3) times ``importance`` into the pixels at film positions
    ``uv`` (pixels) of ``image`` (height × width × 3, float64). Returns (landed, non-finite)."""
    u, v, importance = uv.x.numpy(), uv.y.numpy(), importance.numpy()
    height, width = image.shape[:2]
    x, y = np.floor(u).astype(np.int64), np.floor(v).astype(np.int64)
    lands = (importance > 0) & (x >= 0) & (x < width) & (y >= 0) & (y < height)
    pixel = (y * width + x)[lands]
    values = values[lands] * importance[lands, None].astype(np.float64)
    flat = image.reshape(-1, 3)
    for channel in range(3):
        flat[:, channel] += np.bincount(pixel, weights=values[:, channel], minlength=width * height)
    return int(lands.sum()), int((~np.isfinite(values)).any(axis=1).sum())


class LightTracer(mi.SamplingIntegrator):
    __doc__ = __doc__

    def __init__(self, props):
        super().__init__(props)
        self.emissions = read_integer(props, "emissions", 1_000_000, minimum=1)
        self.components = Components.from_props(props)
        self.camera_rays = read_choice(props, "camera_rays", "linear", CAMERA_RAYS)
        self.connection_props = {key: props[key] for key in CONNECTION_KEYS if key in props}
        read_table_settings(self.connection_props)
        read_settings(self.connection_props)
        if self.camera_rays == "curved" and not dr.is_diff_v(mi.Float):
            raise ValueError(f"camera_rays: 'curved' differentiates the march and needs an AD variant "
                             f"(llvm_ad_rgb, cuda_ad_rgb), got {mi.variant()}")
        self.max_depth = min(read_depth(props, "max_depth", -1), DEPTH_CAP)
        self.rr_depth = min(read_positive_int(props, "rr_depth", RR_DEPTH), DEPTH_CAP)
        self.mirror_bounces = read_integer(props, "mirror_bounces", 2, minimum=0)
        if self.mirror_bounces > MAX_MIRROR_BOUNCES:
            raise ValueError(f"mirror_bounces: must be an integer in [0, {MAX_MIRROR_BOUNCES}], "
                             f"got {self.mirror_bounces}")
        self.seed = read_integer(props, "seed", 0, minimum=0)
        if self.seed >= 2**32:
            raise ValueError(f"seed: must be an integer in [0, 2^32), got {self.seed}")
        self.progress = read_bool(props, "progress", True)
        self.memory_limit = memory.read_limit(props)
        self.record = {}
        self._nonfinite = None
        self._camera_mirrors = []

    # -- the light pass ------------------------------------------------------------------

    def _images(self, scene, sensor):
        """(the scene's planar mirrors, the camera's images in every sequence of up to
        ``mirror_bounces`` of them whose last mirror is in view: :class:`nlvrl.media.mirrors.MirrorImage`);
        none where ``mirror_bounces`` is 0."""
        if not self.mirror_bounces:
            return [], []
        found = mirrors.planar_mirrors(scene)
        transform = sensor.world_transform()
        camera = np.array(transform.translation(), np.float64).ravel()
        forward = np.array(dr.normalize(transform @ mi.Vector3f(0, 0, 1)), np.float64).ravel()
        corners, _ = sensor.sample_ray(0.0, 0.5, mi.Point2f(mi.Float(0, 1, 1, 0), mi.Float(0, 0, 1, 1)),
                                       mi.Point2f(0.5))
        corners = np.array(corners.d, np.float64).T
        seen = [mirrors.in_view(m, camera, corners, forward, sensor.near_clip()) for m in found]
        return found, [mirrors.MirrorImage.of([found[k] for k in sequence], camera)
                       for sequence in mirrors.mirror_sequences(len(found), self.mirror_bounces)
                       if seen[sequence[-1]]]

    def _connected(self, vertex):
        """(scatter, surface): the vertices whose light ``components`` asks for."""
        components = self.components
        scatter = vertex.scatter & components.volume
        if components.name == "single":
            scatter &= (vertex.flags & DIRECT) != 0
        elif components.name == "multiple":
            scatter &= (vertex.flags & DIRECT) == 0
        return scatter, vertex.surface & components.surface

    def _vertex_record(self, vertex):
        """The photon pass's callback for curved camera rays: a vertex's record (position,
        direction of arrival, power, 1 for a medium vertex or 2 for a surface), to connect after
        the batch (the connections march, search and iterate: no work for inside the pass)."""
        scatter, surface = self._connected(vertex)
        p, d, power = vertex.position, vertex.direction, vertex.power
        code = dr.select(scatter, 1.0, dr.select(surface, 2.0, 0.0))
        return [p.x, p.y, p.z, d.x, d.y, d.z, power[0], power[1], power[2], code], \
            (scatter | surface) & dr.any(power > 0)

    def _connection(self, scene, sensor, medium, images):
        """The callback of the photon pass: a vertex's connection record (module docstring),
        kept where the camera sees the vertex, straight or through one of ``images``
        (:class:`nlvrl.media.mirrors.MirrorImage`).

        A record is the vertex (3 floats), then the splat weight before the importance (3)
        of the straight connection and of each image's, 0 where it is not made. Every
        connection ends at the near-clip plane, as camera rays start there: the medium
        between it and the pinhole is seen by neither. Vertices whose apparent position is
        outside the cone through the film's corner rays cannot land in the film and are not
        connected."""
        transform = sensor.world_transform()
        camera = mi.Point3f(transform.translation())
        forward = dr.normalize(transform @ mi.Vector3f(0, 0, 1))
        corners, _ = sensor.sample_ray(0.0, 0.5, mi.Point2f(mi.Float(0, 1, 0, 1), mi.Float(0, 0, 1, 1)),
                                       mi.Point2f(0.5))
        cos_cone = dr.opaque(mi.Float, float(np.min(dr.dot(corners.d, forward).numpy())) - CONE_MARGIN)
        near = dr.opaque(mi.Float, sensor.near_clip())
        for value in (camera, forward):
            dr.make_opaque(value)
        camera_inside = starts_inside(sensor.get_medium(), medium, 1)
        w_camera = initial_weight(camera_weight(medium), medium, camera, camera_inside)
        dr.make_opaque(w_camera)
        albedo = dr.opaque(mi.Float, medium.albedo if medium is not None else 0.0)
        g = medium.g if medium is not None else 0.0
        medium_ptr = medium_pointer(medium) if medium is not None else None
        transmittance = straight_connection(scene, medium, index_factor=False) if medium is not None else None
        importance_mode = mi.BSDFContext(mi.TransportMode.Importance)
        labels = mirrors.face_labels([m for image in images for m in image.mirrors])
        first = first_surface(scene) if images else None
        image_legs = [(image.device_apparent(), image.device_targets(),
                       [mirrors.reflection_leg(scene, first, m, labels) for m in image.mirrors]) for image in images]

        def straight_leg(origin, end, active, inside):
            """Visibility × transmittance inside the medium of the segment from origin to end."""
            if transmittance is not None:
                return transmittance(origin, end, active, inside)
            shadow = mi.Ray3f(origin, dr.normalize(end - origin))
            shadow.maxt = dr.norm(end - origin) * (1.0 - SHADOW_MARGIN)
            return dr.select(active & ~scene.ray_test(shadow, active), 1.0, 0.0)

        def in_view(apparent, wanted):
            """Where the camera sees the point ``apparent`` (beyond the near-clip plane, in the cone)."""
            to_camera = camera - apparent
            depth = -dr.dot(to_camera, forward)
            return wanted & (depth > near) & (depth >= cos_cone * dr.norm(to_camera))

        def near_point(point, wanted):
            """Where the camera's line of sight to ``point`` crosses the near-clip plane."""
            to_point = point - camera
            depth = dr.dot(to_point, forward)
            return dr.fma(to_point, near / dr.select(wanted, depth, 1.0), camera)

        def connect(vertex):
            scatter, surface = self._connected(vertex)
            si = vertex.si

            def leave(toward_point, wanted):
                """The vertex's weight toward ``toward_point`` (phase function, or adjoint BSDF with
                the cosine), where the first leg starts and on which side of the boundary."""
                toward = dr.normalize(toward_point - vertex.position)
                # Collisions are sampled ∝ σt, so α of them scatter.
                phase = albedo * hg_eval(g, dr.dot(vertex.direction, toward))
                bsdf = si.bsdf().eval(importance_mode, si, si.to_local(toward), wanted & surface)
                weight = vertex.power * w_camera * dr.select(scatter, mi.Spectrum(phase), bsdf)
                origin = dr.select(surface, si.spawn_ray_to(toward_point).o, vertex.position)
                inside = (dr.select(surface, si.target_medium(toward) == medium_ptr, vertex.inside)
                          if medium is not None else mi.Bool(False))
                return weight, origin, inside

            wanted = in_view(vertex.position, scatter | surface)
            end = near_point(vertex.position, wanted)
            weight, origin, inside = leave(end, wanted)
            wanted &= dr.any(weight > 0)
            weight *= straight_leg(origin, end, wanted, inside)
            weights = [dr.select(wanted & dr.any(weight > 0), weight, 0.0)]
            for apparent, targets, legs in image_legs:
                wanted = in_view(apparent(vertex.position), scatter | surface)
                weight, origin, inside = leave(targets[0], wanted)
                wanted &= dr.any(weight > 0)
                for k, leg in enumerate(legs):
                    mirror_si, reflectance, hit = leg(origin, targets[k], wanted)
                    wanted &= hit
                    weight *= straight_leg(origin, mirror_si.p, wanted, inside) * reflectance
                    wanted &= dr.any(weight > 0)
                    after = targets[k + 1] if k + 1 < len(legs) else camera
                    origin = mirror_si.spawn_ray_to(after).o
                    if medium is not None:
                        inside = mirror_si.target_medium(after - mirror_si.p) == medium_ptr
                # The last leg, from the mirror nearest the camera; that mirror must lie beyond
                # the near-clip plane, where the camera's rays start.
                wanted &= dr.dot(origin - camera, forward) > near
                weight *= straight_leg(origin, near_point(origin, wanted), wanted, inside)
                weights.append(dr.select(wanted & dr.any(weight > 0), weight, 0.0))
            p = vertex.position
            keep = dr.zeros(mi.Bool, dr.width(p))
            for weight in weights:
                keep |= dr.any(weight != 0)
            return [p.x, p.y, p.z] + [w[c] for w in weights for c in range(3)], keep

        return connect

    def _splat(self, sensor, rows, image, images):
        """Add a batch's records to ``image`` (float64, height × width × 3): each connection lands
        in the pixel ``sensor.sample_direction`` projects its apparent position to (the vertex,
        or its position T x seen through an image's mirrors), times the importance / d².
        Returns (connections, splats, non-finite splats)."""
        if not len(rows):
            return 0, 0, 0
        vertex = rows[:, 0:3].astype(np.float64)
        positions, values = [], []
        for k, mirror_image in enumerate([None] + list(images)):
            weight = rows[:, 3 + CONNECTION_FLOATS * k:3 + CONNECTION_FLOATS * (k + 1)]
            made = np.any(weight != 0, axis=1)
            points = vertex[made] if mirror_image is None else mirror_image.apparent_positions(vertex[made])
            positions.append(points.astype(np.float32))
            values.append(weight[made].astype(np.float64))
        positions, values = np.concatenate(positions), np.concatenate(values)
        if not len(positions):
            return 0, 0, 0
        it = dr.zeros(mi.Interaction3f, len(positions))
        it.p = owned(mi.Point3f, positions.T)
        ds, importance = sensor.sample_direction(it, dr.zeros(mi.Point2f, len(positions)), True)
        # The sensor writes the film's size into this kernel: a small one of its own.
        dr.eval(ds.uv, ds.pdf, importance)
        landed, bad = _accumulate(image, ds.uv, dr.select(ds.pdf > 0, importance[0], 0.0), values)
        return len(positions), landed, bad

    def _splat_curved(self, camera, scene, medium, rows, image):
        """Connect a batch's vertex records (:meth:`_vertex_record`) to the camera through the
        index field (:class:`~nlvrl.media.camera_connections.CameraConnections`) and add them to
        ``image``: the weight of a linear connection with the curved ray's transmittance,
        mirror reflectances and 1/J in place of 1/d², landing where the ray leaves the camera.
        Returns (connections, splats, non-finite splats)."""
        connections = splats = nonfinite = 0
        w_camera = initial_weight(camera_weight(medium), medium, mi.Point3f(*(float(c) for c in camera.camera)),
                                  mi.Bool(camera.inside))
        albedo = dr.opaque(mi.Float, medium.albedo if medium is not None else 0.0)
        g = medium.g if medium is not None else 0.0
        offset = dr.opaque(mi.Float, SURFACE_REFIND * camera.solver.diagonal)
        importance_mode = mi.BSDFContext(mi.TransportMode.Importance)
        for first in range(0, len(rows), CURVED_CHUNK):
            chunk = rows[first:first + CURVED_CHUNK]
            found = camera.connect(owned(mi.Point3f, np.ascontiguousarray(chunk[:, 0:3].T)))
            for key in ("seeds", "unconverged"):
                self._curved_record[key] += camera.record[key]
            made = dr.compress(found.found)
            count = dr.width(made)
            if count == 0:
                continue
            pair = dr.gather(mi.UInt32, found.pair, made)

            def column(k):
                return dr.gather(mi.Float, owned(mi.Float, np.ascontiguousarray(chunk[:, k])), pair)
            position = mi.Point3f(column(0), column(1), column(2))
            incoming = mi.Vector3f(column(3), column(4), column(5))
            power = mi.Spectrum(column(6), column(7), column(8))
            surface = column(9) == 2.0
            toward = -_take(found.arrival, made)
            phase = albedo * hg_eval(g, dr.dot(incoming, toward))
            # The surface of a surface vertex, found again along the photon's own arrival.
            probe = mi.Ray3f(position - offset * incoming, incoming)
            probe.maxt = 2.0 * offset
            si = scene.ray_intersect(probe, surface)
            bsdf = si.bsdf().eval(importance_mode, si, si.to_local(toward), surface & si.is_valid())
            weight = power * w_camera * dr.select(surface, bsdf, mi.Spectrum(phase)) * \
                dr.gather(mi.Float, found.transmittance, made) * _take(found.throughput, made) / \
                dr.gather(mi.Float, found.jacobian, made)
            uv, importance = camera.importance(_take(found.direction, made))
            dr.eval(weight, uv, importance)
            landed, bad = _accumulate(image, uv, importance[0],
                                      np.asarray(weight.numpy(), np.float64).reshape(3, -1).T)
            connections, splats, nonfinite = connections + count, splats + landed, nonfinite + bad
        return connections, splats, nonfinite

    def _light_pass(self, scene, sensor, medium, images, image):
        """Trace the photon paths batch by batch and splat them; (trace_s, splat_s, connections,
        splats, non-finite splats, emissions traced)."""
        if self.camera_rays == "curved":
            start = time.perf_counter()
            camera = CameraConnections(scene, medium, sensor, self.connection_props,
                                       mirror_bounces=self.mirror_bounces)
            # The share of light the connections miss, measured on points of the camera's own
            # rays: the image is low by about that much (module docstring).
            missed = camera_miss_rate(camera, MISS_SAMPLES, seed=self.seed)
            if missed["miss_rate"] > MISS_WARNING:
                warnings.warn(f"{PLUGIN_NAME}: the curved camera connections miss {missed['miss_rate']:.1%} "
                              f"± {missed['standard_error']:.1%} of the camera's rays here, so the image is low "
                              f"by about that much (docs/design.md §16)", stacklevel=2)
            self._curved_record = {"table_s": time.perf_counter() - start, "table_rays": camera.record["table_rays"],
                                   "torn_cells": camera.record["torn_cells"], "seeds": 0, "unconverged": 0,
                                   "connection_miss_rate": missed["miss_rate"],
                                   "connection_miss_error": missed["standard_error"]}
            connect, stride = self._vertex_record, CURVED_RECORD_FLOATS

            def splat(rows):
                return self._splat_curved(camera, scene, medium, rows, image)
        else:
            connect, stride = self._connection(scene, sensor, medium, images), record_floats(images)

            def splat(rows):
                return self._splat(sensor, rows, image, images)
        bar = tqdm(total=self.emissions, desc=PLUGIN_NAME, unit="emission", unit_scale=True, delay=2.0,
                   disable=not self.progress, file=sys.stderr, leave=False)
        trace_s = splat_s = 0.0
        connections = splats = nonfinite = done = 0
        batches = trace_vertices(scene, connect, stride, self.emissions, seed=self.seed,
                                 max_depth=self.max_depth, rr_depth=self.rr_depth,
                                 progress=lambda n: bar.update(n - bar.n))
        try:
            while True:
                start = time.perf_counter()
                batch = next(batches, None)
                trace_s += time.perf_counter() - start
                if batch is None:
                    break
                first, count, rows = batch
                start = time.perf_counter()
                made, landed, bad = splat(rows)
                splat_s += time.perf_counter() - start
                connections, splats, nonfinite, done = connections + made, splats + landed, nonfinite + bad, first + count
                if self.should_stop():   # Mitsuba's Ctrl-C handler cancelled the render
                    break
        finally:
            bar.close()
        return trace_s, splat_s, connections, splats, nonfinite, done

    # -- the render ----------------------------------------------------------------------

    def render(self, scene, sensor=0, seed=0, spp=0, develop=True, evaluate=True):
        """The light pass, then the camera pass of directly seen emitters, summed in the film."""
        sensor = sensor_of(scene, sensor)
        self._check_sensor(sensor)
        check_scene(self, scene, sensor, PLUGIN_NAME)
        film = sensor.film()
        width, height = (int(v) for v in film.crop_size())
        self._camera_mirrors, images = self._images(scene, sensor)
        curved = self.camera_rays == "curved"
        if curved:
            images = []     # the connections reflect in the mirrors themselves
        stride = CURVED_RECORD_FLOATS if curved else record_floats(images)
        records = 2 * 4 * (stride + 1) * VERTEX_BATCH_RECORDS   # a batch's, on the device and the host
        table = []
        if curved:
            rays, knots = read_table_settings(self.connection_props)
            rays *= max(2, round(rays * height / width))
            table = [("camera_table", f"connection table ({rays} rays × {knots} knots, cells binned)",
                      rays * knots * 4 * (3 + 2 * 12))]
        memory.check(camera_pass_items(sensor, spp) + table
                     + [("emissions", "a batch's connection records", records),
                        ("resolution", f"splat image ({width}×{height}, float64)", width * height * 3 * 8)],
                     self.memory_limit, PLUGIN_NAME)
        meter = CompileMeter().start()
        medium = scene_medium(scene)
        image = np.zeros((height, width, 3), np.float64)
        with PathsCut() as cut:
            trace_s, splat_s, connections, splats, nonfinite, emissions = self._light_pass(scene, sensor, medium,
                                                                                           images, image)
            start = time.perf_counter()
            self._nonfinite = dr.zeros(mi.UInt32, 1)
            camera_pass(self, scene, sensor, seed, spp, develop=False)
        spp = int(spp) if spp else sensor.sampler().sample_count()
        # The camera pass left spp samples of weight 1 in every pixel (a box filter): the
        # splats go in with weight 0, times spp, so that the film's division leaves them whole.
        scale = width * height / emissions if emissions else 0.0
        self._put(film, image * (scale * spp))
        result = film.develop() if develop else mi.TensorXf()
        if evaluate or develop:
            dr.eval(result)
        dr.sync_thread()
        dr.eval(self._nonfinite)
        render_s = splat_s + time.perf_counter() - start
        self.record = {"trace_s": trace_s, "build_s": 0.0, "render_s": render_s, "total_s": trace_s + render_s,
                       "emissions": emissions, "connections": connections, "splats": splats,
                       "nonfinite_samples": nonfinite + int(self._nonfinite[0]), "paths_cut": cut.count(),
                       "mirror_images": len(images), "camera_rays": self.camera_rays,
                       **(self._curved_record if curved else {}), **meter.stop()}
        return result

    @staticmethod
    def _check_sensor(sensor):
        """Refuse, by name, the sensors a pinhole connection cannot serve (and variants it cannot splat in)."""
        if not mi.is_rgb:
            raise ValueError(f"{PLUGIN_NAME}: splats RGB; variant {mi.variant()} is not an RGB variant")
        if not str(sensor).startswith("PerspectiveCamera") or sensor.needs_aperture_sample():
            raise ValueError(f"sensor: {PLUGIN_NAME} connects to a pinhole and needs Mitsuba's 'perspective' "
                             f"camera, got {str(sensor).split('[')[0]}")
        if not sensor.film().rfilter().is_box_filter():
            raise ValueError(f"rfilter: {PLUGIN_NAME} splats each connection into one pixel and needs the film's "
                             f"'box' filter, got {str(sensor.film().rfilter()).split('[')[0]}")

    @staticmethod
    def _put(film, image):
        """Add ``image`` (height × width × 3, already times spp) to the film with weight 0."""
        height, width = image.shape[:2]
        index = dr.arange(mi.UInt32, width * height)
        row_length = dr.opaque(mi.UInt32, width, 1)
        row = index // row_length
        offset = film.crop_offset()
        position = mi.Vector2f(mi.Float(index - row * row_length) + dr.opaque(mi.Float, float(offset[0]), 1),
                               mi.Float(row) + dr.opaque(mi.Float, float(offset[1]), 1))
        rgb = [owned(mi.Float, np.ascontiguousarray(image[..., c].ravel(), np.float32)) for c in range(3)]
        alpha = [mi.Float(0.0)] if mi.has_flag(film.flags(), mi.FilmFlags.Alpha) else []
        block = film.create_block()
        block.put(position, [*rgb, *alpha, mi.Float(0.0)])
        film.put_block(block)

    # -- the camera pass: emitters seen straight ---------------------------------------

    def sample(self, scene, sampler, ray, medium=None, active=True):
        """Emitted radiance seen along the straight camera ray (``surface`` and ``all``), with
        the transmittance inside the medium and, under ``basic``, w_cam/ñ² at the emitter."""
        width = dr.width(ray.o)
        if not self.components.surface:
            return dr.zeros(mi.Spectrum, width), mi.Bool(active), []
        nl_medium = scene_medium(scene)
        index_weight = camera_weight(nl_medium)
        inside = starts_inside(medium, nl_medium, width)
        w_camera = initial_weight(index_weight, nl_medium, ray.o, inside)

        mirror_count = dr.opaque(mi.UInt32, self.mirror_bounces)
        found = self._camera_mirrors
        is_mirror = mirrors.on_mirror(found, mirrors.face_labels(found)) if found else None

        def on_event(event, state, sampler):
            radiance, throughput = state
            seen = (event.kind == marcher.SURFACE) | (event.kind == marcher.ESCAPE)
            emitted = event.si.emitter(scene, seen).eval(event.si, seen)
            if index_weight is not None:
                at = dr.select(event.kind == marcher.SURFACE, event.si.p, event.origin)
                emitted *= w_camera / squared_index(nl_medium, at, event.inside)
            radiance += dr.select(seen, throughput * emitted * dr.exp(-event.optical_depth_end), 0.0)
            surface = event.kind == marcher.SURFACE
            if is_mirror is None:
                return (radiance, throughput), mi.Vector3f(event.direction), ~surface
            # Planar mirrors reflect the ray, up to mirror_bounces times (the light pass's images).
            reflects, reflectance, reflected = mirrors.mirror_reflection(is_mirror, event, mirror_count, True)
            throughput *= reflectance
            return (radiance, throughput), reflected, ~surface | reflects

        (radiance, _), _ = marcher.march(scene, nl_medium, ray.o, ray.d, inside, sampler, on_event,
                                         (dr.zeros(mi.Spectrum, width), dr.ones(mi.Spectrum, width)),
                                         sample_scattering=False, follow_field=self.camera_rays == "curved",
                                         active=active)
        if self._nonfinite is not None:
            count_nonfinite(self._nonfinite, radiance, active)
        return radiance, mi.Bool(active), []

    def aov_names(self):
        return []

    def traverse(self, callback):
        pass

    def to_string(self):
        return f"LightTracer[emissions={self.emissions}, components={self.components.name}, seed={self.seed}]"


mi.register_integrator(PLUGIN_NAME, named_factory(PLUGIN_NAME, LightTracer))
