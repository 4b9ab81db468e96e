#!/usr/bin/env bash
# V&V harness runs as an outside client: starts a run with POST /api/v1/runs,
# polls GET /api/v1/runs/{id} until it is final, then saves the report JSON and
# HTML and prints the headline metrics.
#
#   ALPACA_URL=https://127.0.0.1:8443 ALPACA_TOKEN=… scripts/vv-runs.sh BODY.json [OUT_DIR]
#   scripts/vv-runs.sh - <<< '{"app":"uav","mode":"condition","episodes":100}'
#
# Needs curl and python3. -k accepts the server's self-signed certificate.
set -euo pipefail
URL=${ALPACA_URL:-https://127.0.0.1:8443}
TOKEN=${ALPACA_TOKEN:?set ALPACA_TOKEN (alpaca serve prints or writes the dev token)}
BODY=${1:?usage: vv-runs.sh BODY.json|- [OUT_DIR]}
OUT=${2:-.}
mkdir -p "$OUT"
if [ "$BODY" = "-" ]; then BODY=$(mktemp); cat > "$BODY"; fi
resp=$(curl -sSk -X POST "$URL/api/v1/runs" -H "Authorization: Bearer $TOKEN" \
  -H 'Content-Type: application/json' --data @"$BODY")
id=$(python3 -c 'import json,sys; d=json.loads(sys.argv[1]); print(d.get("id") or sys.exit("refused: "+sys.argv[1]))' "$resp")
echo "run $id started" >&2
while :; do
  st=$(curl -sSk "$URL/api/v1/runs/$id" | python3 -c 'import json,sys; d=json.load(sys.stdin); print(d["status"], d["done"], d["total"])')
  set -- $st
  echo "  $1 $2/$3" >&2
  case $1 in queued|running) sleep 5 ;; *) break ;; esac
done
curl -sSk "$URL/api/v1/runs/$id/report" > "$OUT/run-$id.json"
curl -sSk "$URL/api/v1/runs/$id/report.html" > "$OUT/run-$id.html"
python3 - "$OUT/run-$id.json" <<'PY'
import json, sys
r = json.load(open(sys.argv[1])); m = r["metrics"]
pct = lambda p: f'{100*p["rate"]:.1f}% [{100*p["lo"]:.1f}, {100*p["hi"]:.1f}] (n={p["n"]})'
print(f'run {r["run_id"]} ({r["app"]}, {r["mode"]}, {r["status"]}): {m["n"]} trajectories')
print(f'success {pct(m["success"])}; fidelity 1-Brier {m["fidelity"]["overall"]["fidelity"]:.3f} '
      f'(calibration {m["fidelity"]["calibration"]:.4f}, refinement {m["fidelity"]["refinement"]:.4f})')
for c, s in m["conditions"].items():
    f = m["fidelity"]["by_condition"].get(c, {})
    print(f'  {c}: success {pct(s["success"])}, mean predicted {100*s["mean_p"]:.1f}%, fidelity {f.get("fidelity", 0):.3f}')
for c in m["correctness"]:
    print(f'correctness {c["category"]}: {pct(c["overall"])}')
for x in m["metric_intervals"]:
    print(f'interval {x["metric"]}: actual inside 5-95% {pct(x["inside"])}')
for x in m["reliability"]:
    w = pct(x["without"]) if x["without"] else "-"
    print(f'reliability {x["expectation"]}: with {pct(x["with"])}, without {w}, hit {x["performance_hit"]}')
for n in r["notes"]: print("note:", n)
PY
