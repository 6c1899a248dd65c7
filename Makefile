# gesturebot: the two README commands are `make demo` and `make test`; both run setup first.
SHELL := /bin/bash
PYTHON ?= python3.11
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.gesturebot-installed
export PIP_DISABLE_PIP_VERSION_CHECK := 1

.PHONY: setup demo test test-fast lint format bench lock clean \
        prefect-server prefect-worker deploy mlflow-server services-env

setup: $(STAMP)

# Idempotent: the venv is rebuilt only when the lock or the project metadata changes.
$(STAMP): pyproject.toml constraints.txt requirements-nodeps.txt
	@test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install -q --upgrade pip
	$(BIN)/python -m pip install -q -c constraints.txt -e '.[dev]'
	# mediapipe / resemblyzer declare broken or shadowing dependencies: see requirements-nodeps.txt
	$(BIN)/python -m pip install -q --no-deps -c constraints.txt -r requirements-nodeps.txt
	# the offline PoseLandmarker bundle (from the mediapipe 0.10.21 wheel; cached, reproducible)
	$(BIN)/python -m tasks.pose.bundle
	touch $(STAMP)

demo: setup
	$(BIN)/python -m flows.demo

test: setup lint
	$(BIN)/python -m pytest -q -p no:cacheprovider

test-fast: setup
	$(BIN)/python -m pytest -q -m "not slow"

lint: setup
	$(BIN)/ruff check .
	$(BIN)/lint-imports --no-cache

format: setup
	$(BIN)/ruff check --fix .
	$(BIN)/ruff format .

bench: setup
	@for f in tests/benchmarks/bench_*.py; do echo "== $$f"; $(BIN)/python $$f || exit 1; done

# Local services, all on 127.0.0.1 with the offline settings (README "Services").
prefect-server: setup
	$(BIN)/python -m flows.services prefect-server

prefect-worker: setup
	$(BIN)/python -m flows.services worker

deploy: setup
	$(BIN)/python -m flows.services deploy

mlflow-server: setup
	$(BIN)/python -m flows.services mlflow

services-env: setup
	@$(BIN)/python -m flows.services env

# Refresh the lock from the current venv (after changing pyproject.toml ranges).
lock:
	$(BIN)/python -m pip freeze --exclude-editable | grep -v '^gesturebot' \
	  | sed 's/^torch==2.13.0+cpu/torch==2.13.0/' > constraints.txt.new
	( echo "# The lock: exact versions for every runtime and dev dependency (make setup installs with -c)."; \
	  echo "# Regenerate with: make lock"; cat constraints.txt.new ) > constraints.txt; rm constraints.txt.new

clean:
	rm -rf $(VENV) .pytest_cache .ruff_cache
