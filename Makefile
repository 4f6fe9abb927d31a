# One place that defines setup, demo and tests; .ci/run calls `make test`.
PYTHON ?= python3
VENV   ?= .venv
BIN    := $(VENV)/bin

.PHONY: setup demo test lint bench clean

$(BIN)/fleet: pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/pip install --quiet --upgrade pip
	$(BIN)/pip install --quiet -e '.[dev]'
	-$(BIN)/rerun analytics disable >/dev/null 2>&1
	touch $(BIN)/fleet

setup: $(BIN)/fleet

# The main job on the bundled map, headless; leaves a run record and recording in runs/demo.
demo: setup
	$(BIN)/fleet up --robots 3 --out runs/demo --force

lint: setup
	$(BIN)/ruff check .

test: setup lint
	$(BIN)/python -m pytest tests

bench: setup
	$(BIN)/python benchmarks/bench_planner.py
	$(BIN)/python benchmarks/bench_decomposition.py
	$(BIN)/python benchmarks/bench_simulator.py
	$(BIN)/fleet bench-plan ../shared/maps --output runs/bench-plan.md

clean:
	rm -rf $(VENV) runs .pytest_cache .ruff_cache .hypothesis
