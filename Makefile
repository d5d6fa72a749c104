# octoflex: `make demo` and `make test` work on a fresh machine (Python 3.11 + cargo).
# They create .venv, install the Python dependencies, and build the Rust core in release mode.

PYTHON ?= python3
VENV   := .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.deps-stamp
BUILT  := $(VENV)/.build-stamp
RUST_SOURCES := $(shell find crates -name '*.rs' -o -name Cargo.toml) Cargo.toml pyproject.toml

.PHONY: demo test build rust-test py-test bench clean

$(STAMP): pyproject.toml
	@command -v cargo >/dev/null || { echo "cargo not found: install Rust (https://rustup.rs) or run .ci/install-rust"; exit 1; }
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet "maturin>=1.5,<2" numpy meshio matplotlib pytest scipy scikit-fem pyamg "viser>=1.1,<2" playwright imageio imageio-ffmpeg hypothesis atheris pytest-timeout
	touch $@

$(BUILT): $(STAMP) $(RUST_SOURCES) $(shell find python -name '*.py' -o -name '*.pyi')
	VIRTUAL_ENV=$(abspath $(VENV)) PATH=$(abspath $(VENV))/bin:$$PATH $(VENV)/bin/maturin develop --release --quiet
	touch $@

build: $(BUILT)

## Runs the built-in demo: writes demo-out/ (ParaView series + PNG).
demo: build
	$(VENV)/bin/octoflex demo --out demo-out

## Runs the whole test suite: Rust numerics, then the Python boundary, CLI and examples.
test: build rust-test py-test

rust-test:
	cargo test --release --workspace --exclude octoflex-py

py-test: build browser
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

## Coverage-guided fuzzing (atheris) of mesh ingestion and scene parsing, FUZZ_SECONDS in all
## (half each). Findings stop the run with the input under target/fuzz/artifacts/; fixed ones
## are kept in fuzz/regressions/ and replayed by tests/test_fuzz_regressions.py.
FUZZ_SECONDS ?= 300
.PHONY: fuzz
fuzz: build
	mkdir -p target/fuzz/mesh target/fuzz/scene target/fuzz/artifacts
	$(PY) fuzz/fuzz_mesh.py -dict=fuzz/mesh.dict -max_total_time=$$(( $(FUZZ_SECONDS) / 2 )) -max_len=4096 -timeout=20 -rss_limit_mb=3072 -print_final_stats=1 -artifact_prefix=target/fuzz/artifacts/mesh- target/fuzz/mesh fuzz/corpus/mesh
	$(PY) fuzz/fuzz_scene.py -dict=fuzz/scene.dict -max_total_time=$$(( $(FUZZ_SECONDS) / 2 )) -max_len=2048 -timeout=20 -rss_limit_mb=3072 -print_final_stats=1 -artifact_prefix=target/fuzz/artifacts/scene- target/fuzz/scene fuzz/corpus/scene
