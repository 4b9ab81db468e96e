#!/usr/bin/env bash
# The API contract test (`make test-contract`, part of `make test`): schemathesis (PyPI,
# pinned, installed into .venv-contract by this script) generates requests from
# /api/v1/openapi.json of a real server (the release binary, temporary data directory,
# a known token; scripts/lib/test-server.sh) and runs every check (`-c all`): no 5xx,
# every answered status documented, every body matching its schema, schema-valid
# requests accepted, invalid ones rejected, 405 for undeclared methods, links followed.
#
# Excluded (by operation id): world-model training (`POST …/world-models`: a long
# libtorch job), the live sessions' writes (`POST …/live`, `…/observations`, `…/stop`:
# a session is a thread fed in real time; tests/api/live.rs and scripts/api/live.sh
# cover them) and the websocket upgrade (`GET /stream`: not a request/response
# operation; tests/api/stream.rs). Every other operation is fuzzed, reads of live
# sessions and world models included. Exits non-zero on any
# failure. CONTRACT_EXAMPLES (default 10) sets `-n`; CONTRACT_SEED the seed.
set -euo pipefail
cd "$(dirname "$0")/.."
VENV=.venv-contract
ST_VERSION=4.32.5
if ! "$VENV/bin/st" --version 2>/dev/null | grep -q "$ST_VERSION"; then
  python3 -m venv "$VENV"
  "$VENV/bin/pip" install -q --disable-pip-version-check "schemathesis==$ST_VERSION"
fi
. scripts/lib/test-server.sh
start_test_server
# A few stored episodes so that the trajectory/condition operations see data.
curl -sk -X POST -H "Authorization: Bearer $ALPACA_TOKEN" -H 'content-type: application/json' \
  -d '{"episodes":4,"seed":7}' "$ALPACA_URL/api/v1/apps/pusher/episodes" >/dev/null
# Training (start_training) and the live sessions' writes, plus the websocket upgrade.
EXCLUDE='^(start_training|create_live|post_observation|stop_live|stream)$'
"$VENV/bin/st" run "$ALPACA_URL/api/v1/openapi.json" \
  -H "Authorization: Bearer $ALPACA_TOKEN" --tls-verify false \
  -n "${CONTRACT_EXAMPLES:-10}" --seed "${CONTRACT_SEED:-20261218}" -c all \
  --exclude-operation-id-regex "$EXCLUDE" \
  --request-timeout 60 --workers 1 \
  --report junit --report-dir "$ALPACA_TEST_DIR/report" "$@"
