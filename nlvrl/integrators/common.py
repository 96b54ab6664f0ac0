"""What nlvrl's integrators (``nlvrl_volpath``, ``nlvrl_vpm``, ``nlvrl_vrl``) share.

:func:`render_with_prepass` is their ``render``: the scene's checks
(:func:`check_scene`) and the memory budget (:mod:`nlvrl.memory`: the camera
pass's samples and film, and what ``integrator.memory_items`` estimates),
both before anything is allocated; then ``integrator.prepare(scene, sensor)``
(photon tracing, maps, trees), then the camera pass, timed into
``integrator.record`` next to the pre-pass's ``trace_s`` and ``build_s``, with
the kernels the render compiled (:class:`CompileMeter`) and ``paths_cut``, the
paths that the marcher's piece limit ended (:class:`~nlvrl.media.marcher.PathsCut`;
a warning, once per integrator, names what to change).

The camera pass is ours (:func:`camera_pass`), not Mitsuba's
``SamplingIntegrator.render``: Mitsuba's writes the film's size, its crop and
the sample count into the render kernel as literals, so every new resolution
or spp compiled the whole integrator again (seconds on LLVM). Ours hands them
to the kernel as opaque variables (``docs/design.md`` §12); the camera rays,
whose kernel Mitsuba's sensors specialise on the film's size, are evaluated
in a small kernel of their own, and so is the splatting into the image
block, which does the same. It follows
Mitsuba's sample layout: one wavefront, the spp samples of a pixel
consecutive, the same calls to the sampler in the same order.
"""
import sys
import time

import drjit as dr
import mitsuba as mi
import numpy as np

from nlvrl import memory
from nlvrl._device import medium_pointer, opaque_count, owned
from nlvrl.integrators.camera_path import sensor_of
from nlvrl.media.marcher import MAX_PIECES, PathsCut
from nlvrl.media.nonlinear import scene_medium


class CompileMeter:
    """The kernels compiled between :meth:`start` and :meth:`stop`, from Dr.Jit's
    kernel history: how many missed the in-memory cache (``kernels_compiled``) and
    the time their code generation and back-end compile took (``compile_s``; a
    kernel found in the on-disk cache costs only its code generation).

    ``CompileMeter.history`` keeps the last measured render's kernel history (with
    each kernel's IR), to find the literal that made a kernel compile again."""
    history = []

    def __init__(self):
        self.previous = dr.flag(dr.JitFlag.KernelHistory)

    def start(self):
        dr.set_flag(dr.JitFlag.KernelHistory, True)
        dr.kernel_history()   # empties the history
        return self

    def stop(self):
        history = CompileMeter.history = dr.kernel_history()
        dr.set_flag(dr.JitFlag.KernelHistory, self.previous)
        compiled = [k for k in history if k.get("type") == dr.KernelType.JIT and not k.get("cache_hit")]
        return {"kernels_compiled": len(compiled),
                "compile_s": sum(k.get("codegen_time", 0.0) + k.get("backend_time", 0.0) for k in compiled) / 1000}


def count_nonfinite(counter, radiance, active):
    """Add to ``counter`` (a UInt32 of width 1) the lanes whose ``radiance`` is NaN or
    infinite: counted for the record, never hidden by zeroing."""
    width = dr.width(radiance)
    dr.scatter_add(counter, dr.ones(mi.UInt32, width), dr.zeros(mi.UInt32, width),
                   mi.Bool(active) & ~dr.all(dr.isfinite(radiance)))


