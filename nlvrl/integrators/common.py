"""What nlvrl's integrators (``nlvrl_volpath``, ``nlvrl_vpm``, ``nlvrl_vrl``) share.

:func:`render_with_prepass` is their ``render``: ``integrator.prepare(scene, sensor)``
(photon tracing, maps, trees), then the camera pass, timed into
``integrator.record`` next to the pre-pass's ``trace_s`` and ``build_s``, with
the kernels the render compiled (:class:`CompileMeter`).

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
import time

import drjit as dr
import mitsuba as mi

from nlvrl._device import opaque_count
from nlvrl.integrators.camera_path import sensor_of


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


def render_with_prepass(integrator, scene, sensor, seed, spp, develop, evaluate):
    """``prepare`` + the camera pass; calls ``integrator.before_camera_pass()``
    and ``after_camera_pass()`` around it when the integrator has them."""
    sensor = sensor_of(scene, sensor)
    meter = CompileMeter().start()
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
    if hasattr(integrator, "after_camera_pass"):
        integrator.after_camera_pass()
    return image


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
    width, height = (int(v) + 2 * border for v in film.crop_size())
    wavefront = width * height * spp
    if wavefront >= 2 ** 32:
        raise ValueError(f"spp: {width}×{height} pixels × {spp} samples exceed 2^32 camera samples")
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
