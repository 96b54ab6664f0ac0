"""Stability studies: where the methods break, each with a chart and a one-line finding.

``python -m nlvrl.experiments stability`` runs, each into its own subfolder
of the output folder (``results/stability``):

- ``tir_lines``: index-grid resolution (layers) against artificial total
  internal reflection lines [thesis §9.1]. Every point is an
  ``nlvrl_volpath`` render scored against the finest grid's, and its row
  adds the fraction of camera rays with TIR, counted by marching them
  through the medium without scattering (:func:`nlvrl.media.paths.count_tir`).
- ``vrl_singularities``: VRLs passing near camera rays (the 1/w² kernel),
  uniform against importance sampling: RMSE and the share of the squared
  error in the worst 1% of pixels (``error_top1_share``).
- ``few_photons``: VPM with too few photons, at three gathering radii:
  RMSE and mean relative bias against the photon count.
- ``slc_leaves``: stochastic lightcuts with few leaf evaluations against
  LC and brute force: RMSE and time against ``max_leaves``.

The last three run on the laser tank (multiple scattering, the laser
scene's reference). Every study runs through the scene sweeps' run loop
(:func:`nlvrl.experiments.runner.run_sweep`), so rows, references and
resume work as there; the laser studies' references live in
``stability/reference`` and are shared by them. ``findings.md`` collects
the findings; ``charts/<study>.png|svg`` the charts.
"""
import dataclasses
import operator
import pathlib
import shutil
import sys
import time
from dataclasses import replace
from typing import Mapping

import numpy as np
from matplotlib.figure import Figure

from nlvrl.experiments import charts, runner, scenes_laser, store
from nlvrl.experiments.config import VOLPATH, VRL_BRUTE, VRL_LC, Experiment, Method, Reference, vrl_slc
from nlvrl.media.paths import count_tir, pixel_rays

STUDY_NAMES = ("tir_lines", "vrl_singularities", "few_photons", "slc_leaves")
COUNT_AXIS = {"vrl_singularities": "VRLs", "few_photons": "volume photons"}
FINDINGS_FILE = "findings.md"


# ------------------------------------------------------------ definitions

@dataclasses.dataclass(frozen=True)
class TirScene:
    """One scene of the TIR study."""
    scene: str
    resolution: tuple
    overrides: Mapping = dataclasses.field(default_factory=dict)
    """Scene-builder overrides besides the medium's ``ior_res``."""


@dataclasses.dataclass(frozen=True)
class TirStudy:
    """Index-grid resolution against TIR lines."""
    scenes: tuple
    """:class:`TirScene` objects."""
    ior_res: tuple
    """Layer counts to test."""
    reference_ior_res: int
    """Layer count of the reference render (finer than all tested)."""
    spp: int
    reference_spp: int
    max_depth: int = 16
    seed: int = 0

    def experiment(self, tir_scene, ior_res):
        """The one-point path-tracer experiment of ``tir_scene`` at ``ior_res`` layers."""
        medium = {**tir_scene.overrides.get("medium", {}), "ior_res": int(ior_res)}
        return Experiment(name=f"tir_lines_{tir_scene.scene}", scene=tir_scene.scene,
                          resolution=tir_scene.resolution, methods=(VOLPATH,),
                          references=(Reference(VOLPATH, spp=self.reference_spp, note=self.reference_note),),
                          scene_overrides={**tir_scene.overrides, "medium": medium},
                          plugin_params={"nlvrl_volpath": {"max_depth": self.max_depth}},
                          spp_values=(self.spp,), seed=self.seed)

    @property
    def reference_note(self):
        return f"{VOLPATH.label}, {self.reference_ior_res} index layers"

    def to_dict(self):
        return store.json_ready(dataclasses.asdict(self))


@dataclasses.dataclass(frozen=True)
class Study:
    """A sweep study: an experiment, its chart and its finding."""
    name: str
    experiment: Experiment
    x: str
    """Row field on the chart's x axis (``count`` or ``max_leaves``)."""
    metrics: tuple
    """Row fields charted, one panel each."""


def vrl_uniform(camera_rays=("linear",)):
    return Method("vrl_uniform", "VRL uniform", {**VRL_BRUTE.integrator, "sampling": "uniform"},
                  count_param="vrl_count", camera_rays=camera_rays)


def vpm_radius(factor, radius):
    return Method(f"vpm_r{factor:g}x", f"VPM radius ×{factor:g}", {"type": "nlvrl_vpm", "volume_radius": radius * factor},
                  count_param="volume_photons", camera_rays=("linear",))


