# Fresh machine: `make reproduce` (set up + the whole embedded pipeline) or `make test`.
PYTHON ?= python3
VENV   := .venv
BIN    := $(abspath $(VENV))/bin
STAMP  := $(VENV)/.setup-stamp
export OMP_WAIT_POLICY ?= PASSIVE
export PATH := $(BIN):$(PATH)

.PHONY: setup test test-slow test-all reproduce bench bench-quick clean-venv

setup: $(STAMP)

# torch goes in first, pinned by constraints.txt: a bare `torch` (e.g. pulled in by kornia) would
# resolve a multi-GB CUDA build. The stamp makes a second `make setup` a no-op.
$(STAMP): pyproject.toml constraints.txt
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install -q --disable-pip-version-check --upgrade pip
	$(BIN)/python -m pip install -q --disable-pip-version-check -c constraints.txt torch==2.13.0
	$(BIN)/python -m pip install -q --disable-pip-version-check -c constraints.txt -e '.[dev,bench]'
	touch $(STAMP)

test: setup
	$(BIN)/python -m pytest -q

test-slow: setup
	$(BIN)/python -m pytest -q -m slow

test-all: setup
	$(BIN)/python -m pytest -q -m "slow or not slow"

reproduce: setup
	$(BIN)/dvc repro

bench: setup
	$(BIN)/python -m benchmarks

bench-quick: setup
	$(BIN)/python -m benchmarks --quick --json reports/benchmarks-quick.json

clean-venv:
	rm -rf $(VENV)
