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
	$(CARGO) build --release --locked --bin alpaca
	$(TARGET_DIR)/release/alpaca serve

## test: set up and run the whole test suite (release profile, shared with `make run`)
test: setup
	$(CARGO) test --release --locked --all-targets
	$(MAKE) test-ui
	$(MAKE) test-pg

## test-pg: the store and cluster tests on a throwaway Postgres (initdb in a temp dir, random port; issue 23)
.PHONY: test-pg
test-pg: setup
	CARGO="$(CARGO)" scripts/pg-test.sh

## test-ui: the dashboard's browser tests (headless Chromium via Playwright against a real server; < 1 min)
.PHONY: test-ui
test-ui: setup
	$(CARGO) build --release --locked --bin alpaca
	scripts/test-ui.sh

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