def laser_studies(base, vrl_counts, photon_counts, slc_count, leaves=(1, 2, 4, 10, 32)):
    """The three laser-tank studies derived from the laser preset ``base``.

    Linear camera rays throughout: the studies isolate the VRL and photon
    estimators from the curved camera path.
    """
    linear = ("linear",)
    radius = base.plugin_params["nlvrl_vpm"]["volume_radius"]
    # One reference shared by the three (same key): the laser's VRL one at 8× the largest VRL count
    # (the studies follow the methods' error with their count, not their bias).
    references = tuple(replace(r, count=8 * max(vrl_counts), camera_rays=linear)
                       for r in base.references if r.method.count_param == "vrl_count")
    common = dict(references=references, spp_study=None, bias_check=None)
    return (
        Study("vrl_singularities", replace(
            base, name="vrl_singularities",
            methods=(vrl_uniform(), replace(VRL_BRUTE, label="VRL importance", camera_rays=linear)),
            counts={"vrl_count": tuple(vrl_counts)}, **common), x="count", metrics=("rmse", "error_top1_share")),
        Study("few_photons", replace(
            base, name="few_photons", methods=tuple(vpm_radius(f, radius) for f in (0.5, 1, 2)),
            counts={"volume_photons": tuple(photon_counts)}, **common),
            x="count", metrics=("rmse", "mean_relative_bias")),
        Study("slc_leaves", replace(
            base, name="slc_leaves",
            methods=(*(vrl_slc(n, linear) for n in leaves), replace(VRL_LC, camera_rays=linear),
                     replace(VRL_BRUTE, camera_rays=linear)),
            counts={"vrl_count": (int(slc_count),)}, **common), x="max_leaves", metrics=("rmse", "total_s")),
    )


@dataclasses.dataclass(frozen=True)
class StabilityPreset:
    tir: TirStudy
    studies: tuple


FULL = StabilityPreset(
    tir=TirStudy(scenes=(TirScene("cornell", (128, 128)), TirScene("mirage", (256, 128), {"fog": False})),
                 ior_res=(10, 20, 40, 80, 160, 320, 640, 1280, 2560), reference_ior_res=5120,
                 spp=64, reference_spp=1024),
    studies=laser_studies(scenes_laser.FULL, vrl_counts=(1000, 4000, 16_000, 64_000),
                          photon_counts=(1000, 4000, 16_000, 64_000, 256_000, 1_000_000), slc_count=16_000),
)
DEFAULT = replace(
    FULL,
    tir=replace(FULL.tir, scenes=(replace(FULL.tir.scenes[0], resolution=(48, 48)),
                                  replace(FULL.tir.scenes[1], resolution=(96, 48))),
                ior_res=(10, 40, 160, 640, 2560), spp=16, reference_spp=128),
    studies=laser_studies(scenes_laser.DEFAULT, vrl_counts=(1000, 4000, 16_000),
                          photon_counts=(1000, 4000, 16_000, 64_000), slc_count=4000),
)
QUICK = replace(
    DEFAULT,
    tir=replace(DEFAULT.tir, scenes=(replace(DEFAULT.tir.scenes[0], resolution=(24, 24)),
                                     replace(DEFAULT.tir.scenes[1], resolution=(32, 16))),
                ior_res=(10, 40, 160), reference_ior_res=640, spp=8, reference_spp=32),
    studies=laser_studies(replace(scenes_laser.QUICK, resolution=(24, 24)), vrl_counts=(500, 2000),
                          photon_counts=(1000, 10_000), slc_count=1000, leaves=(1, 10)),
)
PRESETS = {"full": FULL, "default": DEFAULT, "quick": QUICK}


# -------------------------------------------------------------- TIR study

def tir_sweep(study, preset):
    """The TIR study as one sweep: every scene at every layer count, each scene's points
    scored against its finest grid, each row with :func:`tir_fields`.

    No warm-up: the study charts errors and TIR, not times.
    """
    points = tuple(study.experiment(tir_scene, layers).points()[0]
                   for tir_scene in study.scenes for layers in study.ior_res)
    references = {tir_scene.scene: runner.ReferenceJob(reference_point(study, tir_scene), study.reference_note)
                  for tir_scene in study.scenes}
    identity = {"format": store.FORMAT_VERSION, "preset": preset,
                "experiment": {"name": "tir_lines", **study.to_dict()}}
    return runner.Sweep(name="tir_lines", identity=identity, points=points, references=references,
                        group=operator.attrgetter("scene"), methods=(VOLPATH.name,), extra_fields=tir_fields)


