# jaxal: `make run` (the grid world with the paper's settings) and `make test` set everything up themselves.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: install run test lint bench bench-peers reproduce mutate clean

$(STAMP): pyproject.toml setup.py  # an editable install maps the packages setup.py lists
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install -q --upgrade pip
	$(BIN)/python -m pip install -q -e ".[test]"
	touch $(STAMP)

install: $(STAMP)

run: $(STAMP)
	$(BIN)/python -m jaxal domain=grid3d2d

test: $(STAMP)
	$(BIN)/python -m pytest

# ruff, then mypy on jaxal/ as pyproject.toml's [tool.mypy] configures it (CI runs both before the tests).
lint: $(STAMP)
	$(BIN)/ruff check jaxal hydra_plugins reference tests benchmarks scripts
	$(BIN)/mypy

# The benchmarks (benchmarks/, not installed; docs/bench.md), run from the repository root; outputs go to bench/ under
# the current directory. Flags through BENCH_ARGS, e.g. `make bench BENCH_ARGS="--quick --only vi,reirl"`.
BENCH_ARGS ?=
bench: $(STAMP)
	$(BIN)/python -m benchmarks.bench $(BENCH_ARGS)

# The rows against peer libraries (group `peers`: mce_vs_imitation, imitation 1.0.1's MCE IRL on torch, CPU;
# docs/bench.md 4b), which `make bench` skips: their Python is its own virtualenv, .venv-peers/ (git-ignored, about
# 1.7 GB), built once from the pinned benchmarks/requirements-peers.txt; outputs go to bench/peers/.
PEERS_VENV := .venv-peers
PEERS_STAMP := $(PEERS_VENV)/.installed
$(PEERS_STAMP): benchmarks/requirements-peers.txt
	test -x $(PEERS_VENV)/bin/python || $(PYTHON) -m venv $(PEERS_VENV)
	$(PEERS_VENV)/bin/python -m pip install -q -r benchmarks/requirements-peers.txt
	touch $(PEERS_STAMP)

bench-peers: $(STAMP) $(PEERS_STAMP)
	JAXAL_IMITATION_PYTHON=$(abspath $(PEERS_VENV))/bin/python $(BIN)/python -m benchmarks.bench --only peers \
		--out bench/peers $(BENCH_ARGS)

reproduce: $(STAMP)
	$(BIN)/python -m jaxal.reproduce

# Mutation testing of the engine and domain modules (not part of `make test`): random mutants (seed
# MUTATE_SEED) tried against a fast subset of the tests until MUTATE_BUDGET seconds have passed; the survivors are
# listed. See scripts/mutate.py.
MUTATE_BUDGET ?= 900
MUTATE_SEED ?= 0
mutate: $(STAMP)
	$(BIN)/python -m pip install -q -e ".[mutate]"
	$(BIN)/python scripts/mutate.py --budget-s $(MUTATE_BUDGET) --seed $(MUTATE_SEED) --out mutate-latest.json

clean:
	rm -rf outputs multirun reproduce bench/latest.* bench/scaling.png .pytest_cache mutate-latest.json