def render_with_prepass(integrator, scene, sensor, seed, spp, develop, evaluate):
    """The checks, ``prepare`` + the camera pass; calls ``integrator.before_camera_pass()``
    and ``after_camera_pass()`` around it when the integrator has them."""
    sensor = sensor_of(scene, sensor)
    plugin = sys.modules[type(integrator).__module__].PLUGIN_NAME
    check_scene(integrator, scene, sensor, plugin)
    items = camera_pass_items(sensor, spp)
    if hasattr(integrator, "memory_items"):
        items += integrator.memory_items(scene, sensor)
    memory.check(items, integrator.memory_limit, plugin)
    meter = CompileMeter().start()
    with PathsCut() as cut:
        integrator.prepare(scene, sensor)
        if hasattr(integrator, "before_camera_pass"):
            integrator.before_camera_pass()
        start = time.perf_counter()
        image = camera_pass(integrator, scene, sensor, seed, spp, develop)
        if evaluate or develop:
            dr.eval(image)
        dr.sync_thread()
    record = integrator.record
    record["render_s"] = time.perf_counter() - start
    record["total_s"] = record["trace_s"] + record["build_s"] + record["render_s"]
    record.update(meter.stop())
    record["paths_cut"] = cut.count()
    if record["paths_cut"] and not getattr(integrator, "_warned_paths_cut", False):
        integrator._warned_paths_cut = True
        limit = getattr(integrator, "max_pieces", MAX_PIECES)
        change = "raise max_pieces, or " if hasattr(integrator, "max_pieces") else ""
        mi.Log(mi.LogLevel.Warn, f"{plugin}: {record['paths_cut']} paths were cut at the marcher's limit of {limit} "
                                 f"straight pieces (record['paths_cut']), their light lost; {change}raise the "
                                 "medium's ior_step (each ray-equation step is a piece)")
    if hasattr(integrator, "after_camera_pass"):
        integrator.after_camera_pass()
    return image


# Emitter properties that place or scale light: a NaN or infinity there is refused by name.
_EMITTER_KEYS = ("position", "to_world", "intensity.value", "radiance.value", "irradiance.value")


def check_scene(integrator, scene, sensor, plugin):
    """Refuse emitters placed or scaled by non-finite values, naming them, and a scene without
    emitters for a photon pass; warn (once per integrator and scene) when a scene without
    emitters is path traced, and when the camera is inside the medium but its sensor has no
    medium reference (its rays would start as in vacuum)."""
    if not scene.emitters() and hasattr(integrator, "photons"):
        raise ValueError(f"scene: has no emitter, and the photon pass of {plugin} needs at least one")
    for emitter in scene.emitters():
        params = mi.traverse(emitter)
        for key in params.keys():
            if key.endswith(_EMITTER_KEYS):
                value = params[key]
                values = np.array(value.matrix if isinstance(value, mi.Transform4f) else value, np.float64)
                if not np.all(np.isfinite(values)):
                    raise ValueError(f"{plugin}: emitter {emitter.id()!r}: {key} must be finite, got "
                                     f"{values.ravel().tolist()}")
    checked = integrator.__dict__.setdefault("_checked_scenes", set())
    if id(scene) in checked:
        return
    checked.add(id(scene))
    if not scene.emitters():
        mi.Log(mi.LogLevel.Warn, f"{plugin}: the scene has no emitter: the image is black")
    medium = scene_medium(scene)
    if medium is not None and sensor.get_medium() is None and _camera_inside(scene, sensor, medium):
        mi.Log(mi.LogLevel.Warn, f"{plugin}: the camera {sensor.id()!r} is inside the medium {medium.id()!r}, but "
                                 "its sensor has no medium reference: its rays start as in vacuum (the medium "
                                 "before the first surface is missed); add <ref name=\"medium\" "
                                 f"id=\"{medium.id()}\"/> to the sensor")


_PROBES = np.array([[1, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, 1], [0, 0, -1]], np.float32).T


def _camera_inside(scene, sensor, medium):
    """Whether most probe rays from the camera's position leave the medium at the surface
    they meet first (Mitsuba's convention: that surface's medium behind the ray is it)."""
    origin = np.array(sensor.world_transform().translation(), np.float32).reshape(3, 1)
    ray = mi.Ray3f(owned(mi.Point3f, np.repeat(origin, _PROBES.shape[1], axis=1)), owned(mi.Vector3f, _PROBES))
    si = scene.ray_intersect(ray)
    from_medium = si.is_valid() & (si.target_medium(-ray.d) == medium_pointer(medium))
    return int(np.count_nonzero(np.array(from_medium))) > _PROBES.shape[1] // 2


def camera_pass_size(sensor, spp):
    """(width, height, spp) of :func:`camera_pass`'s wavefront (the film's crop and its border)."""
    film = sensor.film()
    border = film.rfilter().border_size() if film.sample_border() else 0
    width, height = (int(v) + 2 * border for v in film.crop_size())
    return width, height, int(spp) if spp else sensor.sampler().sample_count()


