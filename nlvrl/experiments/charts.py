"""Charts and the summary of an experiment's output folder.

Everything here reads what :mod:`nlvrl.experiments.runner` wrote
(config.json, results.jsonl, references.json, runs.jsonl) through
:mod:`nlvrl.experiments.store`, without Mitsuba, so the command line and the
notebooks draw the same charts from the same files:

>>> results = load_results("results/laser")
>>> figure = error_vs_time(results)      # a matplotlib Figure
>>> draw_all("results/laser")            # charts/*.png, charts/*.svg, summary.md

Figures are built with ``matplotlib.figure.Figure`` (no pyplot), so writing
them needs no display and never changes the caller's backend; Jupyter shows
a returned Figure inline.

Charts (each PNG and SVG in ``charts/``):

- ``error_vs_time``: RMSE and relative MSE against total time per method,
  the headline;
- ``error_vs_count``: RMSE against the VRL count, the photon count, and spp
  for methods without a count;
- ``time_breakdown``: trace / map or tree build / render / other per count;
- ``slc_error_vs_spp``: the stochastic lightcuts' error against spp.
"""
import dataclasses
import json
import math
import pathlib

import numpy as np
from matplotlib import ticker
from matplotlib.figure import Figure

from nlvrl.experiments import store

CHART_NAMES = ("error_vs_time", "error_vs_count", "time_breakdown", "slc_error_vs_spp")
COUNT_LABELS = {"vrl_count": "VRLs", "volume_photons": "volume photons"}
TIME_PARTS = (("trace_s", "trace"), ("build_s", "map / tree build"), ("render_s", "render"))
LINESTYLES = {"curved": "-", "linear": "--"}
METRIC_LABELS = {"rmse": "RMSE", "relative_mse": "relative MSE", "mean_relative_bias": "mean relative bias",
                 "error_top1_share": "share of the squared error in the worst 1% of pixels",
                 "total_s": "total time (s)", "count": "count", "max_leaves": "leaf evaluations (max_leaves)"}


@dataclasses.dataclass
class Results:
    """An output folder read back."""
    folder: pathlib.Path
    config: dict          # config.json
    rows: list            # the current row of every finished point
    references: dict      # camera rays -> reference provenance
    unavailable: dict     # method name -> why it did not run (latest invocation)

    @property
    def experiment(self):
        return self.config["experiment"]

    @property
    def name(self):
        return self.experiment["name"]

    def sweep_rows(self):
        """Rows of the count sweeps (at the experiment's spp) and of the spp-swept methods."""
        spp = self.experiment["spp"]
        return [r for r in self.rows if r.get("role") != "bias" and (r["count_param"] is None or r["spp"] == spp)]

    def spp_rows(self):
        """Rows of the error-vs-spp study."""
        study = self.experiment.get("spp_study")
        if not study:
            return []
        return [r for r in self.rows if r["method"] in study["methods"] and r["count"] == study["count"]
                and r["camera_rays"] == study["camera_rays"]]


def compiles_note(rows):
    """What the timed renders of ``rows`` compiled, from their records' kernel history."""
    def finite(row, key):
        value = row.get(key)
        return value if isinstance(value, (int, float)) and math.isfinite(value) else None

    kernels = [finite(r, "kernels_compiled") for r in rows if finite(r, "kernels_compiled") is not None]
    if not kernels:
        return ""
    seconds = max(finite(r, "compile_s") or 0.0 for r in rows)
    return (f"; the timed renders compiled {int(sum(kernels))} kernels in all "
            f"({_fmt(seconds)} s at most in one render)")


def load_results(folder):
    """Read an output folder (see :mod:`nlvrl.experiments.store`)."""
    folder = pathlib.Path(folder)
    config_path = folder / store.CONFIG_FILE
    if not config_path.is_file():
        raise FileNotFoundError(f"{folder} holds no {store.CONFIG_FILE}: not an experiment output folder")
    config = json.loads(config_path.read_text(encoding="utf-8"))
    references = store.load_references(folder)
    keys = {p["key"] for p in references.values()} or None
    runs = store.read_jsonl(folder / store.RUNS_FILE)
    unavailable = runs[-1].get("unavailable", {}) if runs else {}
    return Results(folder=folder, config=config, rows=store.current_rows(folder, keys),
                   references=references, unavailable=unavailable)


# ----------------------------------------------------------------- helpers

