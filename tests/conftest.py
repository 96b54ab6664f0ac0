"""Test-session set-up for ``make test``'s parallel workers (pytest-xdist, one
file per worker at a time).

- **One Dr.Jit thread per worker.** The workers already keep every core busy,
  compiling or rendering; Dr.Jit's own pool of one thread per core on top
  would only make them take turns.
- **The longest test files first.** Started last, one long file would leave
  the other workers idle at the end, so files are ordered by their seconds in
  one run of the suite (``file_seconds.json``; a file not listed counts as 10 s).
  Only the order changes: within a file, tests keep theirs.
"""
import json
import os
import pathlib

import nlvrl  # noqa: F401  (the libLLVM and the variant before Dr.Jit starts)
import drjit as dr

if os.environ.get("PYTEST_XDIST_WORKER"):
    dr.set_thread_count(1)

SECONDS = json.loads(pathlib.Path(__file__).with_name("file_seconds.json").read_text())
UNLISTED_SECONDS = 10


def pytest_collection_modifyitems(config, items):
    items.sort(key=lambda item: -SECONDS.get(pathlib.Path(str(item.fspath)).name, UNLISTED_SECONDS))
