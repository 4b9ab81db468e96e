#!/usr/bin/env bash
# Forecasting benchmark: our Rust forecaster vs. the PyTorch-Python reference
# (scripts/bench_forecast.py), side by side in one run; prints JSON lines with
# samples·steps/s and the speed-up ratio for 100x200 and 1000x200.
#
# Creates .venv-bench (gitignored) with a full `torch==2.15.0` from PyPI the first
# time (~5 GB: the project's .venv holds a CPU-only subset that cannot `import torch`).
set -euo pipefail
cd "$(dirname "$0")/.."
VENV=.venv-bench
if ! "$VENV/bin/python" -c "import torch" >/dev/null 2>&1; then
  echo "bench: creating $VENV with torch==2.15.0 (one-time, ~5 GB)" >&2
  python3 -m venv "$VENV"
  nice -n 10 "$VENV/bin/python" -m pip install --quiet --disable-pip-version-check torch==2.15.0 numpy
fi
cargo build --release --locked --bins
exec nice -n "${NICE:-0}" "${CARGO_TARGET_DIR:-target}/release/alpaca" bench forecast --python "$VENV/bin/python" "$@"
