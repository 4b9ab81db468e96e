#!/usr/bin/env bash
# Postgres tests (issue 23): starts a throwaway Postgres from Debian's `postgresql`
# package — initdb into a temporary directory as an unprivileged user, a random
# port, a Unix socket in that directory — runs the store tests and the cluster
# tests against it, and stops it (also on failure or Ctrl-C).
#
#   scripts/pg-test.sh            # what `make test` runs
#   PG_TEST_FILTER=store:: scripts/pg-test.sh
#   PG_TEST_CMD='target/release/alpaca bench cluster --database-url "$ALPACA_TEST_POSTGRES_URL"' scripts/pg-test.sh
#
# Finds initdb/pg_ctl on PATH or under /usr/lib/postgresql/*/bin; when neither is
# there and we are root with apt, installs `postgresql`. Runs as the `postgres`
# system user when we are root (initdb refuses root), creating an `alpaca-pg`
# user when no `postgres` user exists. Exit status: that of the tests.
set -euo pipefail
cd "$(dirname "$0")/.."

CARGO=${CARGO:-cargo}

find_bin() {
    local name=$1 p
    if p=$(command -v "$name" 2>/dev/null); then echo "$p"; return 0; fi
    for p in /usr/lib/postgresql/*/bin/"$name"; do
        [ -x "$p" ] && { echo "$p"; return 0; }
    done
    return 1
}

if ! find_bin initdb >/dev/null || ! find_bin pg_ctl >/dev/null; then
    if [ "$(id -u)" = 0 ] && command -v apt-get >/dev/null; then
        echo "pg-test: installing Debian's postgresql package" >&2
        DEBIAN_FRONTEND=noninteractive apt-get install -y -q postgresql >/dev/null 2>&1 || {
            DEBIAN_FRONTEND=noninteractive apt-get update -q >/dev/null
            DEBIAN_FRONTEND=noninteractive apt-get install -y -q postgresql >/dev/null
        }
    fi
fi
INITDB=$(find_bin initdb) || { echo "pg-test: initdb not found (apt-get install postgresql)" >&2; exit 1; }
PG_CTL=$(find_bin pg_ctl) || { echo "pg-test: pg_ctl not found" >&2; exit 1; }

# Who runs the server: ourselves, or an unprivileged system user when root.
RUN_AS=()
if [ "$(id -u)" = 0 ]; then
    PG_USER=postgres
    if ! id "$PG_USER" >/dev/null 2>&1; then
        PG_USER=alpaca-pg
        id "$PG_USER" >/dev/null 2>&1 || useradd --system --no-create-home --shell /usr/sbin/nologin "$PG_USER"
    fi
    if command -v runuser >/dev/null; then RUN_AS=(runuser -u "$PG_USER" --); else RUN_AS=(su -s /bin/sh "$PG_USER" -c); fi
else
    PG_USER=$(id -un)
fi

TMP=$(mktemp -d /tmp/alpaca-pg.XXXXXX)
chmod 755 "$TMP"
DATA="$TMP/data"
mkdir -p "$DATA"
[ "${#RUN_AS[@]}" -gt 0 ] && chown "$PG_USER" "$TMP" "$DATA"

# A free port: ask the kernel for one.
PORT=$(python3 -c 'import socket; s=socket.socket(); s.bind(("127.0.0.1",0)); print(s.getsockname()[1]); s.close()')

as_pg() {
    if [ "${#RUN_AS[@]}" -eq 0 ]; then "$@"; return; fi
    if [ "${RUN_AS[0]}" = runuser ]; then "${RUN_AS[@]}" "$@"; else "${RUN_AS[@]}" "$(printf '%q ' "$@")"; fi
}

cleanup() {
    as_pg "$PG_CTL" -D "$DATA" -m immediate stop >/dev/null 2>&1 || true
    rm -rf "$TMP"
}
trap cleanup EXIT INT TERM

as_pg "$INITDB" -D "$DATA" -U alpaca --auth=trust -E UTF8 --no-sync >"$TMP/initdb.log" 2>&1 \
    || { cat "$TMP/initdb.log" >&2; exit 1; }
# Throwaway: no fsync; enough connections for parallel tests and worker processes.
as_pg "$PG_CTL" -D "$DATA" -l "$TMP/server.log" -w -t 60 \
    -o "-p $PORT -k $TMP -c listen_addresses=127.0.0.1 -c fsync=off -c synchronous_commit=off -c full_page_writes=off -c max_connections=200" \
    start >/dev/null || { cat "$TMP/server.log" >&2; exit 1; }

export ALPACA_TEST_POSTGRES_URL="postgres://alpaca@127.0.0.1:$PORT/postgres"
echo "pg-test: Postgres $("$INITDB" --version | awk '{print $3}') on port $PORT (data $DATA, user $PG_USER)" >&2

status=0
if [ -n "${PG_TEST_CMD:-}" ]; then
    # Anything else against the throwaway server, e.g.
    # PG_TEST_CMD='target/release/alpaca bench cluster --database-url $ALPACA_TEST_POSTGRES_URL'
    bash -c "$PG_TEST_CMD" || status=$?
    exit $status
fi
# The store's unit tests (the same tests as on SQLite, each on a fresh schema) and
# the cluster tests (queue, leases, worker processes).
"$CARGO" test --release --locked --lib "${PG_TEST_FILTER:-store::}" || status=$?
if [ -z "${PG_TEST_FILTER:-}" ]; then
    "$CARGO" test --release --locked --lib cluster:: || status=$?
    "$CARGO" test --release --locked --test cluster || status=$?
fi
exit $status