def _series(rows, x):
    """``{series: (xs, rows)}`` sorted by ``x``; rows without a finite x dropped."""
    grouped = {}
    for row in rows:
        value = row.get(x)
        if value is None or (isinstance(value, float) and not math.isfinite(value)):
            continue
        grouped.setdefault(row["series"], []).append(row)
    return {name: sorted(group, key=lambda r: r[x]) for name, group in sorted(grouped.items())}


def _colours(results):
    """A fixed colour per method label, in the experiment's method order."""
    labels = [m["label"] for m in results.experiment["methods"]]
    palette = [f"C{i}" for i in range(10)]
    return {label: palette[i % len(palette)] for i, label in enumerate(labels)}


def _style(results, rows):
    row = rows[0]
    return {"color": _colours(results).get(row["label"], "k"),
            "linestyle": LINESTYLES.get(row["camera_rays"], "-") if "camera_rays" in row["integrator"] else "-",
            "marker": "o", "markersize": 4}


def _finite(values):
    return np.array([np.nan if v is None else v for v in values], dtype=float)


def no_data(ax, results, what, methods=None):
    """Say in the panel that it is empty, and which of ``methods`` (default
    all) did not run and why."""
    lines = [f"no finished points {what}".strip()]
    lines += [f"{name}: {reason}" for name, reason in sorted(results.unavailable.items())
              if methods is None or name in methods][:8]
    ax.text(0.5, 0.5, "\n".join(lines), ha="center", va="center", transform=ax.transAxes, fontsize=7,
            wrap=True)
    ax.set_xticks([])
    ax.set_yticks([])


def plot_lines(ax, results, rows, x, y):
    """One line per series of ``y`` against ``x``, its points joined in sweep
    order (count, then spp), so a line over time follows the sweep."""
    series = _series(rows, x)
    for name, group in series.items():
        group = sorted(group, key=lambda r: (r["count"] or 0, r["spp"], r[x]))
        ys = _finite([r.get(y) for r in group])
        if np.all(np.isnan(ys)):
            continue
        ax.plot([r[x] for r in group], ys, label=name, **_style(results, group))
    return bool(series)


def log_axes(ax, y=True):
    """Log scales (x, and y if ``y``) where the data allow, with plain number
    labels (mathtext labels cost most of a chart's drawing time)."""
    pairs = ((ax.xaxis, ax.set_xscale), (ax.yaxis, ax.set_yscale))
    for axis, set_scale in pairs if y else pairs[:1]:
        low, high = axis.get_data_interval()
        if np.isfinite(low) and low > 0 and high > low:
            set_scale("log")
            axis.set_major_formatter(_PLAIN)
            # Within a decade there may be no major tick: then every minor one is labelled.
            axis.set_minor_formatter(_PLAIN if high / low < 10 else _PLAIN_MINOR if high / low < 100
                                     else ticker.NullFormatter())
    ax.grid(True, which="both", alpha=0.3)


def _number(value, _position=None):
    """A tick label: 5,000 or 0.25 (no mathtext)."""
    return f"{value:,.0f}" if value >= 1000 else f"{value:.3g}"


def _minor_label(value, _position):
    """Label the minor log ticks at 2 and 5 times a power of ten."""
    if value <= 0:
        return ""
    mantissa = value / 10 ** math.floor(math.log10(value))
    return _number(value) if any(abs(mantissa - m) < 1e-6 for m in (2, 5)) else ""


_PLAIN = ticker.FuncFormatter(_number)
_PLAIN_MINOR = ticker.FuncFormatter(_minor_label)


def _rmse_panel(ax, results, rows, x, x_label, empty, methods):
    """RMSE against ``x``, one line per series; without rows, :func:`no_data` says ``empty``."""
    if rows and plot_lines(ax, results, rows, x, "rmse"):
        log_axes(ax)
        ax.set_xlabel(x_label)
        ax.set_ylabel("RMSE")
        ax.legend(fontsize=7)
    else:
        no_data(ax, results, empty, methods)


def _title(results, text):
    return f"{results.name} ({results.config.get('preset', '?')}): {text}"


# ------------------------------------------------------------------ charts

