"""The cornell sweeps: ``python -m nlvrl.experiments cornell [--quick | --full]``.

The definitions are data in :mod:`nlvrl.experiments.scenes_cornell` (FULL, and
DEFAULT and QUICK derived from it with dataclasses.replace), installed with
the package so the command works outside a checkout; this file re-exports
them and runs them: ``python experiments/cornell.py --quick`` is the same
command. Copy it and edit PRESETS to make your own experiment, then run
``python -m nlvrl.experiments path/to/your_file.py``.
"""
import sys

from nlvrl.experiments.scenes_cornell import DEFAULT, FULL, PRESETS, QUICK

__all__ = ["FULL", "DEFAULT", "QUICK", "PRESETS"]

if __name__ == "__main__":
    from nlvrl.experiments.__main__ import main

    sys.exit(main(["cornell", *sys.argv[1:]]))
