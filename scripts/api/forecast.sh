#!/usr/bin/env bash
# World-model forecast of a stored episode's scenario, then its fan chart.
cd "$(dirname "$0")/../.." && . scripts/api/common.sh
call POST /apps/pusher/episodes 201 '{"episodes":1,"seed":21}'
call GET "/trajectories/$(jget ids.0 <"$OUT_FILE")" 200
scenario=$(jget scenario <"$OUT_FILE")
call POST /apps/pusher/forecasts 201 "{\"scenario\":$scenario,\"samples\":16,\"thresholds\":[\"time_to_goal<=5\"]}"
id=$(jget id <"$OUT_FILE")
echo "p_success $(jget p_success <"$OUT_FILE")"
call GET "/apps/pusher/forecasts/$id/image.svg" 200
call POST /apps/pusher/forecasts 422 "{\"scenario\":$scenario,\"samples\":0}"
echo "forecast: ok"
