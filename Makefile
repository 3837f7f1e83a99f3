# suture — the two commands a user needs are `make run` and `make test`.
# Every target installs what it needs by itself (idempotent; caches live in $(SUTURE_CACHE)).

SHELL := bash
.SHELLFLAGS := -eu -o pipefail -c
CARGO ?= cargo
SUTURE_CACHE ?= $(HOME)/.cache/suture
export SUTURE_CACHE
PYTHON ?= python3

# libtorch for the `torch` feature (SPEC §9): taken from PyPI's torch wheel, trimmed to what tch
# links, cached at a stable path (torch-sys rebuilds when LIBTORCH changes). Only the TorchScript
# plugin (lfd/torch: a shared library that `suture` opens on its first TorchScript model) links
# it, through an rpath that its build.rs adds from LIBTORCH, so no LD_LIBRARY_PATH is needed.
LIBTORCH_VERSION := 2.13.0
LIBTORCH_DIR := $(SUTURE_CACHE)/libtorch-$(LIBTORCH_VERSION)
LIBTORCH_PIP := torch==$(LIBTORCH_VERSION) nvidia-cuda-runtime==13.0.96 nvidia-cuda-cupti==13.0.85
export LIBTORCH := $(LIBTORCH_DIR)/torch
# Full torch in a venv, for the Python reference trainer and the Rust/Python interop test.
TORCH_VENV := $(SUTURE_CACHE)/venv-torch
# pip installs are retried (3 tries, 10 s apart): a large wheel (torch is 0.9 GB) cut short on
# the way fails pip's hash check, and a second download usually arrives whole.
PIP_RETRY := scripts/retry.sh 3 10
export SUTURE_TORCH_PYTHON := $(TORCH_VENV)/bin/python
TORCH_FEATURES := --features suture-server/torch,suture-lfd/torch,suture-tests/torch,suture-torch/torch,suture-server/ros2
# The `suture` binary and, beside it, the TorchScript plugin it opens (`--lib`: `--bin` alone
# would filter the plugin's library out).
SUTURE_BIN_BUILD := -p suture-server --bin suture -p suture-torch --lib --features suture-server/torch,suture-torch/torch,suture-server/ros2
# Python cyclonedds (its wheel bundles Eclipse Cyclone DDS) for the CRTK and --ros2 interop tests:
# the fake CRTK arms and the ROS 2 listener in tests/python/ (skipped when unset).
CYCLONEDDS_VENV := $(SUTURE_CACHE)/venv-cyclonedds
export SUTURE_CYCLONEDDS_PYTHON := $(CYCLONEDDS_VENV)/bin/python
# Python mcap/mcap-ros2-support/pyarrow/numpy for the recordings interop tests (skipped when unset).
RECORDINGS_VENV := $(SUTURE_CACHE)/venv-recordings
export SUTURE_RECORDINGS_PYTHON := $(RECORDINGS_VENV)/bin/python
# LeRobot's standalone dataset loader/writer (`lerobot-dataset`, module `ledataset`, codebase v3.0)
# for the LeRobot interop tests and the export benchmark (skipped when SUTURE_LEROBOT_PYTHON is
# unset). It reuses the torch venv's torch through a .pth file (no second 5 GB torch, and the torch
# venv itself is left as it is) and adds torchvision and lerobot-dataset's own pins beside it,
# plus mcap / mcap-ros2-support, so the checks read our recordings independently of our reader.
LEROBOT_DATASET_VERSION := 0.4.4
TORCHVISION_VERSION := 0.28.0
LEROBOT_VENV := $(SUTURE_CACHE)/venv-lerobot
LEROBOT_PIP := lerobot-dataset==$(LEROBOT_DATASET_VERSION) torchvision==$(TORCHVISION_VERSION) mcap mcap-ros2-support
LEROBOT_STAMP := $(LEROBOT_VENV)/.complete-$(LEROBOT_DATASET_VERSION)-torch-$(LIBTORCH_VERSION)-mcap
export SUTURE_LEROBOT_PYTHON := $(LEROBOT_VENV)/bin/python

