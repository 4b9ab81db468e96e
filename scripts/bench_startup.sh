#!/usr/bin/env bash
# CLI start-up benchmark (issue 21.7): median wall time of commands that need no
# libtorch, run by the light front `alpaca` and — the baseline, in the same run — by
# `alpaca-full` (libtorch linked), N runs each (default 30), interleaved.
# Usage: scripts/bench_startup.sh [N]
set -euo pipefail
cd "$(dirname "$0")/.."
T=${CARGO_TARGET_DIR:-target}/release
[ -x "$T/alpaca-full" ] || cargo build --release --locked --bins
exec python3 - "$T" "${1:-30}" <<'PY'
import statistics, subprocess, sys, tempfile, time, os
t, n = os.path.abspath(sys.argv[1]), int(sys.argv[2])
d = tempfile.mkdtemp()
ep = os.path.join(d, "e.jsonl")
subprocess.run([f"{t}/alpaca", "simulate", "--app", "pusher", "--episodes", "1", "--out", ep], check=True)
cmds = [["--version"], ["--help"], ["config", "show"],
        ["simulate", "--app", "pusher", "--episodes", "1", "--no-output"],
        ["render", "--input", ep, "--out", os.path.join(d, "r.svg")],
        ["logic", "--help"]]
print(f"{'command':<50} {'alpaca (ms)':>12} {'alpaca-full (ms)':>17} {'ratio':>7}")
for c in cmds:
    times = {"alpaca": [], "alpaca-full": []}
    for _ in range(n):
        for b in times:
            s = time.perf_counter()
            subprocess.run([f"{t}/{b}", *c], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, check=True, cwd=d)
            times[b].append((time.perf_counter() - s) * 1000)
    a, f = statistics.median(times["alpaca"]), statistics.median(times["alpaca-full"])
    print(f"{' '.join(c)[:50]:<50} {a:12.1f} {f:17.1f} {f / a:6.1f}x")
print(f"medians of {n} runs each, interleaved")
PY
