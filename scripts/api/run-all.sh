#!/usr/bin/env bash
# Runs every scripts/api/*.sh against a fresh test server (scripts/lib/test-server.sh:
# the release binary, a temporary data directory, a known token) — or, with
# ALPACA_URL and ALPACA_TOKEN set, against that server. Prints `N passed, M failed`.
set -uo pipefail
cd "$(dirname "$0")/../.."
if [ -z "${ALPACA_URL:-}" ]; then
  . scripts/lib/test-server.sh
  start_test_server || exit 1
fi
export ALPACA_URL ALPACA_TOKEN
# The answers are checked against the OpenAPI document with jsonschema_rs, which
# schemathesis brings (scripts/contract.sh installs it); install it if missing.
if ! .venv-contract/bin/python -c 'import jsonschema_rs' 2>/dev/null; then
  python3 -m venv .venv-contract && .venv-contract/bin/pip install -q --disable-pip-version-check "schemathesis==4.32.5"
fi
export CONFORM_PY=.venv-contract/bin/python
pass=0; fail=0; failed=()
for s in episodes trajectories forecast assessment conditions runs live; do
  echo "== scripts/api/$s.sh"
  if timeout 300 bash "scripts/api/$s.sh"; then pass=$((pass + 1)); else fail=$((fail + 1)); failed+=("$s"); fi
done
[ "$fail" = 0 ] || echo "failed: ${failed[*]}"
echo "api-scripts: $pass passed, $fail failed"
[ "$fail" = 0 ]
