"""``python -m nlvrl.experiments``: the sweeps, their charts and the stability studies.

Exit status: 0 when every point ran or was already done, 1 when a point
failed or nothing could run (no reference can be made), 2 for bad arguments
(unknown scene or method, a bad experiment file, an output folder holding
another configuration or in use by another run), 130 when interrupted by
Ctrl-C or SIGTERM (finished points, the run's line and the summary are kept:
rerun with --resume).
"""
import argparse
import dataclasses
import os
import pathlib
import sys
import tempfile
import traceback

import nlvrl  # noqa: F401  (variant, LLVM path and plugins before anything else)
from nlvrl.experiments import SCENE_EXPERIMENTS, charts, config, load_experiment, runner, stability, store
from nlvrl.__main__ import seed_argument
from nlvrl.errors import log_to_stderr, report
from nlvrl.media.radiance import RADIANCE_MODELS

TARGETS = (*SCENE_EXPERIMENTS, "all", "stability")

DESCRIPTION = """\
Sweep methods (VPM, VRL brute force, VRL lightcuts LC / SLC / ALC / SALC, the
nlvrl_volpath path tracer), VRL and photon counts, spp and camera-ray models
in one scene; score every render against a cached reference (RMSE, relative
MSE, mean relative bias); write rows, renders, charts and summary.md.

Targets: laser, mirage, cornell (one scene each), all (the three scenes and
the stability studies, each in a subfolder of --out), stability (index-grid
TIR lines, VRL singularities, too few photons, SLC with few leaves), or the
path of a .py file that defines PRESETS = {'quick': ..., 'default': ...,
'full': ...} of nlvrl.experiments.config.Experiment.

A method whose plugin Mitsuba does not know (an experiment file written for
a build with more plugins) is skipped with a message.

The output folder checks itself: every row records its files' sizes and
SHA-256 checksums, and --resume renders again a point whose files are missing
or damaged, rebuilds a damaged reference and scores again the points scored
against the old one, and drops (naming it) a line of results.jsonl that is
not a row. One run at a time holds a folder: a second is refused (exit 2)."""

EPILOG = """\
output folder:
  config.json      the resolved experiment and all its points (the folder's identity)
  results.jsonl    one JSON row per finished point (metrics, timings, counts, memory)
  runs.jsonl       one line per invocation; references.json  the current references
  .lock            the PID of the run that holds the folder
  reference/       reference render(s) with provenance (.json); renders/  every point
  charts/          error_vs_time, error_vs_count, time_breakdown, slc_error_vs_spp (.png, .svg)
  summary.md       reference, skipped methods, Table-1-style equal-time comparison

examples:
  python -m nlvrl.experiments cornell --quick --out /tmp/cornell
  python -m nlvrl.experiments laser --methods vpm,vrl_lc --resume
  python -m nlvrl.experiments laser --rebuild-config   # config.json damaged, results.jsonl intact
  python -m nlvrl.experiments all --full --out results_full"""


def parse_methods(text):
    names = [n.strip() for n in text.split(",") if n.strip()]
    if not names:
        raise argparse.ArgumentTypeError("expected a comma-separated list of method names")
    return names


