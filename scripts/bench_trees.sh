#!/usr/bin/env bash
# Runs scripts/bench_trees.py in a throw-away venv (.venv-sklearn, scikit-learn from PyPI)
# against the release binary. Arguments are passed through (see bench_trees.py --help).
set -euo pipefail
cd "$(dirname "$0")/.."
if [ ! -x .venv-sklearn/bin/python ]; then
  python3 -m venv .venv-sklearn
  .venv-sklearn/bin/pip install -q scikit-learn numpy
fi
BIN="${CARGO_TARGET_DIR:-target}/release/alpaca"
[ -x "$BIN" ] || cargo build --release --locked --bins
exec nice -n 10 .venv-sklearn/bin/python scripts/bench_trees.py --alpaca "$BIN" "$@"