def error_vs_time(results):
    """The headline: RMSE and relative MSE against total time, per method."""
    figure = Figure(figsize=(11, 4.5), layout="constrained")
    axes = figure.subplots(1, 2)
    rows = results.sweep_rows()
    for ax, metric, name in ((axes[0], "rmse", "RMSE"), (axes[1], "relative_mse", "relative MSE")):
        if plot_lines(ax, results, rows, "total_s", metric):
            log_axes(ax)
            ax.set_xlabel("total time (s)")
            ax.set_ylabel(name)
        else:
            no_data(ax, results, "")
    handles, labels = axes[0].get_legend_handles_labels()
    if handles:
        figure.legend(handles, labels, loc="outside right upper", fontsize=8)
    figure.suptitle(_title(results, "error against total time"))
    return figure


def error_vs_count(results):
    """RMSE against each swept count (VRLs, photons) and against spp."""
    methods = results.experiment["methods"]
    count_params = list(dict.fromkeys(m["count_param"] for m in methods if m["count_param"]))
    rows = results.sweep_rows()
    panels = [(p, [r for r in rows if r["count_param"] == p]) for p in count_params]
    spp_rows = [r for r in rows if r["count_param"] is None]
    if spp_rows or not panels:
        panels.append((None, spp_rows))
    figure = Figure(figsize=(5 * len(panels) + 2, 4.5), layout="constrained")
    axes = np.atleast_1d(figure.subplots(1, len(panels)))
    for ax, (param, group) in zip(axes, panels):
        x = "count" if param else "spp"
        label = COUNT_LABELS.get(param, param) if param else "samples per pixel"
        _rmse_panel(ax, results, group, x, label, f"over {label}",
                    [m["name"] for m in methods if m["count_param"] == param])
        ax.set_title(f"RMSE against {label}", fontsize=10)
    figure.suptitle(_title(results, "error against count"))
    return figure


def time_breakdown(results):
    """Stacked trace / build / render / other time, one panel per method."""
    series = _series(results.sweep_rows(), "total_s")
    names = list(series)
    columns = max(1, min(4, len(names)))
    rows_count = max(1, math.ceil(len(names) / columns))
    figure = Figure(figsize=(4 * columns + 1, 3.2 * rows_count + 0.6), layout="constrained")
    axes = np.atleast_1d(figure.subplots(rows_count, columns)).ravel()
    if not names:
        no_data(axes[0], results, "")
    for ax, name in zip(axes, names):
        group = sorted(series[name], key=lambda r: (r["count"] or 0, r["spp"]))
        xs = np.arange(len(group))
        bottom = np.zeros(len(group))
        for index, (field, part) in enumerate(TIME_PARTS):
            values = np.nan_to_num(_finite([r.get(field) for r in group]))
            ax.bar(xs, values, bottom=bottom, color=f"C{index}", label=part)
            bottom += values
        # Whatever the integrator did not itemise (or all of it, for wall-time-only rows).
        other = np.maximum(_finite([r["total_s"] for r in group]) - bottom, 0.0)
        ax.bar(xs, other, bottom=bottom, color="0.7", label="other / not itemised")
        ticks = [f"{r['count']:,}" if r["count"] is not None else f"{r['spp']} spp" for r in group]
        ax.set_xticks(xs, ticks, rotation=45, fontsize=7)
        ax.set_title(name, fontsize=9)
        ax.set_ylabel("time (s)")
    for ax in axes[len(names):]:
        ax.set_visible(False)
    if names:
        handles, labels = axes[0].get_legend_handles_labels()
        figure.legend(handles, labels, loc="outside lower center", ncols=4, fontsize=8)
    figure.suptitle(_title(results, "time breakdown"))
    return figure


def slc_error_vs_spp(results):
    """The stochastic lightcuts' RMSE against spp, and against total time."""
    figure = Figure(figsize=(11, 4.5), layout="constrained")
    axes = figure.subplots(1, 2)
    rows = results.spp_rows()
    study = results.experiment.get("spp_study") or {}
    for ax, x, label in ((axes[0], "spp", "samples per pixel"), (axes[1], "total_s", "total time (s)")):
        _rmse_panel(ax, results, rows, x, label, "of the spp study" if study else "(no spp study)",
                    study.get("methods", []))
    count = f" at {study['count']:,} VRLs" if study else ""
    figure.suptitle(_title(results, f"stochastic lightcuts against spp{count}"))
    return figure


CHARTS = {"error_vs_time": error_vs_time, "error_vs_count": error_vs_count,
          "time_breakdown": time_breakdown, "slc_error_vs_spp": slc_error_vs_spp}


