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
# Early answers to a body over HTTP/2 (curl's default over TLS), 20 times each: a
# 3 MB body (over the 2 MiB limit) is a 413, a 92 KB body without a token a 401 —
# never `curl: (92)` (a reset stream).
big=$(mktemp); python3 -c 'import sys; sys.stdout.write("{\"episodes\":1,\"pad\":\"" + "x" * 3000000 + "\"}")' >"$big"
mid=$(mktemp); head -c 92000 "$big" >"$mid"
for i in $(seq 1 20); do
  code=$(curl -sk --http2 -o /dev/null -w '%{http_code}' -X POST -H "Authorization: Bearer $T" \
    -H 'content-type: application/json' --data-binary @"$big" "$U/apps/pusher/episodes") || code="curl exit $?"
  expect_eq "3 MB over HTTP/2, try $i" "$code" 413
  code=$(curl -sk --http2 -o /dev/null -w '%{http_code}' -X POST \
    -H 'content-type: application/json' --data-binary @"$mid" "$U/apps/pusher/episodes") || code="curl exit $?"
  expect_eq "92 KB without a token over HTTP/2, try $i" "$code" 401
done
rm -f "$big" "$mid"
echo "HTTP/2 early answers: 20 x 413, 20 x 401"
echo "episodes: ok"
