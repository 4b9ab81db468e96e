#!/usr/bin/env bash
# UAV agent evaluation (issue 4): success on fresh scenarios, the minimum-speed
# expectation (7 m/s) and the eight named conditions, through the generic CLI.
# fraction_min_speed_ge_7 uses the outcome metric `min_speed` (ground speed after
# the 1-s launch transient, impact state excluded: eval::flight_window);
# fraction_all_states_ge_7 is the stricter raw figure over every state of the
# episode (reset and crash states included), printed for comparison.
# Usage: scripts/uav-eval.sh [EPISODES=1000] [PER_CONDITION=200] [THREADS=2]
# Set ALPACA to the binary (default: target/release/alpaca, built here with --bins).
set -euo pipefail
N=${1:-1000}; M=${2:-200}; T=${3:-2}
if [ -z "${ALPACA:-}" ]; then cargo build --release --locked --quiet --bins; fi
B=${ALPACA:-"${CARGO_TARGET_DIR:-target}/release/alpaca"}
D=$(mktemp -d)
$B simulate --app uav --episodes "$N" --seed 2026 --threads "$T" --out "$D/free.jsonl"
$B simulate --app uav --episodes "$N" --seed 2026 --threads "$T" --expect-min-speed 7 --out "$D/speed7.jsonl"
for c in calm strong_headwind tailwind heavy_payload light_payload cold_battery low_battery high_goals; do
  $B simulate --app uav --episodes "$M" --seed 2027 --threads "$T" --condition "$c" --out "$D/cond_$c.jsonl"
done
python3 - "$D"/*.jsonl <<'PY'
import json, math, sys
for path in sys.argv[1:]:
    n = s = c = kept = raw = glide = 0
    for line in open(path):
        t = json.loads(line); o = t["outcome"]; n += 1
        s += o["success"]; c += o["reason"] == "crash"
        kept += o["metrics"].get("min_speed", 0) >= 7.0
        raw += min(math.sqrt(x[6]**2 + x[7]**2 + x[8]**2)
                   for x in t["states"][:o["steps"] + 1]) >= 7.0
        glide += any(e["kind"] == "battery_empty" for e in t["events"])
    print(json.dumps({"run": path.split("/")[-1][:-6], "episodes": n,
                      "success_rate": round(s / n, 4), "crash_rate": round(c / n, 4),
                      "fraction_min_speed_ge_7": round(kept / n, 4),
                      "fraction_all_states_ge_7": round(raw / n, 4),
                      "battery_emptied_rate": round(glide / n, 4)}))
PY
rm -rf "$D"