def save_figure(figure, stem):
    """Write ``stem.png`` and ``stem.svg``; returns both paths."""
    stem = pathlib.Path(stem)
    stem.parent.mkdir(parents=True, exist_ok=True)
    paths = []
    for suffix, options in ((".png", {"dpi": 120}), (".svg", {})):
        path = stem.with_suffix(suffix)
        temporary = path.with_name(f".{path.name}.tmp")
        figure.savefig(temporary, format=suffix[1:], **options)
        temporary.replace(path)
        paths.append(path)
    return paths


# ----------------------------------------------------------------- summary

def _fmt(value, digits=3):
    if value is None or (isinstance(value, float) and not math.isfinite(value)):
        return "—"
    if isinstance(value, int) or (isinstance(value, float) and value.is_integer() and abs(value) >= 1000):
        return f"{int(value):,}"
    return f"{value:.{digits}g}"


def _mib(value):
    return _fmt(value / 2**20) if isinstance(value, (int, float)) and math.isfinite(value) else "—"


def equal_time_points(rows):
    """``(target_s, {series: row})``: the largest total time every method
    reaches, and per method the point with the largest total time not above it
    (its fastest point when even that is slower)."""
    series = _series(rows, "total_s")
    if not series:
        return None, {}
    target = min(max(r["total_s"] for r in group) for group in series.values())
    chosen = {}
    for name, group in series.items():
        within = [r for r in group if r["total_s"] <= target * (1 + 1e-9)]
        chosen[name] = within[-1] if within else group[0]
    return target, chosen


TABLE_ROWS = (
    ("Photons/VRLs", lambda r: _fmt(r["count"]) if r["count"] is not None else "—"),
    ("spp", lambda r: _fmt(r["spp"])),
    ("Map size (MiB)", lambda r: _mib(r.get("map_bytes"))),
    ("Light tree size (MiB)", lambda r: _mib(r.get("tree_bytes"))),
    ("Total emissions", lambda r: _fmt(r.get("emissions"))),
    ("Pre time (s)", lambda r: _fmt(r.get("trace_s", math.nan) + r.get("build_s", math.nan))),
    ("Pre trace time (s)", lambda r: _fmt(r.get("trace_s"))),
    ("Map construct time (s)", lambda r: _fmt(r.get("build_s"))),
    ("Render time (s)", lambda r: _fmt(r.get("render_s"))),
    ("Total time (s)", lambda r: _fmt(r["total_s"]) + ("" if r.get("total_source") == "record" else " (wall)")),
    ("Queries", lambda r: _fmt(r.get("queries"))),
    ("Mean cut size", lambda r: _fmt(r.get("mean_cut_size"))),
    ("Mean leaf evaluations", lambda r: _fmt(r.get("mean_leaf_evaluations"))),
    ("RMSE", lambda r: _fmt(r["rmse"])),
    ("Relative MSE", lambda r: _fmt(r["relative_mse"])),
    ("Mean relative bias", lambda r: _fmt(r["mean_relative_bias"], 2)),
)


def equal_time_table(rows):
    """Markdown for the thesis's Table 1 layout at equal time; '' without rows."""
    target, chosen = equal_time_points(rows)
    if not chosen:
        return "", None, {}
    names = list(chosen)
    lines = ["| | " + " | ".join(names) + " |", "|---|" + "---|" * len(names)]
    for title, cell in TABLE_ROWS:
        lines.append(f"| {title} | " + " | ".join(cell(chosen[n]) for n in names) + " |")
    return "\n".join(lines), target, chosen


def finding(target, chosen):
    """One line: who has the lowest error at equal time, and by how much. Only points at or
    below the target compete; methods whose fastest point is slower are named apart."""
    in_time = {name: r for name, r in chosen.items() if r["total_s"] <= target * (1 + 1e-9)}
    too_slow = sorted(set(chosen) - set(in_time))
    ranked = sorted(((r["rmse"], name) for name, r in in_time.items() if math.isfinite(r["rmse"])))
    slow_note = (f" ({', '.join(too_slow)}: no point at or below the target time)" if too_slow else "")
    if not ranked:
        return "no finished point within the target time has an error yet" + slow_note + "."
    best_rmse, best = ranked[0]
    line = f"at ≈{target:.3g} s the lowest RMSE is {best}'s ({best_rmse:.3g})"
    if len(ranked) > 1:
        runner_up_rmse, runner_up = ranked[1]
        line += f"; next is {runner_up} ({runner_up_rmse:.3g}, ×{runner_up_rmse / best_rmse:.2g})"
    return line + slow_note + "."


