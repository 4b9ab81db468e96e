#!/usr/bin/env bash
# Bring your own agent: upload trajectories (one JSON document, then JSON lines),
# list them with the filters and the cursor, and read one back as stored, as a
# Gymnasium/Minari-like episode and as JSON lines.
cd "$(dirname "$0")/../.." && . scripts/api/common.sh
# Two episodes to stand in for "your agent's" data (any agent's, in simulate's shape).
call POST /apps/pusher/episodes 201 '{"policy":"random","episodes":2,"seed":11}'
a=$(jget ids.0 <"$OUT_FILE"); b=$(jget ids.1 <"$OUT_FILE")
call GET "/trajectories/$a" 200; ta=$(cat "$OUT_FILE")
call GET "/trajectories/$b" 200; tb=$(cat "$OUT_FILE")
since=$(python3 -c 'import datetime; print(datetime.datetime.now(datetime.timezone.utc).strftime("%Y-%m-%dT%H:%M:%S.%fZ"))')
call POST /apps/pusher/trajectories 201 "{\"agent\":\"curl-json\",\"trajectories\":[$ta]}"
expect_eq "policy" "$(jget policies.0 <"$OUT_FILE")" external:curl-json
up=$(jget ids.0 <"$OUT_FILE")
printf '%s\n%s\n' "$ta" "$tb" >"$OUT_FILE.ndjson"
call POST '/apps/pusher/trajectories?agent=curl-lines' 201 "@$OUT_FILE.ndjson" application/x-ndjson
rm -f "$OUT_FILE.ndjson"
expect_eq "policy" "$(jget policies.0 <"$OUT_FILE")" external:curl-lines
call GET '/trajectories?policy=external:curl-lines&limit=1' 200
cursor=$(jget next_cursor <"$OUT_FILE")
[ "$cursor" != null ] || { echo "FAIL: expected a second page" >&2; exit 1; }
call GET "/trajectories?policy=external:curl-lines&limit=1&cursor=$cursor" 200
expect_eq "second page" "$(jget next_cursor <"$OUT_FILE")" null
call GET "/trajectories?app=pusher&since=$since&limit=50" 200
n=$(python3 -c 'import json,sys; print(len(json.load(sys.stdin)["items"]))' <"$OUT_FILE")
expect_eq "uploads since $since" "$n" 3
call GET "/trajectories/$up?format=gymnasium" 200
steps=$(jget total_steps <"$OUT_FILE")
call GET "/trajectories/$up?format=ndjson" 200
lines=$(wc -l <"$OUT_FILE")
expect_eq "ndjson lines (header + steps)" "$lines" "$((steps + 1))"
call POST /apps/pusher/trajectories 422 '{"trajectories":[{"app":"pusher"}]}'
echo "trajectory upload error names: $(jget error.details.field <"$OUT_FILE")"
call GET '/trajectories?limit=0' 422
echo "trajectories: ok"
