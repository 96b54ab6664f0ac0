"""The experiment store under damage and contention: every kind of file it keeps is damaged
(a render, the reference, a line of results.jsonl, config.json), ``--resume`` runs, and the
outcome is exact: nothing finished is lost, nothing damaged is kept, the log names what was
redone. Two runs on one folder, a stale lock, SIGTERM mid-run, bad experiment files.

One tiny sweep (a fake integrator of the experiment file itself, 8×8, three points) is
rendered once per module and copied for each test (``shutil.copytree``).
"""
import json
import os
import pathlib
import shutil
import signal
import subprocess
import sys
import time

import pytest

import nlvrl  # noqa: F401  (variant and plugins first)

from nlvrl import io
from nlvrl.experiments import runner, store
from nlvrl.experiments.__main__ import main

PROG = "python -m nlvrl.experiments"
REAL_RENDER_POINT = runner.render_point
# A fake estimator registered by the experiment file itself, so that a subprocess running
# the file has it too; NLVRL_TEST_RENDER_SLEEP slows every render (the SIGTERM test).
EXPERIMENT = '''
import math
import os
import time

import mitsuba as mi

from nlvrl.experiments.config import Experiment, Method, Reference


class Fake(mi.SamplingIntegrator):
    def __init__(self, props):
        super().__init__(props)
        self.count = int(props.get("vrl_count", 1000))
        props.get("seed", 0)
        props.get("camera_rays", "curved")
        self.record = None

    def render(self, scene, sensor=0, seed=0, spp=0, develop=True, evaluate=True):
        time.sleep(float(os.environ.get("NLVRL_TEST_RENDER_SLEEP", "0")))
        image = super().render(scene, sensor, seed, spp, develop, evaluate)
        self.record = {"total_s": 0.001 * self.count / 1000, "vrls": self.count}
        return image

    def sample(self, scene, sampler, ray, medium=None, active=True):
        value = 0.5 + (sampler.next_1d() - 0.5) / math.sqrt(self.count / 1000)
        return mi.Spectrum(value), mi.Bool(True), []

    def aov_names(self):
        return []

    def to_string(self):
        return "Fake[]"


mi.register_integrator("test_store_fake", lambda props: Fake(props))
FAKE = Method("fake", "Fake", {"type": "test_store_fake"}, count_param="vrl_count", camera_rays=("curved",))
SMALL = Experiment(name="small", scene="cornell", resolution=(8, 8), methods=(FAKE,),
                   references=(Reference(FAKE, spp=4, count_factor=4, note="the fake at four times the count"),),
                   counts={"vrl_count": (1000, 2000, 4000)}, warm_up=False)
PRESETS = {"quick": SMALL, "default": SMALL, "full": SMALL}
'''


class RenderSpy:
    """Wraps runner.render_point: records the points rendered."""

    def __init__(self, monkeypatch):
        self.points = []
        monkeypatch.setattr(runner, "render_point", self)

    def __call__(self, point, scene_cache):
        self.points.append(point)
        return REAL_RENDER_POINT(point, scene_cache)


@pytest.fixture(scope="module")
def experiment_file(tmp_path_factory):
    path = tmp_path_factory.mktemp("experiment") / "small.py"
    path.write_text(EXPERIMENT)
    return path


@pytest.fixture(scope="module")
def rendered(tmp_path_factory, experiment_file):
    out = tmp_path_factory.mktemp("rendered") / "small"
    assert main([str(experiment_file), "--out", str(out), "--no-progress"]) == 0
    return out


@pytest.fixture
def copy(rendered, tmp_path):
    out = tmp_path / "small"
    shutil.copytree(rendered, out)
    return out


def lines_of(path):
    return pathlib.Path(path).read_text().splitlines()


def rows_of(out):
    return store.read_jsonl(out / store.RESULTS_FILE)


def current(out):
    """The latest row of each key, as stored (null stays None)."""
    return {row["key"]: row for row in rows_of(out)}


def last_run(out):
    return store.read_jsonl(out / store.RUNS_FILE)[-1]


def resume(experiment_file, out, *extra):
    return main([str(experiment_file), "--out", str(out), "--no-progress", "--resume", *extra])


def reference_stem(out):
    (provenance,) = store.load_references(out).values()
    return out / provenance["exr"][: -len(".exr")]


def snapshot(folder):
    """Every file under ``folder`` with its bytes."""
    return {path.relative_to(folder): path.read_bytes() for path in sorted(folder.rglob("*")) if path.is_file()}


