#!/usr/bin/env bash
# The bounded soak of issue 6 ("Load and faults"), on loopback.
#
#   server/bench/soak.sh [DURATION_S]        (default 60; or SOAK_DURATION_S)
#
# 1. `suture serve --sim-speed 1` on a free port with a temp data dir; POST /plan/go; 50
#    `WS /api/v1/stream` clients and 500 REST requests/s for the duration (server/examples/
#    soak.rs, run under `nice` so the load generator yields to the server); then the control
#    loop's jitter/overruns from GET /api/v1/diagnostics, an e-stop and its latency in ticks,
#    and the run's recording once closed.
# 2. The recording's per-arm joint_states, read back with `suture recordings echo`: MCAP
#    sequence numbers continuous from 0, equal counts, no log-time step over 1.5 recording
#    periods (no frame lost).
# 3. Reset, a second Go, kill -9 of the server mid-run, restart with the same data dir: the run
#    is `interrupted`, its MCAP `recovered`, readable by `suture recordings inspect --json`, and
#    its frames continuous.
#
# Prints one table per part and exits 1 when a criterion failed (2 on an error).
# Environment: SUTURE_BIN and SOAK_BIN (default: built here with cargo, debug), SOAK_WS (50),
# SOAK_RPS (500), SOAK_KEEP=1 keeps the temp dir.
set -euo pipefail

duration="${1:-${SOAK_DURATION_S:-60}}"
ws="${SOAK_WS:-50}"
rps="${SOAK_RPS:-500}"
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/../.." && pwd)"
target="${CARGO_TARGET_DIR:-$root/target}"
if [[ -z "${SUTURE_BIN:-}" || -z "${SOAK_BIN:-}" ]]; then
    (cd "$root" && nice cargo build -q -p suture-server --bin suture --example soak)
fi
suture="${SUTURE_BIN:-$target/debug/suture}"
soak="${SOAK_BIN:-$target/debug/examples/soak}"

tmp="$(mktemp -d)"
data="$tmp/data"
token="soak-$RANDOM$RANDOM"
pid=""
cleanup() {
    if [[ -n "$pid" ]]; then
        kill "$pid" 2>/dev/null || true
        wait "$pid" 2>/dev/null || true
    fi
    if [[ "${SOAK_KEEP:-0}" == 1 ]]; then echo "kept $tmp"; else rm -rf "$tmp"; fi
}
trap cleanup EXIT

# Starts the server on a free port; sets $pid and $base.
serve() {
    local log="$tmp/stdout.$1"
    RUST_LOG="${RUST_LOG:-warn}" "$suture" serve --addr 127.0.0.1:0 --token "$token" \
        --data-dir "$data" --models "$data/models" --sim-speed 1 \
        >"$log" 2>>"$tmp/stderr" &
    pid=$!
    base=""
    for _ in $(seq 1 100); do
        kill -0 "$pid" 2>/dev/null || { cat "$tmp/stderr" >&2; echo "suture serve exited" >&2; exit 2; }
        base="$(grep -o 'http://[0-9.:]*' "$log" | head -n 1 || true)"
        [[ -n "$base" ]] && return 0
        sleep 0.1
    done
    echo "suture serve printed no URL" >&2
    exit 2
}

api() { curl -fsS -X "$1" -H "Authorization: Bearer $token" "$base/api/v1$2"; }

# Checks the per-arm frame continuity of a recording file.
frames() {
    local file="$1" title="$2"; shift 2
    for arm in primary secondary; do
        "$suture" recordings echo --topic "/$arm/joint_states" "$file" >"$tmp/$arm.jsonl"
    done
    "$soak" frames --record-hz 100 --title "$title" "$@" "$tmp/primary.jsonl" "$tmp/secondary.jsonl"
}

failed=0
echo "soak: ${duration} s, $ws stream clients, $rps REST req/s, sim speed 1 ($(nproc) cores)"
serve 1
echo "server $base (pid $pid), data dir $data"

# 1. Load, deadline statistics, e-stop.
nice -n 10 "$soak" load --base "$base" --token "$token" --duration-s "$duration" \
    --ws "$ws" --rps "$rps" --env-out "$tmp/run1.env" || { rc=$?; [[ $rc == 1 ]] || exit $rc; failed=1; }
# shellcheck disable=SC1091
source "$tmp/run1.env"

# 2. The recording, read back.
frames "$data/recordings/$RECORDING_FILE" "Recorded frames of run $RUN_ID ($RECORDING_FILE)" || failed=1

# 3. kill -9 mid-run, restart.
api POST /estop/release >/dev/null
api POST /task/reset >/dev/null
run2="$(api POST /plan/go | grep -o '"run_id":[0-9]*' | cut -d: -f2)"
sleep 5
api GET /recordings | grep -q '"status":"recording"' || { echo "run $run2 is not recording" >&2; failed=1; }
# (Braces: bash reports a child killed by a signal on the enclosing command's stderr.)
{ kill -9 "$pid"; wait "$pid"; } 2>/dev/null || true
echo
echo "killed the server (kill -9) 5 s into run $run2; restarting with the same data dir"
serve 2
"$soak" restart --base "$base" --token "$token" --run-id "$run2" --env-out "$tmp/run2.env" \
    || { rc=$?; [[ $rc == 1 ]] || exit $rc; failed=1; }
# shellcheck disable=SC1091
source "$tmp/run2.env"
recovered="$data/recordings/$RECORDING_FILE"
if "$suture" recordings inspect --json "$recovered" >"$tmp/inspect.json" \
    && grep -q '"error": null' "$tmp/inspect.json"; then
    printf '| %-48s | %28s | PASS |\n' "suture recordings inspect --json (recovered)" \
        "$(grep -o '"mode": "[a-z]*"' "$tmp/inspect.json" | head -n 1 | cut -d'"' -f4) read, no error"
else
    printf '| %-48s | %28s | FAIL |\n' "suture recordings inspect --json (recovered)" "error"
    failed=1
fi
frames "$recovered" "Recorded frames of the interrupted run $run2 ($RECORDING_FILE)" \
    --torn-tail allowed || failed=1

echo
if [[ $failed == 0 ]]; then echo "soak: every criterion held"; else echo "soak: a criterion FAILED"; fi
exit "$failed"
