#!/usr/bin/env bash
# The V&V campaign the issue's note quotes, offline into SQLite (`alpaca vv run`):
# for one application, any of
#   condition  every named condition, 100 trajectories each        (seed 1801)
#   range      1,000 scenarios sampled uniformly from the range      (seed 1802)
#   speed      reliability, min-speed expectation, with and without  (seed 1803)
#   strategy   reliability, maintain the predicted strategy, w/ w/o  (seed 1804)
# Each run's report JSON goes to OUT/APP-NAME.json, its stderr (progress) to
# OUT/APP-NAME.log, its wall time to OUT/APP-NAME.time; then scripts/vv-summary.py
# prints the tables.
#
#   scripts/vv-campaign.sh APP OUT_DIR [RUN ...]        (default: all four)
#
# Environment: ALPACA (the binary, default target/release/alpaca), SAMPLES
# (Monte-Carlo samples per prediction, default 30), RELIABILITY_N (scenarios of a
# reliability run, default 500), SPEED (the min-speed expectation, default: 1.8 for
# the Pusher's peak ball speed, 7 for the UAV), CATEGORY (the strategy category of
# "predicted"; default the model's first). One thread each (OMP/RAYON = 1), so two
# campaigns can share a 2-core machine.
set -euo pipefail
APP=${1:?usage: vv-campaign.sh APP OUT_DIR [condition|range|speed|strategy ...]}
OUT=${2:?usage: vv-campaign.sh APP OUT_DIR [RUN ...]}
shift 2
RUNS=${*:-condition range speed strategy}
ROOT=$(cd "$(dirname "$0")/.." && pwd)
BIN=${ALPACA:-$ROOT/target/release/alpaca}
SAMPLES=${SAMPLES:-30}
N=${RELIABILITY_N:-500}
case $APP in
  pusher) SPEED=${SPEED:-1.8} ;;
  *) SPEED=${SPEED:-7} ;;
esac
if [ -n "${CATEGORY:-}" ]; then
  STRATEGY="{\"maintain_strategy\":\"predicted\",\"category\":\"$CATEGORY\"}"
else
  STRATEGY='{"maintain_strategy":"predicted"}'
fi
mkdir -p "$OUT"
export OMP_NUM_THREADS=1 RAYON_NUM_THREADS=1
export ALPACA__MODELS__DIR=${ALPACA__MODELS__DIR:-$ROOT/models}
for run in $RUNS; do
  case $run in
    condition) args=(--mode condition --episodes 100 --seed 1801) ;;
    range) args=(--mode range --episodes 1000 --seed 1802) ;;
    speed) args=(--mode range --episodes "$N" --seed 1803 --expectations "{\"min_speed\":$SPEED}" --baseline) ;;
    strategy) args=(--mode range --episodes "$N" --seed 1804 --expectations "$STRATEGY" --baseline) ;;
    *) echo "unknown run \`$run\` (condition, range, speed, strategy)" >&2; exit 2 ;;
  esac
  export ALPACA__DATA_DIR="$OUT/$APP-$run.data"
  mkdir -p "$ALPACA__DATA_DIR"
  echo "== $APP $run: ${args[*]} --samples $SAMPLES" >&2
  start=$(date +%s)
  "$BIN" vv run --app "$APP" --samples "$SAMPLES" "${args[@]}" --json \
    > "$OUT/$APP-$run.json" 2> "$OUT/$APP-$run.log"
  echo "$(( $(date +%s) - start )) s" > "$OUT/$APP-$run.time"
done
for run in $RUNS; do
  echo "(wall $(cat "$OUT/$APP-$run.time"))"
  python3 "$ROOT/scripts/vv-summary.py" "$OUT/$APP-$run.json"
done
