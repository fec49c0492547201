# Set-up contract: `make run` and `make test` work on a fresh Debian machine with Python 3.11.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: install run test bench lint clean

$(STAMP): pyproject.toml
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e '.[test]'
	$(BIN)/python -m rsv_engine.sim.compiled  # compiles the control step once into numba's on-disk cache
	$(BIN)/python -m rsv_engine.world.navigation  # and the path search kernels
	touch $(STAMP)

install: $(STAMP)

run: install
	$(BIN)/rsv serve

test: install
	$(BIN)/python -m pytest -q --durations=15

bench: install
	$(BIN)/python benchmarks/engine_bench.py

lint: install
	$(BIN)/ruff check .

clean:
	rm -rf $(VENV) runs .pytest_cache