def reference_noise_lines(results):
    """Per camera-ray model, whether the reference's own noise (the RMSE of its mean, from its two
    independent halves) is below a third of the best method's RMSE, as a converged reference's must be."""
    lines = []
    for mode, provenance in sorted(results.references.items()):
        noise = provenance.get("noise_rmse")
        errors = [r["rmse"] for r in results.sweep_rows()
                  if r["camera_rays"] == mode and r["rmse"] is not None and math.isfinite(r["rmse"])]
        if noise is None or not errors:
            continue
        best = min(errors)
        verdict = ("below a third of" if noise < best / 3 else
                   "NOT below a third of (errors near it are partly the reference's)")
        lines.append(f"- {mode} camera rays: the reference's own noise {noise:.3g} RMSE is {verdict} the best "
                     f"method's RMSE {best:.3g}")
    return lines


def bias_check_rows(results):
    """``(check, count, rows)``: the experiment's bias check, its count and its rows (one per
    seed); ``(None, None, [])`` without one."""
    check = results.experiment.get("bias_check")
    if not check:
        return None, None, []
    method = next(m for m in results.experiment["methods"] if m["name"] == check["method"])
    count = check["count"] or max(results.experiment["counts"][method["count_param"]])
    rows = [r for r in results.rows if r["method"] == check["method"] and r["camera_rays"] == check["camera_rays"]
            and r["count"] == count and r["spp"] == results.experiment["spp"] and r.get("image_mean")]
    return check, count, rows


def ratio_bias(values, reference_values):
    """``(bias, standard error, z)`` of mean(values) / mean(reference_values) − 1, each list
    holding independent estimates of one image mean (seeds, a reference's parts)."""
    x, ref = np.asarray(values, np.float64), np.asarray(reference_values, np.float64)
    ratio = x.mean() / ref.mean()
    error = ratio * math.hypot(x.std(ddof=1) / math.sqrt(len(x)) / x.mean(),
                               ref.std(ddof=1) / math.sqrt(len(ref)) / ref.mean())
    return ratio - 1, error, (ratio - 1) / error


def bias_lines(results):
    """The closing note: the bias check's method against the reference, per camera-ray model,
    with its standard error (from its seeds and the reference's parts) and z."""
    check, count, rows = bias_check_rows(results)
    if check is None:
        return []
    label = next(m["label"] for m in results.experiment["methods"] if m["name"] == check["method"])
    lines = ["", "## Closing note: bias against the reference", ""]
    for mode, provenance in sorted(results.references.items()):
        reference = f"the reference ({provenance['label']}, {provenance['plugin']})"
        if mode != check["camera_rays"]:
            same = provenance.get("method") == check["method"]
            lines.append(f"- {mode} camera rays: not measured: " + (
                f"the reference is {label} itself, which cannot show its own bias." if same else
                f"the bias check runs with {check['camera_rays']} camera rays only."))
            continue
        parts = provenance.get("part_means") or []
        if len(rows) < 2 or len(parts) < 2:
            lines.append(f"- {mode} camera rays: {label} at {count:,}: {len(rows)} of {check['seeds']} seeds "
                         f"finished, {len(parts)} reference parts with image means; no standard error yet.")
            continue
        bias, error, z = ratio_bias([float(np.mean(r["image_mean"])) for r in rows], parts)
        lines.append(f"- {mode} camera rays: {label} at {count:,} {rows[0]['count_param']}, image mean over "
                     f"{len(rows)} seeds against {reference} over its {len(parts)} parts: bias {bias:+.2%} "
                     f"± {error:.2%} (z {z:+.1f}; the standard error from the seeds' and the parts' spread).")
    return lines


def log_log_slope(xs, ys):
    """Least-squares slope of log y against log x, or None with fewer than two distinct
    positive x (or a non-positive, non-finite y)."""
    xs, ys = np.asarray(xs, np.float64), np.asarray(ys, np.float64)
    if len(set(xs.tolist())) < 2 or not (np.all(xs > 0) and np.all(ys > 0) and np.all(np.isfinite(ys))):
        return None
    return float(np.polyfit(np.log(xs), np.log(ys), 1)[0])


