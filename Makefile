# Set-up contract: `make run` and `make test` work on a fresh Debian machine with Python 3.11.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: install run test test-fast test-slow test-timing bench lint clean

$(STAMP): pyproject.toml
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	@echo 'installing the package and its test dependencies into $(VENV)...'
	$(BIN)/python -m pip install --quiet -e '.[test]'
	$(BIN)/python -m rsv_engine.warmup  # every kernel group into numba's on-disk cache, two at a time, with progress
	touch $(STAMP)

install: $(STAMP)

run: install
	$(BIN)/rsv serve

# What CI gates on: every tier but `slow` (runs of many simulated minutes: `make test-slow`) and `timing`.
test: install
	$(BIN)/python -m pytest -q --durations=15 -m "not slow and not timing"

# The edit loop: no browser, no fault injection, no long runs.
test-fast: install
	$(BIN)/python -m pytest -q -m "not slow and not web and not reliability and not timing"

# The long tier: the whole battery of hard harbours, long harbour runs, the big coast.
test-slow: install
	$(BIN)/python -m pytest -q --durations=15 -m slow

# Tests asserting wall-clock bounds: meaningful on a quiet machine only.
test-timing: install
	$(BIN)/python -m pytest -q -m timing

bench: install
	$(BIN)/python benchmarks/engine_bench.py

lint: install
	$(BIN)/ruff check .
	$(BIN)/python -m mypy

clean:
	rm -rf $(VENV) runs .pytest_cache
