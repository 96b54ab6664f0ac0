"""The experiments job: ``--quick`` runs end to end, resume after an
interruption, refusals, bad names, and the pieces they rest on.

Two runs carry most tests (module fixtures): the real cornell ``--quick``
sweep and a sweep of ``test_experiments_fake``, a tiny Python integrator
defined here that reports a ``record`` as nlvrl_vpm/nlvrl_vrl do, loaded
from an experiment file by path, beside a method whose plugin does not
exist. Films are tiny (≤ 32×32).
"""
import dataclasses
import json
import math
import pathlib
import shutil

import pytest

import nlvrl  # noqa: F401  (variant and plugins first)
import mitsuba as mi
import numpy as np

from nlvrl import io
from nlvrl.experiments import charts, load_experiment, runner, scenes_cornell, scenes_laser, stability, store
from nlvrl.experiments.__main__ import main
from nlvrl.experiments.config import REFERENCE_SEED_OFFSET, VOLPATH, Experiment, Reference, geometric

FAKE = "test_experiments_fake"
REAL_RENDER_POINT = runner.render_point
CHART_FILES = [f"{name}{suffix}" for name in charts.CHART_NAMES for suffix in (".png", ".svg")]


class FakeEstimator(mi.SamplingIntegrator):
    """0.5 ± noise/√(count/1000) (+0.25 with linear camera rays), with a record."""

    def __init__(self, props):
        super().__init__(props)
        self.count = int(props.get("vrl_count", 1000))
        self.linear = props.get("camera_rays", "curved") == "linear"
        props.get("seed", 0)
        props.get("max_leaves", 0)
        self.record = None

    def render(self, scene, sensor=0, seed=0, spp=0, develop=True, evaluate=True):
        image = super().render(scene, sensor, seed, spp, develop, evaluate)
        # No mean_cut_size and no photons: the runner must give NaN for them.
        self.record = {"trace_s": 0.001, "build_s": 0.002 * self.count / 1000, "render_s": 0.003,
                       "total_s": 0.005 + 0.002 * self.count / 1000, "map_bytes": 64 * self.count,
                       "emissions": self.count // 10, "vrls": self.count, "queries": 4096}
        return image

    def sample(self, scene, sampler, ray, medium=None, active=True):
        value = 0.5 + 0.25 * self.linear + (sampler.next_1d() - 0.5) / math.sqrt(self.count / 1000)
        return mi.Spectrum(value), mi.Bool(True), []

    def aov_names(self):
        return []

    def to_string(self):
        return "FakeEstimator[]"


mi.register_integrator(FAKE, lambda props: FakeEstimator(props))

FAKE_EXPERIMENT = f'''
from dataclasses import replace
from nlvrl.experiments.config import Experiment, Method, Reference, SppStudy

LC = Method("fake_lc", "Fake LC", {{"type": "{FAKE}"}}, count_param="vrl_count", camera_rays=("linear", "curved"))
SLC = Method("fake_slc1", "Fake SLC 1", {{"type": "{FAKE}", "max_leaves": 1}}, count_param="vrl_count")
MISSING = Method("missing", "No such plugin", {{"type": "test_experiments_no_such_plugin"}}, count_param="vrl_count")
FULL = Experiment(name="fake", scene="cornell", resolution=(16, 16), methods=(LC, SLC, MISSING),
                  references=(Reference(LC, spp=16, note="the fake's own most converged render"),),
                  counts={{"vrl_count": (1000, 4000, 16000)}},
                  spp_study=SppStudy(methods=("fake_slc1",), count=1000, spp_values=(1, 2, 4)))
QUICK = replace(FULL, counts={{"vrl_count": (1000, 4000)}})
PRESETS = {{"full": FULL, "default": FULL, "quick": QUICK}}
'''


class RenderSpy:
    """Wraps runner.render_point: records what is rendered, can interrupt."""

    def __init__(self, monkeypatch, interrupt_at=None):
        self.points = []
        self.interrupt_at = interrupt_at
        monkeypatch.setattr(runner, "render_point", self)

    def __call__(self, point, scene_cache):
        if self.interrupt_at is not None and len(self.points) + 1 == self.interrupt_at:
            raise KeyboardInterrupt
        self.points.append(point)
        return REAL_RENDER_POINT(point, scene_cache)


def rows_of(folder):
    return store.read_jsonl(pathlib.Path(folder) / store.RESULTS_FILE)


def usage_error(capsys, argv):
    """Run main, expect argparse's exit 2; returns stderr."""
    with pytest.raises(SystemExit) as exit_info:
        main(argv)
    assert exit_info.value.code == 2
    return capsys.readouterr().err


@pytest.fixture(scope="module")
def cornell_quick(tmp_path_factory):
    out = tmp_path_factory.mktemp("cornell") / "run"
    assert main(["cornell", "--quick", "--out", str(out), "--no-progress"]) == 0
    return out


@pytest.fixture(scope="module")
def fake_file(tmp_path_factory):
    path = tmp_path_factory.mktemp("fake_experiment") / "fake_sweep.py"
    path.write_text(FAKE_EXPERIMENT)
    return path


@pytest.fixture(scope="module")
def fake_quick(tmp_path_factory, fake_file):
    out = tmp_path_factory.mktemp("fake") / "run"
    assert main([str(fake_file), "--quick", "--out", str(out), "--no-progress"]) == 0
    return out


# ------------------------------------------------------------ quick runs

def test_cornell_quick_writes_every_available_point(cornell_quick):
    experiment = load_experiment("cornell", "quick")
    available = [p for p in experiment.points() if runner.missing_plugin(p.plugin) is None]
    assert available, "nlvrl_volpath at least must be registered"
    rows = rows_of(cornell_quick)
    assert sorted(r["key"] for r in rows) == sorted(p.key() for p in available)
    for row in rows:
        for name in ("rmse", "relative_mse", "wall_s", "total_s"):
            assert math.isfinite(row[name]) and row[name] >= 0, (name, row)
        assert (cornell_quick / row["exr"]).is_file() and (cornell_quick / row["png"]).is_file()
    # The path tracer's error falls with spp (1 → 16: 4× fewer, about halves twice).
    path_tracer = sorted((r for r in rows if r["method"] == "volpath"), key=lambda r: r["spp"])
    assert path_tracer[-1]["rmse"] < path_tracer[0]["rmse"]


def test_cornell_quick_writes_charts_summary_and_provenance(cornell_quick):
    for name in CHART_FILES:
        assert (cornell_quick / "charts" / name).stat().st_size > 1000, name
    summary = (cornell_quick / "summary.md").read_text()
    assert "## Reference" in summary and "nlvrl_volpath" in summary and "Equal-time comparison" in summary
    assert "radiance model basic" in summary   # the default model, for the sweep and its reference
    # One path-traced reference serves every camera-ray model.
    references = store.load_references(cornell_quick)
    assert "curved" in references and len({p["key"] for p in references.values()}) == 1
    provenance = references["curved"]
    assert provenance["plugin"] == "nlvrl_volpath" and provenance["spp"] == 256
    assert provenance["seed"] == REFERENCE_SEED_OFFSET and provenance["wall_s"] > 0
    assert (cornell_quick / provenance["exr"]).is_file()
    # Its own noise, from two independent halves, is recorded and held against the methods' errors.
    best = min(r["rmse"] for r in rows_of(cornell_quick) if r["role"] == "sweep")
    assert 0 < provenance["noise_rmse"] < best
    assert "the reference's own noise" in summary and "the best method's RMSE" in summary
    config = json.loads((cornell_quick / "config.json").read_text())
    assert config["preset"] == "quick"
    assert config["experiment"] == scenes_cornell.QUICK.to_dict()
    assert len(config["points"]) == len(scenes_cornell.QUICK.points())
    # Methods that could not run are named with the reason.
    unavailable = store.read_jsonl(cornell_quick / store.RUNS_FILE)[-1]["unavailable"]
    for name, reason in unavailable.items():
        assert f"`{name}`: {reason}" in summary


def test_resume_after_interruption_renders_only_the_lost_point(cornell_quick, tmp_path, monkeypatch):
    out = tmp_path / "copy"
    shutil.copytree(cornell_quick, out)
    results = out / store.RESULTS_FILE
    lines = results.read_text().splitlines(keepends=True)
    lost = json.loads(lines[-1])["key"]
    # The last row is gone and the interrupted append left half a line.
    results.write_text("".join(lines[:-1]) + lines[-1][: len(lines[-1]) // 2])
    reference_before = (out / "references.json").read_text()

    spy = RenderSpy(monkeypatch)
    assert main(["cornell", "--quick", "--out", str(out), "--resume", "--no-progress"]) == 0
    assert [p.key() for p in spy.points] == [lost]  # no reference, no finished point again
    rows = rows_of(out)
    assert sorted(r["key"] for r in rows) == sorted(json.loads(line)["key"] for line in lines)
    assert len({r["run_id"] for r in rows if r["key"] == lost} - {r["run_id"] for r in rows if r["key"] != lost}) == 1
    assert (out / "references.json").read_text() == reference_before

    spy.points.clear()
    assert main(["cornell", "--quick", "--out", str(out), "--resume", "--no-progress"]) == 0
    assert spy.points == []


def test_refuses_a_finished_folder_without_resume_or_overwrite(cornell_quick, capsys):
    err = usage_error(capsys, ["cornell", "--quick", "--out", str(cornell_quick)])
    assert "--resume" in err and "--overwrite" in err


def test_refuses_a_different_configuration_unless_overwrite(cornell_quick, tmp_path, capsys):
    out = tmp_path / "copy"
    shutil.copytree(cornell_quick, out)
    err = usage_error(capsys, ["cornell", "--quick", "--out", str(out), "--seed", "5", "--resume"])
    assert "different configuration" in err and "seed" in err
    err = usage_error(capsys, ["laser", "--quick", "--out", str(out)])
    assert "different configuration" in err
    assert rows_of(out) == rows_of(cornell_quick)

    assert main(["cornell", "--quick", "--out", str(out), "--seed", "5", "--overwrite", "--methods", "volpath",
                 "--no-progress"]) == 0
    rows = rows_of(out)
    assert rows and all(r["seed"] == 5 and r["method"] == "volpath" for r in rows)
    assert json.loads((out / "config.json").read_text())["experiment"]["seed"] == 5


def test_unknown_names_list_the_known_ones(tmp_path, capsys):
    err = usage_error(capsys, ["atlantis", "--quick"])
    assert "atlantis" in err and all(name in err for name in ("laser", "mirage", "cornell", "all", "stability"))
    out = tmp_path / "never"
    err = usage_error(capsys, ["cornell", "--quick", "--out", str(out), "--methods", "volpath,warp_drive"])
    assert "warp_drive" in err and "vrl_salc10" in err and "volpath" in err
    assert not out.exists()
    err = usage_error(capsys, ["stability", "--quick", "--out", str(out), "--studies", "tir_lines,nope"])
    assert "nope" in err and "slc_leaves" in err
    err = usage_error(capsys, ["all", "--quick", "--out", str(out), "--methods", "nope"])
    assert "nope" in err and "vpm" in err
    err = usage_error(capsys, ["stability", "--quick", "--rebuild-reference"])
    assert "--rebuild-reference applies to one experiment" in err


def test_help_explains_every_option(capsys):
    with pytest.raises(SystemExit) as exit_info:
        main(["--help"])
    assert exit_info.value.code == 0
    text = capsys.readouterr().out
    for option in ("--out", "--quick", "--full", "--resume", "--overwrite", "--rebuild-reference", "--methods",
                   "--seed", "--studies", "--radiance", "laser", "mirage", "cornell", "all", "stability"):
        assert option in text


# ------------------------------------------- methods with a record (fake)

def test_fake_sweep_reads_records_and_scores_per_camera_ray_model(fake_quick, fake_file):
    experiment = load_experiment(str(fake_file), "quick")
    rows = rows_of(fake_quick)
    expected = [p for p in experiment.points() if p.method != "missing"]
    assert sorted(r["key"] for r in rows) == sorted(p.key() for p in expected)
    references = store.load_references(fake_quick)
    assert set(references) == {"linear", "curved"}
    for row in rows:
        assert row["reference"] == references[row["camera_rays"]]["key"]
        assert row["total_source"] == "record" and row["vrls"] == row["count"]
        assert row["mean_cut_size"] is None and row["photons"] is None  # not in the record
        assert row["wall_s"] > 0 and math.isfinite(row["rmse"])
        # Scored against its own camera-ray model's reference: the 0.25 offset cancels (σ ≈ 0.04).
        assert abs(row["mean_relative_bias"]) < 0.2
    loaded = charts.load_results(fake_quick)
    assert all(math.isnan(r["mean_cut_size"]) for r in loaded.rows)
    lc = sorted((r for r in rows if r["method"] == "fake_lc" and r["camera_rays"] == "curved"),
                key=lambda r: r["count"])
    assert lc[-1]["rmse"] < lc[0]["rmse"]  # 4× the count: half the noise
    assert len(loaded.spp_rows()) == 3
    summary = (fake_quick / "summary.md").read_text()
    assert "`missing`: test_experiments_no_such_plugin is not registered" in summary
    assert "Equal-time comparison, linear camera rays" in summary
    assert "| Total emissions |" in summary and "Finding:" in summary
    for name in CHART_FILES:
        assert (fake_quick / "charts" / name).is_file()


def test_log_log_slope_recovers_a_power_law():
    counts = [1000, 2000, 4000, 8000]
    assert charts.log_log_slope(counts, [3.0 * c ** 0.5 for c in counts]) == pytest.approx(0.5)
    assert charts.log_log_slope(counts, [7.0 / c for c in counts]) == pytest.approx(-1.0)
    assert charts.log_log_slope([1000, 1000], [1.0, 2.0]) is None        # one count
    assert charts.log_log_slope(counts, [1.0, 0.0, 1.0, 1.0]) is None    # no logarithm of 0


def test_summary_gives_each_count_sweeps_slopes(fake_quick):
    """The fake LC's noise halves at 4× the count: its RMSE slope is near −0.5, and the summary says so."""
    lines = charts.scaling_lines(charts.load_results(fake_quick).sweep_rows())
    row = next(line for line in lines if line.startswith("| Fake LC (curved) |"))
    rmse_slope = float(row.strip("| ").split("|")[-1])
    assert -0.8 < rmse_slope < -0.25, row
    assert "## Scaling with the count" in (fake_quick / "summary.md").read_text()


def test_interrupted_run_resumes_without_repeating_points(fake_file, tmp_path, monkeypatch):
    out = tmp_path / "run"
    # Renders: the curved and linear references (two independent halves each), the first
    # series' untimed warm-up and its first point, then the interruption during the second point.
    spy = RenderSpy(monkeypatch, interrupt_at=7)
    assert main([str(fake_file), "--quick", "--out", str(out), "--no-progress"]) == 130
    first = [p.key() for p in spy.points]
    assert [p.role for p in spy.points] == ["reference"] * 4 + ["sweep", "sweep"]
    assert first[4] == first[5]  # warm-up, then the timed render
    assert [r["key"] for r in rows_of(out)] == first[5:]

    resumed = RenderSpy(monkeypatch)
    assert main([str(fake_file), "--quick", "--out", str(out), "--resume", "--no-progress"]) == 0
    again = [p.key() for p in resumed.points]
    assert not set(again) & set(first)  # neither the references nor the finished point
    experiment = load_experiment(str(fake_file), "quick")
    remaining = [p for p in experiment.points() if p.method != "missing" and p.key() not in first]
    # Each remaining point once, plus one untimed warm-up per series.
    assert len(again) == len(remaining) + len({p.series for p in remaining})
    assert sorted(r["key"] for r in rows_of(out)) == sorted(
        p.key() for p in experiment.points() if p.method != "missing")
    assert all(r["warm_up"] for r in rows_of(out))


# ------------------------------------------------ shipped references (fake)

@pytest.fixture
def shipped(tmp_path, monkeypatch):
    """An empty folder in place of the references that ship with the package."""
    directory = tmp_path / "shipped"
    monkeypatch.setattr(store, "SHIPPED_REFERENCES", directory)
    return directory


def rebuild_argv(fake_file, tmp_path, *extra):
    return [str(fake_file), "--quick", "--rebuild-reference", "--no-progress", "--out", str(tmp_path / "unused"),
            *extra]


def test_a_shipped_reference_with_the_same_key_is_copied_not_rendered(fake_file, shipped, tmp_path, monkeypatch):
    spy = RenderSpy(monkeypatch)
    argv = rebuild_argv(fake_file, tmp_path)
    assert main(argv) == 0
    assert [p.role for p in spy.points] == ["reference"] * 4   # two models, two parts each
    built = store.shipped_references("fake", "quick", shipped)
    assert sorted(p["camera_rays"] for p in built.values()) == ["curved", "linear"]
    for stem, provenance in built.items():
        # Provenance: command, commit, seeds, time.
        by = provenance["built_by"]
        assert by["command"] == "python -m nlvrl.experiments " + " ".join(argv) and by["preset"] == "quick"
        assert len(by["commit"]) == 40 and isinstance(by["dirty"], list) and by["machine"]
        assert by["started_at"] <= provenance["finished_at"] and provenance["wall_s"] > 0
        assert provenance["parts"] == 2 and len(set(provenance["part_seeds"])) == 2
        assert provenance["seed"] == REFERENCE_SEED_OFFSET and provenance["shipped"]
        assert len(provenance["part_region_means"]) == 2 and not (shipped / f"{stem}.parts").exists()

    spy.points.clear()
    out = tmp_path / "run"
    assert main([str(fake_file), "--quick", "--out", str(out), "--no-progress"]) == 0
    assert "reference" not in {p.role for p in spy.points}
    references = store.load_references(out)
    for mode, provenance in references.items():
        assert built[pathlib.Path(provenance["exr"]).stem]["key"] == provenance["key"] and provenance["shipped"]
        name = pathlib.Path(provenance["exr"]).name
        assert (out / provenance["exr"]).read_bytes() == (shipped / name).read_bytes()
    assert all(r["reference_sha256"] == references[r["camera_rays"]]["exr_sha256"] for r in rows_of(out))
    assert "shipped with the package" in (out / "summary.md").read_text()


def test_a_shipped_reference_of_another_key_or_part_count_is_not_used(fake_file, shipped, tmp_path, monkeypatch):
    assert main(rebuild_argv(fake_file, tmp_path, "--seed", "5")) == 0   # another key: another seed
    spy = RenderSpy(monkeypatch)
    out = tmp_path / "run"
    assert main([str(fake_file), "--quick", "--out", str(out), "--no-progress"]) == 0
    assert [p.role for p in spy.points][:4] == ["reference"] * 4
    assert not any(p.get("shipped") for p in store.load_references(out).values())

    # The same key, but the mean of three parts where the experiment asks for two.
    assert main(rebuild_argv(fake_file, tmp_path)) == 0
    for path in shipped.glob("*.json"):
        provenance = json.loads(path.read_text())
        path.write_text(json.dumps({**provenance, "parts": 3}))
    spy.points.clear()
    assert main([str(fake_file), "--quick", "--out", str(tmp_path / "again"), "--no-progress"]) == 0
    assert [p.role for p in spy.points][:4] == ["reference"] * 4


def test_an_interrupted_rebuild_resumes_from_its_finished_parts(fake_file, shipped, tmp_path, monkeypatch, capsys):
    argv = rebuild_argv(fake_file, tmp_path)
    first = RenderSpy(monkeypatch, interrupt_at=2)   # the first reference's second part
    assert main(argv) == 130
    assert "finished parts are kept" in capsys.readouterr().err
    (kept,) = first.points
    assert not store.shipped_references("fake", "quick", shipped)

    again = RenderSpy(monkeypatch)
    assert main(argv) == 0
    experiment = load_experiment(str(fake_file), "quick")
    jobs = runner.experiment_sweep(experiment, "quick", log=lambda message: None).references
    expected = [part.key() for mode in sorted(jobs) for part in runner.reference_parts(jobs[mode].point)]
    assert expected[0] == kept.key() and [p.key() for p in again.points] == expected[1:]
    curved = jobs["curved"].point
    image = io.read_exr(shipped / f"{curved.stem}.exr")[0]
    parts = [REAL_RENDER_POINT(part, runner.SceneCache()).image for part in runner.reference_parts(curved)]
    np.testing.assert_allclose(image, (parts[0].astype(np.float64) + parts[1]) / 2, rtol=1e-6)


# ----------------------------------------------------------- the pieces

def test_presets_derive_and_full_has_the_thesis_ranges():
    for module in (scenes_laser, scenes_cornell):
        full, default, quick = module.FULL, module.DEFAULT, module.QUICK
        assert quick.methods is default.methods is full.methods  # derived, not copied
        assert full.counts["vrl_count"][0] == 1000 and full.counts["vrl_count"][-1] == 128_000
        assert full.counts["volume_photons"][0] == 1000 and full.counts["volume_photons"][-1] == 8_000_000
        assert len(quick.points()) < len(default.points()) < len(full.points())
    assert geometric(1000, 8_000_000)[-2:] == (4_096_000, 8_000_000)
    names = {m.name for m in scenes_laser.FULL.methods}
    assert {"vpm", "vrl", "vrl_lc", "vrl_slc1", "vrl_slc10", "vrl_alc", "vrl_salc1", "vrl_salc10"} <= names
    modes = {p.camera_rays for p in scenes_laser.FULL.points()}
    assert modes == {"linear", "curved"}


def test_point_keys_are_stable_and_cover_what_makes_the_image():
    experiment = Experiment(name="k", scene="cornell", resolution=(8, 8), methods=(VOLPATH,),
                            references=(Reference(VOLPATH, spp=4),), spp_values=(1, 2))
    one, two = experiment.points()
    assert one.key() != two.key()
    relabelled = dataclasses.replace(experiment, methods=(dataclasses.replace(VOLPATH, label="PT"),))
    assert relabelled.points()[0].key() == one.key()
    assert experiment.reference_for(experiment.references[0], "linear").seed == REFERENCE_SEED_OFFSET
    assert one.key() == experiment.points()[0].key()  # deterministic


def test_the_radiance_model_reaches_every_point_and_its_key():
    experiment = Experiment(name="k", scene="cornell", resolution=(8, 8), methods=(VOLPATH,),
                            references=(Reference(VOLPATH, spp=4),))
    plain = dataclasses.replace(experiment, radiance="plain")
    basic_point, plain_point = experiment.points()[0], plain.points()[0]
    assert basic_point.scene_overrides["medium"]["radiance"] == "basic"
    assert plain_point.scene_overrides["medium"]["radiance"] == "plain"
    assert basic_point.key() != plain_point.key()
    assert plain.reference_for(plain.references[0], "curved").scene_overrides["medium"]["radiance"] == "plain"
    with pytest.raises(ValueError, match="radiance.*allowed: basic, plain"):
        dataclasses.replace(experiment, radiance="physical")


def test_an_unknown_radiance_model_on_the_command_line_is_refused(capsys):
    with pytest.raises(SystemExit) as exit_info:
        main(["laser", "--radiance", "physical"])
    assert exit_info.value.code == 2 and "--radiance" in capsys.readouterr().err


def test_jsonl_append_and_torn_line_repair(tmp_path):
    path = tmp_path / "rows.jsonl"
    store.append_line(path, {"a": 1, "b": float("nan"), "c": np.float32(2.5)})
    store.append_line(path, {"a": 2})
    with open(path, "a") as file:
        file.write('{"a": 3, "b"')
    assert [r["a"] for r in store.read_jsonl(path)] == [1, 2]
    assert store.read_jsonl(path)[0]["b"] is None and store.read_jsonl(path)[0]["c"] == 2.5
    assert store.repair_jsonl(path) and path.read_text().endswith("}\n")
    assert not store.repair_jsonl(path)


def test_stability_quick_writes_findings_and_charts(tmp_path):
    out = tmp_path / "stability"
    assert main(["stability", "--quick", "--out", str(out), "--no-progress"]) == 0
    findings = (out / stability.FINDINGS_FILE).read_text()
    for name in stability.STUDY_NAMES:
        assert f"**{name}**" in findings
        assert (out / "charts" / f"{name}.png").is_file() and (out / "charts" / f"{name}.svg").is_file()
    assert "layers, TIR on" in findings
    rows = rows_of(out / "tir_lines")
    assert {r["scene"] for r in rows} == {"cornell", "mirage"}
    assert all(0 <= r["tir_fraction"] <= 1 and math.isfinite(r["rmse"]) for r in rows)
    # Studies whose integrators are missing say so; the others have rows.
    for study in stability.QUICK.studies:
        line = next(line for line in findings.splitlines() if f"**{study.name}**" in line)
        runnable = [p for p in study.experiment.points() if runner.missing_plugin(p.plugin) is None]
        assert rows_of(out / study.name) if runnable else "skipped" in line and "not registered" in line


def test_the_equal_time_finding_compares_only_points_within_the_target():
    """A method whose fastest point took 10× the target time cannot win the equal-time finding;
    it is named as having no point within the target."""
    from nlvrl.experiments.charts import finding
    chosen = {"VRL LC": {"rmse": 0.02, "total_s": 0.16}, "VRL SLC 10": {"rmse": 0.01, "total_s": 1.54},
              "VPM": {"rmse": 0.03, "total_s": 0.1}}
    line = finding(0.165, chosen)
    assert "lowest RMSE is VRL LC's" in line and "next is VPM" in line
    assert "VRL SLC 10: no point at or below the target time" in line


def test_an_unwritable_out_is_refused_before_any_work():
    import subprocess
    import sys
    result = subprocess.run([sys.executable, "-m", "nlvrl.experiments", "laser", "--quick", "--out",
                             "/proc/nlvrl-cannot-write-here"], capture_output=True, text=True, timeout=120)
    assert result.returncode == 2
    assert "cannot write --out" in result.stderr and "Traceback" not in result.stderr


def test_a_render_that_mitsubas_own_handler_cancelled_stops_the_sweep(monkeypatch):
    """A SIGINT that reaches Mitsuba's C-level handler during a render cancels the integrator
    without Python seeing it: render_point must still discard that render and stop."""
    point = scenes_laser.QUICK.points()[0]
    real_render = mi.render

    def cancelled_render(scene, integrator, **kwargs):
        image = real_render(scene, integrator=integrator, **kwargs)
        integrator.cancel()   # what Mitsuba's handler does on a SIGINT
        return image

    monkeypatch.setattr(runner.mi, "render", cancelled_render)
    with runner.Interrupt():
        with pytest.raises(KeyboardInterrupt):
            runner.render_point(point, runner.SceneCache())
        assert runner.Interrupt.requested


def test_a_seed_beyond_32_bits_is_refused_before_anything_is_written(capsys, tmp_path):
    """It ended in a raw traceback and left config.json and an empty reference/ behind."""
    message = usage_error(capsys, ["laser", "--seed", "99999999999", "--out", str(tmp_path / "run")])
    assert "--seed" in message and "[0, 4294967295]" in message
    assert not (tmp_path / "run").exists()


def pooled_region_test(shipped_parts, shipped_emissions, quick_parts, quick_emissions):
    """Per region (and for the whole image), t = (quick mean − shipped mean) / its standard error,
    both from the same estimator's per-emission variance pooled over the two sets of parts, and
    the Bonferroni threshold on |t| for a false alarm rate of 1e-3 over all of them."""
    from scipy import stats
    tests = []
    for a, b in ((shipped_parts, quick_parts), (shipped_parts.mean(axis=(1, 2)), quick_parts.mean(axis=(1, 2)))):
        a, b = a.reshape(len(a), -1), b.reshape(len(b), -1)
        # Each part's variance is per-emission variance / its emissions.
        pooled = (a.var(axis=0, ddof=1) * (len(a) - 1) * shipped_emissions
                  + b.var(axis=0, ddof=1) * (len(b) - 1) * quick_emissions) / (len(a) + len(b) - 2)
        error = np.sqrt(pooled / (len(a) * shipped_emissions) + pooled / (len(b) * quick_emissions))
        tests.append((b.mean(axis=0) - a.mean(axis=0)) / error)
    t = np.concatenate(tests)
    return t, stats.t.ppf(1 - 1e-3 / (2 * len(t)), len(shipped_parts) + len(quick_parts) - 2)


@pytest.mark.slow
def test_a_quick_rebuild_agrees_with_the_shipped_laser_reference():
    """The light tracer's reference of the default laser preset, as it ships, against a rebuild of
    1/32 its emissions under other seeds: no region differs beyond noise; scaled by 1.05 it does."""
    candidate, job = runner.choose_reference(scenes_laser.DEFAULT, "linear")
    assert candidate.method.plugin == "nlvrl_lighttrace"
    provenance, problem = store.reference_in(store.SHIPPED_REFERENCES, job.point)
    assert provenance is not None, problem or "none shipped: python -m nlvrl.experiments laser --rebuild-reference"
    shipped_parts = np.array(provenance["part_region_means"])
    emissions = candidate.count // 16
    quick = dataclasses.replace(scenes_laser.DEFAULT, seed=777)   # seeds the shipped parts did not use
    point = quick.reference_for(dataclasses.replace(candidate, count=emissions), "linear")
    scene_cache = runner.SceneCache()
    with runner.Interrupt():   # a stop request left by an earlier test does not carry over
        quick_parts = np.array([runner.region_means(runner.render_point(part, scene_cache).image)
                                for part in runner.reference_parts(point, 8)])
    t, threshold = pooled_region_test(shipped_parts, candidate.count, quick_parts, emissions)
    assert np.all(np.abs(t) < threshold), (t, threshold)
    # Power: a copy 5% brighter (a wrong weight, a lost factor) is rejected.
    t, threshold = pooled_region_test(shipped_parts * 1.05, candidate.count, quick_parts, emissions)
    assert np.any(np.abs(t) > threshold), (t, threshold)
