#!/usr/bin/env bash
# Installs libtorch (PyPI torch==2.15.0, CPU-usable subset) into .venv, idempotently,
# and links .venv/libtorch -> the wheel's torch/ directory (what .cargo/config.toml's
# LIBTORCH points at).
#
# tch 0.27 requires libtorch 2.15.0 exactly. `--no-deps` plus the two CUDA runtime
# wheels that libtorch_cpu links against is enough for CPU use (~1.3 GB).
# On a machine with a GPU, ALPACA_TORCH_FULL=1 installs the full dependency set.
set -euo pipefail
cd "$(dirname "$0")/.."
VENV=.venv
if [ -f "$VENV/libtorch/lib/libtorch_cpu.so" ] && grep -q "__version__ = '2.15.0" "$VENV/libtorch/version.py" 2>/dev/null; then
  exit 0
fi
need() { command -v "$1" >/dev/null 2>&1; }
apt_install() {
  if need apt-get && [ "$(id -u)" = 0 ]; then
    echo "setup: apt-get install $*" >&2
    DEBIAN_FRONTEND=noninteractive apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq "$@" >/dev/null
  else
    echo "setup: please install: $* (sudo apt-get install $*)" >&2; exit 1
  fi
}
need g++ || apt_install g++
PY=${PYTHON:-python3}
need "$PY" || apt_install python3 python3-venv python3-pip
if [ ! -x "$VENV/bin/python" ]; then
  "$PY" -m venv "$VENV" 2>/dev/null || { apt_install python3-venv; "$PY" -m venv "$VENV"; }
fi
echo "setup: installing libtorch (torch==2.15.0) into $VENV (one-time, ~1.3 GB)" >&2
if [ "${ALPACA_TORCH_FULL:-0}" = 1 ]; then
  "$VENV/bin/python" -m pip install --quiet --disable-pip-version-check torch==2.15.0
else
  "$VENV/bin/python" -m pip install --quiet --disable-pip-version-check --no-deps \
    torch==2.15.0 nvidia-cuda-runtime nvidia-cuda-cupti
fi
TORCH_DIR=$(ls -d "$VENV"/lib/python3*/site-packages/torch | head -1)
ln -sfn "${TORCH_DIR#"$VENV"/}" "$VENV/libtorch"
test -f "$VENV/libtorch/lib/libtorch_cpu.so"
echo "setup: libtorch ready at $VENV/libtorch" >&2
