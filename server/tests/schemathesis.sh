#!/usr/bin/env bash
# Schemathesis against the live server's own OpenAPI document (`make test-api-schema`).
#
# Starts `suture serve` (the binary in $SUTURE_BIN) on a free loopback port with a temporary data
# dir, a token and --sim-speed 50, runs schemathesis ($SCHEMATHESIS) against
# /api/v1/openapi.json with the bearer token, and always stops the server. Exits non-zero on any
# finding (a 5xx, a status the document does not list, a body that does not match its schema).
# schemathesis.toml beside this script allows the documented 503 (in fault) of motion commands.
#
# Environment: SUTURE_BIN, SCHEMATHESIS (the `st` executable), ST_MAX_EXAMPLES (per operation,
# default 100), ST_SEED (default 1), ST_WORKERS (default 1: schemathesis 4.32 on CPython 3.11 hits a
# SystemError in hypothesis' lambda-source parsing with several worker threads).
set -euo pipefail

: "${SUTURE_BIN:?set SUTURE_BIN to the suture binary}"
: "${SCHEMATHESIS:?set SCHEMATHESIS to the schemathesis st executable}"
max_examples="${ST_MAX_EXAMPLES:-100}"
seed="${ST_SEED:-1}"
workers="${ST_WORKERS:-1}"
here="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"

tmp="$(mktemp -d)"
pid=""
cleanup() {
    if [[ -n "$pid" ]]; then
        kill "$pid" 2>/dev/null || true
        wait "$pid" 2>/dev/null || true
    fi
    rm -rf "$tmp"
}
trap cleanup EXIT

token="schemathesis-$RANDOM$RANDOM"
RUST_LOG="${RUST_LOG:-warn}" "$SUTURE_BIN" serve --addr 127.0.0.1:0 --token "$token" \
    --data-dir "$tmp/data" --models "$tmp/data/models" --sim-speed 50 \
    >"$tmp/stdout" 2>"$tmp/stderr" &
pid=$!

# The first line of stdout names the URL (port 0: the OS picked a free one).
base=""
for _ in $(seq 1 100); do
    if ! kill -0 "$pid" 2>/dev/null; then
        echo "suture serve exited early:" >&2
        cat "$tmp/stderr" >&2
        exit 1
    fi
    base="$(grep -o 'http://[0-9.:]*' "$tmp/stdout" | head -n 1 || true)"
    [[ -n "$base" ]] && break
    sleep 0.1
done
[[ -n "$base" ]] || { echo "suture serve printed no URL" >&2; exit 1; }
# Seed one finished run (run 1, recording 1) so the detail, file and export endpoints answer with
# real bodies; schemathesis.toml pins their {id} to 1. Then a reset leaves the task idle.
api() { curl -fsS -X "$1" -H "Authorization: Bearer $token" "$base/api/v1$2"; }
api POST /plan/go >/dev/null
for _ in $(seq 1 300); do
    api GET /recordings | grep -q '"status":"complete"' && break
    sleep 0.1
done
api GET /recordings | grep -q '"status":"complete"' || { echo "the seed run did not finish" >&2; exit 1; }
api POST /task/reset >/dev/null

echo "schemathesis against $base (max $max_examples examples per operation, seed $seed)"

status=0
# From the temp dir: schemathesis keeps state in ./.schemathesis.
cd "$tmp"
"$SCHEMATHESIS" --config-file "$here/schemathesis.toml" run "$base/api/v1/openapi.json" \
    --url "$base/api/v1" \
    --header "Authorization: Bearer $token" \
    --checks not_a_server_error,response_schema_conformance,status_code_conformance \
    --phases examples,coverage,fuzzing \
    --max-examples "$max_examples" \
    --seed "$seed" \
    --workers "$workers" \
    --request-timeout 35 \
    --generation-database none \
    --no-color \
    --report-dir "$tmp/report" || status=$?

if ! kill -0 "$pid" 2>/dev/null; then
    echo "suture serve died during the run:" >&2
    tail -n 50 "$tmp/stderr" >&2
    status=1
fi
if grep -q 'internal error' "$tmp/stderr"; then
    echo "the server logged internal errors:" >&2
    grep 'internal error' "$tmp/stderr" | head -n 20 >&2
    status=1
fi
exit "$status"
