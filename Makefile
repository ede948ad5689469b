# SEMPose developer entry points. Everything is installed into .venv by these targets;
# nothing needs to be installed by hand (a Rust toolchain and Python 3.11 are assumed).
SHELL := /bin/bash
VENV ?= .venv
PY := $(VENV)/bin/python
export VIRTUAL_ENV := $(abspath $(VENV))
export PATH := $(abspath $(VENV))/bin:$(PATH)
# Keep thread pools polite on small machines; users can override.
export OMP_NUM_THREADS ?= 2

.PHONY: all venv build test test-fast lint rust-test py-test py-test-fast stubtest wheel-check demo bench clean

all: build

# Create the venv once and install the dependencies: pyproject.toml's ranges, resolved to the
# exact tested set of constraints.txt (torch is large: once per venv).
CONSTRAINTS := constraints.txt
$(VENV)/.deps: pyproject.toml $(CONSTRAINTS)
	test -x $(PY) || python3 -m venv $(VENV)
	$(PY) -m pip install --quiet -c $(CONSTRAINTS) "pip>=24" "packaging>=26,<27"
	$(PY) scripts/list_deps.py --check
	$(PY) -m pip install --quiet -c $(CONSTRAINTS) $$($(PY) scripts/list_deps.py dev)
	touch $@

venv: $(VENV)/.deps

# Build the Rust extension (release) into python/sempose and install the package editable. The dev
# build carries the test scaffolding (cargo feature `testing`: sempose._geom._testing); the wheel does not.
build: $(VENV)/.deps
	$(VENV)/bin/maturin develop --release --quiet --features testing
	$(PY) -c "import sempose._geom, sempose._geom._testing"

lint: $(VENV)/.deps
	cargo fmt --all --check
	cargo clippy --workspace --all-targets -- -D warnings
	cargo clippy --workspace --all-targets --features testing -- -D warnings
	$(VENV)/bin/ruff check python tests benchmarks scripts
	$(PY) -m mypy python/sempose

rust-test:
	cargo test
	cargo test --features testing

stubtest: build
	$(PY) -m mypy.stubtest sempose._geom --allowlist scripts/stubtest-allowlist.txt

# pytest spreads the test files over PYTEST_WORKERS processes (pytest-xdist; a file's tests stay
# together and in order, so its module fixtures are built once), one torch thread each: most
# tests are single-threaded (small models, spawned processes), so one process leaves a core idle.
# PYTEST_WORKERS=0 runs everything in one process; PYTEST_ARGS adds options (-x, -k NAME, ...).
PYTEST_WORKERS ?= 2
PYTEST = OMP_NUM_THREADS=1 MKL_NUM_THREADS=1 $(PY) -m pytest -q -n $(PYTEST_WORKERS) --dist loadfile $(PYTEST_ARGS)

py-test: build
	$(PYTEST)

# Without the tests marked slow (long synth -> train -> predict -> eval chains, learning runs,
# spawned processes): see `markers` in pyproject.toml.
py-test-fast: build
	$(PYTEST) -m "not slow"

# The built wheel in a fresh venv beside .venv's torch (no reinstall, no download): see the script.
wheel-check: build
	bash scripts/wheel_check.sh $(PY)

test: lint rust-test build stubtest py-test wheel-check

# Everything `make test` checks except the slow tests: for the edit-test loop.
test-fast: lint rust-test build stubtest py-test-fast wheel-check

demo: build
	$(VENV)/bin/sempose demo

bench: build
	$(PY) benchmarks/run_all.py

clean:
	rm -rf target $(VENV) python/sempose/*.so
