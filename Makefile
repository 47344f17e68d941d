# marsprint — see README.md.  `make demo` and `make test` each set everything up first.
SHELL := /bin/bash
VENV := .venv
PY := $(VENV)/bin/python
export PYTHONUNBUFFERED := 1

.PHONY: setup demo test test-fast lint bench bench-ablation bench-middlebury bench-quick up down openapi clean \
	bench-mars bench-completion bench-endtoend bench-printable bench-speed bench-report bench-mosaic

setup:
	bash scripts/setup.sh

demo: setup
	$(VENV)/bin/marsprint demo -o out/demo
	$(PY) -m scripts.demo_api out/demo/scene out/demo/api

test: setup
	$(PY) -m ruff check .
	$(PY) -m mypy shared services
	$(PY) -m pytest -q

test-fast: setup
	$(PY) -m pytest -q -m "not slow and not e2e"

lint: setup
	$(PY) -m ruff check .
	$(PY) -m ruff format --check . || true
	$(PY) -m mypy shared services

bench-ablation: setup
	$(PY) -m benchmarks.ablation $(ARGS)

bench-middlebury: setup
	$(PY) -m benchmarks.middlebury $(ARGS)

# Every table (< 30 min on 2 cores), then docs/BENCHMARKS.md; bench-quick (< 5 min) writes out/bench-quick/.
bench: setup
	$(PY) -m benchmarks.run_all $(ARGS)

bench-quick: setup
	$(PY) -m benchmarks.run_all --quick $(ARGS)

bench-mars: setup
	$(PY) -m benchmarks.mars $(ARGS)

bench-completion: setup
	$(PY) -m benchmarks.completion_real $(ARGS)

bench-endtoend: setup
	$(PY) -m benchmarks.endtoend $(ARGS)

bench-printable: setup
	$(PY) -m benchmarks.printable $(ARGS)

bench-speed: setup
	$(PY) -m benchmarks.speed $(ARGS)

# Synthetic Navcam panoramas (N = 1, 2, 4, 8 pairs, 3 seeds) against their true DEM, and sol 395 (~30 min on 2 cores).
bench-mosaic: setup
	$(PY) -m benchmarks.mosaic $(ARGS)

bench-report: setup
	$(PY) -m benchmarks.report $(ARGS)

# Corpus, fuzzing, faults and the 200-job load run: one table, docs/RELIABILITY.md (~8 min on 2 cores).
.PHONY: reliability
reliability: setup
	$(PY) -m benchmarks.reliability $(ARGS)

up: setup
	bash scripts/up.sh

down:
	bash scripts/down.sh

openapi: setup
	$(PY) -m scripts.gen_openapi

clean:
	rm -rf out var .pytest_cache .mypy_cache .ruff_cache
