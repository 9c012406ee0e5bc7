# jaxal: `make run` (the grid world with the paper's settings) and `make test` set everything up themselves.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: install run test lint bench reproduce clean

$(STAMP): pyproject.toml
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install -q --upgrade pip
	$(BIN)/python -m pip install -q -e ".[test]"
	touch $(STAMP)

install: $(STAMP)

run: $(STAMP)
	$(BIN)/python -m jaxal domain=grid3d2d

test: $(STAMP)
	$(BIN)/python -m pytest

lint: $(STAMP)
	$(BIN)/ruff check jaxal tests

bench: $(STAMP)
	$(BIN)/python -m jaxal.bench

reproduce: $(STAMP)
	$(BIN)/python -m jaxal.reproduce

clean:
	rm -rf outputs multirun reproduce bench/latest.* .pytest_cache
