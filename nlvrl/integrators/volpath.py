"""``nlvrl_volpath``: an unbiased volumetric path tracer along curved rays.

Parameters
----------
===========  =====  =======  =====================================================
Name         Type   Default  Meaning
===========  =====  =======  =====================================================
max_depth    int    64       longest path (scatter + surface vertices + 1), -1: ∞;
                             1 shows only directly visible emitters (Mitsuba's rule)
rr_depth     int    5        depth from which Russian roulette may end paths
max_pieces   int    100000   safety bound on straight pieces per path; the paths
                             it cuts are counted (``record['paths_cut']``, a
                             warning)
memory_      float  (free    bytes the render may take (:mod:`nlvrl.memory`);
limit               memory)  refused before anything is allocated beyond it
===========  =====  =======  =====================================================

Paths follow the refractive-index field of the scene's ``nlvrl_nonlinear``
medium through :func:`nlvrl.media.marcher.march`: free flights are sampled
along the curved path, scattering samples the phase function, surfaces sample
their BSDF. Light is collected only where a path hits an emitter (area lights,
environment maps): a connection to a light would need a curved shadow ray, so
there is no next-event estimation. It is therefore unbiased for every scene
whose emitters can be hit, and it is the reference the other nlvrl
integrators are judged against there; delta emitters (``nlvrl_laser``, point
lights) are invisible to it.

Paths conserve plain radiance by construction; under the medium's ``basic``
radiance model each emitter's light gets the path's index weight w/ñ² at the
emitter (:mod:`nlvrl.media.radiance`), which makes it basic radiance.

After a render, ``integrator.record`` holds ``render_s``, ``total_s``,
``paths_cut`` (paths ended at ``max_pieces``, their light lost) and
``nonfinite_samples`` (camera samples whose radiance was NaN or infinite:
they are returned as they are, never hidden).

Example::

    mi.render(scene, integrator=mi.load_dict({'type': 'nlvrl_volpath', 'max_depth': 32}), spp=256)
"""
import dataclasses

import drjit as dr
import mitsuba as mi

from nlvrl import memory
from nlvrl._device import medium_pointer
from nlvrl.integrators._props import read_depth, read_positive_int
from nlvrl.integrators.common import count_nonfinite, render_with_prepass
from nlvrl.media import marcher
from nlvrl.media.nonlinear import scene_medium, starts_inside
from nlvrl.media.phase import hg_sample
from nlvrl.media.radiance import camera_weight, crossing_factor, initial_weight, squared_index
from nlvrl.params import named_factory

PLUGIN_NAME = "nlvrl_volpath"
PLUGIN_KIND = "integrator"


@dataclasses.dataclass
class PathState:
    radiance: mi.Spectrum    # L collected so far
    throughput: mi.Spectrum  # β of the path
    index_weight: mi.Float   # w of nlvrl.media.radiance (1 unless the path carries one)


