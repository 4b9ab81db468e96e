#!/usr/bin/env bash
# Workers killed at random during a queued V&V run (issue 23), end to end through
# the binary: an API node (`serve --role api`), a run of N slots queued over HTTP,
# WORKERS `alpaca worker` processes of which one, chosen at random, is killed with
# SIGKILL every 1.5–5 s (KILLS times, a fresh worker started each time); then the
# run must be `succeeded` with exactly N trajectories and N finished slots.
#
# Needs a Postgres URL in ALPACA_TEST_POSTGRES_URL and psql; the usual way is
# under the throwaway server of scripts/pg-test.sh:
#
#   PG_TEST_CMD=scripts/cluster-chaos.sh scripts/pg-test.sh
#   PG_TEST_CMD='N=500 KILLS=12 WORKERS=3 scripts/cluster-chaos.sh' scripts/pg-test.sh
#
# Uses target/release/alpaca (BIN to override); KEEP_LOGS=DIR keeps the API node's
# and the workers' logs there. Not part of `make test` (minutes).
set -euo pipefail
cd "$(dirname "$0")/.."
BIN=${BIN:-${CARGO_TARGET_DIR:-target}/release/alpaca}
URL=${ALPACA_TEST_POSTGRES_URL:?a Postgres URL (run under scripts/pg-test.sh)}
PSQL=$(command -v psql 2>/dev/null || ls /usr/lib/postgresql/*/bin/psql 2>/dev/null | head -1)
[ -x "$PSQL" ] || { echo "chaos: psql not found" >&2; exit 1; }
N=${N:-300}; KILLS=${KILLS:-8}; WORKERS=${WORKERS:-2}; LEASE=${LEASE:-3}
TMPD=$(mktemp -d /tmp/alpaca-chaos.XXXXXX)
PORT=$(python3 -c 'import socket; s=socket.socket(); s.bind(("127.0.0.1",0)); print(s.getsockname()[1]); s.close()')
TOKEN=chaos-token
ALPACA__DATABASE__URL=$URL ALPACA__DATA_DIR=$TMPD ALPACA__SERVER__TLS=false \
ALPACA__AUTH__TOKENS=$TOKEN ALPACA__LOG__LEVEL=warn \
    "$BIN" serve --role api --port "$PORT" >"$TMPD/api.log" 2>&1 &
API=$!
pids=()
start_worker() {
    ALPACA__DATABASE__URL=$URL ALPACA__CLUSTER__POLL_MS=100 ALPACA__LOG__LEVEL=warn RAYON_NUM_THREADS=1 \
        "$BIN" worker --lease-secs "$LEASE" --heartbeat-secs 1 >>"$TMPD/workers.log" 2>&1 &
    pids+=($!)
}
cleanup() {
    for p in "${pids[@]}" "$API"; do kill "$p" 2>/dev/null || true; done
    wait 2>/dev/null || true
    [ -n "${KEEP_LOGS:-}" ] && cp "$TMPD"/*.log "$KEEP_LOGS"/ 2>/dev/null; rm -rf "$TMPD"
}
trap cleanup EXIT
q() { "$PSQL" "$URL" -tAc "$1"; }
for _ in $(seq 120); do curl -fs "http://127.0.0.1:$PORT/healthz" >/dev/null 2>&1 && break; sleep 0.5; done
RUN=$(curl -fsS -H "Authorization: Bearer $TOKEN" -H 'content-type: application/json' \
    -d "{\"app\":\"pusher\",\"mode\":\"range\",\"episodes\":$N,\"seed\":11,\"assess\":{\"samples\":2,\"forecaster\":\"simulator\"}}" \
    "http://127.0.0.1:$PORT/api/v1/runs" | python3 -c 'import json,sys; print(json.load(sys.stdin)["id"])')
echo "chaos: run $RUN ($N slots), $WORKERS workers, $KILLS random kill -9s, lease ${LEASE}s"
for _ in $(seq "$WORKERS"); do start_worker; done
status() { curl -fsS "http://127.0.0.1:$PORT/api/v1/runs/$RUN" | python3 -c 'import json,sys; print(json.load(sys.stdin)["status"])'; }
k=0; t0=$(date +%s)
while :; do
    st=$(status)
    case $st in queued|running) ;; *) break ;; esac
    if [ "$k" -lt "$KILLS" ]; then
        sleep "$(python3 -c 'import random; print(round(random.uniform(1.5, 5), 2))')"
        i=$((RANDOM % ${#pids[@]})); victim=${pids[$i]}
        done_now=$(q "SELECT count(*) FROM run_items WHERE run_id = '$RUN' AND actual IS NOT NULL")
        kill -9 "$victim" 2>/dev/null || true
        wait "$victim" 2>/dev/null || true
        unset "pids[$i]"; pids=("${pids[@]}"); k=$((k + 1))
        echo "  kill -9 #$k: worker pid $victim at $done_now/$N slots done; a fresh worker started"
        start_worker
    else
        sleep 1
    fi
    [ $(($(date +%s) - t0)) -lt 900 ] || { echo "chaos: the run is still $st after 900 s" >&2; exit 1; }
done
echo "chaos: run $st after $(($(date +%s) - t0)) s"
items=$(q "SELECT count(*) FROM run_items WHERE run_id = '$RUN'")
finished=$(q "SELECT count(*) FROM run_items WHERE run_id = '$RUN' AND actual IS NOT NULL")
trajs=$(q "SELECT count(*) FROM trajectories WHERE run_id = '$RUN'")
linked=$(q "SELECT count(DISTINCT trajectory_id) FROM run_items WHERE run_id = '$RUN'")
orphans=$(q "SELECT count(*) FROM trajectories t WHERE t.run_id = '$RUN' AND NOT EXISTS \
    (SELECT 1 FROM run_items i WHERE i.run_id = t.run_id AND i.trajectory_id = t.id)")
echo "  slots $items, finished $finished; trajectories $trajs, linked from distinct slots $linked, unlinked $orphans"
echo "  finalized $(q "SELECT round((r.updated_at - (SELECT max(updated_at) FROM cluster_tasks WHERE run_id = r.id)) / 1e6, 1) FROM runs r WHERE r.id = '$RUN'") s after its last chunk ended"
echo "  chunks $(q "SELECT count(*) FROM cluster_tasks WHERE run_id = '$RUN'"), done $(q "SELECT count(*) FROM cluster_tasks WHERE run_id = '$RUN' AND status = 'done'"), claimed again after a kill $(q "SELECT count(*) FROM cluster_tasks WHERE run_id = '$RUN' AND attempts > 1")"
[ "$st" = succeeded ] && [ "$items" = "$N" ] && [ "$finished" = "$N" ] && [ "$trajs" = "$N" ] \
    && [ "$linked" = "$N" ] && [ "$orphans" = 0 ] || { echo "chaos: FAILED" >&2; exit 1; }
echo "chaos: ok"
