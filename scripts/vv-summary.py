#!/usr/bin/env python3
"""Prints the metric tables of V&V run reports as Markdown-ish text.

Reads what `alpaca vv run --json` prints (`{"run_id", "result": {...}}`) or what
`GET /api/v1/runs/{id}/report` answers (the report itself), one file per run:

    scripts/vv-summary.py pusher-condition.json uav-range.json

Per run: success with its 95% interval, fidelity (1 − Brier) with the base-rate
Brier ō(1 − ō) beside it and the calibration/resolution split, correctness per
category beside the majority-strategy base rate, with its confusion matrix (rows actual, columns predicted), per-condition
lines, reliability (expectation conformity and success with and without), the
coverage verdicts and the metric-interval hit rates.
"""
import json
import sys
from collections import Counter


def pct(p):
    if not p:
        return "-"
    return f'{100 * p["rate"]:.1f}% [{100 * p["lo"]:.1f}, {100 * p["hi"]:.1f}] (n={p["n"]})'


def metrics_of(doc):
    if "result" in doc and isinstance(doc["result"], dict):
        return doc.get("run_id"), doc["result"]["metrics"]
    return doc.get("run_id"), doc["metrics"]


def summary(path):
    doc = json.load(open(path))
    run_id, m = metrics_of(doc)
    out = [f"### {path}: run {run_id}, {m['n']} trajectories"]
    out.append(f"- success {pct(m['success'])}")
    f = m["fidelity"]
    o = f["overall"]
    brier = o.get("brier", 1 - o["fidelity"])
    out.append(
        f"- fidelity 1−Brier {o['fidelity']:.3f} (Brier {brier:.4f}, base rate {f['uncertainty']:.4f}, "
        f"mean p {o.get('mean_p', float('nan')):.3f}); calibration {f['calibration']:.4f}, "
        f"resolution {f['resolution']:.4f}"
    )
    for c in m["correctness"]:
        # the base rate: always predicting the most frequent actual strategy
        rows = [sum(r) for r in c["confusion"]]
        base = max(rows) / max(sum(rows), 1)
        out.append(
            f"- correctness {c['category']}: {pct(c['overall'])} (majority-strategy base rate "
            f"{100 * base:.1f}%); labels {c['labels']} "
            f"confusion (rows actual, columns predicted) {c['confusion']}"
        )
    by_cond = f.get("by_condition", {})
    if len(m["conditions"]) > 1:
        for name, s in sorted(m["conditions"].items()):
            fc = by_cond.get(name, {}).get("fidelity")
            cor = ", ".join(
                f"{c['category']} {100 * c['by_condition'][name]['rate']:.0f}%"
                for c in m["correctness"]
                if name in c["by_condition"]
            )
            fid = f"{fc:.3f}" if fc is not None else "-"
            out.append(
                f"  - {name}: success {pct(s['success'])}, mean p {s['mean_p']:.2f}, "
                f"fidelity {fid}, correctness {cor}"
            )
    for r in m.get("reliability", []):
        out.append(
            f"- reliability {r['expectation']}: conformity with {pct(r['with'])}, without {pct(r.get('without'))}; "
            f"success with {pct(r.get('success_with'))}, without {pct(r.get('success_without'))}; "
            f"performance hit {r.get('performance_hit')}"
        )
    verdicts = Counter(c["verdict"] for c in m.get("coverage", []))
    out.append(f"- coverage: {sum(verdicts.values())} statements checked: {dict(verdicts)}")
    hits = ", ".join(f"{x['metric']} {100 * x['inside']['rate']:.0f}%" for x in m.get("metric_intervals", []))
    out.append(f"- metric intervals (actual inside the predicted interval): {hits}")
    return "\n".join(out)


if __name__ == "__main__":
    if len(sys.argv) < 2:
        sys.exit("usage: vv-summary.py REPORT.json [REPORT.json ...]")
    for p in sys.argv[1:]:
        try:
            print(summary(p))
        except (OSError, ValueError, KeyError) as e:
            print(f"### {p}: not a finished run report ({type(e).__name__}: {e})")