def truncate(path):
    size = path.stat().st_size
    with open(path, "r+b") as file:
        file.truncate(size // 2)
    return size


# ------------------------------------------------------------- checksums

def test_rows_and_the_reference_record_their_files_sizes_and_checksums(rendered):
    rows = rows_of(rendered)
    assert len(rows) == 3
    stem = reference_stem(rendered)
    provenance = json.loads(stem.with_suffix(".json").read_text())
    assert store.load_references(rendered)["curved"] == provenance
    for record, base in [(provenance, rendered), *((row, rendered) for row in rows)]:
        for name in ("exr", "png"):
            size, digest = store.file_checksum(base / record[name])
            assert (record[f"{name}_bytes"], record[f"{name}_sha256"]) == (size, digest)
    assert {row["reference_sha256"] for row in rows} == {provenance["exr_sha256"]}
    # The lock is released: its file stays, empty.
    assert (rendered / store.LOCK_FILE).read_text() == ""


def test_a_truncated_render_and_a_missing_png_are_rendered_again(experiment_file, copy, monkeypatch, capsys):
    before = lines_of(copy / store.RESULTS_FILE)
    rows = [json.loads(line) for line in before]
    truncated, missing, intact = rows
    exr = copy / truncated["exr"]
    size = truncate(exr)
    (copy / missing["png"]).unlink()

    spy = RenderSpy(monkeypatch)
    assert resume(experiment_file, copy) == 0
    err = capsys.readouterr().err
    assert [p.key() for p in spy.points] == [truncated["key"], missing["key"]]  # no reference, not the intact one
    assert (f"small: Fake (curved) n=1000 spp=1 ({truncated['key']}): {exr.name} has {size // 2} bytes, "
            f"{size} recorded; rendering it again") in err
    png = pathlib.Path(missing["png"]).name
    assert f"small: Fake (curved) n=2000 spp=1 ({missing['key']}): {png} is missing; rendering it again" in err
    after = lines_of(copy / store.RESULTS_FILE)
    assert after[:3] == before  # nothing finished is lost: the new rows supersede, appended
    new = [json.loads(line) for line in after[3:]]
    assert [r["key"] for r in new] == [truncated["key"], missing["key"]]
    latest = current(copy)
    assert latest[intact["key"]] == intact
    for row in latest.values():  # nothing damaged is kept
        assert store.row_damage(copy, row) is None
    io.read_exr(exr)
    assert set(last_run(copy)["damaged"]) == {truncated["key"], missing["key"]}


# ------------------------------------------------------------- the reference

@pytest.mark.parametrize("pending", [False, True], ids=["every point done", "a point to render"])
def test_a_truncated_reference_is_rebuilt_and_the_rows_scored_again(experiment_file, copy, monkeypatch, capsys,
                                                                    pending):
    lines = lines_of(copy / store.RESULTS_FILE)
    kept = lines[:2] if pending else lines
    (copy / store.RESULTS_FILE).write_text("".join(line + "\n" for line in kept))
    stem = reference_stem(copy)
    size = truncate(stem.with_suffix(".exr"))
    renders = snapshot(copy / "renders")

    spy = RenderSpy(monkeypatch)
    assert resume(experiment_file, copy) == 0
    err = capsys.readouterr().err
    assert [p.role for p in spy.points] == ["reference", "reference"] + ["sweep"] * pending
    assert (f"the reference Fake ({stem.name}) is damaged: {stem.name}.exr has {size // 2} bytes, {size} "
            "recorded; rendering it again") in err
    assert f"small: scoring {len(kept)} finished point(s) again against the reference Fake" in err
    provenance = json.loads(stem.with_suffix(".json").read_text())
    assert store.files_damage({n: pathlib.Path(f"{stem}.{n}") for n in ("exr", "png")}, provenance) is None
    assert store.load_references(copy)["curved"] == provenance
    reference, _ = io.read_exr(stem.with_suffix(".exr"))
    latest = current(copy)
    assert sorted(latest) == sorted(json.loads(line)["key"] for line in lines)
    run = last_run(copy)
    assert run["rebuilt_references"] == {"curved": f"{stem.name}.exr has {size // 2} bytes, {size} recorded"}
    assert sorted(run["rescored"]) == sorted(json.loads(line)["key"] for line in kept)
    for row in latest.values():
        assert row["reference_sha256"] == provenance["exr_sha256"] and store.row_damage(copy, row) is None
        scores = runner.score(io.read_exr(copy / row["exr"])[0], reference)
        assert {name: row[name] for name in scores} == scores
    for line in kept:   # re-scored, not re-rendered: the same render, its files untouched
        old = json.loads(line)
        row = latest[old["key"]]
        assert row["rescored_by"] == run["run_id"] and row["run_id"] == old["run_id"]
        changed = (*scores, "reference_sha256", "rescored_by", "rescored_at")
        assert {k: v for k, v in row.items() if k not in changed} == {k: v for k, v in old.items() if k not in changed}
        for name in ("exr", "png"):
            assert (copy / row[name]).read_bytes() == renders[pathlib.Path(row[name]).relative_to("renders")]


# ------------------------------------------------------------- results.jsonl

@pytest.mark.parametrize("damage, why", [
    (lambda line: line[:25] + line[40:], "not JSON"),
    (lambda line: "[1, 2, 3]", "a JSON list, not an object"),
    (lambda line: json.dumps({k: v for k, v in json.loads(line).items() if k != "key"}), "no key"),
], ids=["not JSON", "a list", "no key"])
def test_a_damaged_line_of_results_is_dropped_and_its_point_rendered_again(experiment_file, copy, monkeypatch,
                                                                          capsys, damage, why):
    results = copy / store.RESULTS_FILE
    lines = lines_of(results)
    lost = json.loads(lines[1])["key"]
    results.write_text("\n".join([lines[0], damage(lines[1]), lines[2]]) + "\n")

    spy = RenderSpy(monkeypatch)
    assert resume(experiment_file, copy) == 0
    err = capsys.readouterr().err
    assert [p.key() for p in spy.points] == [lost]
    assert f"{results}: line 2 is damaged ({why}" in err and "dropped, its point is rendered again" in err
    after = lines_of(results)
    assert after[:2] == [lines[0], lines[2]] and json.loads(after[2])["key"] == lost and len(after) == 3
    assert [entry[:2] for entry in last_run(copy)["dropped_lines"]] == [["results.jsonl", 2]]


def test_rows_written_before_checksums_are_verified_by_opening_their_files(experiment_file, copy, monkeypatch,
                                                                          capsys):
    """Rows and a reference without checksum fields (the format before them) are accepted
    while their files open; a truncated EXR or PNG among them is rendered again."""
    fields = ("exr_bytes", "exr_sha256", "png_bytes", "png_sha256", "reference_sha256")
    legacy = [{k: v for k, v in row.items() if k not in fields} for row in rows_of(copy)]
    (copy / store.RESULTS_FILE).write_text("".join(json.dumps(row) + "\n" for row in legacy))
    stem = reference_stem(copy)
    provenance = {k: v for k, v in json.loads(stem.with_suffix(".json").read_text()).items() if k not in fields}
    stem.with_suffix(".json").write_text(json.dumps(provenance))
    (copy / store.REFERENCES_FILE).write_text(json.dumps({"curved": provenance}))

    spy = RenderSpy(monkeypatch)
    assert resume(experiment_file, copy) == 0
    assert spy.points == [] and "3 point(s) already done, 0 to render" in capsys.readouterr().err
    assert rows_of(copy) == legacy and last_run(copy)["rescored"] == []

    truncate(copy / legacy[0]["exr"])
    truncate(copy / legacy[2]["png"])
    assert resume(experiment_file, copy) == 0
    err = capsys.readouterr().err
    assert [p.key() for p in spy.points] == [legacy[0]["key"], legacy[2]["key"]]
    assert f"({legacy[0]['key']}): {pathlib.Path(legacy[0]['exr']).name} does not open" in err
    assert f"({legacy[2]['key']}): {pathlib.Path(legacy[2]['png']).name} is not a whole PNG" in err
    # New rows are scored against the legacy reference: no checksum to name it by.
    assert [r["reference_sha256"] for r in rows_of(copy)[3:]] == [None, None]


# ------------------------------------------------------------- config.json

def test_a_damaged_config_is_refused_with_a_way_out_that_keeps_the_rows(experiment_file, copy, monkeypatch,
                                                                       capsys):
    config = copy / store.CONFIG_FILE
    original = config.read_text()
    config.write_text(original[: len(original) // 3])
    results = copy / store.RESULTS_FILE
    rows = lines_of(results)
    foreign = json.dumps({**json.loads(rows[0]), "key": "0123456789abcdef"})
    results.write_text("".join(line + "\n" for line in [*rows, foreign]))
    damaged = snapshot(copy)

    with pytest.raises(SystemExit) as exit_info:
        resume(experiment_file, copy)
    assert exit_info.value.code == 2
    err = capsys.readouterr().err
    assert f"{config} is not readable JSON" in err and "beside 4 row(s)" in err and "--rebuild-config" in err
    assert snapshot(copy) == damaged   # refused: nothing written

    spy = RenderSpy(monkeypatch)
    assert main([str(experiment_file), "--out", str(copy), "--no-progress", "--rebuild-config"]) == 0
    err = capsys.readouterr().err
    assert spy.points == []
    assert (f"{config}: rebuilt from this command; kept 3 row(s) of its points, set 1 row(s) of other points "
            f"aside in {store.SET_ASIDE_FILE}") in err
    assert json.loads(config.read_text()) == json.loads(original)
    assert lines_of(results) == rows
    assert lines_of(copy / store.SET_ASIDE_FILE) == [json.dumps(json.loads(foreign), sort_keys=True)]


def test_rebuild_config_is_refused_where_it_has_no_one_folder(capsys):
    with pytest.raises(SystemExit) as exit_info:
        main(["stability", "--rebuild-config"])
    assert exit_info.value.code == 2 and "--rebuild-config applies to one folder" in capsys.readouterr().err


# ------------------------------------------------------------- the lock

def test_a_second_run_on_a_held_folder_is_refused_at_once_and_writes_nothing(experiment_file, copy, capsys):
    config = json.loads((copy / store.CONFIG_FILE).read_text())
    holder = store.OutputFolder(copy, config, resume=True)   # the first run, alive
    try:
        held = snapshot(copy)
        assert (copy / store.LOCK_FILE).read_text() == f"{os.getpid()}\n"
        start = time.perf_counter()
        assert resume(experiment_file, copy) == 2
        assert time.perf_counter() - start < 5
        assert capsys.readouterr().err == (f"{PROG}: error: {copy} is in use by another run (PID {os.getpid()}); "
                                           "wait for it to end, or choose another --out\n")
        assert snapshot(copy) == held
    finally:
        holder.close()
    assert (copy / store.LOCK_FILE).read_text() == ""


def test_stability_on_a_held_folder_is_refused_before_overwrite_removes_anything(tmp_path, capsys):
    """The stability studies share their folder's reference/ and findings: a second run,
    --overwrite included, is refused at once and leaves them as they are."""
    out = tmp_path / "stability"
    (out / "reference").mkdir(parents=True)
    (out / "reference" / "kept.exr").write_bytes(b"reference")
    with store.FolderLock(out):
        assert main(["stability", "--quick", "--out", str(out), "--overwrite", "--no-progress"]) == 2
    assert capsys.readouterr().err == (f"{PROG}: error: {out} is in use by another run (PID {os.getpid()}); "
                                       "wait for it to end, or choose another --out\n")
    assert (out / "reference" / "kept.exr").read_bytes() == b"reference"
    assert (out / store.LOCK_FILE).read_text() == ""


def test_a_stale_lock_is_taken_over_with_a_note(experiment_file, copy, capsys):
    dead = subprocess.Popen(["true"])
    dead.wait()
    (copy / store.LOCK_FILE).write_text(f"{dead.pid}\n")
    assert resume(experiment_file, copy) == 0
    assert f"{copy}: taking over the lock of run PID {dead.pid}, which is no longer running" in \
        capsys.readouterr().err
    assert (copy / store.LOCK_FILE).read_text() == ""


# ------------------------------------------------------------- SIGTERM

def test_a_run_beside_a_live_one_is_refused_and_sigterm_stops_that_one_like_ctrl_c(experiment_file, tmp_path,
                                                                                     capsys):
    """A sweep in a process of its own, slowed down: once a row exists, a second run on its
    folder is refused (exit 2, the first one's PID) and adds nothing; then SIGTERM to the
    first: exit 130, the run's line in runs.jsonl (naming SIGTERM) and the summary written,
    the finished rows whole."""
    out = tmp_path / "small"
    process = subprocess.Popen([sys.executable, "-m", "nlvrl.experiments", str(experiment_file), "--out", str(out),
                                "--no-progress"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                               env={**os.environ, "NLVRL_TEST_RENDER_SLEEP": "1"})
    results = out / store.RESULTS_FILE
    deadline = time.time() + 120
    while time.time() < deadline and process.poll() is None and not (results.is_file() and results.read_text()):
        time.sleep(0.05)
    second = main([str(experiment_file), "--out", str(out), "--no-progress", "--resume"])
    refusal = capsys.readouterr().err
    process.send_signal(signal.SIGTERM)
    _, err = process.communicate(timeout=120)
    assert second == 2 and refusal == (f"{PROG}: error: {out} is in use by another run (PID {process.pid}); "
                                       "wait for it to end, or choose another --out\n")
    assert process.returncode == 130, err[-3000:]
    assert "interrupted (SIGTERM): stopping after the current render" in err
    assert f"{PROG}: interrupted (SIGTERM); finished points, charts and summary are saved" in err
    rows = rows_of(out)
    assert 1 <= len(rows) < 3, "the sweep finished before the signal: the test saw nothing"
    assert all(store.row_damage(out, row) is None for row in rows)
    (run,) = store.read_jsonl(out / store.RUNS_FILE)   # the first run's line only
    assert run["interrupted"] == "SIGTERM" and run["rendered"] == len(rows)
    assert {row["run_id"] for row in rows} == {run["run_id"]}
    assert (out / "summary.md").is_file() and (out / store.LOCK_FILE).read_text() == ""


def test_help_names_rebuild_config(capsys):
    with pytest.raises(SystemExit):
        main(["--help"])
    assert "--rebuild-config" in capsys.readouterr().out


# ------------------------------------------------------------- bad experiment files

@pytest.mark.parametrize("source, tail", [
    ("PRESETS = {\n", ": syntax error at line 1: '{' was never closed"),
    ("PRESETS = []\n", ": PRESETS is of type list; it must be a dict of preset name to "
                       "nlvrl.experiments.config.Experiment"),
    ("X = 1\nPRESETS = {'quick': QUICK}\n", ": NameError at line 2: name 'QUICK' is not defined"),
    ("X = 1\n", " defines no PRESETS (a dict of preset name to nlvrl.experiments.config.Experiment: 'quick', "
               "'default', 'full')"),
    ("PRESETS = {'quick': 3}\n", ": PRESETS['quick'] is of type int, not nlvrl.experiments.config.Experiment"),
    ("PRESETS = {}\n", ": PRESETS has no preset 'quick'; it has: none"),
], ids=["syntax", "list", "missing name", "no PRESETS", "not an Experiment", "no such preset"])
def test_a_bad_experiment_file_is_one_line_naming_it_and_exit_2(tmp_path, capsys, source, tail):
    path = tmp_path / "bad.py"
    path.write_text(source)
    out = tmp_path / "out"
    assert main([str(path), "--quick", "--out", str(out), "--no-progress"]) == 2
    assert capsys.readouterr().err == f"{PROG}: error: experiment file {str(path)!r}{tail}\n"
    assert not out.exists()


def test_the_library_loader_names_a_bad_experiment_file_as_the_command_line_does(tmp_path):
    from nlvrl.experiments import load_experiment
    from nlvrl.experiments.config import ExperimentFileError
    path = tmp_path / "bad.py"
    path.write_text("PRESETS = []\n")
    with pytest.raises(ExperimentFileError, match=r"bad\.py'?: PRESETS is of type list"):
        load_experiment(str(path), "quick")
    with pytest.raises(ExperimentFileError, match="not found"):
        load_experiment(str(tmp_path / "missing.py"), "quick")
    with pytest.raises(ValueError, match="unknown experiment 'lazer'"):
        load_experiment("lazer")


def test_a_bad_experiment_file_shows_its_traceback_with_debug(tmp_path, capsys):
    path = tmp_path / "bad.py"
    path.write_text("PRESETS = {'quick': 1 / 0}\n")
    assert main([str(path), "--quick", "--out", str(tmp_path / "out"), "--debug"]) == 2
    err = capsys.readouterr().err
    assert "Traceback" in err and "ZeroDivisionError" in err
    assert err.splitlines()[-1] == (f"{PROG}: error: experiment file {str(path)!r}: ZeroDivisionError at line 1: "
                                    "division by zero")


def test_a_seed_beyond_32_bits_leaves_nothing_behind(experiment_file, tmp_path, capsys):
    with pytest.raises(SystemExit) as exit_info:
        main([str(experiment_file), "--seed", "99999999999", "--out", str(tmp_path / "run")])
    assert exit_info.value.code == 2 and "--seed" in capsys.readouterr().err
    assert not (tmp_path / "run").exists()