.PHONY: run models sim-eval test build bench lint fmt setup-rust test-rust setup-libtorch setup-torch-venv setup-recordings-venv setup-lerobot-venv setup-cyclonedds-venv bench-lerobot bench-crtk

## run: build the release binary and the web UI, train the models if there are none yet
## (`models`, cached), then start the server with the simulated dual-arm cell and those models
## (open the URL it prints; SUTURE_ADDR, SUTURE_MODELS and SUTURE_DATA override). Live runs are
## also served to Foxglove on SUTURE_FOXGLOVE (loopback; the server prints the ws:// URL).
SUTURE_ADDR ?= 127.0.0.1:8080
SUTURE_FOXGLOVE ?= 127.0.0.1:8765
SUTURE_MODELS ?= models
SUTURE_DATA ?= suture-data
run: build web-build models
	"$${CARGO_TARGET_DIR:-target}/release/suture" serve --addr $(SUTURE_ADDR) --models $(SUTURE_MODELS) --data-dir $(SUTURE_DATA) --web-dir web/dist --foxglove-addr $(SUTURE_FOXGLOVE)

## models: synthetic demonstrations -> export -> a CNMP per primitive and arm in SUTURE_MODELS
## (once; scripts/train-models.sh says how to retrain; DEMO_COUNT, DEMO_SEED, CNMP_ITERATIONS).
models: build
	scripts/train-models.sh "$${CARGO_TARGET_DIR:-target}/release/suture" $(SUTURE_MODELS) $(SUTURE_DATA)/training

## sim-eval: the CNMPs of `models` vs ProMPs vs DMPs vs the geometric plan, blended and alone, on
## 50 held-out plans plus the default in the sim (per-primitive success, time, w, tip error,
## refusals by reason), then data efficiency on 10/20/40/80 sessions (scripts/sim-eval.sh).
sim-eval: models
	scripts/sim-eval.sh "$${CARGO_TARGET_DIR:-target}/release/suture" $(SUTURE_MODELS) $(SUTURE_DATA)/sim-eval

## test: formatting, clippy -D warnings, and every test suite.
test: setup-recordings-venv setup-lerobot-venv setup-cyclonedds-venv lint test-rust test-api-schema test-web
	@echo "make test: all suites passed"

## build: the release `suture` binary with every feature, and the TorchScript plugin beside it.
build: setup-rust setup-libtorch
	$(CARGO) build --release $(SUTURE_BIN_BUILD)

## bench: criterion benchmarks (numbers print as ns per call).
bench: setup-rust setup-libtorch setup-torch-venv
	$(CARGO) bench -p suture-kinematics
	$(CARGO) build --release -p suture-torch --features suture-torch/torch
	$(CARGO) bench -p suture-lfd --features torch
	$(CARGO) bench -p suture-control

## bench-crtk: the control loop with --backend crtk against the Python fake CRTK arms on loopback
## (server/bench/crtk.sh: loop jitter, servo_jp rate, measured_js -> servo_jp latency).
bench-crtk: build setup-cyclonedds-venv
	server/bench/crtk.sh "$${CARGO_TARGET_DIR:-target}/release/suture"

## lint: rustfmt check and clippy with warnings as errors.
lint: setup-rust setup-libtorch
	$(CARGO) fmt --all -- --check
	$(CARGO) clippy --workspace --all-targets $(TORCH_FEATURES) -- -D warnings
	# No import circles among the server's modules (ARCHITECTURE.md).
	$(PYTHON) scripts/server-module-graph.py >/dev/null
	# The crates with a `torch` feature must also be clean without it (plain `cargo build`).
	$(CARGO) clippy -p suture-lfd -p suture-server -p suture-torch --all-targets -- -D warnings

fmt:
	$(CARGO) fmt --all

test-rust: setup-rust setup-libtorch setup-torch-venv setup-lerobot-venv setup-cyclonedds-venv
	# Two test threads: the server suites start a 1 kHz cell per test, and more of them than
	# cores starves the control threads (see the closing note on timing-dependent failures).
	RUST_TEST_THREADS=2 $(CARGO) test --workspace $(TORCH_FEATURES)

