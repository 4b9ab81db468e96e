#!/usr/bin/env bash
# Conditions analysis (a decision tree of where the agent succeeds) over stored
# episodes — including uploaded ones — as a job; poll it, then fetch the tree and its picture.
cd "$(dirname "$0")/../.." && . scripts/api/common.sh
call POST /apps/pusher/episodes 201 '{"episodes":24,"seed":41}'
call POST /apps/pusher/conditions 202 '{"label":"success","max_depth":2,"min_leaf":3}'
id=$(jget id <"$OUT_FILE")
echo "trajectories analysed: $(jget trajectories <"$OUT_FILE")"
for _ in $(seq 1 120); do
  call GET "/apps/pusher/conditions/$id" 200 >/dev/null
  status=$(jget status <"$OUT_FILE")
  case "$status" in succeeded) break ;; failed|cancelled|interrupted) echo "FAIL: job $status" >&2; exit 1 ;; esac
  sleep 0.5
done
expect_eq "conditions job" "$status" succeeded
call GET "/apps/pusher/conditions/$id/image.svg" 200
echo "conditions: ok"
