# suture — the two commands a user needs are `make run` and `make test`.
# Every target installs what it needs by itself (idempotent; caches live in $(SUTURE_CACHE)).

SHELL := bash
.SHELLFLAGS := -eu -o pipefail -c
CARGO ?= cargo
SUTURE_CACHE ?= $(HOME)/.cache/suture
export SUTURE_CACHE

.PHONY: run test build bench lint fmt setup-rust test-rust

## run: build the release binary and start suture (see README for what it shows today).
run: build
	./target/release/suture kinematics experiment --robot panda-wrist

## test: formatting, clippy -D warnings, and every test suite.
test: lint test-rust
	@echo "make test: all suites passed"

## build: the release `suture` binary with every feature.
build: setup-rust
	$(CARGO) build --release -p suture-server --bin suture

## bench: criterion benchmarks (numbers print as ns per call).
bench: setup-rust
	$(CARGO) bench -p suture-kinematics

## lint: rustfmt check and clippy with warnings as errors.
lint: setup-rust
	$(CARGO) fmt --all -- --check
	$(CARGO) clippy --workspace --all-targets -- -D warnings

fmt:
	$(CARGO) fmt --all

test-rust: setup-rust
	$(CARGO) test --workspace

# The toolchain comes with rustup; rustfmt and clippy are components of it.
setup-rust:
	@command -v $(CARGO) >/dev/null || { echo "cargo not found: install Rust with rustup" >&2; exit 1; }
	@$(CARGO) fmt --version >/dev/null 2>&1 || rustup component add rustfmt
	@$(CARGO) clippy --version >/dev/null 2>&1 || rustup component add clippy
