"""Experiments: ``python -m nlvrl.experiments laser|mirage|cornell|all|stability``.

Sweeps over methods (VPM, VRL brute force, lightcuts LC/SLC/ALC/SALC, the
reference path tracer), VRL and photon counts, spp and camera-ray models,
scored against a cached reference per scene, charted and summarised.

- :mod:`.config`: the typed configuration (Method, Reference, Experiment,
  Point) and the method catalogue;
- ``scenes_laser``, ``scenes_mirage``, ``scenes_cornell``: each scene's
  presets (full, default, quick) as data; ``experiments/*.py`` at the
  repository root re-export them;
- :mod:`.store`: the output folder on disk (rows, JSONL, the folder guard,
  references), without Mitsuba;
- :mod:`.runner`: renders, scores and appends rows (resumable), the one run
  loop every sweep and study goes through;
- :mod:`.charts`: charts and summary.md from an output folder;
- :mod:`.stability`: studies of the methods' failure modes.

Nothing in nlvrl imports this package; it imports the rest of nlvrl.
"""
import importlib
import pathlib

SCENE_EXPERIMENTS = {"laser": "nlvrl.experiments.scenes_laser",
                     "mirage": "nlvrl.experiments.scenes_mirage",
                     "cornell": "nlvrl.experiments.scenes_cornell"}
PRESET_NAMES = ("quick", "default", "full")


def load_experiment(name, preset="default"):
    """The :class:`~nlvrl.experiments.config.Experiment` of ``name`` at ``preset``: a key of
    SCENE_EXPERIMENTS, or the path of a Python file with a ``PRESETS`` dict (read by
    :func:`~nlvrl.experiments.config.load_experiment_file`, whose ExperimentFileError, a
    ValueError, names the file and what is wrong). ValueError lists the known names."""
    if pathlib.Path(name).suffix == ".py":
        from nlvrl.experiments.config import load_experiment_file
        return load_experiment_file(name, preset)
    if name not in SCENE_EXPERIMENTS:
        raise ValueError(f"unknown experiment {name!r}; known: {', '.join(SCENE_EXPERIMENTS)}, all, stability, "
                         "or the path of a .py file defining PRESETS")
    presets = importlib.import_module(SCENE_EXPERIMENTS[name]).PRESETS
    if preset not in presets:
        raise ValueError(f"experiment {name!r} has no preset {preset!r}; known: {', '.join(presets)}")
    return presets[preset]