def tir_fields(point, scene):
    """The TIR study's row fields: the point's layer count and how its camera rays, marched
    through ``scene`` without scattering, meet total internal reflection."""
    start = time.perf_counter()
    rays, inside = pixel_rays(scene)
    tir = count_tir(scene, rays.o, rays.d, inside)
    return {"ior_res": int(point.scene_overrides["medium"]["ior_res"]), "tir_fraction": float(np.mean(tir > 0)),
            "tir_per_affected_ray": float(tir[tir > 0].mean()) if np.any(tir > 0) else 0.0,
            "march_s": time.perf_counter() - start}


def reference_point(study, tir_scene):
    """The TIR study's reference point of ``tir_scene`` (the finest grid)."""
    experiment = study.experiment(tir_scene, study.reference_ior_res)
    return experiment.reference_for(experiment.references[0], "curved")


def tir_chart(rows):
    """TIR fraction and RMSE against the number of index layers, per scene."""
    figure = Figure(figsize=(11, 4.2), layout="constrained")
    axes = figure.subplots(1, 2)
    by_scene = {}
    for row in rows:
        by_scene.setdefault(row["scene"], []).append(row)
    for scene, group in sorted(by_scene.items()):
        group.sort(key=lambda r: r["ior_res"])
        layers = [r["ior_res"] for r in group]
        axes[0].plot(layers, [100 * r["tir_fraction"] for r in group], "o-", label=scene)
        axes[1].plot(layers, [r["rmse"] for r in group], "o-", label=scene)
    for ax, label in ((axes[0], "camera rays with TIR (%)"), (axes[1], "RMSE against the finest grid")):
        ax.set_xlabel("index layers (ior_res)")
        ax.set_ylabel(label)
        if rows:
            ax.set_xscale("log")
            ax.legend(fontsize=8)
        ax.grid(True, which="both", alpha=0.3)
    if rows and min(r["rmse"] for r in rows) > 0:
        axes[1].set_yscale("log")
    figure.suptitle("tir_lines: index-grid resolution against artificial TIR lines")
    return figure


def tir_finding(rows, study):
    if not rows:
        return "no finished points."
    parts = []
    for scene in sorted({r["scene"] for r in rows}):
        group = sorted((r for r in rows if r["scene"] == scene), key=lambda r: r["ior_res"])
        first, last = group[0], group[-1]
        parts.append(f"{scene}: {first['ior_res']}→{last['ior_res']} layers, TIR on "
                     f"{first['tir_fraction']:.1%}→{last['tir_fraction']:.1%} of camera rays, RMSE against "
                     f"{study.reference_ior_res} layers {first['rmse']:.3g}→{last['rmse']:.3g}")
    return "; ".join(parts) + "."


# ------------------------------------------------------------ sweep studies

def study_chart(study, results):
    """One panel per metric against ``study.x``, one line per method."""
    figure = Figure(figsize=(5.5 * len(study.metrics) + 1, 4.2), layout="constrained")
    axes = np.atleast_1d(figure.subplots(1, len(study.metrics)))
    rows = results.rows
    if study.x == "max_leaves":
        # All SLC points form one line over max_leaves; LC and brute force are levels to compare with.
        rows = [{**r, "max_leaves": r["integrator"].get("max_leaves"), "series": "VRL SLC"} for r in rows]
        baselines = [{**r, "series": r["label"]} for r in rows if r["max_leaves"] is None]
        rows = [r for r in rows if r["max_leaves"] is not None]
    else:
        baselines = []
    for ax, metric in zip(axes, study.metrics):
        if rows and charts.plot_lines(ax, results, rows, study.x, metric):
            for index, row in enumerate(baselines):
                ax.axhline(row[metric], color=f"C{index + 5}", linestyle=":", label=row["series"])
            charts.log_axes(ax, y=metric != "mean_relative_bias")
            if metric == "mean_relative_bias":
                ax.axhline(0.0, color="k", linewidth=0.5)
            x_label = COUNT_AXIS.get(study.name, charts.METRIC_LABELS[study.x])
            ax.set_xlabel(x_label)
            ax.set_ylabel(charts.METRIC_LABELS.get(metric, metric))
            ax.legend(fontsize=7)
        else:
            charts.no_data(ax, results, "")
    figure.suptitle(f"{study.name} ({results.config.get('preset', '?')})")
    return figure


def _by_method(rows):
    grouped = {}
    for row in rows:
        grouped.setdefault(row["method"], []).append(row)
    return {name: sorted(group, key=lambda r: r["count"]) for name, group in grouped.items()}