def build_parser():
    parser = argparse.ArgumentParser(prog="python -m nlvrl.experiments", description=DESCRIPTION,
                                     epilog=EPILOG, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("target", metavar="TARGET",
                        help=f"{', '.join(TARGETS)}, or an experiment .py file")
    size = parser.add_mutually_exclusive_group()
    size.add_argument("--quick", dest="preset", action="store_const", const="quick",
                      help="tiny films and two counts per method: finishes within about 2 minutes on "
                           "2 cores (what the tests run)")
    size.add_argument("--full", dest="preset", action="store_const", const="full",
                      help="the thesis's ranges: VRL counts 1k-128k, photon counts 1k-8M, spp 1-128 "
                           "for the SLC study, 256x256 films (hours)")
    parser.set_defaults(preset="default")
    parser.add_argument("--out", metavar="DIR", type=pathlib.Path,
                        help="output folder (default results/TARGET; for 'all', the parent of one "
                             "folder per target)")
    again = parser.add_mutually_exclusive_group()
    again.add_argument("--resume", action="store_true",
                       help="continue in a folder of the same configuration: finished points are "
                            "skipped, the cached reference is reused")
    again.add_argument("--overwrite", action="store_true",
                       help="delete the folder's previous results (only the files this command writes) "
                            "and start again, even if their configuration differs")
    again.add_argument("--rebuild-reference", action="store_true",
                       help="render the preset's references (one per camera-ray model; a tqdm bar over the "
                            "independent renders of each) into nlvrl/experiments/references/, the copies that "
                            "ship with the package, with their provenance (command, commit, seeds, count, "
                            "time), then exit without a sweep. A run whose reference has the same key copies "
                            "the shipped one instead of rendering its own. Resumes from the finished renders of "
                            "an interrupted rebuild; for laser, mirage, cornell or an experiment file")
    again.add_argument("--rebuild-config", action="store_true",
                       help="rewrite the folder's config.json (damaged or missing) from this command's "
                            "configuration, keep every row whose point belongs to it (others are set aside "
                            "in results.other.jsonl), then resume; for laser, mirage, cornell or an "
                            "experiment file")
    parser.add_argument("--methods", type=parse_methods, metavar="A,B",
                        help="render only these methods (names as in --list); the folder keeps the "
                             "whole experiment's identity, so other methods can follow with --resume")
    parser.add_argument("--studies", type=parse_methods, metavar="A,B",
                        help=f"stability only: run these studies ({', '.join(stability.STUDY_NAMES)})")
    parser.add_argument("--seed", type=seed_argument, metavar="S",
                        help="seed of every point (default: the preset's, 0); references use "
                             "S + 1009. A different seed is a different configuration")
    parser.add_argument("--radiance", choices=RADIANCE_MODELS, default="basic",
                        help="the medium's radiance model: basic (radiance/n² conserved along rays, the "
                             "default) or plain (radiance conserved, the thesis's). A different model is a "
                             "different configuration")
    parser.add_argument("--list", action="store_true",
                        help="print the methods and points of the preset and exit without rendering")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    parser.add_argument("--debug", action="store_true",
                        help="on an error, print the whole traceback (by default its root cause in one "
                             "line; exit status 2 for bad input, 1 for other failures)")
    return parser


def list_experiment(experiment, preset):
    print(f"{experiment.name} ({preset}): scene {experiment.scene} {experiment.resolution[0]}x"
          f"{experiment.resolution[1]}, seed {experiment.seed}")
    for method in experiment.methods:
        status = runner.missing_plugin(method.plugin)
        print(f"  {method.name:12s} {method.label:18s} {method.plugin:14s} "
              f"{'available' if status is None else status}")
    points = experiment.points()
    print(f"  {len(points)} points; references: "
          + "; ".join(f"{r.method.label} {r.spp} spp" for r in experiment.references))


def scene_methods(experiment, names, strict):
    """``names`` restricted to ``experiment``'s methods; for 'all' (not
    strict) names that only other scenes know are dropped."""
    if names is None or strict:
        return names
    known = {m.name for m in experiment.methods}
    return [n for n in names if n in known]


def run_scene(name, args, out, argv, strict=True):
    experiment = dataclasses.replace(load_experiment(name, args.preset), radiance=args.radiance)
    if args.seed is not None:
        experiment = dataclasses.replace(experiment, seed=args.seed)
    if args.list:
        list_experiment(experiment, args.preset)
        return 0
    if args.rebuild_reference:
        provenances = runner.rebuild_references(experiment, args.preset, argv=argv, progress=not args.no_progress)
        for mode, provenance in sorted(provenances.items()):
            print(f"{experiment.name} {mode} camera rays: {store.describe_reference(provenance)}", file=sys.stderr)
        return 0
    methods = scene_methods(experiment, args.methods, strict)
    if methods == []:
        print(f"{experiment.name}: none of --methods {','.join(args.methods)} belongs here; skipped",
              file=sys.stderr)
        return 0
    try:
        report = runner.run_experiment(experiment, out, preset=args.preset, resume=args.resume,
                                       overwrite=args.overwrite, rebuild_config=args.rebuild_config,
                                       methods=methods, argv=argv, progress=not args.no_progress)
    except KeyboardInterrupt:
        if (pathlib.Path(out) / store.RESULTS_FILE).is_file():
            charts.draw_all(out)   # the charts and summary of what finished
        raise
    paths = charts.draw_all(out)
    print(f"{experiment.name}: {len(report.rendered)} rendered, {report.skipped_done} already done, "
          f"{len(report.unavailable)} method(s) skipped, {len(report.failed)} failed; "
          f"summary: {paths[-1]}", file=sys.stderr)
    if not report.rendered and not report.skipped_done and not report.failed:
        print(f"{experiment.name}: nothing could run: every selected method was skipped (see above)",
              file=sys.stderr)
    return 0 if report.ok else 1


def check_all_methods(names):
    """For 'all': every --methods name must belong to at least one scene."""
    known = {m.name for name in SCENE_EXPERIMENTS for m in load_experiment(name).methods}
    unknown = [n for n in names if n not in known]
    if unknown:
        raise runner.UnknownNameError(f"unknown method(s) {', '.join(unknown)}; known: {', '.join(sorted(known))}")


def unwritable(folder):
    """None if ``folder`` can be created and written, else the reason; leaves nothing behind
    (a scratch folder is made and removed in its nearest existing ancestor)."""
    ancestor = pathlib.Path(folder).absolute()
    while not ancestor.exists():
        ancestor = ancestor.parent
    if not ancestor.is_dir():
        return f"{str(ancestor)!r} is not a folder"
    try:
        os.rmdir(tempfile.mkdtemp(dir=ancestor, prefix=".nlvrl-write-test-"))
    except OSError as error:
        return error.strerror or str(error)
    return None


def main(argv=None):
    """Entry point; returns the exit status (argparse exits 2 by itself on bad options)."""
    argv = sys.argv[1:] if argv is None else list(argv)
    parser = build_parser()
    args = parser.parse_args(argv)
    log_to_stderr()   # stdout carries only this command's output
    is_file = args.target.endswith(".py")
    if args.target not in TARGETS and not is_file:
        parser.error(f"unknown target {args.target!r}; known: {', '.join(TARGETS)}, or an experiment .py file")
    if args.studies and args.target not in ("stability", "all"):
        parser.error("--studies applies to the stability target only")
    if args.methods and args.target == "stability":
        parser.error("--methods selects scene methods; choose stability studies with --studies")
    if args.rebuild_config and args.target in ("stability", "all"):
        parser.error("--rebuild-config applies to one folder: laser, mirage, cornell or an experiment file")
    if args.rebuild_reference and args.target in ("stability", "all"):
        parser.error("--rebuild-reference applies to one experiment: laser, mirage, cornell or an experiment file")
    if args.target == "all":
        base = args.out or pathlib.Path("results")
        jobs = [(t, base / t) for t in (*SCENE_EXPERIMENTS, "stability")]
    else:
        name = pathlib.Path(args.target).stem if is_file else args.target
        jobs = [(args.target, args.out or pathlib.Path("results") / name)]
    for _, out in ([] if args.list else jobs):
        problem = unwritable(out)
        if problem:  # before any work: a long sweep must not end at an unwritable folder
            parser.error(f"cannot write --out {str(out)!r}: {problem}")
    status = 0
    try:
        if args.target == "all" and args.methods:
            check_all_methods(args.methods)
        for target, out in jobs:
            try:
                if target == "stability":
                    status = max(status, stability.main(args, out, argv))
                else:
                    status = max(status, run_scene(target, args, out, argv, strict=args.target != "all"))
            except runner.NoReferenceError as error:
                print(f"{parser.prog}: {error}", file=sys.stderr)
                status = max(status, 1)
    except config.ExperimentFileError as error:
        if args.debug:
            traceback.print_exception(error)
        print(f"{parser.prog}: error: {error}", file=sys.stderr)
        return 2
    except store.FolderInUseError as error:
        print(f"{parser.prog}: error: {error}", file=sys.stderr)
        return 2
    except (runner.UnknownNameError, store.OutputFolderError) as error:
        parser.error(str(error))
    except ValueError as error:  # experiment file or preset problems
        parser.error(str(error))
    except (RuntimeError, OSError, MemoryError) as error:
        return report(parser.prog, error, args.debug)
    except KeyboardInterrupt:
        saved = ("the reference's finished parts are kept: rerun --rebuild-reference" if args.rebuild_reference
                 else "finished points, charts and summary are saved: rerun with --resume")
        print(f"{parser.prog}: interrupted ({runner.Interrupt.signal_name or 'SIGINT'}); {saved}", file=sys.stderr)
        return 130
    return status


if __name__ == "__main__":
    sys.exit(main())
