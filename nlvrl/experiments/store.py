"""An experiment's output folder on disk: rows, JSONL files, the folder guard and the references.

Nothing here imports Mitsuba or Dr.Jit: :mod:`nlvrl.experiments.charts` and
the notebooks read results with this module alone, and
:mod:`nlvrl.experiments.runner` writes them through it. An output folder
holds::

    config.json      the fully resolved experiment and its points (the folder's identity)
    results.jsonl    one JSON row per finished point, appended with flush + fsync
    runs.jsonl       one line per invocation (argv, versions, what was skipped, failed or redone)
    references.json  per reference group (camera-ray model), the provenance of the reference rows are scored against
    reference/       the reference image(s): STEM.exr, STEM.png, STEM.json (provenance), copied from
                     SHIPPED_REFERENCES when one ships for its key; STEM.parts/ while one is rendered
    renders/         STEM.exr and STEM.png of every point (STEM = Point.stem)
    charts/          written by nlvrl.experiments.charts
    summary.md       written by nlvrl.experiments.charts
    .lock            the PID of the run that holds the folder (empty when none does)
    results.other.jsonl  rows set aside by ``--rebuild-config`` (points of another configuration)

A row is written only after its images, so a row means a finished point.
``--resume`` skips points whose key has a row scored against the current
reference; an interruption loses at most the point being rendered (a
half-written last line is cut off when the folder is opened again).

The folder checks itself. A row records the size and SHA-256 of its EXR and
PNG (``exr_bytes``, ``exr_sha256``, ``png_bytes``, ``png_sha256``) and the
SHA-256 of the reference EXR it was scored against (``reference_sha256``); a
reference's provenance records its own files' likewise. On opening, a line
of results.jsonl that is not a JSON row is dropped with a warning naming it
(its point is rendered again); the runner then re-renders a point whose files
are missing or differ from its row (:func:`files_damage`), rebuilds a
damaged reference (:func:`cached_reference`) and re-scores the rows scored
against another reference file than the current one. Rows and references
written before checksums were recorded are accepted when their EXR opens
with the recorded resolution and their PNG is whole (its signature and its
IEND trailer). ``fcntl.flock`` on ``.lock`` keeps a second run out of the
folder while the first is alive; the kernel releases it when a process
dies, so a killed run leaves no live lock.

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
compilation; ``compile_s`` and ``kernels_compiled`` are what the timed render
compiled all the same, from the kernel history), counts and memory (``map_bytes``,
``tree_bytes``, ``emissions``, ``photons``, ``vrls``, ``queries``,
``mean_cut_size``, ``mean_leaf_evaluations``), ``image_mean`` per
channel, ``reference`` (the reference point's key) and ``reference_sha256``
(its EXR's checksum; null for a reference made before checksums),
``exr``/``png`` (paths relative to the folder) with ``exr_bytes``,
``exr_sha256``, ``png_bytes``, ``png_sha256``, ``record`` (the integrator's
whole record), ``rescored_at``/``rescored_by`` (time and run id) on a row
scored again against a rebuilt reference, and the fields a study adds (the
TIR study's ``ior_res``, ``tir_fraction``, ...).
"""
import fcntl
import hashlib
import json
import math
import os
import pathlib
import shutil
from typing import Mapping

import numpy as np

from nlvrl import io

CONFIG_FILE = "config.json"
RESULTS_FILE = "results.jsonl"
RUNS_FILE = "runs.jsonl"
REFERENCES_FILE = "references.json"
LOCK_FILE = ".lock"
SET_ASIDE_FILE = "results.other.jsonl"
FORMAT_VERSION = 1
#: References that ship with the package (STEM.exr, STEM.png, STEM.json: the provenance), written by
#: ``python -m nlvrl.experiments SCENE --rebuild-reference``; a run whose reference point has the key
#: of one of them copies it instead of rendering its own.
SHIPPED_REFERENCES = pathlib.Path(__file__).with_name("references")
# The files of a render or a reference, by the field that names them.
IMAGE_FILES = ("exr", "png")
PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
PNG_TRAILER = b"IEND\xaeB`\x82"   # the IEND chunk's type and CRC end every whole PNG

# What an integrator's ``record`` may hold; missing keys become null/NaN.
RECORD_FIELDS = ("trace_s", "build_s", "render_s", "total_s", "compile_s", "kernels_compiled", "map_bytes",
                 "tree_bytes", "emissions", "photons", "vrls", "queries", "mean_cut_size", "mean_leaf_evaluations")
