"""Run an :class:`~nlvrl.experiments.config.Experiment`: render every point,
score it against a cached reference, append one row per point.

An output folder holds::

    config.json      the fully resolved experiment and its points (the folder's identity)
    results.jsonl    one JSON row per finished point, appended with flush + fsync
    runs.jsonl       one line per invocation (argv, versions, what was skipped or failed)
    references.json  per camera-ray model, the provenance of the reference rows are scored against
    reference/       the reference image(s): STEM.exr, STEM.png, STEM.json (provenance)
    renders/         STEM.exr and STEM.png of every point (STEM = Point.stem)
    charts/          written by nlvrl.experiments.charts
    summary.md       written by nlvrl.experiments.charts

A row is written only after its images, so a row means a finished point.
``--resume`` skips points whose key has a row scored against the current
reference; an interruption loses at most the point being rendered (a
half-written last line is cut off when the folder is opened again).

Rows are flat JSON objects; numbers an integrator did not report are
``null`` (NaN once read by :func:`load_rows`). Fields: ``key``, ``run_id``,
``finished_at``, the point's fields (``experiment``, ``scene``, ``method``,
``label``, ``series``, ``plugin``, ``camera_rays``, ``count_param``,
``count``, ``spp``, ``seed``, ``resolution``, ``integrator``,
``scene_overrides``, ``role``), metrics (``rmse``, ``relative_mse``,
``mean_relative_bias``, ``error_top1_share``), timings in seconds
(``trace_s``, ``build_s``, ``render_s`` and ``total_s`` as the integrator
reports them, ``wall_s`` measured around ``mi.render``, ``load_s`` for scene
and integrator set-up; ``total_s`` falls back to ``wall_s`` and
``total_source`` says which; with ``Experiment.warm_up`` the first point of
each series is rendered once untimed first, so no timing includes JIT
compilation), counts and memory (``map_bytes``,
``tree_bytes``, ``emissions``, ``photons``, ``vrls``, ``queries``,
``mean_cut_size``, ``mean_leaf_evaluations``), ``image_mean`` per
channel, ``reference`` (the reference point's key), ``exr``/``png`` (paths
relative to the folder) and ``record`` (the integrator's whole record).
"""
import collections
import dataclasses
import datetime
import json
import math
import os
import pathlib
import shutil
import signal
import sys
import threading
import time
import uuid
from typing import Mapping

import drjit as dr
import mitsuba as mi

from nlvrl.errors import one_line, root_cause
import numpy as np
from tqdm import tqdm

import nlvrl
from nlvrl import io, metrics, scenes
from nlvrl.experiments.config import canonical_json

CONFIG_FILE = "config.json"
RESULTS_FILE = "results.jsonl"
RUNS_FILE = "runs.jsonl"
REFERENCES_FILE = "references.json"
FORMAT_VERSION = 1

# What an integrator's ``record`` may hold; missing keys become null/NaN.
RECORD_FIELDS = ("trace_s", "build_s", "render_s", "total_s", "map_bytes", "tree_bytes", "emissions",
                 "photons", "vrls", "queries", "mean_cut_size", "mean_leaf_evaluations")
NUMERIC_FIELDS = RECORD_FIELDS + ("rmse", "relative_mse", "mean_relative_bias", "error_top1_share",
                                  "wall_s", "load_s")


class ExperimentError(RuntimeError):
    """A run that cannot go on; the message says why."""


class OutputFolderError(ExperimentError):
    """An output folder this run must not write into (a usage error)."""


class NoReferenceError(ExperimentError):
    """No reference candidate's integrator can be loaded."""


class UnknownNameError(ValueError):
    """A method or study name the experiment does not define (a usage error)."""


# ---------------------------------------------------------------- JSON rows

