#!/usr/bin/env bash
# A small V&V run over a range of scenarios: start it, poll it to the end, list its
# trajectory slots (prediction made before the episode, then the actual outcome),
# its Table 2 report and the trajectories it stored (`GET /trajectories?run=`).
cd "$(dirname "$0")/../.." && . scripts/api/common.sh
call POST /runs 202 '{"app":"pusher","mode":"range","sampling":"halton","episodes":3,"seed":2,"assess":{"samples":4}}'
id=$(jget id <"$OUT_FILE")
for _ in $(seq 1 240); do
  call GET "/runs/$id" 200 >/dev/null
  status=$(jget status <"$OUT_FILE")
  case "$status" in succeeded) break ;; failed|cancelled|interrupted) echo "FAIL: run $status: $(cat "$OUT_FILE")" >&2; exit 1 ;; esac
  sleep 0.5
done
expect_eq "run" "$status" succeeded
call GET "/runs/$id/trajectories?limit=2" 200
call GET "/runs/$id/report" 200
call GET "/runs/$id/report.html" 200
call GET "/trajectories?run=$id" 200
n=$(python3 -c 'import json,sys; print(len(json.load(sys.stdin)["items"]))' <"$OUT_FILE")
expect_eq "trajectories of the run" "$n" 3
call GET /runs 200
call POST "/runs/$id/cancel" 409
echo "runs: ok"