def camera_pass_items(sensor, spp):
    """The camera pass's :mod:`nlvrl.memory` items; a ValueError naming the resolution and
    spp when the wavefront exceeds 2^32 samples (Dr.Jit's 32-bit sample index)."""
    width, height, spp = camera_pass_size(sensor, spp)
    if width * height * spp >= 2 ** 32:
        raise ValueError(f"resolution/spp: {width}×{height} pixels × {spp} samples exceed 2^32 camera samples "
                         "(one wavefront); reduce the resolution or spp")
    channels = 5 if mi.has_flag(sensor.film().flags(), mi.FilmFlags.Alpha) else 4   # RGB, alpha, weight
    return memory.film_items(width, height, spp, channels)


def camera_pass(integrator, scene, sensor, seed, spp, develop=True):
    """One wavefront of camera samples through ``integrator.sample``, splatted into
    ``sensor``'s film; the developed image (or an empty tensor, ``develop=False``,
    with the film holding the samples, as Mitsuba's ``render``)."""
    film = sensor.film()
    sampler = sensor.sampler().clone()
    if spp:
        sampler.set_sample_count(int(spp))
    spp = sampler.sample_count()
    sampler.set_samples_per_wavefront(spp)
    film.prepare(integrator.aov_names())
    border = film.rfilter().border_size() if film.sample_border() else 0
    width, height, _ = camera_pass_size(sensor, spp)
    wavefront = width * height * spp
    sampler.seed(opaque_count(mi.UInt32, seed & 0xFFFFFFFF) if isinstance(seed, int) else mi.UInt32(seed),
                 wavefront)

    # The pixel of each sample, from opaque sizes (they change between renders).
    index = dr.arange(mi.UInt32, wavefront) // opaque_count(mi.UInt32, spp)
    row_length = opaque_count(mi.UInt32, width)
    row = index // row_length
    pixel = mi.Vector2i(mi.Int32(index - row * row_length), mi.Int32(row))
    crop_offset = mi.Vector2i(opaque_count(mi.Int32, film.crop_offset()[0]),
                              opaque_count(mi.Int32, film.crop_offset()[1]))
    pixel += crop_offset - border
    position = mi.Vector2f(pixel) + sampler.next_2d()
    crop_size = mi.Vector2f(dr.opaque(mi.Float, float(film.crop_size()[0]), 1),
                            dr.opaque(mi.Float, float(film.crop_size()[1]), 1))
    film_position = (position - mi.Vector2f(crop_offset)) / crop_size

    aperture = sampler.next_2d() if sensor.needs_aperture_sample() else mi.Point2f(0.5)
    shutter = sensor.shutter_open()
    if sensor.shutter_open_time() > 0:
        shutter = shutter + sampler.next_1d() * sensor.shutter_open_time()
    wavelength_sample = sampler.next_1d() if mi.is_spectral else mi.Float(0.0)
    ray, ray_weight = sensor.sample_ray_differential(shutter, wavelength_sample, film_position, aperture)
    ray.scale_differential(dr.rsqrt(dr.opaque(mi.Float, float(spp), 1)))
    # Mitsuba's sensors write the film's size into their ray generation as literals: the
    # rays are made in a small kernel of their own, and the integrator's reads them as data.
    sampler.schedule_state()
    dr.eval(ray, ray_weight, pixel, position)

    radiance, valid, aovs = integrator.sample(scene, sampler, ray, sensor.get_medium(), mi.Bool(True))
    # The image block, too, writes its size into the splatting code: a kernel of its own.
    dr.eval(radiance, valid, aovs)

    block = film.create_block()
    block.set_coalesce(block.coalesce() and spp >= 4)
    value = radiance * ray_weight
    if mi.is_spectral:
        rgb = mi.spectrum_to_srgb(mi.unpolarized_spectrum(value), ray.wavelengths)
    elif mi.is_monochromatic:
        rgb = mi.Color3f(mi.unpolarized_spectrum(value)[0])
    else:
        rgb = mi.unpolarized_spectrum(value)
    alpha = [dr.select(valid, 1.0, 0.0)] if mi.has_flag(film.flags(), mi.FilmFlags.Alpha) else []
    splat_at = mi.Vector2f(pixel) if film.rfilter().is_box_filter() else position
    block.put(splat_at, [rgb[0], rgb[1], rgb[2], *alpha, mi.Float(1.0), *aovs])
    film.put_block(block)
    return film.develop() if develop else mi.TensorXf()
