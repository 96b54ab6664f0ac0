"""Benchmark harness: ``python -m nlvrl.bench NAME`` (or ``all``).

Every figure is printed as one JSON line with its baseline measured in the
same run and their ratio, so noisy machines still give comparable numbers.
Benchmarks live in the modules of this package; each registers functions with
:func:`benchmark` that yield :class:`Figure` records. Timings are medians over
repeats after a warm-up call; the warm-up (kernel compilation) is reported
apart as ``compile_s``.
"""
import dataclasses
import gc
import importlib
import math
import pkgutil
import statistics
import time

import drjit as dr
import mitsuba as mi

from nlvrl import scenes

BENCHMARKS = {}


@dataclasses.dataclass(frozen=True)
class Figure:
    """One measured figure and the baseline it is compared with.

    ``baseline_value`` is measured in the same run where possible; when the
    baseline is a published number (docs/design.md, the thesis), ``baseline`` says so.
    """
    name: str
    value: float
    unit: str
    baseline: str
    baseline_value: float
    extra: dict = dataclasses.field(default_factory=dict)

    @property
    def ratio(self):
        """value / baseline_value, or None (JSON null) without a baseline value."""
        return self.value / self.baseline_value if self.baseline_value else None

    def as_dict(self):
        return _finite_or_null({"name": self.name, "value": self.value, "unit": self.unit,
                                "baseline": self.baseline, "baseline_value": self.baseline_value,
                                "ratio": self.ratio, **self.extra})


def _finite_or_null(value):
    """``value`` with every NaN or infinite float replaced by None: JSON has no NaN."""
    if isinstance(value, dict):
        return {key: _finite_or_null(item) for key, item in value.items()}
    if isinstance(value, (list, tuple)):
        return [_finite_or_null(item) for item in value]
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


@dataclasses.dataclass(frozen=True)
class Timing:
    median_s: float
    compile_s: float
    samples_s: tuple


def time_call(fn, repeats=5, warmup=1):
    """Median wall time of ``fn()`` over ``repeats`` calls after ``warmup`` calls.

    ``fn`` must evaluate what it computes (``dr.eval``); the harness waits for
    the device after each call. ``compile_s`` is the first call's excess over
    the median: kernel compilation and caching.
    """
    first = None
    for _ in range(warmup):
        start = time.perf_counter()
        fn()
        dr.sync_thread()
        first = time.perf_counter() - start if first is None else first
    samples = []
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        dr.sync_thread()
        samples.append(time.perf_counter() - start)
    median = statistics.median(samples)
    return Timing(median, max(0.0, (first or median) - median), tuple(samples))


def time_call_with_cpu(fn, repeats=5, warmup=1):
    """:func:`time_call` and the median CPU seconds of the timed calls (all
    threads of this process): on a shared machine CPU time is the steadier one."""
    cpu = []

    def call():
        start = time.process_time()
        fn()
        dr.sync_thread()  # Dr.Jit kernels run asynchronously: count them in
        cpu.append(time.process_time() - start)

    return time_call(call, repeats, warmup), statistics.median(cpu[warmup:])


def timed_laser_render(props, resolution, seed=0):
    """(wall seconds, record) of one render of the laser tank at ``resolution``² by the
    integrator ``props``, from ``mi.render`` to finished kernels. The previous scene is
    freed first: a scene alive while the next loads makes its kernels compile anew
    (docs/design.md §12)."""
    gc.collect()
    scene = mi.load_dict(scenes.laser(resolution=(resolution, resolution)))
    integrator = mi.load_dict(props)
    start = time.perf_counter()
    image = mi.render(scene, integrator=integrator, spp=1, seed=seed)
    dr.eval(image)
    dr.sync_thread()
    return time.perf_counter() - start, integrator.record


def benchmark(name):
    """Register a generator function yielding :class:`Figure` under ``name``."""
    def decorate(fn):
        if name in BENCHMARKS:
            raise ValueError(f"benchmark {name!r} registered twice")
        BENCHMARKS[name] = fn
        return fn
    return decorate


def load_all():
    """Import every benchmark module of this package (they register themselves)."""
    for info in pkgutil.iter_modules(__path__):
        if not info.name.startswith("_"):
            importlib.import_module(f"{__name__}.{info.name}")
    return BENCHMARKS
