#!/usr/bin/env bash
# Per-request cost of `POST /api/v1/apps/pusher/episodes` with one episode: starts
# `alpaca serve` (the binary given, default target/release/alpaca) on a temporary
# data directory, warms it up with one request, then times N requests (default 200,
# each a fresh seed, `store: true`) with curl over HTTP/1.1 and prints the median,
# p10 and p90 of the total time in milliseconds as one JSON line.
#
#   scripts/bench-episodes-request.sh [BINARY] [N] [PORT]
#
# Compare two builds by running it for each in the same session (the machine is
# shared and noisy: quote the ratio of medians).
set -euo pipefail
BIN=${1:-target/release/alpaca}
N=${2:-200}
PORT=${3:-18443}
DIR=$(mktemp -d)
TOKEN=bench-token-0123456789
cleanup() { [ -n "${PID:-}" ] && kill "$PID" 2>/dev/null; wait 2>/dev/null || true; rm -rf "$DIR"; }
trap cleanup EXIT
ALPACA__DATA_DIR="$DIR" ALPACA__SERVER__PORT="$PORT" ALPACA__AUTH__TOKENS="$TOKEN" \
  ALPACA__LOG__LEVEL=warn "$BIN" serve >"$DIR/server.log" 2>&1 &
PID=$!
URL="https://127.0.0.1:$PORT"
for _ in $(seq 1 200); do
  curl -sk -o /dev/null "$URL/healthz" && break
  sleep 0.1
done
post() {
  curl -sk --http1.1 -o /dev/null -w '%{http_code} %{time_total}\n' \
    -H "Authorization: Bearer $TOKEN" -H 'content-type: application/json' \
    -d "{\"episodes\":1,\"seed\":$1}" "$URL/api/v1/apps/pusher/episodes"
}
post 0 >/dev/null
for i in $(seq 1 "$N"); do post "$i"; done | python3 -c '
import sys, json, statistics
rows = [l.split() for l in sys.stdin if l.strip()]
bad = [r for r in rows if r[0] != "201"]
ms = sorted(float(r[1]) * 1000 for r in rows if r[0] == "201")
q = lambda p: ms[min(len(ms) - 1, int(p * len(ms)))]
print(json.dumps({"binary": sys.argv[1], "requests": len(rows), "non_201": len(bad),
    "median_ms": round(statistics.median(ms), 2), "p10_ms": round(q(0.1), 2),
    "p90_ms": round(q(0.9), 2)}))
' "$BIN"
