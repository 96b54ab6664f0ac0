"""Run a sweep: render every point, score it against a cached reference, append one row per point.

- :func:`run_experiment` runs an :class:`~nlvrl.experiments.config.Experiment`;
- :func:`run_sweep` is the one run loop under it (and under the stability
  studies): a :class:`Sweep` lists the points, the reference of each group of
  points and, optionally, a hook that adds fields to every row.

What the loop writes, and the row fields, are described in
:mod:`nlvrl.experiments.store`. ``--resume`` skips points whose key has a
row scored against the current reference and whose files are whole; it
renders again a point whose files are missing or damaged, rebuilds a damaged
reference and scores again, from their own EXRs, the rows scored against
another reference file (each named in the log and in runs.jsonl). An
interruption (Ctrl-C or SIGTERM, :class:`Interrupt`) loses at most the point
being rendered; the run's line in runs.jsonl is written all the same. A
method whose plugin Mitsuba does not know (an experiment file written for a
build with more plugins) is skipped and named in runs.jsonl and the summary.
"""
import collections
import dataclasses
import datetime
import operator
import os
import pathlib
import platform
import shutil
import signal
import subprocess
import sys
import threading
import time
import uuid
from typing import Callable, Mapping, Optional

import drjit as dr
import mitsuba as mi
import numpy as np
from tqdm import tqdm

import nlvrl
from nlvrl import io, metrics, scenes
from nlvrl.errors import one_line, root_cause
from nlvrl.experiments import store
from nlvrl.experiments.config import canonical_json


class NoReferenceError(store.ExperimentError):
    """No reference candidate's integrator can be loaded."""


class UnknownNameError(ValueError):
    """A method or study name the experiment does not define (a usage error)."""


def missing_plugin(plugin):
    """Why Mitsuba cannot make the plugin called ``plugin``, or None when it knows it."""
    try:
        mi.load_dict({"type": plugin})
    except Exception as error:  # Mitsuba raises RuntimeError; Python plugins anything
        if f'Plugin "{plugin}" not found' in str(error):
            return f"{plugin} is not registered"
    return None


# ------------------------------------------------------------- rendering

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
    """Ctrl-C or SIGTERM during a sweep, as a request rather than an exception in the middle of a render.

    The first SIGINT or SIGTERM asks the sweep to stop: the render under way
    is discarded (Mitsuba cancels a render that a SIGINT reaches, so its
    image may be incomplete; if Mitsuba's handler took the signal, only the
    integrator's ``should_stop()`` tells) and :func:`render_point` raises
    KeyboardInterrupt once it returns, so that finished results stay and the
    caller writes the run's line and its summary. ``signal_name`` says which
    signal asked. A second signal exits at once with status 130.

    ``mi.render`` leaves its own C-level SIGINT handler installed after it
    returns (measured with Mitsuba 3.9.1: Python's handler is still named by
    ``signal.getsignal``, yet a later SIGINT reaches Mitsuba's, which cancels
    the finished integrator and crashes the process), so :meth:`reinstall`
    puts this handler back after every render.
    """
    SIGNALS = (signal.SIGINT, signal.SIGTERM)
    requested = False
    active = False
    signal_name = None

    def __enter__(self):
        Interrupt.requested = False
        Interrupt.signal_name = None
        Interrupt.active = threading.current_thread() is threading.main_thread()
        if Interrupt.active:
            self.previous = {number: signal.signal(number, self._handle) for number in self.SIGNALS}
        return self

    def __exit__(self, *exc):
        if Interrupt.active:
            for number, handler in self.previous.items():
                signal.signal(number, handler)
            Interrupt.active = False
        return False

    @staticmethod
    def reinstall():
        if Interrupt.active:
            for number in Interrupt.SIGNALS:
                signal.signal(number, Interrupt._handle)

    @staticmethod
    def request(name):
        """Record a stop request by ``name`` (a signal's), unless one is already recorded."""
        Interrupt.requested = True
        Interrupt.signal_name = Interrupt.signal_name or name

    @staticmethod
    def _handle(signum, frame):
        if Interrupt.requested:
            os._exit(130)
        name = signal.Signals(signum).name
        Interrupt.request(name)
        again = "Ctrl-C" if signum == signal.SIGINT else name
        print(f"interrupted ({name}): stopping after the current render (which is discarded); "
              f"{again} again quits at once", file=sys.stderr, flush=True)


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
            Interrupt.request("SIGINT")
            raise KeyboardInterrupt from error
        raise
    finally:
        Interrupt.reinstall()
    wall_s = time.perf_counter() - start
    # A SIGINT that reached Mitsuba's own handler during the render cancelled it (its
    # image may be incomplete) without Python seeing it: the integrator says so.
    if integrator.should_stop():
        Interrupt.request("SIGINT")
    if Interrupt.requested:
        raise KeyboardInterrupt
    record = getattr(integrator, "record", None)
    record = store.json_ready(dict(record)) if isinstance(record, Mapping) else {}
    return Render(image=io.as_image(image), wall_s=wall_s, load_s=load_s, record=record)