# The toolchain comes with rustup; rustfmt and clippy are components of it.
setup-rust:
	@command -v $(CARGO) >/dev/null || { echo "cargo not found: install Rust with rustup" >&2; exit 1; }
	@$(CARGO) fmt --version >/dev/null 2>&1 || rustup component add rustfmt
	@$(CARGO) clippy --version >/dev/null 2>&1 || rustup component add clippy

setup-libtorch: $(LIBTORCH_DIR)/.complete
$(LIBTORCH_DIR)/.complete:
	rm -rf "$(LIBTORCH_DIR).download" "$(LIBTORCH_DIR)"
	$(PIP_RETRY) nice $(PYTHON) -m pip install --quiet --no-deps --target "$(LIBTORCH_DIR).download" $(LIBTORCH_PIP)
	d="$(LIBTORCH_DIR).download"; o="$(LIBTORCH_DIR)"; \
	mkdir -p "$$o/torch/lib" "$$o/nvidia/cu13/lib"; \
	mv "$$d/torch/include" "$$o/torch/include"; \
	for f in libtorch_cpu.so libtorch.so libc10.so libgomp.so.1; do mv "$$d/torch/lib/$$f" "$$o/torch/lib/"; done; \
	cp "$$d/torch/version.py" "$$o/torch/"; \
	for f in libcudart.so.13 libcupti.so.13; do mv "$$d/nvidia/cu13/lib/$$f" "$$o/nvidia/cu13/lib/"; done; \
	rm -rf "$$d"
	touch "$@"

setup-torch-venv: $(TORCH_VENV)/.complete
$(TORCH_VENV)/.complete:
	rm -rf "$(TORCH_VENV)"
	$(PYTHON) -m venv "$(TORCH_VENV)"
	$(PIP_RETRY) nice "$(TORCH_VENV)/bin/python" -m pip install --quiet torch==$(LIBTORCH_VERSION) pyarrow numpy
	touch "$@"

setup-recordings-venv: $(RECORDINGS_VENV)/.complete
$(RECORDINGS_VENV)/.complete:
	rm -rf "$(RECORDINGS_VENV)"
	$(PYTHON) -m venv "$(RECORDINGS_VENV)"
	$(PIP_RETRY) nice "$(RECORDINGS_VENV)/bin/python" -m pip install --quiet mcap mcap-ros2-support pyarrow numpy
	touch "$@"

setup-cyclonedds-venv: $(CYCLONEDDS_VENV)/.complete
$(CYCLONEDDS_VENV)/.complete:
	rm -rf "$(CYCLONEDDS_VENV)"
	$(PYTHON) -m venv "$(CYCLONEDDS_VENV)"
	$(PIP_RETRY) nice "$(CYCLONEDDS_VENV)/bin/python" -m pip install --quiet cyclonedds==11.0.1
	touch "$@"

setup-lerobot-venv: $(LEROBOT_STAMP)
$(LEROBOT_STAMP): $(TORCH_VENV)/.complete
	rm -rf "$(LEROBOT_VENV)"
	$(PYTHON) -m venv "$(LEROBOT_VENV)"
	"$(TORCH_VENV)/bin/python" -c 'import sysconfig; print(sysconfig.get_paths()["purelib"])' \
		> "$$("$(LEROBOT_VENV)/bin/python" -c 'import sysconfig; print(sysconfig.get_paths()["purelib"])')/suture-torch-venv.pth"
	$(PIP_RETRY) nice "$(LEROBOT_VENV)/bin/python" -m pip install --quiet $(LEROBOT_PIP)
	"$(LEROBOT_VENV)/bin/python" -c 'import torch, torchvision, ledataset.datasets.lerobot_dataset, mcap_ros2.decoder'
	touch "$@"

