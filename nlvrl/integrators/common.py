"""What nlvrl's integrators (``nlvrl_volpath``, ``nlvrl_vpm``, ``nlvrl_vrl``) share.

:func:`render_with_prepass` is their ``render``: ``integrator.prepare(scene, sensor)``
(photon tracing, maps, trees), then Mitsuba's camera pass, timed into
``integrator.record`` next to the pre-pass's ``trace_s`` and ``build_s``.

Mitsuba's ``SamplingIntegrator.render``, handed a sensor index or a sensor
object, calls ``render`` again through the virtual table, which lands in the
integrator's override: a flag lets that inner call through to the camera pass, so the pre-pass runs (and is
timed) once. A shared base class would not remove the flag
(``tests/test_prepass.py``, ``docs/design.md`` §9).
"""
import time

import drjit as dr
import mitsuba as mi


def render_with_prepass(integrator, scene, sensor, seed, spp, develop, evaluate):
    """``prepare`` + the camera pass; calls ``integrator.before_camera_pass()``
    and ``after_camera_pass()`` around it when the integrator has them."""
    if getattr(integrator, "_in_render", False):
        return mi.SamplingIntegrator.render(integrator, scene, sensor, seed, spp, develop, evaluate)
    integrator._in_render = True
    try:
        integrator.prepare(scene, sensor)
        if hasattr(integrator, "before_camera_pass"):
            integrator.before_camera_pass()
        start = time.perf_counter()
        image = mi.SamplingIntegrator.render(integrator, scene, sensor, seed, spp, develop, evaluate)
        dr.eval(image)
        dr.sync_thread()
        record = integrator.record
        record["render_s"] = time.perf_counter() - start
        record["total_s"] = record["trace_s"] + record["build_s"] + record["render_s"]
        if hasattr(integrator, "after_camera_pass"):
            integrator.after_camera_pass()
        return image
    finally:
        integrator._in_render = False