# --------------------------------------------------------------- scoring

def score(image, reference):
    """The error metrics of ``image`` against ``reference`` (None where undefined)."""
    result = {"rmse": metrics.rmse(image, reference), "relative_mse": metrics.relative_mse(image, reference),
              "error_top1_share": metrics.error_top1_share(image, reference)}
    try:
        result["mean_relative_bias"] = metrics.mean_relative_bias(image, reference)
    except ValueError:  # a black reference
        result["mean_relative_bias"] = None
    return result


def timing_fields(result):
    """Timings, counts and memory of a render (record values, NaN-free JSON)."""
    fields = {name: result.record.get(name) for name in store.RECORD_FIELDS}
    reported = fields["total_s"]
    fields["total_source"] = "record" if isinstance(reported, (int, float)) else "wall"
    if fields["total_source"] == "wall":
        fields["total_s"] = result.wall_s
    fields["wall_s"] = result.wall_s
    fields["load_s"] = result.load_s
    return fields


def now():
    return datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds")


# ------------------------------------------------------------ references

#: Regions per side whose per-part means a reference's provenance keeps (:func:`region_means`).
REGION_GRID = 4


@dataclasses.dataclass(frozen=True)
class ReferenceJob:
    """How the reference of one group of points is made."""
    point: object       # the reference Point (its count, spp, seeds)
    note: str = ""      # why this reference (summary.md)
    parts: int = 2      # independent renders whose mean it is (config.Reference.parts)


