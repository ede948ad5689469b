# SEMPose developer entry points. Everything is installed into .venv by these targets;
# nothing needs to be installed by hand (a Rust toolchain and Python 3.11 are assumed).
SHELL := /bin/bash
VENV ?= .venv
PY := $(VENV)/bin/python
export VIRTUAL_ENV := $(abspath $(VENV))
export PATH := $(abspath $(VENV))/bin:$(PATH)
# Keep thread pools polite on small machines; users can override.
export OMP_NUM_THREADS ?= 2

.PHONY: all venv build wheel test test-fast lint rust-lint py-lint rust-test py-test py-test-fast stubtest wheel-check demo bench clean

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

# The Rust lint needs no venv, and runs clippy in a target folder of its own: cargo locks its target
# folder for a whole build, so in target/ it would wait for the Rust tests and hold up the extension's
# build; apart, it runs beside the venv's install (mostly unpacking: one core) and the Rust tests.
lint: rust-lint py-lint
rust-lint:
	cargo fmt --all --check
	CARGO_TARGET_DIR=target/lint cargo clippy --workspace --all-targets -- -D warnings
	CARGO_TARGET_DIR=target/lint cargo clippy --workspace --all-targets --features testing -- -D warnings
py-lint: $(VENV)/.deps
	$(VENV)/bin/ruff check python tests benchmarks scripts
	$(PY) -m mypy python/sempose

# The Rust tests, once, with the cargo feature `testing`: it only adds code (the visibility baseline
# and the tests that compare the fast path with it; nothing is compiled out by it), so the tests
# without it are a subset of these, and the build without it is checked by `lint`'s first clippy.
# --all-targets: the library's unit tests and every test target, but not the doctests, which would
# build the library once more (at opt-level 2) for none: its docs hold no runnable examples.
rust-test:
	cargo test --features testing --all-targets

stubtest: build
	$(PY) -m mypy.stubtest sempose._geom --allowlist scripts/stubtest-allowlist.txt

# The wheel users get (`maturin build --release`, without the test scaffolding), built once into
# WHEEL_DIR for wheel-check and for the test that runs benchmarks/gpu_check.py from it.
WHEEL_DIR := target/wheel
WHEEL_FILE = $$(ls $(abspath $(WHEEL_DIR))/sempose-*-abi3-*.whl)
wheel: $(VENV)/.deps
	rm -rf $(WHEEL_DIR)
	$(PY) -m maturin build --release --quiet --out $(WHEEL_DIR)

# pytest spreads the test files over PYTEST_WORKERS processes (pytest-xdist; a file's tests stay
# together and in order, so its module fixtures are built once), one torch thread each: most
# tests are single-threaded (small models, spawned processes), so one process leaves a core idle.
# The files are handed out in the order of tests/conftest.py (those with slow tests first), not
# xdist's default of the files with the most tests first, which left the long one-test files
# (the learning run, the wheel's smoke) to the end, one worker running them while the other idled.
# PYTEST_WORKERS=0 runs everything in one process; PYTEST_ARGS adds options (-x, -k NAME, ...).
PYTEST_WORKERS ?= 2
PYTEST = OMP_NUM_THREADS=1 MKL_NUM_THREADS=1 $(PY) -m pytest -q -n $(PYTEST_WORKERS) --dist loadfile \
	--no-loadscope-reorder $(PYTEST_ARGS)

py-test: build wheel
	SEMPOSE_TEST_WHEEL=$(WHEEL_FILE) $(PYTEST)

# Without the tests marked slow (long synth -> train -> predict -> eval chains, learning runs,
# spawned processes): see `markers` in pyproject.toml.
py-test-fast: build
	$(PYTEST) -m "not slow"

# The built wheel in a fresh venv beside .venv's torch (no reinstall, no download): see the script.
wheel-check: wheel
	WHEEL=$(WHEEL_FILE) bash scripts/wheel_check.sh $(PY)

# `make test` and `make test-fast` run TEST_JOBS steps at a time (default 2, the cores of the CI
# machine), in the order listed: the venv's install (on the critical path: first) beside the Rust
# tests, then the Rust lint, the extension, the Python lint, the wheel and their checks, which fill
# each other's single-threaded stretches (mypy, a crate's codegen, the final link). The Python tests
# start last, alone: their spawned processes and section budgets assume the machine to themselves.
# TEST_JOBS=1 runs one step at a time.
TEST_JOBS ?= 2
ifneq ($(filter test test-fast,$(MAKECMDGOALS)),)
MAKEFLAGS += --jobs=$(TEST_JOBS) --output-sync=line
py-test py-test-fast: rust-test rust-lint py-lint build stubtest wheel-check
wheel: build
endif

test: build rust-test rust-lint py-lint stubtest wheel-check py-test

# Everything `make test` checks except the slow tests: for the edit-test loop.
test-fast: build rust-test rust-lint py-lint stubtest wheel-check py-test-fast

demo: build
	$(VENV)/bin/sempose demo

bench: build
	$(PY) benchmarks/run_all.py

clean:
	rm -rf target $(VENV) python/sempose/*.so
