# Project-local virtualenv: every target creates it on first use and reuses it afterwards.
PYTHON ?= python3
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed

$(STAMP): pyproject.toml
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q -e '.[dev]'
	touch $(STAMP)

.PHONY: setup run demo test test-fast lint bench
setup: $(STAMP)

# The main job on the embedded default: the smoke suite (every task family and scene family, one
# trial each, the smoke suite's own shorter time limits) with the full agent on the offline heuristic
# backend; scene families run concurrently (--jobs: CPU count + 1); results in runs/smoke
# (trials.jsonl, summary.md/json, sr_per_task.png). Rerunning resumes; a finished run is kept.
run: $(STAMP)
	$(VENV)/bin/aquacap eval --suite smoke --method full --backend heuristic --out runs/smoke

demo: $(STAMP)
	$(VENV)/bin/aquacap demo

# Two workers (CI has 2 cores); a test file stays on one worker, so its compiled fixtures are shared.
# The 20 slowest tests are listed at the end (CI runs near its 90 min limit: see what to trim).
test: $(STAMP)
	$(PY) -m pytest -q -n 2 --dist loadfile --durations=20

test-fast: $(STAMP)
	$(PY) -m pytest -q -m "not slow"

lint: $(STAMP)
	$(VENV)/bin/ruff check . && $(VENV)/bin/ruff format --check .

bench: $(STAMP)
	$(PY) scripts/bench_physics.py
