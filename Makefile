# The two commands of the README: `make demo` (the main job end to end) and `make test`.
# Both bootstrap the machine through scripts/setup.sh, so each works as the only command.
SHELL := /bin/bash
VENV ?= .venv
PY := $(VENV)/bin/python
PYTEST_ARGS ?=
# Test processes (pytest-xdist): most tests are single-threaded Python (simulation, planning,
# rendering), so two processes keep both cores of a 2-core machine busy. Whole files go to one
# process (--dist loadfile), so a file's module fixtures are built once. TEST_WORKERS=0: serial.
TEST_WORKERS ?= 2

.PHONY: setup demo test bench lint lock clean-outputs

setup:
	@scripts/setup.sh

demo: setup
	$(PY) -m scripts.demo --config configs/demo.yaml

test: setup
	$(PY) -m pytest -n $(TEST_WORKERS) --dist loadfile $(PYTEST_ARGS)

bench: setup
	$(PY) -m benchmarks.run_all

lint: setup
	$(VENV)/bin/ruff check .

# Re-resolve pyproject.toml in a fresh venv and rewrite requirements.lock (see scripts/lock.sh).
lock:
	@scripts/lock.sh

clean-outputs:
	rm -rf outputs/demo
