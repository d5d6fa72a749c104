# octoflex: `make demo` and `make test` work on a fresh machine (Python 3.11+ and Rust through rustup).
# They create .venv, install the Python dependencies at the versions of requirements/lock.txt,
# and build the Rust core in release mode with the toolchain of rust-toolchain.toml.
#   make demo   the runtime dependencies of pyproject.toml (numpy, meshio, matplotlib) + maturin
#   make test   those + the extras test, viewer, render and fuzz
#   make lock   re-resolves requirements/lock.txt from pyproject.toml (newest versions)

PYTHON ?= python3
VENV   := .venv
PY     := $(VENV)/bin/python
LOCK   := requirements/lock.txt
# pyproject.toml's requirement lines of the named groups (build, runtime, extras).
REQS   := requirements/from_pyproject.py
TEST_EXTRAS := test viewer render fuzz images
VENV_STAMP := $(VENV)/.venv-stamp
DEMO_DEPS  := $(VENV)/.demo-deps-stamp
TEST_DEPS  := $(VENV)/.test-deps-stamp
BUILT  := $(VENV)/.build-stamp
RUST_SOURCES := $(shell find crates -name '*.rs' -o -name Cargo.toml) Cargo.toml Cargo.lock rust-toolchain.toml pyproject.toml

.PHONY: demo test build deps test-deps rust-test py-test bench clean lock wheel-check

# pip itself at the locked version too (the venv's own pip depends on the Python build).
$(VENV_STAMP): $(LOCK)
	@command -v cargo >/dev/null || { echo "cargo not found: install Rust with rustup (https://rustup.rs); rust-toolchain.toml picks the version"; exit 1; }
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade -c $(LOCK) pip
	touch $@

$(DEMO_DEPS): $(VENV_STAMP) pyproject.toml $(LOCK) $(REQS)
	$(PY) $(REQS) build runtime > $(VENV)/demo-requirements.txt
	$(PY) -m pip install --quiet -c $(LOCK) -r $(VENV)/demo-requirements.txt
	touch $@

$(TEST_DEPS): $(DEMO_DEPS)
	$(PY) $(REQS) build runtime $(TEST_EXTRAS) > $(VENV)/test-requirements.txt
	$(PY) -m pip install --quiet -c $(LOCK) -r $(VENV)/test-requirements.txt
	touch $@

deps: $(DEMO_DEPS)
test-deps: $(TEST_DEPS)

$(BUILT): $(DEMO_DEPS) $(RUST_SOURCES) $(shell find python -name '*.py' -o -name '*.pyi')
	PIP_CONSTRAINT=$(abspath $(LOCK)) VIRTUAL_ENV=$(abspath $(VENV)) PATH=$(abspath $(VENV))/bin:$$PATH $(VENV)/bin/maturin develop --release --quiet
	touch $@

build: $(BUILT)

## Runs the built-in demo: writes demo-out/ (ParaView series + PNG).
demo: build
	$(VENV)/bin/octoflex demo --out demo-out

## Runs the whole test suite: Rust numerics, then the Python boundary, CLI and examples.
test: build test-deps rust-test py-test

rust-test:
	cargo test --release --workspace --exclude octoflex-py

py-test: build test-deps browser
	$(PY) -m pytest tests

## Debian's chromium for the headless browser test of the viewer (tests/test_viewer.py);
## if it cannot be installed (no root, no apt) that test is skipped with a message.
.PHONY: browser
browser:
	@command -v chromium >/dev/null || command -v chromium-browser >/dev/null || \
	  (apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq chromium) >/dev/null 2>&1 || \
	  echo "note: could not install chromium (needs root and apt-get); the browser test of the viewer will be skipped"

bench: build
	$(VENV)/bin/octoflex bench paper --json docs/bench/bench-paper.json --plot docs/bench/bench-paper.png

clean:
	rm -rf $(VENV) target demo-out

## Re-resolves requirements/lock.txt: the newest versions (from PyPI) that pyproject.toml's
## build requirements, runtime dependencies and every extra allow, resolved together, plus pip.
## Commit the result; `make demo` and `make test` then install exactly those versions.
## `make lock LOCK_UPGRADE=` keeps the present pins and only adds what pyproject.toml added.
LOCK_VENV := target/lock-venv
LOCK_UPGRADE ?= --upgrade
lock:
	rm -rf $(LOCK_VENV) && $(PYTHON) -m venv $(LOCK_VENV)
	$(LOCK_VENV)/bin/pip install --quiet pip-tools
	($(PYTHON) $(REQS) build runtime all-extras; echo pip) > target/lock.in
	CUSTOM_COMPILE_COMMAND="make lock" $(LOCK_VENV)/bin/pip-compile --quiet $(LOCK_UPGRADE) --allow-unsafe --strip-extras \
	  --no-emit-find-links --no-emit-index-url --no-emit-trusted-host -o $(LOCK) target/lock.in

## `pip install .` from this checkout into a scratch venv outside the source tree (the
## PEP 517 build with maturin, the runtime dependencies only, at the locked versions), then
## the installed package and command run from a folder where the checkout is not importable.
WHEEL_CHECK := target/wheel-check
wheel-check:
	rm -rf $(WHEEL_CHECK) && $(PYTHON) -m venv $(WHEEL_CHECK)/venv
	$(WHEEL_CHECK)/venv/bin/pip install --quiet --upgrade -c $(LOCK) pip
	PIP_CONSTRAINT=$(abspath $(LOCK)) $(WHEEL_CHECK)/venv/bin/pip install --quiet .
	cd $(WHEEL_CHECK) && venv/bin/python $(abspath .ci/check_wheel.py) && \
	  venv/bin/octoflex demo --out demo --steps 2 && test -s demo/organ.pvd
	@echo "wheel-check: pip install . gives a working octoflex"

## Coverage-guided fuzzing (atheris) of mesh ingestion and scene parsing, FUZZ_SECONDS in all
## (half each). Findings stop the run with the input under target/fuzz/artifacts/; fixed ones
## are kept in fuzz/regressions/ and replayed by tests/test_fuzz_regressions.py.
FUZZ_SECONDS ?= 300
.PHONY: fuzz
fuzz: build test-deps
	mkdir -p target/fuzz/mesh target/fuzz/scene target/fuzz/artifacts
	$(PY) fuzz/fuzz_mesh.py -dict=fuzz/mesh.dict -max_total_time=$$(( $(FUZZ_SECONDS) / 2 )) -max_len=4096 -timeout=20 -rss_limit_mb=3072 -print_final_stats=1 -artifact_prefix=target/fuzz/artifacts/mesh- target/fuzz/mesh fuzz/corpus/mesh
	$(PY) fuzz/fuzz_scene.py -dict=fuzz/scene.dict -max_total_time=$$(( $(FUZZ_SECONDS) / 2 )) -max_len=2048 -timeout=20 -rss_limit_mb=3072 -print_final_stats=1 -artifact_prefix=target/fuzz/artifacts/scene- target/fuzz/scene fuzz/corpus/scene
