# Fresh machine: `make reproduce` (set up + the whole embedded pipeline) or `make test`.
PYTHON ?= python3
VENV   := .venv
BIN    := $(abspath $(VENV))/bin
STAMP  := $(VENV)/.setup-stamp
# OpenMP (torch's CPU threads): idle threads sleep (PASSIVE) but first spin GOMP_SPINCOUNT iterations, so
# the next op does not wait for them to wake: 2.3x faster embedded teacher step alone on 2 cores than
# PASSIVE with no spin, while a box shared with other jobs loses little (docs/decisions.md, "OpenMP").
# On a box crowded with other jobs: `make ... GOMP_SPINCOUNT=0`.
export OMP_WAIT_POLICY ?= PASSIVE
export GOMP_SPINCOUNT ?= 10000
export PATH := $(BIN):$(PATH)
# The `peers` extra of pyproject.toml (official ManyDepth / Monodepth2 for the differential tests and
# benchmarks/bench_peers.py): versions from constraints.txt, --no-deps so pip never resolves a torch for them.
PEERS  := manydepth monodepth2

.PHONY: setup test test-slow test-all reproduce bench bench-quick clean-venv

setup: $(STAMP)

# torch goes in first, pinned by constraints.txt: a bare `torch` (e.g. pulled in by kornia) would
# resolve a multi-GB CUDA build. The stamp makes a second `make setup` a no-op.
$(STAMP): pyproject.toml constraints.txt
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install -q --disable-pip-version-check --upgrade pip
	$(BIN)/python -m pip install -q --disable-pip-version-check -c constraints.txt torch==2.13.0
	$(BIN)/python -m pip install -q --disable-pip-version-check -c constraints.txt -e '.[dev,bench]'
	$(BIN)/python -m pip install -q --disable-pip-version-check --no-deps -c constraints.txt $(PEERS)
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