def study_finding(study, results):
    """One line computed from the rows (no conclusion written in advance)."""
    rows = results.rows
    if not rows:
        return "no finished points."
    grouped = _by_method(rows)
    if study.name == "vrl_singularities":
        parts = [f"{grouped[m][-1]['label']}: RMSE {grouped[m][-1]['rmse']:.3g}, worst 1% of pixels carry "
                 f"{grouped[m][-1]['error_top1_share']:.0%} of the squared error at {grouped[m][-1]['count']:,} VRLs"
                 for m in grouped]
        return "; ".join(parts) + "."
    if study.name == "few_photons":
        parts = [f"{g[0]['label']}: {g[0]['count']:,}→{g[-1]['count']:,} photons, RMSE {g[0]['rmse']:.3g}→"
                 f"{g[-1]['rmse']:.3g}, mean bias {g[0]['mean_relative_bias']:+.1%}→{g[-1]['mean_relative_bias']:+.1%}"
                 for g in grouped.values()]
        return "; ".join(parts) + "."
    lc = grouped.get("vrl_lc", [None])[0]
    parts = []
    for name, group in grouped.items():
        row = group[0]
        if row["integrator"].get("max_leaves") is None:
            continue
        relative = f" (×{row['rmse'] / lc['rmse']:.2g} LC's RMSE, ×{row['total_s'] / lc['total_s']:.2g} its time)" \
            if lc else ""
        parts.append(f"{row['label']}: RMSE {row['rmse']:.3g}{relative}")
    return ("; ".join(parts) or "no SLC points") + "."


# ------------------------------------------------------------------ driver

def main(args, out, argv=()):
    """Run the studies for parsed ``args`` (see ``python -m nlvrl.experiments --help``)."""
    preset = PRESETS[args.preset]
    names = list(STUDY_NAMES) if not args.studies else args.studies
    unknown = [n for n in names if n not in STUDY_NAMES]
    if unknown:
        raise runner.UnknownNameError(f"unknown stud(y/ies) {', '.join(unknown)}; known: {', '.join(STUDY_NAMES)}")
    out = pathlib.Path(out)
    if args.list:
        print(f"stability ({args.preset}): {', '.join(names)}")
        for study in preset.studies:
            if study.name in names:
                print(f"  {study.name}: methods {', '.join(m.name for m in study.experiment.methods)}")
        return 0
    # The studies share this folder's reference/ and findings: one run at a time owns it,
    # before --overwrite removes anything.
    with store.FolderLock(out, lambda message: print(message, file=sys.stderr)):
        return _run_studies(args, out, argv, preset, names)


def _run_studies(args, out, argv, preset, names):
    """The studies of :func:`main`, with ``out``'s lock held."""
    if args.overwrite:
        for name in (FINDINGS_FILE, "charts", "reference"):
            entry = out / name
            if entry.is_dir():
                shutil.rmtree(entry)
            elif entry.exists():
                entry.unlink()
    findings, status = {}, 0
    chart_dir = out / "charts"
    if "tir_lines" in names:
        tir = preset.tir if args.seed is None else replace(preset.tir, seed=args.seed)
        report = runner.run_sweep(tir_sweep(tir, args.preset), out / "tir_lines", preset=args.preset,
                                  resume=args.resume, overwrite=args.overwrite, argv=argv,
                                  progress=not args.no_progress)
        rows = store.current_rows(out / "tir_lines", {reference_point(tir, s).key() for s in tir.scenes})
        charts.save_figure(tir_chart(rows), chart_dir / "tir_lines")
        findings["tir_lines"] = tir_finding(rows, tir)
        status = max(status, 1 if report.failed else 0)
    for study in preset.studies:
        if study.name not in names:
            continue
        experiment = replace(study.experiment, radiance=args.radiance)
        if args.seed is not None:
            experiment = replace(experiment, seed=args.seed)
        report = runner.run_experiment(experiment, out / study.name, preset=args.preset, resume=args.resume,
                                       overwrite=args.overwrite, argv=argv, progress=not args.no_progress,
                                       reference_dir=out / "reference")
        if report.failed:
            status = 1
        results = charts.load_results(out / study.name)
        charts.save_figure(study_chart(study, results), chart_dir / study.name)
        findings[study.name] = study_finding(study, results)
    lines = [f"# Stability studies ({args.preset} preset)", ""]
    lines += [f"- **{name}**: {text} ([chart](charts/{name}.png))" for name, text in findings.items()]
    (out / FINDINGS_FILE).write_text("\n".join(lines) + "\n", encoding="utf-8")
    for name, text in findings.items():
        print(f"{name}: {text}", file=sys.stderr)
    return status