def json_ready(value):
    """``value`` with numpy/Dr.Jit scalars as Python numbers and NaN/Inf as None."""
    if isinstance(value, Mapping):
        return {str(k): json_ready(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [json_ready(v) for v in value]
    if isinstance(value, (bool, np.bool_)):
        return bool(value)
    if isinstance(value, (int, np.integer)):
        return int(value)
    if isinstance(value, (float, np.floating)):
        return float(value) if math.isfinite(value) else None
    if value is None or isinstance(value, str):
        return value
    try:
        number = float(value)  # Dr.Jit scalars, 0-d arrays
    except (TypeError, ValueError):
        return str(value)
    return number if math.isfinite(number) else None


def append_line(path, record):
    """Append one JSON line durably: a single write, then flush and fsync."""
    line = json.dumps(json_ready(record), sort_keys=True, allow_nan=False) + "\n"
    with open(path, "a", encoding="utf-8") as file:
        file.write(line)
        file.flush()
        os.fsync(file.fileno())


def repair_jsonl(path):
    """Cut off a half-written last line (an interrupted append). Returns True if it cut."""
    path = pathlib.Path(path)
    if not path.is_file():
        return False
    data = path.read_bytes()
    if not data or data.endswith(b"\n"):
        return False
    with open(path, "r+b") as file:
        file.truncate(data.rfind(b"\n") + 1)
        file.flush()
        os.fsync(file.fileno())
    return True


def read_jsonl(path):
    """All complete JSON lines of ``path`` ([] if missing); a torn last line is ignored."""
    path = pathlib.Path(path)
    if not path.is_file():
        return []
    text = path.read_text(encoding="utf-8")
    lines = text.split("\n")
    complete = lines[:-1]  # the text after the last newline is empty or torn
    rows = []
    for number, line in enumerate(complete, 1):
        if not line.strip():
            continue
        try:
            rows.append(json.loads(line))
        except json.JSONDecodeError as error:
            raise ExperimentError(f"{path}: line {number} is not JSON ({error}); fix or delete it") from None
    return rows


def load_rows(folder):
    """The rows of ``folder/results.jsonl`` with null numbers as NaN."""
    rows = read_jsonl(pathlib.Path(folder) / RESULTS_FILE)
    for row in rows:
        for name in NUMERIC_FIELDS:
            if row.get(name) is None:
                row[name] = math.nan
    return rows


def current_rows(folder, reference_keys=None):
    """The latest row of each point (by key); with ``reference_keys`` only rows
    scored against one of those references."""
    latest = {}
    for row in load_rows(folder):
        if reference_keys is None or row.get("reference") in reference_keys:
            latest[row["key"]] = row
    return list(latest.values())


# ---------------------------------------------------------- output folder

class OutputFolder:
    """An experiment's output folder, guarded by the identity in config.json.

    Opening refuses a folder that holds another configuration's results,
    unless ``overwrite`` (which deletes only the entries in ``owned``); it
    refuses a folder with this configuration's results unless ``resume`` or
    ``overwrite``.
    """

    OWNED = (CONFIG_FILE, RESULTS_FILE, RUNS_FILE, REFERENCES_FILE, "summary.md", "reference", "renders", "charts")

    def __init__(self, path, identity, *, resume=False, overwrite=False, owned=OWNED, reference_dir=None):
        self.path = pathlib.Path(path)
        self.reference_dir = pathlib.Path(reference_dir) if reference_dir else self.path / "reference"
        self.identity = json_ready(identity)
        if resume and overwrite:
            raise OutputFolderError("--resume and --overwrite exclude each other")
        config_path = self.path / CONFIG_FILE
        if overwrite:
            self._remove(owned)
        elif config_path.is_file() or (self.path / RESULTS_FILE).is_file():
            stored = self._stored_identity(config_path)
            if stored != self.identity["experiment"]:
                raise OutputFolderError(
                    f"{self.path} holds results of a different configuration ({self._differences(stored)}); "
                    "choose another --out, or pass --overwrite to delete them")
            if not resume and read_jsonl(self.path / RESULTS_FILE):
                raise OutputFolderError(
                    f"{self.path} already holds results of this configuration; pass --resume to "
                    "finish the missing points, or --overwrite to start again")
        self.path.mkdir(parents=True, exist_ok=True)
        repair_jsonl(self.path / RESULTS_FILE)
        repair_jsonl(self.path / RUNS_FILE)
        write_json_atomic(config_path, self.identity)

    def _stored_identity(self, config_path):
        if not config_path.is_file():
            return None
        try:
            return json.loads(config_path.read_text(encoding="utf-8")).get("experiment")
        except (json.JSONDecodeError, AttributeError):
            return None

    def _differences(self, stored):
        if not isinstance(stored, dict):
            return "no readable config.json"
        new = self.identity["experiment"]
        fields = sorted(k for k in set(stored) | set(new) if stored.get(k) != new.get(k))
        return "differs in: " + ", ".join(fields)

    def _remove(self, owned):
        for name in owned:
            entry = self.path / name
            if entry.is_dir() and not entry.is_symlink():
                shutil.rmtree(entry)
            elif entry.exists() or entry.is_symlink():
                entry.unlink()

    @property
    def results(self):
        return self.path / RESULTS_FILE

    def subfolder(self, name):
        folder = self.path / name
        folder.mkdir(parents=True, exist_ok=True)
        return folder

    def append_row(self, row):
        append_line(self.results, row)

    def append_run(self, record):
        append_line(self.path / RUNS_FILE, record)


def write_json_atomic(path, value):
    """Write JSON to ``path`` through a temporary file and a rename."""
    path = pathlib.Path(path)
    temporary = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    temporary.write_text(json.dumps(json_ready(value), indent=1, sort_keys=True, allow_nan=False) + "\n",
                         encoding="utf-8")
    os.replace(temporary, path)


# ------------------------------------------------------------- rendering

_plugin_status_cache = {}


def integrator_status(integrator):
    """None if ``mi.load_dict(integrator)`` works, else a one-line reason.

    A plugin that is not registered yet reads "nlvrl_vrl is not registered";
    one that refuses the properties gives Mitsuba's message.
    """
    text = canonical_json(integrator)
    if text not in _plugin_status_cache:
        try:
            mi.load_dict(dict(integrator))
            reason = None
        except Exception as error:  # Mitsuba raises RuntimeError; Python plugins anything
            message = one_line(error)
            if f'Plugin "{integrator["type"]}" not found' in str(error):
                reason = f"{integrator['type']} is not registered"
            else:
                reason = f"{integrator['type']} refused the properties: {message}"
        _plugin_status_cache[text] = reason
    return _plugin_status_cache[text]


class SceneCache:
    """Loaded scenes by (name, overrides, resolution); keeps the last ``size``."""

    def __init__(self, size=2):
        self.size = size
        self.scenes = collections.OrderedDict()

    def get(self, point):
        key = canonical_json([point.scene, point.scene_overrides, list(point.resolution)])
        if key not in self.scenes:
            scene_dict = scenes.build(point.scene, resolution=tuple(point.resolution), spp=1,
                                      **dict(point.scene_overrides))
            self.scenes[key] = mi.load_dict(scene_dict)
            while len(self.scenes) > self.size:
                self.scenes.popitem(last=False)
        self.scenes.move_to_end(key)
        return self.scenes[key]


@dataclasses.dataclass
class Render:
    """What rendering one point gave."""
    image: np.ndarray   # H×W×C float32
    wall_s: float       # around mi.render, synchronised
    load_s: float       # scene (when not cached) and integrator set-up
    record: dict        # the integrator's record (empty when it has none)


class Interrupt:
    """Ctrl-C during a sweep, as a request rather than an exception in the middle of a render.

    The first SIGINT asks the sweep to stop: the render under way is discarded
    (Mitsuba cancels a render that a SIGINT reaches, so its image may be
    incomplete) and :func:`render_point` raises KeyboardInterrupt once it
    returns, so that finished results stay and the caller writes its
    summary. A second SIGINT exits at once with status 130.

    ``mi.render`` leaves its own C-level SIGINT handler installed after it
    returns (measured with Mitsuba 3.9.1: Python's handler is still named by
    ``signal.getsignal``, yet a later SIGINT reaches Mitsuba's, which cancels
    the finished integrator and crashes the process), so :meth:`reinstall`
    puts this handler back after every render.
    """
    requested = False
    active = False

    def __enter__(self):
        Interrupt.requested = False
        Interrupt.active = threading.current_thread() is threading.main_thread()
        if Interrupt.active:
            self.previous = signal.signal(signal.SIGINT, self._handle)
        return self

    def __exit__(self, *exc):
        if Interrupt.active:
            signal.signal(signal.SIGINT, self.previous)
            Interrupt.active = False
        return False

    @staticmethod
    def reinstall():
        if Interrupt.active:
            signal.signal(signal.SIGINT, Interrupt._handle)

    @staticmethod
    def _handle(signum, frame):
        if Interrupt.requested:
            os._exit(130)
        Interrupt.requested = True
        print("interrupted: stopping after the current render (which is discarded); Ctrl-C again quits at once",
              file=sys.stderr, flush=True)


def render_point(point, scene_cache):
    """Render ``point``; the wall time covers ``mi.render`` up to finished kernels.

    Raises KeyboardInterrupt, before or after the render, once :class:`Interrupt`
    has a request: an interrupted render is never returned.
    """
    if Interrupt.requested:
        raise KeyboardInterrupt
    start = time.perf_counter()
    scene = scene_cache.get(point)
    integrator = mi.load_dict(dict(point.integrator))
    load_s = time.perf_counter() - start
    dr.sync_thread()
    start = time.perf_counter()
    try:
        image = mi.render(scene, integrator=integrator, spp=point.spp, seed=point.seed)
        dr.eval(image)
        dr.sync_thread()
    except Exception as error:
        # A Ctrl-C that Python saw inside the render arrives wrapped by drjit.custom.
        if isinstance(root_cause(error), KeyboardInterrupt):
            Interrupt.requested = True
            raise KeyboardInterrupt from error
        raise
    finally:
        Interrupt.reinstall()
    wall_s = time.perf_counter() - start
    if Interrupt.requested:
        raise KeyboardInterrupt
    record = getattr(integrator, "record", None)
    record = json_ready(dict(record)) if isinstance(record, Mapping) else {}
    return Render(image=io.as_image(image), wall_s=wall_s, load_s=load_s, record=record)


def _luminance(image):
    if image.shape[2] == 1:
        return image[:, :, 0].astype(np.float64)
    return image[:, :, :3].astype(np.float64) @ np.array([0.2126, 0.7152, 0.0722])


def error_top1_share(image, reference):
    """Share of the squared luminance error in the worst 1% of pixels.

    About 0.05–0.1 for Gaussian-like noise; near 1 when a few singular pixels
    (VRL singularities, lone photons) carry the error.
    """
    squared = np.sort((_luminance(image) - _luminance(reference)).ravel() ** 2)[::-1]
    total = squared.sum()
    if total == 0:
        return 0.0
    worst = max(1, int(math.ceil(0.01 * squared.size)))
    return float(squared[:worst].sum() / total)


def score(image, reference):
    """The error metrics of ``image`` against ``reference`` (None where undefined)."""
    result = {"rmse": metrics.rmse(image, reference), "relative_mse": metrics.relative_mse(image, reference),
              "error_top1_share": error_top1_share(image, reference)}
    try:
        result["mean_relative_bias"] = metrics.mean_relative_bias(image, reference)
    except ValueError:  # a black reference
        result["mean_relative_bias"] = None
    return result


def timing_fields(result):
    """Timings, counts and memory of a render (record values, NaN-free JSON)."""
    fields = {name: result.record.get(name) for name in RECORD_FIELDS}
    reported = fields["total_s"]
    fields["total_source"] = "record" if isinstance(reported, (int, float)) else "wall"
    if fields["total_source"] == "wall":
        fields["total_s"] = result.wall_s
    fields["wall_s"] = result.wall_s
    fields["load_s"] = result.load_s
    return fields


def point_fields(point):
    fields = point.to_dict()
    fields["series"] = point.series
    fields["plugin"] = point.plugin
    return fields


def now():
    return datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds")


def describe_reference(provenance):
    """One line: which reference, how it was made."""
    count = f", {provenance['count_param']}={provenance['count']}" if provenance.get("count") else ""
    noise = (f", its own noise {provenance['noise_rmse']:.3g} RMSE (two halves)"
             if provenance.get("noise_rmse") is not None else "")
    return (f"{provenance['label']} ({provenance['plugin']}{count}, {provenance['spp']} spp, seed "
            f"{provenance['seed']}, camera rays {provenance['camera_rays']}), rendered in "
            f"{provenance['wall_s']:.1f} s at {provenance['finished_at']}{noise}"
            + (f" — {provenance['note']}" if provenance.get("note") else ""))


def _reference_paths(folder, point):
    folder.reference_dir.mkdir(parents=True, exist_ok=True)
    stem = folder.reference_dir / point.stem
    return stem, pathlib.Path(f"{stem}.json"), pathlib.Path(f"{stem}.exr")


def cached_provenance(folder, point):
    """The provenance of ``point``'s cached reference, or None."""
    _, provenance_path, exr_path = _reference_paths(folder, point)
    if provenance_path.is_file() and exr_path.is_file():
        provenance = json.loads(provenance_path.read_text(encoding="utf-8"))
        if provenance.get("key") == point.key():
            return provenance
    return None


def ensure_reference(folder, point, note, scene_cache, log=print):
    """The reference image of ``point``: from ``folder/reference`` if cached
    there (same key), else rendered and cached with its provenance.

    Returns ``(image, provenance)``.
    """
    stem, provenance_path, exr_path = _reference_paths(folder, point)
    provenance = cached_provenance(folder, point)
    if provenance is not None:
        image, _ = io.read_exr(exr_path)
        log(f"reference (cached): {describe_reference(provenance)}")
        return image, provenance
    log(f"rendering the reference: {point.label}, {point.spp} spp, as two independent halves ...")
    halves = [render_point(half, scene_cache) for half in reference_halves(point)]
    image = (halves[0].image.astype(np.float64) + halves[1].image) / 2
    timing = timing_fields(halves[0])
    for key in ("wall_s", "total_s", "render_s", "trace_s", "build_s"):
        values = [h.record.get(key) if key != "wall_s" else h.wall_s for h in halves]
        if all(isinstance(v, (int, float)) for v in values):
            timing[key] = float(sum(values))
    provenance = {**point_fields(point), **timing, "record": halves[0].record, "note": note,
                  # Independent halves: E|h1 − h2|² is twice a half's error, four times their mean's.
                  "noise_rmse": metrics.rmse(halves[0].image, halves[1].image) / 2,
                  "finished_at": now(), "nlvrl": nlvrl.__version__, "mitsuba": mi.__version__,
                  "variant": mi.variant(), "exr": f"reference/{point.stem}.exr",
                  "png": f"reference/{point.stem}.png"}
    image = image.astype(np.float32)
    io.save_render(stem, image, json_ready(provenance))
    write_json_atomic(provenance_path, provenance)
    log(f"reference: {describe_reference(provenance)}")
    return image, provenance


def reference_halves(point):
    """Two renders whose mean is the reference: half the spp each, other render seeds, and for
    seeded integrators other pre-pass seeds (a VRL or photon set's own noise must be halved too)."""
    halves = []
    for k in (0, 1):
        integrator = dict(point.integrator)
        if "seed" in integrator:
            integrator["seed"] = int(integrator["seed"]) + k
        halves.append(dataclasses.replace(point, spp=max(point.spp // 2, 1), seed=point.seed + 7 * k,
                                          integrator=integrator))
    return halves


def record_references(folder, provenances):
    """Merge ``{camera rays: provenance}`` into ``references.json``: the
    references the folder's current rows are scored against."""
    path = folder.path / REFERENCES_FILE
    current = json.loads(path.read_text(encoding="utf-8")) if path.is_file() else {}
    current.update({mode: p for mode, p in provenances.items() if p is not None})
    write_json_atomic(path, current)


def load_references(folder):
    """``{camera rays: provenance}`` of the folder's current references ({} if none)."""
    path = pathlib.Path(folder) / REFERENCES_FILE
    return json.loads(path.read_text(encoding="utf-8")) if path.is_file() else {}


def choose_reference(experiment, camera_rays):
    """The first reference candidate whose integrator loads, as
    ``(candidate, point)``; ``(None, reasons)`` when none does."""
    reasons = []
    for candidate in experiment.references:
        point = experiment.reference_for(candidate, camera_rays)
        reason = integrator_status(point.integrator)
        if reason is None:
            return candidate, point
        reasons.append(f"{candidate.method.label}: {reason}")
    return None, reasons


# ----------------------------------------------------------------- the run

@dataclasses.dataclass
class RunReport:
    """What one invocation did."""
    folder: pathlib.Path
    rendered: list = dataclasses.field(default_factory=list)      # keys rendered now
    skipped_done: int = 0                                         # points already finished
    unavailable: dict = dataclasses.field(default_factory=dict)   # method name -> reason
    failed: dict = dataclasses.field(default_factory=dict)        # point key -> error
    references: dict = dataclasses.field(default_factory=dict)    # camera rays -> provenance

    @property
    def ok(self):
        """Nothing failed and at least one point is finished."""
        return not self.failed and bool(self.rendered or self.skipped_done)


def select_methods(experiment, names):
    """The method names to render: ``names`` (None: all of them); ValueError
    lists the known ones when one is unknown."""
    known = [m.name for m in experiment.methods]
    if names is None:
        return known
    unknown = [n for n in names if n not in known]
    if unknown:
        raise UnknownNameError(f"unknown method(s) {', '.join(unknown)} for {experiment.name}; "
                               f"known: {', '.join(known)}")
    return [n for n in known if n in names]


def identity_of(experiment, preset):
    """config.json: the experiment (identity) plus its points (for readers)."""
    return {"format": FORMAT_VERSION, "preset": preset, "experiment": experiment.to_dict(),
            "points": [point.to_dict() for point in experiment.points()]}


def run_experiment(experiment, out, *, preset="default", resume=False, overwrite=False, methods=None,
                   argv=(), progress=True, log=None, reference_dir=None):
    """Render every missing point of ``experiment`` into ``out``.

    Parameters
    ----------
    experiment : Experiment
    out : path
        The output folder (see the module docstring).
    preset : str
        Name of the preset, recorded in config.json.
    resume, overwrite : bool
        See :class:`OutputFolder`.
    methods : list of str, optional
        Render only these methods (the folder's identity stays the whole experiment).
    argv : sequence of str
        Recorded in runs.jsonl.
    progress : bool
        Show a tqdm progress bar.
    log : callable, optional
        Where messages go (default: tqdm.write to stderr).
    reference_dir : path, optional
        Where references are cached (default ``out/reference``); folders
        whose experiments share a reference can share it.

    Returns a :class:`RunReport`. Raises :class:`OutputFolderError` for a
    folder it must not write into, :class:`NoReferenceError` when no
    reference can be made, :class:`UnknownNameError` for unknown methods,
    KeyboardInterrupt after a Ctrl-C (:class:`Interrupt`: the rows finished
    so far are kept).
    """
    with Interrupt():
        return _run_experiment(experiment, out, preset, resume, overwrite, methods, argv, progress, log,
                               reference_dir)


def _run_experiment(experiment, out, preset, resume, overwrite, methods, argv, progress, log, reference_dir):
    log = log or (lambda message: tqdm.write(message, file=sys.stderr))
    wanted = select_methods(experiment, methods)
    folder = OutputFolder(out, identity_of(experiment, preset), resume=resume, overwrite=overwrite,
                          reference_dir=reference_dir)
    report = RunReport(folder=folder.path)
    run_id = uuid.uuid4().hex[:12]
    started = now()
    points = [p for p in experiment.points() if p.method in wanted]

    # Which methods can run now (plugins register as they are written).
    runnable = []
    for point in points:
        reason = report.unavailable.get(point.method) or integrator_status(point.integrator)
        if reason is None:
            runnable.append(point)
        else:
            report.unavailable.setdefault(point.method, reason)
    for name, reason in report.unavailable.items():
        log(f"{experiment.name}: skipping {name}: {reason}")

    # One reference per camera-ray model in use; rows scored against another are stale.
    references = {}
    for mode in sorted({p.camera_rays for p in runnable}):
        candidate, ref = choose_reference(experiment, mode)
        if candidate is None:
            raise NoReferenceError(f"{experiment.name}: no reference for {mode} camera rays can be made "
                                   f"({'; '.join(ref)}); nothing rendered")
        references[mode] = (candidate, ref)
    done = {row["key"] for row in read_jsonl(folder.results)
            if row.get("camera_rays") in references
            and row.get("reference") == references[row["camera_rays"]][1].key()}
    todo = [p for p in runnable if p.key() not in done]
    report.skipped_done = len(runnable) - len(todo)
    if report.skipped_done:
        log(f"{experiment.name}: {report.skipped_done} point(s) already done, {len(todo)} to render")
    scene_cache = SceneCache()
    images = {}
    for mode, (candidate, ref) in references.items():
        if any(p.camera_rays == mode for p in todo):
            images[mode], report.references[mode] = ensure_reference(folder, ref, candidate.note,
                                                                     scene_cache, log)
        else:
            report.references[mode] = cached_provenance(folder, ref)
    record_references(folder, report.references)

    renders = folder.subfolder("renders")
    bar = tqdm(todo, desc=experiment.name, unit="render", disable=not progress, file=sys.stderr,
               dynamic_ncols=True)
    try:
        warmed = set()
        for point in bar:
            bar.set_postfix_str(f"{point.series} n={point.count} spp={point.spp}", refresh=True)
            try:
                if experiment.warm_up and point.series not in warmed:
                    # Untimed: the series' kernels are compiled (or loaded from the cache) here.
                    render_point(point, scene_cache)
                    warmed.add(point.series)
                result = render_point(point, scene_cache)
                scores = score(result.image, images[point.camera_rays])
            except Exception as error:  # a broken integrator must not stop the sweep
                report.failed[point.key()] = f"{point.series} n={point.count} spp={point.spp}: {one_line(error)}"
                log(f"{experiment.name}: FAILED {report.failed[point.key()]}")
                continue
            row = {**point_fields(point), **scores, **timing_fields(result), "run_id": run_id,
                   "finished_at": now(), "reference": references[point.camera_rays][1].key(),
                   "warm_up": experiment.warm_up,
                   "image_mean": result.image.mean(axis=(0, 1), dtype=np.float64).tolist(),
                   "exr": f"renders/{point.stem}.exr", "png": f"renders/{point.stem}.png",
                   "record": result.record}
            io.save_render(renders / point.stem, result.image, json_ready(row))
            folder.append_row(row)
            report.rendered.append(point.key())
    finally:
        bar.close()
        folder.append_run({"run_id": run_id, "started_at": started, "finished_at": now(), "argv": list(argv),
                           "preset": preset, "methods": wanted, "rendered": len(report.rendered),
                           "already_done": report.skipped_done, "unavailable": report.unavailable,
                           "failed": report.failed, "nlvrl": nlvrl.__version__, "mitsuba": mi.__version__,
                           "drjit": dr.__version__, "variant": mi.variant()})
    return report