def ensure_reference(directory, job, scene_cache, log=print, need_image=True, use_shipped=True, progress=True,
                     built_by=None):
    """The reference image of ``job.point`` in the folder ``directory``.

    In order: the reference already there (same key, its files whole:
    :func:`~nlvrl.experiments.store.reference_in`); when ``use_shipped``, a copy
    of the one in :data:`~nlvrl.experiments.store.SHIPPED_REFERENCES` with the
    same key and as many parts; else rendered as
    ``job.parts`` independent renders (:func:`reference_parts`, a tqdm bar over
    them), each kept in ``STEM.parts/`` as it finishes so that an interrupted
    reference resumes from its finished parts, and cached with its provenance
    (its files' sizes and checksums, its own noise from the parts' spread, and
    ``built_by`` when given). A damaged reference is rendered again, saying why.

    Returns ``(image, provenance)``; ``image`` is None when ``need_image`` is
    false and the reference was there and whole (it is not read then).
    """
    point = job.point
    directory = pathlib.Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    stem = directory / point.stem
    provenance, problem = store.reference_in(directory, point)
    if provenance is not None:
        image = io.read_exr(f"{stem}.exr")[0] if need_image else None
        log(f"reference (cached): {store.describe_reference(provenance)}")
        return image, provenance
    shipped = store.SHIPPED_REFERENCES
    if use_shipped and (store.reference_in(shipped, point)[0] or {}).get("parts") == job.parts:
        for source in store.reference_paths(shipped, point).values():
            shutil.copyfile(source, directory / source.name)
        provenance = store.reference_in(directory, point)[0]
        log(f"reference: {store.describe_reference(provenance)}")
        return (io.read_exr(f"{stem}.exr")[0] if need_image else None), provenance
    if problem:
        log(f"the reference {point.label} ({stem.name}) is damaged: {problem}; rendering it again")
    log(f"rendering the reference: {point.label}, {point.camera_rays} camera rays, {job.parts} independent "
        f"renders{f' of {point.count:,} {point.count_param}' if point.count else ''} ...")
    parts = render_reference_parts(stem, job, scene_cache, log, progress)
    stack = np.stack([part.image.astype(np.float64) for part in parts])
    image = stack.mean(axis=0)
    timing = timing_fields(parts[0])
    for key in ("wall_s", "total_s", "render_s", "trace_s", "build_s"):
        values = [part.wall_s if key == "wall_s" else part.record.get(key) for part in parts]
        if all(isinstance(v, (int, float)) for v in values):
            timing[key] = float(sum(values))
    emissions = [part.record.get("emissions") for part in parts]
    provenance = {**store.point_fields(point), **timing, "record": parts[0].record, "note": job.note,
                  "parts": len(parts), "part_seeds": [part.seed for part in parts],
                  "part_integrator_seeds": [part.integrator_seed for part in parts],
                  # Independent estimates of the image mean: the bias check's standard error.
                  "part_means": [float(part.image.mean(dtype=np.float64)) for part in parts],
                  # Per part, the means of REGION_GRID² regions: a rebuild is checked against them.
                  "part_region_means": [region_means(part.image).tolist() for part in parts],
                  "total_emissions": int(sum(emissions)) if all(isinstance(e, int) for e in emissions) else None,
                  # The mean of K independent parts: per value, the parts' variance / K.
                  "noise_rmse": float(np.sqrt(np.mean(stack.var(axis=0, ddof=1) / len(parts)))),
                  "finished_at": now(), "nlvrl": nlvrl.__version__, "mitsuba": mi.__version__,
                  "variant": mi.variant(), "exr": f"reference/{point.stem}.exr",
                  "png": f"reference/{point.stem}.png"}
    if built_by is not None:
        provenance["built_by"] = built_by
        provenance["shipped"] = True
    if problem:
        provenance["rebuilt_because"] = problem
    image = image.astype(np.float32)
    paths = io.save_render(stem, image, store.json_ready(provenance))
    provenance.update(store.file_fields(dict(zip(store.IMAGE_FILES, paths))))
    store.write_json_atomic(f"{stem}.json", provenance)
    shutil.rmtree(f"{stem}.parts", ignore_errors=True)
    log(f"reference: {store.describe_reference(provenance)}")
    return image, provenance


@dataclasses.dataclass
class Part:
    """One finished part of a reference."""
    image: np.ndarray
    wall_s: float
    load_s: float
    record: dict
    seed: int
    integrator_seed: Optional[int]


def render_reference_parts(stem, job, scene_cache, log, progress):
    """The parts of ``job``'s reference (:func:`reference_parts`), each rendered or, when
    ``STEM.parts/K.exr`` holds it (same point key), read back."""
    folder = pathlib.Path(f"{stem}.parts")
    folder.mkdir(parents=True, exist_ok=True)
    points = reference_parts(job.point, job.parts)
    finished = []
    bar = tqdm(points, desc=f"reference ({job.point.camera_rays})", unit="part", disable=not progress,
               file=sys.stderr, dynamic_ncols=True)
    try:
        for k, part in enumerate(bar):
            path = folder / f"{k}.exr"
            image, metadata = None, {}
            if path.is_file():
                try:
                    image, metadata = io.read_exr(path)
                except (OSError, ValueError) as error:
                    log(f"{path}: unreadable ({error}); rendering that part again")
                if metadata.get("key") != part.key():
                    image = None
            if image is None:
                result = render_point(part, scene_cache)
                image = result.image
                metadata = {"key": part.key(), "wall_s": result.wall_s, "load_s": result.load_s,
                            "record": result.record}
                io.write_exr(path, image, store.json_ready(metadata))
            finished.append(Part(image=image, wall_s=metadata["wall_s"], load_s=metadata.get("load_s", 0.0),
                                 record=metadata["record"], seed=part.seed,
                                 integrator_seed=part.integrator.get("seed")))
    finally:
        bar.close()
    return finished


