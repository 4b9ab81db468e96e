# alpaca — the two set-up commands are `make run` and `make test` (see README.md).
# Both install what is missing (libtorch into .venv) and are fast the second time.

CARGO ?= cargo
export CARGO_TERM_COLOR ?= never
# Where cargo puts binaries (honours CARGO_TARGET_DIR, e.g. a shared build cache).
TARGET_DIR := $(or $(CARGO_TARGET_DIR),target)

.PHONY: run test setup build check fmt clippy

## run: set up, build in release, migrate the embedded SQLite DB and serve HTTPS on 127.0.0.1:8443
run: setup
	$(CARGO) build --release --locked --bin alpaca
	$(TARGET_DIR)/release/alpaca serve

## test: set up and run the whole test suite (what CI runs)
test: setup
	$(CARGO) test --locked --all-targets

setup:
	@scripts/setup-libtorch.sh

build: setup
	$(CARGO) build --release --locked

check: setup
	$(CARGO) fmt --check
	$(CARGO) clippy --locked --all-targets -- -D warnings