class NonlinearVolpath(mi.SamplingIntegrator):
    __doc__ = __doc__

    def __init__(self, props):
        super().__init__(props)
        self.max_depth = read_depth(props, "max_depth", 64)
        self.rr_depth = read_positive_int(props, "rr_depth", 5)
        self.max_pieces = read_positive_int(props, "max_pieces", marcher.MAX_PIECES)
        self.memory_limit = memory.read_limit(props)
        self.record = {}
        self._nonfinite = None  # device counter of the render under way

    def prepare(self, scene, sensor=0):
        """No pre-pass: binds the scene's medium (its field's box), warns when no emitter can
        be hit, resets the record and its non-finite sample counter."""
        scene_medium(scene)
        if scene.emitters() and all(mi.has_flag(e.flags(), mi.EmitterFlags.Delta) for e in scene.emitters()):
            mi.Log(mi.LogLevel.Warn, f"{PLUGIN_NAME}: every emitter of the scene is a delta emitter (a laser, "
                                     "a point or spot light), which paths without next-event estimation never "
                                     "hit: the image is black; use nlvrl_vpm or nlvrl_vrl")
        self.record = {"trace_s": 0.0, "build_s": 0.0}
        self._nonfinite = dr.zeros(mi.UInt32, 1)

    def render(self, scene, sensor=0, seed=0, spp=0, develop=True, evaluate=True):
        return render_with_prepass(self, scene, sensor, seed, spp, develop, evaluate)

    def after_camera_pass(self):
        dr.eval(self._nonfinite)
        self.record["nonfinite_samples"] = int(self._nonfinite[0])

    def sample(self, scene, sampler, ray, medium=None, active=True):
        nl_medium = scene_medium(scene)
        albedo = nl_medium.albedo if nl_medium is not None else 0.0
        g = nl_medium.g if nl_medium is not None else 0.0
        max_depth, rr_depth = self.max_depth, self.rr_depth
        width = dr.width(ray.o)
        bsdf_context = mi.BSDFContext()
        index_weight = camera_weight(nl_medium)
        medium_ptr = medium_pointer(nl_medium) if nl_medium is not None else None

        def on_event(event, state, sampler):
            # Emission reached by this piece (surface emitters or the environment).
            path_length = event.depth + 1
            counts = path_length <= max_depth
            reaches_emitter = (event.kind == marcher.SURFACE) | (event.kind == marcher.ESCAPE)
            emitter = event.si.emitter(scene, reaches_emitter & counts)
            emitted = emitter.eval(event.si, reaches_emitter & counts)
            if index_weight is not None:
                at = dr.select(event.kind == marcher.SURFACE, event.si.p, event.origin)
                emitted *= state.index_weight / squared_index(nl_medium, at, event.inside)
            state.radiance += state.throughput * emitted

            # Medium scattering: the albedo weights, the phase function is sampled exactly.
            scatter = event.kind == marcher.SCATTER
            phase_dir, _ = hg_sample(g, event.direction, sampler.next_2d(scatter))
            state.throughput = dr.select(scatter, state.throughput * albedo, state.throughput)

            # Surface scattering by BSDF sampling.
            surface = event.kind == marcher.SURFACE
            bsdf = event.si.bsdf()
            bs, bsdf_weight = bsdf.sample(bsdf_context, event.si, sampler.next_1d(surface),
                                          sampler.next_2d(surface), surface)
            state.throughput = dr.select(surface, state.throughput * bsdf_weight, state.throughput)
            surface_dir = event.si.to_world(bs.wo)

            next_dir = dr.select(scatter, phase_dir, surface_dir)
            if index_weight is not None:
                state.index_weight *= crossing_factor(
                    index_weight, nl_medium, medium_ptr, event, dr.select(event.kind == marcher.PASS, event.direction, next_dir))
            bounced = scatter | surface
            keep = ~bounced | ((path_length < max_depth) & dr.any(state.throughput != 0.0))

            # Russian roulette on the throughput, as Mitsuba's volpath.
            roulette = bounced & (path_length >= rr_depth)
            survive = dr.minimum(dr.max(state.throughput), 0.95)
            alive_rr = sampler.next_1d(roulette) < survive
            state.throughput = dr.select(roulette, state.throughput / dr.maximum(survive, 1e-8), state.throughput)
            keep &= ~roulette | alive_rr
            return state, next_dir, keep

        inside = starts_inside(medium, nl_medium, width)
        state = PathState(radiance=dr.zeros(mi.Spectrum, width), throughput=dr.ones(mi.Spectrum, width),
                          index_weight=initial_weight(index_weight, nl_medium, ray.o, inside))
        state, _ = marcher.march(scene, nl_medium, ray.o, ray.d, inside, sampler, on_event, state,
                                 max_pieces=self.max_pieces, active=active)
        radiance = state.radiance
        if self._nonfinite is not None:
            count_nonfinite(self._nonfinite, radiance, active)
        return radiance, mi.Bool(active), []

    def aov_names(self):
        return []

    def traverse(self, callback):
        pass

    def to_string(self):
        return f"NonlinearVolpath[max_depth={self.max_depth}, rr_depth={self.rr_depth}]"


mi.register_integrator(PLUGIN_NAME, named_factory(PLUGIN_NAME, NonlinearVolpath))