## bench-lerobot: export throughput to LeRobot v3.0, `suture export` against LeRobot's own writer
## on the same episodes (recordings/bench/lerobot_throughput.sh; DEMO_COUNT, DEMO_STITCHES).
bench-lerobot: setup-rust setup-lerobot-venv
	nice $(CARGO) build --release -p suture-server --bin suture
	recordings/bench/lerobot_throughput.sh "$${CARGO_TARGET_DIR:-target}/release/suture"

# ---- API conformance: schemathesis (PyPI, pinned) against the debug server's own OpenAPI
# document; server/tests/schemathesis.sh starts and always stops the server.
SCHEMATHESIS_VERSION := 4.32.5
SCHEMATHESIS_VENV := $(SUTURE_CACHE)/venv-schemathesis
SCHEMATHESIS_STAMP := $(SCHEMATHESIS_VENV)/.complete-$(SCHEMATHESIS_VERSION)

.PHONY: test-api-schema setup-schemathesis-venv

## test-api-schema: schemathesis against `suture serve` (no 5xx, documented statuses, every body
## matching its schema); ST_MAX_EXAMPLES and ST_SEED tune it.
test-api-schema: setup-rust setup-libtorch setup-schemathesis-venv
	nice $(CARGO) build $(SUTURE_BIN_BUILD)
	SUTURE_BIN="$${CARGO_TARGET_DIR:-$(CURDIR)/target}/debug/suture" \
	SCHEMATHESIS="$(SCHEMATHESIS_VENV)/bin/st" server/tests/schemathesis.sh

setup-schemathesis-venv: $(SCHEMATHESIS_STAMP)
$(SCHEMATHESIS_STAMP):
	rm -rf "$(SCHEMATHESIS_VENV)"
	$(PYTHON) -m venv "$(SCHEMATHESIS_VENV)"
	$(PIP_RETRY) nice "$(SCHEMATHESIS_VENV)/bin/python" -m pip install --quiet schemathesis==$(SCHEMATHESIS_VERSION)
	touch "$@"

# ---- web UI (web/): TypeScript + Vite from npm; browser tests drive Debian's Chromium through
# playwright-core (never a downloaded browser).
NPM ?= npm
CHROMIUM ?= /usr/bin/chromium
WEB_SRC := $(shell find web/src -type f 2>/dev/null) web/index.html web/vite.config.ts web/tsconfig.json web/openapi.json web/package.json
WEB_STAMP := web/node_modules/.suture-npm-ci
SUDO := $(shell [ "$$(id -u)" = 0 ] || echo sudo)

.PHONY: setup-web web-build test-web openapi

## openapi: writes the server's OpenAPI document (`suture openapi`, derived from the handlers and
## their wire types) to web/openapi.json and regenerates the web's TypeScript types from it. A
## server test and the web build (`npm run check:api`) fail while either copy is stale.
openapi: setup-rust setup-web
	$(CARGO) run -q -p suture-server --bin suture -- openapi > web/openapi.json
	cd web && $(NPM) run gen:api

## setup-web: the UI's npm packages (npm ci, from web/package-lock.json) and Debian's Chromium.
setup-web: $(WEB_STAMP)
	@test -x $(CHROMIUM) || { $(SUDO) apt-get update -qq && DEBIAN_FRONTEND=noninteractive $(SUDO) apt-get install -y -qq chromium; }
$(WEB_STAMP): web/package.json web/package-lock.json
	cd web && nice $(NPM) ci --no-audit --no-fund
	touch $@

## web-build: the UI bundle in web/dist (served by `suture serve`).
web-build: web/dist/index.html
web/dist/index.html: $(WEB_STAMP) $(WEB_SRC)
	cd web && nice $(NPM) run build

## test-web: vitest unit tests, then the browser test against the debug server binary.
test-web: setup-web web-build setup-rust setup-libtorch
	nice $(CARGO) build $(SUTURE_BIN_BUILD)
	cd web && $(NPM) test
	cd web && SUTURE_BIN="$${CARGO_TARGET_DIR:-$(CURDIR)/target}/debug/suture" CHROMIUM=$(CHROMIUM) node tests/e2e.mjs