NUMERIC_FIELDS = RECORD_FIELDS + ("rmse", "relative_mse", "mean_relative_bias", "error_top1_share",
                                  "wall_s", "load_s")


class ExperimentError(RuntimeError):
    """A run that cannot go on; the message says why."""


class OutputFolderError(ExperimentError):
    """An output folder this run must not write into (a usage error)."""


class FolderInUseError(OutputFolderError):
    """The output folder is locked by a run that is still alive."""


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
            raise ExperimentError(f"{path}: line {number} is not JSON ({error}); fix or delete it, or run "
                                  "the experiment with --resume, which drops it") from None
    return rows


def _line_problem(line, required):
    """Why one line of a JSONL file is not a row (None when it is one)."""
    try:
        value = json.loads(line)
    except json.JSONDecodeError as error:
        return f"not JSON: {error.msg}, column {error.colno}"
    if not isinstance(value, dict):
        return f"a JSON {type(value).__name__}, not an object"
    missing = [name for name in required if not isinstance(value.get(name), str)]
    return f"no {', '.join(missing)}" if missing else None


def damaged_lines(path, required=()):
    """``[(line number, why, the line)]`` of the lines of ``path`` that are not
    JSON objects with string fields ``required``; a torn last line is not listed."""
    path = pathlib.Path(path)
    if not path.is_file():
        return []
    text = path.read_text(encoding="utf-8", errors="replace")
    found = []
    for number, line in enumerate(text.split("\n")[:-1], 1):
        if line.strip():
            problem = _line_problem(line, required)
            if problem:
                found.append((number, problem, line))
    return found


def drop_damaged_lines(path, required=()):
    """Rewrite ``path`` without its :func:`damaged_lines` (atomically); returns them."""
    path = pathlib.Path(path)
    found = damaged_lines(path, required)
    if found:
        bad = {number for number, _, _ in found}
        lines = path.read_text(encoding="utf-8", errors="replace").split("\n")[:-1]
        kept = "".join(line + "\n" for number, line in enumerate(lines, 1) if number not in bad)
        write_text_atomic(path, kept)
    return found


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


def point_fields(point):
    """The row fields that describe a :class:`~nlvrl.experiments.config.Point`."""
    fields = point.to_dict()
    fields["series"] = point.series
    fields["plugin"] = point.plugin
    return fields


# ------------------------------------------------------------- checksums

def file_checksum(path):
    """``(size in bytes, SHA-256 hex digest)`` of the file at ``path``."""
    digest = hashlib.sha256()
    with open(path, "rb") as file:
        for block in iter(lambda: file.read(1 << 20), b""):
            digest.update(block)
    return os.path.getsize(path), digest.hexdigest()


def file_fields(paths):
    """``{NAME_bytes, NAME_sha256}`` for each ``{NAME: path}`` (NAME: exr, png)."""
    fields = {}
    for name, path in paths.items():
        fields[f"{name}_bytes"], fields[f"{name}_sha256"] = file_checksum(path)
    return fields


def _legacy_damage(name, path, resolution):
    """Why a file recorded without a checksum is unusable (None when it opens whole)."""
    if name == "exr":
        try:
            image, _ = io.read_exr(path)
        except (OSError, ValueError) as error:
            return f"{path.name} does not open ({error})"
        if resolution is not None and tuple(image.shape[:2]) != (int(resolution[1]), int(resolution[0])):
            return f"{path.name} is {image.shape[1]}x{image.shape[0]}, not {resolution[0]}x{resolution[1]}"
        return None
    with open(path, "rb") as file:
        head = file.read(len(PNG_SIGNATURE))
        file.seek(max(os.path.getsize(path) - len(PNG_TRAILER), 0))
        tail = file.read()
    return None if head == PNG_SIGNATURE and tail == PNG_TRAILER else f"{path.name} is not a whole PNG"


def files_damage(paths, record, resolution=None):
    """Why the files ``{NAME: path}`` of ``record`` (a row or a provenance) are not
    the ones it recorded, or None when they are.

    A file must exist; with ``NAME_sha256`` in ``record`` its size and checksum
    must match; without (written before checksums were recorded) an EXR must open
    with ``resolution`` (width, height) and a PNG must be whole.
    """
    for name, path in paths.items():
        path = pathlib.Path(path)
        if not path.is_file():
            return f"{path.name} is missing"
        expected = record.get(f"{name}_sha256")
        if expected is None:
            problem = _legacy_damage(name, path, resolution)
            if problem:
                return problem
            continue
        size, digest = file_checksum(path)
        if size != record.get(f"{name}_bytes"):
            return f"{path.name} has {size} bytes, {record.get(f'{name}_bytes')} recorded"
        if digest != expected:
            return f"{path.name} has another SHA-256 than recorded"
    return None


