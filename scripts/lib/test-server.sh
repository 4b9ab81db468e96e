# Sourced by scripts/contract.sh and scripts/api/run-all.sh: starts the release binary
# as a real HTTPS server on a free port with a temporary data directory and a known
# token, waits until /readyz answers 200, and stops it (and removes the directory)
# when the calling script exits.
#
# After `start_test_server`: $ALPACA_URL (https://127.0.0.1:PORT), $ALPACA_TOKEN,
# $ALPACA_TEST_DIR. Needs the binary built first (cargo build --release --locked --bins).

ALPACA_TOKEN=${ALPACA_TOKEN:-contract-test-token-0123456789}
ALPACA_BIN=${ALPACA_BIN:-${CARGO_TARGET_DIR:-target}/release/alpaca}

stop_test_server() {
  if [ -n "${ALPACA_SERVER_PID:-}" ]; then
    kill "$ALPACA_SERVER_PID" 2>/dev/null
    wait "$ALPACA_SERVER_PID" 2>/dev/null
    ALPACA_SERVER_PID=
  fi
  if [ -n "${ALPACA_TEST_DIR:-}" ] && [ -z "${ALPACA_KEEP_DIR:-}" ]; then
    rm -rf "$ALPACA_TEST_DIR"
  fi
}

start_test_server() {
  if [ ! -x "$ALPACA_BIN" ]; then
    echo "$ALPACA_BIN is missing (cargo build --release --locked --bins)" >&2
    return 1
  fi
  local root port i
  root=$(pwd)
  local bin
  bin=$(realpath "$ALPACA_BIN")
  ALPACA_TEST_DIR=$(mktemp -d "${TMPDIR:-/tmp}/alpaca-test-server.XXXXXX")
  port=$(python3 -c 'import socket; s=socket.socket(); s.bind(("127.0.0.1",0)); print(s.getsockname()[1])')
  trap stop_test_server EXIT
  (cd "$ALPACA_TEST_DIR" && exec env ALPACA__DATA_DIR="$ALPACA_TEST_DIR" \
      ALPACA__AUTH__TOKENS="$ALPACA_TOKEN" ALPACA__MODELS__DIR="$root/models" \
      ALPACA__LOG__LEVEL=warn ALPACA__JOBS__MAX_CONCURRENT=1 \
      "$bin" serve --host 127.0.0.1 --port "$port" >"$ALPACA_TEST_DIR/server.log" 2>&1) &
  ALPACA_SERVER_PID=$!
  ALPACA_URL="https://127.0.0.1:$port"
  for i in $(seq 1 300); do
    if ! kill -0 "$ALPACA_SERVER_PID" 2>/dev/null; then
      echo "the test server exited:" >&2
      tail -n 40 "$ALPACA_TEST_DIR/server.log" >&2
      return 1
    fi
    if [ "$(curl -sk -o /dev/null -w '%{http_code}' "$ALPACA_URL/readyz")" = 200 ]; then
      export ALPACA_URL ALPACA_TOKEN ALPACA_TEST_DIR
      return 0
    fi
    sleep 0.2
  done
  echo "the test server did not become ready in 60 s" >&2
  return 1
}