def region_means(image, grid=None):
    """``grid`` × ``grid`` (default :data:`REGION_GRID`) means of ``image`` (H×W×C) over regions
    of about equal size, pixels and channels alike."""
    grid = grid or REGION_GRID
    return np.array([[block.mean(dtype=np.float64) for block in np.array_split(band, grid, axis=1)]
                     for band in np.array_split(np.asarray(image), grid, axis=0)])


def reference_parts(point, parts=2):
    """``parts`` renders whose mean is the reference: ``point``'s spp divided among them (at least
    1 each), other render seeds, and for seeded integrators other pre-pass seeds (a VRL or photon
    set's own noise must fall too); each keeps the full count."""
    renders = []
    for k in range(parts):
        integrator = dict(point.integrator)
        if "seed" in integrator:
            integrator["seed"] = int(integrator["seed"]) + k
        renders.append(dataclasses.replace(point, spp=max(point.spp // parts, 1), seed=point.seed + 7 * k,
                                           integrator=integrator))
    return renders


def choose_reference(experiment, camera_rays):
    """The first reference candidate that serves ``camera_rays`` and whose plugin Mitsuba knows, as
    ``(candidate, job)`` (a :class:`ReferenceJob`); ``(None, reasons)`` when none does."""
    reasons = []
    for candidate in experiment.references:
        if camera_rays not in candidate.camera_rays:
            continue
        reason = missing_plugin(candidate.method.plugin)
        if reason is None:
            return candidate, ReferenceJob(experiment.reference_for(candidate, camera_rays), candidate.note,
                                           candidate.parts)
        reasons.append(f"{candidate.method.label}: {reason}")
    return None, reasons or [f"no candidate serves {camera_rays} camera rays"]


# ----------------------------------------------------------------- the run

@dataclasses.dataclass(frozen=True)
class Sweep:
    """What one run renders into its output folder.

    Points fall into groups, each scored against the reference of its group:
    an experiment's groups are its camera-ray models; the TIR study's, its
    scenes. ``extra_fields(point, scene)``, when given, returns more fields
    for the point's row; it runs after the point is rendered and scored, on
    the scene it was rendered in.
    """
    name: str
    identity: Mapping                   # config.json
    points: tuple                       # the points to render, in order
    references: Mapping                 # group -> ReferenceJob (its point, the note on it, its parts)
    group: Callable                     # Point -> its group
    warm_up: bool = False               # render each series' first point once untimed first
    methods: tuple = ()                 # method names, for runs.jsonl
    unavailable: Mapping = dataclasses.field(default_factory=dict)   # method name -> why it is skipped
    extra_fields: Optional[Callable] = None


@dataclasses.dataclass
class RunReport:
    """What one invocation did."""
    folder: pathlib.Path
    rendered: list = dataclasses.field(default_factory=list)      # keys rendered now
    skipped_done: int = 0                                         # points already finished
    unavailable: dict = dataclasses.field(default_factory=dict)   # method name -> reason
    failed: dict = dataclasses.field(default_factory=dict)        # point key -> error
    references: dict = dataclasses.field(default_factory=dict)    # group -> provenance
    damaged: dict = dataclasses.field(default_factory=dict)       # point key -> why its files were rendered again
    rescored: list = dataclasses.field(default_factory=list)      # keys scored again against a rebuilt reference
    rebuilt_references: dict = dataclasses.field(default_factory=dict)  # group -> why its reference was rebuilt
    dropped_lines: list = dataclasses.field(default_factory=list)  # (file, line number, why) dropped on opening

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


def experiment_sweep(experiment, preset, methods=None, log=print):
    """The :class:`Sweep` of ``experiment``'s ``methods`` (None: all) whose plugins Mitsuba knows.

    Raises :class:`UnknownNameError` for unknown method names and
    :class:`NoReferenceError` when a camera-ray model in use has no reference
    that can be made.
    """
    wanted = select_methods(experiment, methods)
    unavailable = {}
    for method in experiment.methods:
        reason = missing_plugin(method.plugin) if method.name in wanted else None
        if reason is not None:
            unavailable[method.name] = reason
            log(f"{experiment.name}: skipping {method.name}: {reason}")
    points = [p for p in experiment.points() if p.method in wanted and p.method not in unavailable]
    references = {}
    for mode in sorted({p.camera_rays for p in points}):
        candidate, reference = choose_reference(experiment, mode)
        if candidate is None:
            raise NoReferenceError(f"{experiment.name}: no reference for {mode} camera rays can be made "
                                   f"({'; '.join(reference)}); nothing rendered")
        references[mode] = reference
    return Sweep(name=experiment.name, identity=store.identity_of(experiment, preset), points=tuple(points),
                 references=references, group=operator.attrgetter("camera_rays"), warm_up=experiment.warm_up,
                 methods=tuple(wanted), unavailable=unavailable)


def run_experiment(experiment, out, *, preset="default", resume=False, overwrite=False, rebuild_config=False,
                   methods=None, argv=(), progress=True, log=None, reference_dir=None):
    """Render every missing point of ``experiment`` into ``out``.

    Parameters
    ----------
    experiment : Experiment
    out : path
        The output folder (see :mod:`nlvrl.experiments.store`).
    preset : str
        Name of the preset, recorded in config.json.
    resume, overwrite, rebuild_config : bool
        See :class:`~nlvrl.experiments.store.OutputFolder`; ``rebuild_config``
        resumes after rewriting config.json.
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

    Returns a :class:`RunReport`. Raises
    :class:`~nlvrl.experiments.store.OutputFolderError` for a folder it must
    not write into (:class:`~nlvrl.experiments.store.FolderInUseError` while
    another run holds it), :class:`NoReferenceError` when no reference can be
    made, :class:`UnknownNameError` for unknown methods, KeyboardInterrupt
    after a Ctrl-C or SIGTERM (:class:`Interrupt`: the rows finished so far
    are kept, the run's line is written).
    """
    log = log or _log_to_stderr
    return run_sweep(experiment_sweep(experiment, preset, methods, log), out, preset=preset, resume=resume,
                     overwrite=overwrite, rebuild_config=rebuild_config, argv=argv, progress=progress, log=log,
                     reference_dir=reference_dir)


def rebuild_references(experiment, preset, *, argv=(), progress=True, log=None, directory=None):
    """Render ``experiment``'s references, one per camera-ray model its points use, into
    ``directory`` (default :data:`~nlvrl.experiments.store.SHIPPED_REFERENCES`, the copies that
    ship with the package), each with ``built_by`` in its provenance: the command, the preset,
    the commit and the files changed since, the machine. References there of the same experiment
    and preset under other keys (an older configuration) are removed. A reference interrupted by
    Ctrl-C keeps its finished parts (``STEM.parts/``), which the next rebuild uses.

    Returns ``{camera rays: provenance}``.
    """
    log = log or _log_to_stderr
    directory = pathlib.Path(directory or store.SHIPPED_REFERENCES)
    jobs = experiment_sweep(experiment, preset, None, log).references
    current = {job.point.stem for job in jobs.values()}
    for stem in store.shipped_references(experiment.name, preset, directory):
        if stem not in current:
            log(f"removing the reference {stem}, made for another configuration of {experiment.name} ({preset})")
            for suffix in (*store.IMAGE_FILES, "json"):
                (directory / f"{stem}.{suffix}").unlink(missing_ok=True)
    built_by = {"command": " ".join(["python -m nlvrl.experiments", *argv]), "preset": preset,
                **source_state(), "cpus": os.cpu_count(), "machine": platform.platform()}
    scene_cache = SceneCache()
    provenances = {}
    with Interrupt():
        for mode, job in jobs.items():
            for path in store.reference_paths(directory, job.point).values():
                path.unlink(missing_ok=True)
            provenances[mode] = ensure_reference(directory, job, scene_cache, log, need_image=False, use_shipped=False,
                                                 progress=progress, built_by={**built_by, "started_at": now()})[1]
    return provenances


def source_state():
    """``{commit, dirty}``: the repository's HEAD and the tracked files changed since (None
    outside a git checkout)."""
    root = pathlib.Path(nlvrl.__file__).resolve().parents[1]

    def git(*args):
        result = subprocess.run(["git", "-C", str(root), *args], capture_output=True, text=True)
        return result.stdout.strip() if result.returncode == 0 else None

    commit = git("rev-parse", "HEAD")
    dirty = git("status", "--porcelain", "--untracked-files=no")
    return {"commit": commit, "dirty": None if commit is None else [line[3:] for line in dirty.splitlines()]}


def _log_to_stderr(message):
    tqdm.write(message, file=sys.stderr)


def run_sweep(sweep, out, *, preset, resume=False, overwrite=False, rebuild_config=False, argv=(), progress=True,
              log=None, reference_dir=None):
    """Render every point of ``sweep`` that ``out`` lacks, or whose files are damaged; rows
    scored against a reference that was rebuilt are scored again. The options are
    :func:`run_experiment`'s."""
    log = log or _log_to_stderr
    with Interrupt():
        folder = store.OutputFolder(out, sweep.identity, resume=resume or rebuild_config, overwrite=overwrite,
                                    rebuild_config=rebuild_config, reference_dir=reference_dir, log=log)
        with folder:
            return _run_sweep(sweep, folder, preset, argv, progress, log)


def describe_point(point):
    """``series n=count spp=spp`` of a point, as the log and runs.jsonl name it."""
    return f"{point.series} n={point.count} spp={point.spp}"


def finished_rows(sweep, folder, reference_key, report, log):
    """The latest row of each point of ``sweep`` scored against its group's reference key
    and whose files are whole; a point whose files are damaged is named through ``log``
    and in ``report.damaged`` (it is rendered again, its new row supersedes the old)."""
    latest = {}
    for row in store.read_jsonl(folder.results):
        if row["key"] in reference_key and row.get("reference") == reference_key[row["key"]]:
            latest[row["key"]] = row
    by_key = {p.key(): p for p in sweep.points}
    for key, row in list(latest.items()):
        problem = store.row_damage(folder.path, row)
        if problem:
            report.damaged[key] = problem
            log(f"{sweep.name}: {describe_point(by_key[key])} ({key}): {problem}; rendering it again")
            del latest[key]
    return latest


def rescore(folder, row, reference_image, provenance, run_id):
    """``row`` scored again against ``reference_image`` from its own (whole) EXR: the same
    render and timings, new metrics. The render's files are left as they are (its EXR
    header keeps the record it was rendered with), so a crash here costs nothing."""
    image, _ = io.read_exr(folder.path / row["exr"])
    fresh = {**row, **score(image, reference_image), "reference_sha256": provenance.get("exr_sha256"),
             "rescored_at": now(), "rescored_by": run_id}
    # Rows from before checksums get them now: their files were just verified by opening.
    fresh.update(store.file_fields({name: folder.path / row[name] for name in store.IMAGE_FILES}))
    return fresh


def _run_sweep(sweep, folder, preset, argv, progress, log):
    report = RunReport(folder=folder.path, unavailable=dict(sweep.unavailable),
                       dropped_lines=list(folder.dropped_lines))
    run_id = uuid.uuid4().hex[:12]
    started = now()
    bar = None
    try:
        # A row is current when it was scored against its group's reference of this run (by
        # key, and by checksum of the reference file) and its own files are whole.
        reference_key = {p.key(): sweep.references[sweep.group(p)].point.key() for p in sweep.points}
        done = finished_rows(sweep, folder, reference_key, report, log)
        todo = [p for p in sweep.points if p.key() not in done]
        report.skipped_done = len(sweep.points) - len(todo)
        if report.skipped_done:
            log(f"{sweep.name}: {report.skipped_done} point(s) already done, {len(todo)} to render")
        scene_cache = SceneCache()
        images = {}
        for group, job in sweep.references.items():
            reference = job.point
            members = {p.key() for p in sweep.points if sweep.group(p) == group}
            pending = any(p.key() in members for p in todo)
            if not pending and not members & done.keys():
                report.references[group] = store.cached_provenance(folder, reference)
                continue
            damage = store.cached_reference(folder, reference)[1]
            image, provenance = ensure_reference(folder.reference_dir, job, scene_cache, log, need_image=pending,
                                                 progress=progress)
            report.references[group] = provenance
            if damage:
                report.rebuilt_references[group] = damage
            stale = [key for key in sorted(members & done.keys())
                     if done[key].get("reference_sha256") != provenance.get("exr_sha256")]
            if stale:
                if image is None:
                    image = io.read_exr(f"{folder.reference_stem(reference)}.exr")[0]
                log(f"{sweep.name}: scoring {len(stale)} finished point(s) again against the reference "
                    f"{reference.label}, which is not the file they were scored against")
                for key in stale:
                    if Interrupt.requested:
                        raise KeyboardInterrupt
                    done[key] = rescore(folder, done[key], image, provenance, run_id)
                    folder.append_row(done[key])
                    report.rescored.append(key)
            images[group] = image
        store.record_references(folder, report.references)

        renders = folder.subfolder("renders")
        bar = tqdm(todo, desc=sweep.name, unit="render", disable=not progress, file=sys.stderr,
                   dynamic_ncols=True)
        warmed = set()
        for point in bar:
            bar.set_postfix_str(describe_point(point), refresh=True)
            try:
                if sweep.warm_up and point.series not in warmed:
                    # Untimed: the series' kernels are compiled (or loaded from the cache) here.
                    render_point(point, scene_cache)
                    warmed.add(point.series)
                result = render_point(point, scene_cache)
                scores = score(result.image, images[sweep.group(point)])
                extra = sweep.extra_fields(point, scene_cache.get(point)) if sweep.extra_fields else {}
            except Exception as error:  # a broken integrator must not stop the sweep
                report.failed[point.key()] = f"{describe_point(point)}: {one_line(error)}"
                log(f"{sweep.name}: FAILED {report.failed[point.key()]}")
                continue
            provenance = report.references[sweep.group(point)]
            row = {**store.point_fields(point), **scores, **timing_fields(result), **extra, "run_id": run_id,
                   "finished_at": now(), "reference": reference_key[point.key()],
                   "reference_sha256": provenance.get("exr_sha256"), "warm_up": sweep.warm_up,
                   "image_mean": result.image.mean(axis=(0, 1), dtype=np.float64).tolist(),
                   "exr": f"renders/{point.stem}.exr", "png": f"renders/{point.stem}.png",
                   "record": result.record}
            paths = io.save_render(renders / point.stem, result.image, store.json_ready(row))
            # After the images: a file cannot hold its own checksum.
            row.update(store.file_fields(dict(zip(store.IMAGE_FILES, paths))))
            folder.append_row(row)
            report.rendered.append(point.key())
        if Interrupt.requested:   # a signal after the last render (or with nothing to render) still stops
            raise KeyboardInterrupt
    finally:
        if bar is not None:
            bar.close()
        folder.append_run({"run_id": run_id, "started_at": started, "finished_at": now(), "argv": list(argv),
                           "preset": preset, "methods": list(sweep.methods), "rendered": len(report.rendered),
                           "already_done": report.skipped_done, "unavailable": report.unavailable,
                           "failed": report.failed, "damaged": report.damaged, "rescored": report.rescored,
                           "dropped_lines": [list(entry) for entry in report.dropped_lines],
                           "rebuilt_references": report.rebuilt_references,
                           "interrupted": Interrupt.signal_name if Interrupt.requested else None,
                           "nlvrl": nlvrl.__version__, "mitsuba": mi.__version__,
                           "drjit": dr.__version__, "variant": mi.variant()})
    return report
