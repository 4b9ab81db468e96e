#!/usr/bin/env bash
# Episodes: run and store four Pusher episodes with the trained agent, read one back
# (JSON and its picture), and see the errors a client meets (no token, bad field).
cd "$(dirname "$0")/../.." && . scripts/api/common.sh
call GET /apps 200
call GET /apps/pusher 200
call POST /apps/pusher/episodes 201 '{"policy":"agent","episodes":4,"seed":3}'
id=$(jget ids.0 <"$OUT_FILE")
expect_eq "episodes stored" "$(jget ids <"$OUT_FILE" | python3 -c 'import json,sys; print(len(json.load(sys.stdin)))')" 4
call GET "/trajectories/$id" 200
expect_eq "app of the stored episode" "$(jget app <"$OUT_FILE")" pusher
call GET "/trajectories/$id/image.svg" 200
head -c 4 "$OUT_FILE" | grep -q '<svg' || { echo "FAIL: not an SVG" >&2; exit 1; }
call POST /apps/pusher/episodes 422 '{"episodes":0}'
expect_eq "field named" "$(jget error.details.field <"$OUT_FILE")" episodes
code=$(curl -sk -o /dev/null -w '%{http_code}' -X POST -H 'content-type: application/json' -d '{"episodes":1}' "$U/apps/pusher/episodes")
expect_eq "without a token" "$code" 401
echo "episodes: ok"
