# Sourced by every scripts/api/*.sh: the base URL, the token and two helpers.
#
#   ALPACA_URL    server origin (default https://127.0.0.1:8443, what `make run` serves)
#   ALPACA_TOKEN  bearer token (default: the dev token in data/dev-token)
#
# `call METHOD PATH STATUS [BODY|@FILE] [CONTENT-TYPE]` sends one request with curl
# (HTTP/2 over TLS, as curl does by default; -k for the self-signed certificate),
# prints `METHOD PATH -> STATUS`, leaves the body in $OUT_FILE and fails the
# script unless the status is the expected one and the answer matches the OpenAPI
# document (scripts/api/conform.py: documented status and content type, body schema). `jget PATH < file` prints one value
# of a JSON document (`ids.0`, `scenario`, `error.code`; objects as JSON).
set -euo pipefail
ALPACA_URL=${ALPACA_URL:-https://127.0.0.1:8443}
if [ -z "${ALPACA_TOKEN:-}" ] && [ -f data/dev-token ]; then
  ALPACA_TOKEN=$(cat data/dev-token)
fi
: "${ALPACA_TOKEN:?set ALPACA_TOKEN (or run from the checkout after make run: data/dev-token)}"
U="$ALPACA_URL/api/v1"
T="$ALPACA_TOKEN"
OUT_FILE=$(mktemp "${TMPDIR:-/tmp}/alpaca-api.XXXXXX")
DOC_FILE="$OUT_FILE.openapi.json"
trap 'rm -f "$OUT_FILE" "$OUT_FILE.ct" "$DOC_FILE"' EXIT
# Every answer is checked against the document when jsonschema_rs is at hand
# (.venv-contract, installed by scripts/contract.sh); CONFORM_PY= turns it off.
if [ -z "${CONFORM_PY+set}" ]; then
  CONFORM_PY=
  [ -x .venv-contract/bin/python ] && .venv-contract/bin/python -c 'import jsonschema_rs' 2>/dev/null && CONFORM_PY=.venv-contract/bin/python
fi

call() {
  local method=$1 path=$2 want=$3 body=${4:-} ctype=${5:-application/json}
  local args=(-sk -o "$OUT_FILE" -w '%{http_code} %{content_type}' -X "$method" -H "Authorization: Bearer $T")
  if [ -n "$body" ]; then
    args+=(-H "content-type: $ctype" --data-binary "$body")
  fi
  local got
  got=$(curl "${args[@]}" "$U$path") || { echo "FAIL $method $path: curl exited $?" >&2; return 1; }
  echo "${got#* }" >"$OUT_FILE.ct"
  got=${got%% *}
  echo "$method $path -> $got"
  if [ "$got" != "$want" ]; then
    echo "FAIL $method $path: expected $want, got $got: $(head -c 600 "$OUT_FILE")" >&2
    return 1
  fi
  # The answer matches the OpenAPI document (status, content type, body schema).
  if [ -n "$CONFORM_PY" ]; then
    [ -s "$DOC_FILE" ] || curl -sk -o "$DOC_FILE" "$U/openapi.json"
    "$CONFORM_PY" scripts/api/conform.py "$DOC_FILE" "$method" "/api/v1$path" "$got" "$OUT_FILE" "$(cat "$OUT_FILE.ct")" ||
      { echo "FAIL $method $path: the answer does not match the OpenAPI document" >&2; return 1; }
  fi
}

jget() {
  python3 -c '
import json, sys
v = json.load(sys.stdin)
for k in sys.argv[1].split("."):
    if k == "":
        continue
    v = v[int(k)] if isinstance(v, list) else v[k]
print(v if isinstance(v, str) else json.dumps(v))' "$1"
}

# `expect_eq WHAT GOT WANT`
expect_eq() {
  if [ "$2" != "$3" ]; then
    echo "FAIL $1: got $2, expected $3" >&2
    return 1
  fi
}
