# Two commands: `make run` (the main job) and `make test` (the suite CI runs).
VENV ?= .venv
PY := $(VENV)/bin/python

.PHONY: setup run test bench
setup:
	@echo "setup: libLLVM, $(VENV) and the package (about a minute on a fresh clone, at once after)"
	@./scripts/setup.sh

run: setup
	$(PY) -m nlvrl.experiments laser

test: setup
	$(PY) -m pytest -q -n 2 --dist loadfile

bench: setup
	$(PY) -m nlvrl.bench all
