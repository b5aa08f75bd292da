# The two commands of the README: `make demo` (the main job end to end) and `make test`.
# Both bootstrap the machine through scripts/setup.sh, so each works as the only command.
SHELL := /bin/bash
VENV ?= .venv
PY := $(VENV)/bin/python
PYTEST_ARGS ?=

.PHONY: setup demo test bench lint lock clean-outputs

setup:
	@scripts/setup.sh

demo: setup
	$(PY) -m scripts.demo --config configs/demo.yaml

test: setup
	$(PY) -m pytest $(PYTEST_ARGS)

bench: setup
	$(PY) -m benchmarks.run_all

lint: setup
	$(VENV)/bin/ruff check .

# Re-resolve pyproject.toml in a fresh venv and rewrite requirements.lock (see scripts/lock.sh).
lock:
	@scripts/lock.sh

clean-outputs:
	rm -rf outputs/demo
