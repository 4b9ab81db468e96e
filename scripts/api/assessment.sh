#!/usr/bin/env bash
# Pre-mission competency assessment of a scenario, read back by id.
cd "$(dirname "$0")/../.." && . scripts/api/common.sh
call POST /apps/pusher/episodes 201 '{"episodes":1,"seed":31}'
call GET "/trajectories/$(jget ids.0 <"$OUT_FILE")" 200
scenario=$(jget scenario <"$OUT_FILE")
call POST /apps/pusher/assessments 201 "{\"scenario\":$scenario,\"samples\":16,\"outcomes\":[{\"metric\":\"success\"}]}"
id=$(jget id <"$OUT_FILE")
echo "statement: $(jget statements.0 <"$OUT_FILE")"
call GET "/apps/pusher/assessments/$id" 200
expect_eq "stored id" "$(jget id <"$OUT_FILE")" "$id"
call GET /apps/pusher/assessments/no-such-id 404
echo "assessment: ok"
