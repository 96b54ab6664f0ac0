"""An experiment's output folder on disk: rows, JSONL files, the folder guard and the references.

Nothing here imports Mitsuba or Dr.Jit: :mod:`nlvrl.experiments.charts` and
the notebooks read results with this module alone, and
:mod:`nlvrl.experiments.runner` writes them through it. An output folder
holds::

    config.json      the fully resolved experiment and its points (the folder's identity)
    results.jsonl    one JSON row per finished point, appended with flush + fsync
    runs.jsonl       one line per invocation (argv, versions, what was skipped or failed)
    references.json  per reference group (camera-ray model), the provenance of the reference rows are scored against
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
compilation; ``compile_s`` and ``kernels_compiled`` are what the timed render
compiled all the same, from the kernel history), counts and memory (``map_bytes``,
``tree_bytes``, ``emissions``, ``photons``, ``vrls``, ``queries``,
``mean_cut_size``, ``mean_leaf_evaluations``), ``image_mean`` per
channel, ``reference`` (the reference point's key), ``exr``/``png`` (paths
relative to the folder), ``record`` (the integrator's whole record) and the
fields a study adds (the TIR study's ``ior_res``, ``tir_fraction``, ...).
"""
import json
import math
import os
import pathlib
import shutil
from typing import Mapping

import numpy as np

CONFIG_FILE = "config.json"
RESULTS_FILE = "results.jsonl"
RUNS_FILE = "runs.jsonl"
REFERENCES_FILE = "references.json"
FORMAT_VERSION = 1

# What an integrator's ``record`` may hold; missing keys become null/NaN.
RECORD_FIELDS = ("trace_s", "build_s", "render_s", "total_s", "compile_s", "kernels_compiled", "map_bytes",
                 "tree_bytes", "emissions", "photons", "vrls", "queries", "mean_cut_size", "mean_leaf_evaluations")
NUMERIC_FIELDS = RECORD_FIELDS + ("rmse", "relative_mse", "mean_relative_bias", "error_top1_share",
                                  "wall_s", "load_s")


class ExperimentError(RuntimeError):
    """A run that cannot go on; the message says why."""


class OutputFolderError(ExperimentError):
    """An output folder this run must not write into (a usage error)."""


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


def point_fields(point):
    """The row fields that describe a :class:`~nlvrl.experiments.config.Point`."""
    fields = point.to_dict()
    fields["series"] = point.series
    fields["plugin"] = point.plugin
    return fields


def identity_of(experiment, preset):
    """config.json: the experiment (identity) plus its points (for readers)."""
    return {"format": FORMAT_VERSION, "preset": preset, "experiment": experiment.to_dict(),
            "points": [point.to_dict() for point in experiment.points()]}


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

    def reference_stem(self, point):
        """Where the reference ``point`` is cached: STEM.exr, STEM.png and STEM.json (its provenance)."""
        return self.reference_dir / point.stem


def write_json_atomic(path, value):
    """Write JSON to ``path`` through a temporary file and a rename."""
    path = pathlib.Path(path)
    temporary = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    temporary.write_text(json.dumps(json_ready(value), indent=1, sort_keys=True, allow_nan=False) + "\n",
                         encoding="utf-8")
    os.replace(temporary, path)


# ------------------------------------------------------------- references

def cached_provenance(folder, point):
    """The provenance of ``point``'s reference cached in ``folder`` (an :class:`OutputFolder`), or None."""
    stem = folder.reference_stem(point)
    provenance_path, exr_path = pathlib.Path(f"{stem}.json"), pathlib.Path(f"{stem}.exr")
    if provenance_path.is_file() and exr_path.is_file():
        provenance = json.loads(provenance_path.read_text(encoding="utf-8"))
        if provenance.get("key") == point.key():
            return provenance
    return None


def record_references(folder, provenances):
    """Merge ``{group: provenance}`` into ``references.json``: the
    references the folder's current rows are scored against."""
    path = folder.path / REFERENCES_FILE
    current = json.loads(path.read_text(encoding="utf-8")) if path.is_file() else {}
    current.update({group: p for group, p in provenances.items() if p is not None})
    write_json_atomic(path, current)


def load_references(folder):
    """``{group: provenance}`` of the folder's current references ({} if none); an
    experiment's groups are its camera-ray models."""
    path = pathlib.Path(folder) / REFERENCES_FILE
    return json.loads(path.read_text(encoding="utf-8")) if path.is_file() else {}


def describe_reference(provenance):
    """One line: which reference, how it was made."""
    count = f", {provenance['count_param']}={provenance['count']}" if provenance.get("count") else ""
    noise = (f", its own noise {provenance['noise_rmse']:.3g} RMSE (two halves)"
             if provenance.get("noise_rmse") is not None else "")
    model = provenance.get("scene_overrides", {}).get("medium", {}).get("radiance", "plain (made before the models)")
    return (f"{provenance['label']} ({provenance['plugin']}{count}, {provenance['spp']} spp, seed "
            f"{provenance['seed']}, camera rays {provenance['camera_rays']}, radiance model {model}), rendered in "
            f"{provenance['wall_s']:.1f} s at {provenance['finished_at']}{noise}"
            + (f" — {provenance['note']}" if provenance.get("note") else ""))
