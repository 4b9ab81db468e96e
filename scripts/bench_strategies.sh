#!/usr/bin/env bash
# `alpaca bench strategies` with dtaidistance (PyPI, C) as the DTW reference, in a
# throw-away venv (.venv-dtw). Arguments pass through, e.g.
#   scripts/bench_strategies.sh --app pusher --episodes p4k.jsonl --pipeline
set -euo pipefail
cd "$(dirname "$0")/.."
if [ ! -x .venv-dtw/bin/python ]; then
  python3 -m venv .venv-dtw
  .venv-dtw/bin/pip install -q dtaidistance numpy
fi
BIN="${CARGO_TARGET_DIR:-target}/release/alpaca"
[ -x "$BIN" ] || cargo build --release --locked --bins
exec "$BIN" bench strategies --python .venv-dtw/bin/python "$@"