def row_damage(folder, row):
    """Why the render files of ``row`` in ``folder`` are damaged (:func:`files_damage`), or None."""
    missing = [name for name in IMAGE_FILES if not isinstance(row.get(name), str)]
    if missing:
        return f"the row names no {', '.join(missing)} file"
    paths = {name: pathlib.Path(folder) / row[name] for name in IMAGE_FILES}
    return files_damage(paths, row, row.get("resolution"))


def identity_of(experiment, preset):
    """config.json: the experiment (identity) plus its points (for readers)."""
    return {"format": FORMAT_VERSION, "preset": preset, "experiment": experiment.to_dict(),
            "points": [point.to_dict() for point in experiment.points()]}


# ---------------------------------------------------------- output folder

class FolderLock:
    """An exclusive ``fcntl.flock`` on ``folder/.lock`` (:data:`LOCK_FILE`), holding this
    process's PID, taken at once or refused with :class:`FolderInUseError` naming the holder.
    The kernel drops the lock of a process that dies, so a killed run cannot leave a live
    lock; its PID, left in the file, is taken over with a note to ``log``."""

    def __init__(self, folder, log=None):
        folder = pathlib.Path(folder)
        folder.mkdir(parents=True, exist_ok=True)
        descriptor = os.open(folder / LOCK_FILE, os.O_RDWR | os.O_CREAT, 0o644)
        try:
            fcntl.flock(descriptor, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            holder = os.pread(descriptor, 32, 0).decode("ascii", "replace").strip() or "unknown"
            os.close(descriptor)
            raise FolderInUseError(f"{folder} is in use by another run (PID {holder}); wait for it to "
                                   "end, or choose another --out") from None
        previous = os.pread(descriptor, 32, 0).decode("ascii", "replace").strip()
        if previous and log is not None:
            # A run that ends releases the lock and empties the file: this one was killed.
            log(f"{folder}: taking over the lock of run PID {previous}, which is no longer running")
        os.ftruncate(descriptor, 0)
        os.pwrite(descriptor, f"{os.getpid()}\n".encode("ascii"), 0)
        self._descriptor = descriptor

    def release(self):
        """Empty the lock file and release the lock. Idempotent."""
        if self._descriptor is not None:
            os.ftruncate(self._descriptor, 0)
            fcntl.flock(self._descriptor, fcntl.LOCK_UN)
            os.close(self._descriptor)
            self._descriptor = None

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.release()


class OutputFolder:
    """An experiment's output folder, guarded by the identity in config.json and by a lock.

    Opening takes the folder's lock (:data:`LOCK_FILE`, ``fcntl.flock``):
    :class:`FolderInUseError`, naming the holder's PID, while another run
    holds it; a lock file left by a run that died is taken over with a note.
    It refuses a folder that holds another configuration's results, or an
    unreadable config.json beside results, unless ``overwrite`` (which
    deletes only the entries in ``owned``) or ``rebuild_config`` (which
    writes this identity to config.json and keeps the rows of its points,
    setting the others aside in :data:`SET_ASIDE_FILE`); it refuses a folder
    with this configuration's results unless ``resume``. Then lines of
    results.jsonl and runs.jsonl that are not rows are dropped, each named
    through ``log``. Refused, it writes nothing. :meth:`close` releases the lock.
    """

    OWNED = (CONFIG_FILE, RESULTS_FILE, RUNS_FILE, REFERENCES_FILE, SET_ASIDE_FILE, "summary.md", "reference",
             "renders", "charts")

    def __init__(self, path, identity, *, resume=False, overwrite=False, rebuild_config=False, owned=OWNED,
                 reference_dir=None, log=None):
        self.path = pathlib.Path(path)
        self.reference_dir = pathlib.Path(reference_dir) if reference_dir else self.path / "reference"
        self.identity = json_ready(identity)
        self.log = log or (lambda message: None)
        self.dropped_lines = []   # (file name, line number, why) of the lines dropped on opening
        if sum((resume and not rebuild_config, overwrite, rebuild_config)) > 1:
            raise OutputFolderError("--resume, --overwrite and --rebuild-config exclude each other")
        self.path.mkdir(parents=True, exist_ok=True)
        self._lock = FolderLock(self.path, self.log)
        try:
            self._open(owned, resume, overwrite, rebuild_config)
        except BaseException:
            self.close()
            raise

    def _open(self, owned, resume, overwrite, rebuild_config):
        config_path = self.path / CONFIG_FILE
        if overwrite:
            self._remove(owned)
        elif not rebuild_config and (config_path.is_file() or self.results.is_file()):
            stored, problem = self._stored_identity(config_path)
            rows = self._row_count()
            if problem and rows:
                raise OutputFolderError(
                    f"{config_path} {problem}, beside {rows} row(s) in {self.results}; pass --rebuild-config to "
                    "rewrite it from this command, keeping the rows of its points, or --overwrite to delete "
                    "every result")
            if not problem and stored != self.identity["experiment"]:
                raise OutputFolderError(
                    f"{self.path} holds results of a different configuration ({self._differences(stored)}); "
                    "choose another --out, or pass --overwrite to delete them")
            if not resume and rows:
                raise OutputFolderError(
                    f"{self.path} already holds results of this configuration; pass --resume to "
                    "finish the missing points, or --overwrite to start again")
        for name, required in ((RESULTS_FILE, ("key",)), (RUNS_FILE, ())):
            repair_jsonl(self.path / name)
            for number, problem, line in drop_damaged_lines(self.path / name, required):
                self.dropped_lines.append((name, number, problem))
                excerpt = line if len(line) <= 60 else line[:57] + "..."
                self.log(f"{self.path / name}: line {number} is damaged ({problem}): dropped"
                         + (", its point is rendered again" if name == RESULTS_FILE else "")
                         + f" [{excerpt}]")
        if rebuild_config:
            self._keep_rows_of_identity()
        write_json_atomic(config_path, self.identity)

    def close(self):
        """Release the folder's lock (the lock file stays, empty). Idempotent."""
        self._lock.release()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
        return False

    def _row_count(self):
        """How many lines of results.jsonl are rows (damaged ones not counted)."""
        if not self.results.is_file():
            return 0
        lines = [line for line in self.results.read_text(encoding="utf-8", errors="replace").split("\n")[:-1]
                 if line.strip()]
        return len(lines) - len(damaged_lines(self.results, ("key",)))

    def _keep_rows_of_identity(self):
        """--rebuild-config: keep the rows whose key is a point of this identity, set the others aside."""
        keys = {point["key"] for point in self.identity["points"]}
        rows = read_jsonl(self.results)
        other = [row for row in rows if row["key"] not in keys]
        for row in other:
            append_line(self.path / SET_ASIDE_FILE, row)
        if other:
            write_text_atomic(self.results, "".join(
                json.dumps(row, sort_keys=True, allow_nan=False) + "\n" for row in rows if row["key"] in keys))
        self.log(f"{self.path / CONFIG_FILE}: rebuilt from this command; kept {len(rows) - len(other)} row(s) "
                 f"of its points" + (f", set {len(other)} row(s) of other points aside in {SET_ASIDE_FILE}"
                                     if other else ""))

    def _stored_identity(self, config_path):
        """``(the stored experiment, None)``, or ``(None, what is wrong with config.json)``."""
        if not config_path.is_file():
            return None, "is missing"
        try:
            stored = json.loads(config_path.read_text(encoding="utf-8"))
        except (json.JSONDecodeError, UnicodeDecodeError) as error:
            return None, f"is not readable JSON ({error})"
        if not isinstance(stored, dict) or not isinstance(stored.get("experiment"), dict):
            return None, "holds no experiment"
        return stored["experiment"], None

    def _differences(self, stored):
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

    def reference_stem(self, point):
        """Where the reference ``point`` is cached: STEM.exr, STEM.png and STEM.json (its provenance)."""
        return self.reference_dir / point.stem


def write_text_atomic(path, text):
    """Write ``text`` to ``path`` through a synced temporary file and a rename."""
    path = pathlib.Path(path)
    temporary = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    with open(temporary, "w", encoding="utf-8") as file:
        file.write(text)
        file.flush()
        os.fsync(file.fileno())
    os.replace(temporary, path)


def write_json_atomic(path, value):
    """Write JSON to ``path`` through a temporary file and a rename."""
    write_text_atomic(path, json.dumps(json_ready(value), indent=1, sort_keys=True, allow_nan=False) + "\n")


# ------------------------------------------------------------- references

def reference_paths(directory, point):
    """``{exr, png, json}`` paths of ``point``'s reference in the folder ``directory``."""
    stem = pathlib.Path(directory) / point.stem
    return {name: pathlib.Path(f"{stem}.{name}") for name in (*IMAGE_FILES, "json")}


def cached_reference(folder, point):
    """``(provenance, problem)`` of ``point``'s reference cached in ``folder`` (an
    :class:`OutputFolder`): :func:`reference_in` its reference folder."""
    return reference_in(folder.reference_dir, point)


def reference_in(directory, point):
    """``(provenance, problem)`` of ``point``'s reference in the folder ``directory``.

    ``(provenance, None)`` when it is there and whole (:func:`files_damage`
    against its provenance), ``(None, None)`` when none was made, ``(None,
    what is wrong)`` when it is damaged: then it must be rendered again.
    """
    paths = reference_paths(directory, point)
    if not any(path.exists() for path in paths.values()):
        return None, None
    if not paths["json"].is_file():
        return None, f"its provenance {paths['json'].name} is missing"
    try:
        provenance = json.loads(paths["json"].read_text(encoding="utf-8"))
    except (json.JSONDecodeError, UnicodeDecodeError) as error:
        return None, f"its provenance {paths['json'].name} is not readable JSON ({error})"
    if not isinstance(provenance, dict) or provenance.get("key") != point.key():
        return None, f"its provenance {paths['json'].name} is of another point"
    problem = files_damage({name: paths[name] for name in IMAGE_FILES}, provenance, provenance.get("resolution"))
    return (provenance, None) if problem is None else (None, problem)


def cached_provenance(folder, point):
    """The provenance of ``point``'s reference cached in ``folder`` when it is whole, else None."""
    return cached_reference(folder, point)[0]


def record_references(folder, provenances):
    """Merge ``{group: provenance}`` into ``references.json``: the
    references the folder's current rows are scored against (an unreadable
    file is replaced: the provenances beside the reference images are the originals)."""
    path = folder.path / REFERENCES_FILE
    try:
        current = json.loads(path.read_text(encoding="utf-8")) if path.is_file() else {}
    except (json.JSONDecodeError, UnicodeDecodeError):
        current = {}
    if not isinstance(current, dict):
        current = {}
    current.update({group: p for group, p in provenances.items() if p is not None})
    write_json_atomic(path, current)


def load_references(folder):
    """``{group: provenance}`` of the folder's current references ({} if none); an
    experiment's groups are its camera-ray models."""
    path = pathlib.Path(folder) / REFERENCES_FILE
    return json.loads(path.read_text(encoding="utf-8")) if path.is_file() else {}


def shipped_references(experiment, preset, directory=None):
    """``{stem: provenance}`` of the references in ``directory`` (default
    :data:`SHIPPED_REFERENCES`) built for ``experiment`` (its name) at ``preset``."""
    directory = pathlib.Path(directory or SHIPPED_REFERENCES)
    found = {}
    for path in sorted(directory.glob("*.json")):
        try:
            provenance = json.loads(path.read_text(encoding="utf-8"))
        except (json.JSONDecodeError, UnicodeDecodeError):
            continue
        if isinstance(provenance, dict) and (provenance.get("experiment"),
                                             (provenance.get("built_by") or {}).get("preset")) == (experiment, preset):
            found[path.stem] = provenance
    return found


def describe_reference(provenance):
    """One line: which reference, how it was made, where it comes from."""
    count = f", {provenance['count_param']}={provenance['count']:,}" if provenance.get("count") else ""
    parts = provenance.get("parts", 2)
    each = f"{parts} independent renders" if parts > 2 else "two halves"
    noise = (f", its own noise {provenance['noise_rmse']:.3g} RMSE ({each})"
             if provenance.get("noise_rmse") is not None else "")
    emissions = provenance.get("total_emissions")
    emitted = f", {emissions:,} emissions in all" if emissions else ""
    model = provenance.get("scene_overrides", {}).get("medium", {}).get("radiance", "plain (made before the models)")
    built = provenance.get("built_by") or {}
    source = (f"shipped with the package (nlvrl/experiments/references/{pathlib.Path(provenance['exr']).name}, "
              f"built by `{built.get('command')}` at commit {str(built.get('commit'))[:10]}"
              + (" with uncommitted changes" if built.get("dirty") else "") + ")"
              if provenance.get("shipped") else "rendered for this run")
    return (f"{provenance['label']} ({provenance['plugin']}{count}{' each' if parts > 2 else ''}, "
            f"{provenance['spp']} spp, seed {provenance['seed']}, camera rays {provenance['camera_rays']}, "
            f"radiance model {model}), {source}, rendered in {provenance['wall_s']:.1f} s at "
            f"{provenance['finished_at']}{emitted}{noise}"
            + (f" — {provenance['note']}" if provenance.get("note") else ""))
