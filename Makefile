# alpaca — the two set-up commands are `make run` and `make test` (see README.md).
# Both install what is missing (libtorch into .venv) and are fast the second time.
#
# One profile for everything: `make run` and `make test` both build with the release
# profile, so the dependencies are compiled once (a fresh `make test` after `make run`
# only compiles the crate's own test targets). CI (`.ci/run` → `make ci`) adds the
# format and lint checks in front of the tests.

CARGO ?= cargo
export CARGO_TERM_COLOR ?= never
# Where cargo puts binaries (honours CARGO_TARGET_DIR, e.g. a shared build cache).
TARGET_DIR := $(or $(CARGO_TARGET_DIR),target)

.PHONY: run test ci setup build check fmt clippy

## run: set up, build in release, migrate the embedded SQLite DB and serve HTTPS on 127.0.0.1:8443
run: setup
	$(CARGO) build --release --locked --bins
	$(TARGET_DIR)/release/alpaca serve

## test: set up and run the whole test suite (release profile, shared with `make run`)
# `cargo test --all-targets` has just built both binaries (with the dev-dependencies'
# features unified in, as integration tests need): the browser and contract tests use
# those (BINS_BUILT=1) instead of a `cargo build --bins`, which without those features
# would compile the crate once more for nothing.
test: setup
	$(CARGO) test --release --locked --all-targets
	$(MAKE) test-ui BINS_BUILT=1
	$(MAKE) test-contract BINS_BUILT=1
	$(MAKE) test-pg

## test-pg: the store and cluster tests on a throwaway Postgres (initdb in a temp dir, random port; issue 23)
.PHONY: test-pg
test-pg: setup
	CARGO="$(CARGO)" scripts/pg-test.sh

## test-ui: the dashboard's browser tests (headless Chromium via Playwright against a real server; < 1 min)
.PHONY: test-ui
test-ui: setup
	$(if $(BINS_BUILT),,$(CARGO) build --release --locked --bins)
	scripts/test-ui.sh

## test-contract: the API contract against a real server — schemathesis on /api/v1/openapi.json
## (scripts/contract.sh, every check, 0 failures) and the curl scripts (scripts/api/run-all.sh); a few minutes
.PHONY: test-contract
test-contract: setup
	$(if $(BINS_BUILT),,$(CARGO) build --release --locked --bins)
	scripts/contract.sh
	scripts/api/run-all.sh

## ci: what .ci/run runs — the layering check, formatting, clippy with warnings as errors, then the tests
ci: check test

setup:
	@scripts/setup-libtorch.sh

build: setup
	$(CARGO) build --release --locked

check: setup
	python3 scripts/import-graph.py
	$(CARGO) fmt --check
	$(CARGO) clippy --release --locked --all-targets -- -D warnings
