#!/usr/bin/env bash
# The dashboard's browser tests (`make test-ui`, part of `make test`): installs
# Debian's chromium and PyPI playwright if missing (scripts/setup-ui-tests.sh), then
# runs tests/ui/test_ui.py against a real server started from the release binary
# (build it first: `cargo build --release --locked --bins`).
#
# Skipped — with a message saying so, never a silent pass — only when chromium
# cannot be installed on this machine (no root / no apt-get / the install failed).
# Every other problem, and every failed check, fails.
set -uo pipefail
cd "$(dirname "$0")/.."
scripts/setup-ui-tests.sh
rc=$?
if [ "$rc" = 3 ]; then
  echo "test-ui: SKIPPED — chromium cannot be installed here (see the message above); the dashboard's browser tests did not run" >&2
  exit 0
elif [ "$rc" != 0 ]; then
  echo "test-ui: setting up the browser tests failed (exit $rc)" >&2
  exit "$rc"
fi
exec timeout 300 .venv-ui/bin/python tests/ui/test_ui.py
