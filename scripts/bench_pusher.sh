#!/usr/bin/env bash
# Pusher simulator benchmark against a PyBullet baseline, in the same run.
# Usage: scripts/bench_pusher.sh [EPISODES]   (needs a release build: cargo build --release)
# Installs pybullet 3.2.7 into a throw-away venv under ${VENV:-/tmp/alpaca-pybullet-venv}.
set -euo pipefail
EPISODES=${1:-100}
VENV=${VENV:-/tmp/alpaca-pybullet-venv}
BIN=${ALPACA_BIN:-${CARGO_TARGET_DIR:-target}/release/alpaca}
if [ ! -x "$VENV/bin/python" ]; then
  python3 -m venv "$VENV"
  "$VENV/bin/pip" install -q pybullet==3.2.7 numpy
fi
base=$("$VENV/bin/python" "$(dirname "$0")/pusher_pybullet_baseline.py" 20 | tail -n 1)
echo "$base"
ours=$("$BIN" bench sim --app pusher --episodes "$EPISODES" --policies random,agent)
echo "$ours"
python3 - "$base" "$ours" <<'PY'
import json, sys
b = json.loads(sys.argv[1]); rows = [json.loads(l) for l in sys.argv[2].splitlines() if l.strip()]
r = next(x for x in rows if x["policy"] == "random")
print(json.dumps({"random_steps_per_s": r["one_core_steps_per_s"], "pybullet_steps_per_s": b["one_core_steps_per_s"],
                  "speedup_vs_pybullet": round(r["one_core_steps_per_s"] / b["one_core_steps_per_s"], 2)}))
PY