def scaling_lines(rows):
    """The count sweeps' log–log slopes: render time (the camera pass), total time and RMSE
    against the count, per series. Brute force's render time grows like the count (slope ≈ 1)
    and a light tree's should grow far slower; an RMSE slope above 0 is an error that rises
    with the count."""
    series = {name: group for name, group in _series([r for r in rows if r["count_param"]], "count").items()
              if len({r["count"] for r in group}) > 1}
    if not series:
        return []
    lines = ["", "## Scaling with the count", "",
             "Log–log slopes over each count sweep (least squares; 1 is linear growth, 0 none).", "",
             "| series | counts | render time | total time | RMSE |", "|---|---|---|---|---|"]
    for name, group in series.items():
        counts = [r["count"] for r in group]
        slopes = [log_log_slope(counts, [r.get(key) for r in group]) for key in ("render_s", "total_s", "rmse")]
        lines.append(f"| {name} | {_fmt(min(counts))}–{_fmt(max(counts))} | "
                     + " | ".join("—" if slope is None else f"{slope:+.2f}" for slope in slopes) + " |")
    return lines


def summary_markdown(results):
    """The whole summary.md text."""
    experiment = results.experiment
    lines = [f"# {results.name} — {results.config.get('preset', '?')} preset", ""]
    if experiment.get("description"):
        lines += [experiment["description"], ""]
    width, height = experiment["resolution"]
    lines += [f"Scene `{experiment['scene']}` {width}×{height}, overrides "
              f"`{json.dumps(experiment['scene_overrides'])}`, radiance model "
              f"{experiment.get('radiance', 'plain (made before the models)')}, seed {experiment['seed']}. "
              f"{len(results.rows)} of {len(results.config['points'])} points finished.", "",
              "## Reference", ""]
    if results.references:
        lines += [f"- {mode} camera rays: {store.describe_reference(p)}" for mode, p in
                  sorted(results.references.items())]
        lines += reference_noise_lines(results)
    else:
        lines.append("- none made yet; the candidates, best first (the first whose plugin Mitsuba "
                     "knows is used):")
        for candidate in experiment["references"]:
            method = candidate["method"]
            reason = results.unavailable.get(method["name"])
            lines.append(f"  - {method['label']} ({method['integrator']['type']}, {candidate['spp']} spp)"
                         + (f": {reason}" if reason else "") + (f" — {candidate['note']}" if candidate["note"] else ""))
    if results.unavailable:
        lines += ["", "## Not run", ""]
        lines += [f"- `{name}`: {reason}" for name, reason in sorted(results.unavailable.items())]
    sweep = results.sweep_rows()
    for mode in ("linear", "curved"):
        rows = [r for r in sweep if r["camera_rays"] == mode]
        table, target, chosen = equal_time_table(rows)
        if not table:
            continue
        lines += ["", f"## Equal-time comparison, {mode} camera rays", "",
                  f"Target {target:.3g} s, the largest total time every method reaches; per method the "
                  "point with the largest total time not above it (its fastest point when all are slower). "
                  "'(wall)': the integrator reports no "
                  "timings, the wall time around mi.render is shown. Timings "
                  + ("exclude JIT compilation (each series warmed up untimed)" if experiment.get("warm_up")
                     else "include JIT compilation (no warm-up in this preset)") + compiles_note(rows) + ".",
                  "", table, "",
                  f"Finding: {finding(target, chosen)}"]
    lines += scaling_lines(sweep)
    if sweep:
        lines += ["", "## All points", "",
                  "| method | count | spp | total (s) | RMSE | relative MSE | mean relative bias |",
                  "|---|---|---|---|---|---|---|"]
        for row in sorted(sweep, key=lambda r: (r["series"], r["count"] or 0, r["spp"])):
            lines.append(f"| {row['series']} | {_fmt(row['count']) if row['count'] is not None else '—'} | "
                         f"{row['spp']} | {_fmt(row['total_s'])} | {_fmt(row['rmse'])} | "
                         f"{_fmt(row['relative_mse'])} | {_fmt(row['mean_relative_bias'], 2)} |")
    lines += bias_lines(results)
    lines += ["", "Charts: " + ", ".join(f"[{name}](charts/{name}.png)" for name in CHART_NAMES), ""]
    return "\n".join(lines)


def draw_all(folder):
    """Write every chart (PNG and SVG) and summary.md; returns the paths."""
    results = load_results(folder)
    paths = []
    for name, draw in CHARTS.items():
        paths += save_figure(draw(results), results.folder / "charts" / name)
    summary = results.folder / "summary.md"
    temporary = summary.with_name(".summary.md.tmp")
    temporary.write_text(summary_markdown(results), encoding="utf-8")
    temporary.replace(summary)
    return paths + [summary]
