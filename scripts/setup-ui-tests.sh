#!/usr/bin/env bash
# Installs what the browser tests of the dashboard (`tests/ui/test_ui.py`, `make test-ui`)
# need, idempotently: Debian's `chromium` (Playwright's own browser download cannot
# work here, so the tests drive the system browser) and PyPI `playwright` in `.venv-ui`.
#
# Exit status: 0 when both are ready; 3 when chromium cannot be installed (not root,
# no apt-get, or the install failed) — the test runner then skips with that message.
# Any other failure (pip) is an error.
set -euo pipefail
cd "$(dirname "$0")/.."
VENV=.venv-ui
PLAYWRIGHT_VERSION=1.65.2
need() { command -v "$1" >/dev/null 2>&1; }

chromium_bin() {
  for b in "${ALPACA_CHROMIUM:-}" /usr/bin/chromium /usr/bin/chromium-browser; do
    if [ -n "$b" ] && [ -x "$b" ]; then echo "$b"; return 0; fi
  done
  return 1
}

if ! chromium_bin >/dev/null; then
  if need apt-get && [ "$(id -u)" = 0 ]; then
    echo "setup-ui: apt-get install chromium (one-time)" >&2
    if ! { DEBIAN_FRONTEND=noninteractive apt-get update -qq &&
           DEBIAN_FRONTEND=noninteractive apt-get install -y -qq chromium >/dev/null; }; then
      echo "setup-ui: chromium could not be installed with apt-get" >&2
      exit 3
    fi
  else
    echo "setup-ui: chromium is missing and cannot be installed here (needs root and apt-get: apt-get install chromium)" >&2
    exit 3
  fi
fi
chromium_bin >/dev/null || { echo "setup-ui: chromium still missing after install" >&2; exit 3; }

if [ ! -x "$VENV/bin/python" ] || ! "$VENV/bin/python" -c "import playwright, sys; from importlib.metadata import version; sys.exit(version('playwright') != '$PLAYWRIGHT_VERSION')" 2>/dev/null; then
  PY=${PYTHON:-python3}
  if [ ! -x "$VENV/bin/python" ]; then
    "$PY" -m venv "$VENV" 2>/dev/null || {
      if need apt-get && [ "$(id -u)" = 0 ]; then
        DEBIAN_FRONTEND=noninteractive apt-get install -y -qq python3-venv >/dev/null
      fi
      "$PY" -m venv "$VENV"
    }
  fi
  echo "setup-ui: pip install playwright==$PLAYWRIGHT_VERSION into $VENV (one-time)" >&2
  "$VENV/bin/python" -m pip install --quiet --disable-pip-version-check "playwright==$PLAYWRIGHT_VERSION"
fi
echo "setup-ui: ready ($(chromium_bin), playwright $PLAYWRIGHT_VERSION in $VENV)" >&2
