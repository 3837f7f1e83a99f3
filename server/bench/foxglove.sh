#!/usr/bin/env bash
# Control-loop jitter with Foxglove clients connected during a plan, against none (issue 16).
#
#   server/bench/foxglove.sh [SECONDS] [ROUNDS]      (defaults 30 and 2; FX_CLIENTS=5)
#
# Each round starts `suture serve --sim-speed 1 --foxglove-addr 127.0.0.1:0` twice, one after
# the other, with a fresh data dir: once with no Foxglove client, once with FX_CLIENTS clients
# (server/bench/foxglove_clients.py, Python stdlib: foxglove.sdk.v1, every channel subscribed).
# Both run the default plan (POST /plan/go) for SECONDS after a 2 s settle. The loop's deadline
# statistics are the server's whole life (GET /api/v1/diagnostics), so each configuration gets
# its own process; the order alternates between rounds. Prints one row per server and the
# server's CPU time, and exits 0 (it reports, it does not judge; the numbers go in the note).
# Environment: SUTURE_BIN (default: built here with cargo, debug), PYTHON (python3).
set -euo pipefail

seconds="${1:-30}"
rounds="${2:-2}"
clients="${FX_CLIENTS:-5}"
python="${PYTHON:-python3}"
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/../.." && pwd)"
target="${CARGO_TARGET_DIR:-$root/target}"
if [[ -z "${SUTURE_BIN:-}" ]]; then
    (cd "$root" && nice cargo build -q -p suture-server --bin suture)
fi
suture="${SUTURE_BIN:-$target/debug/suture}"
here="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
tmp="$(mktemp -d)"
pid=""
cleanup() {
    if [[ -n "$pid" ]]; then kill "$pid" 2>/dev/null || true; wait "$pid" 2>/dev/null || true; fi
    rm -rf "$tmp"
}
trap cleanup EXIT

cpu_ticks() { awk '{print $14 + $15}' "/proc/$1/stat"; }

# One server, one configuration; prints a table row.
measure() {
    local n="$1" tag="$2" data="$tmp/data-$2"
    local token="fx-$RANDOM$RANDOM"
    RUST_LOG="${RUST_LOG:-warn}" "$suture" serve --addr 127.0.0.1:0 --token "$token" \
        --data-dir "$data" --models "$data/models" --sim-speed 1 \
        --foxglove-addr 127.0.0.1:0 >"$tmp/out-$tag" 2>>"$tmp/stderr" &
    pid=$!
    local base="" fox=""
    for _ in $(seq 1 100); do
        kill -0 "$pid" 2>/dev/null || { cat "$tmp/stderr" >&2; echo "suture serve exited" >&2; exit 2; }
        base="$(grep -o 'http://[0-9.:]*' "$tmp/out-$tag" | head -n 1 || true)"
        fox="$(grep -o 'ws://[0-9.:]*' "$tmp/out-$tag" | head -n 1 || true)"
        [[ -n "$base" && -n "$fox" ]] && break
        sleep 0.1
    done
    [[ -n "$fox" ]] || { echo "no Foxglove URL" >&2; exit 2; }
    curl -fsS -X POST -H "Authorization: Bearer $token" "$base/api/v1/plan/go" >/dev/null
    sleep 2
    local c0 got="-"
    c0="$(cpu_ticks "$pid")"
    if [[ "$n" -gt 0 ]]; then
        got="$("$python" "$here/foxglove_clients.py" "$fox" "$n" "$seconds")"
    else
        sleep "$seconds"
    fi
    local cpu
    cpu="$(awk -v a="$c0" -v b="$(cpu_ticks "$pid")" -v hz="$(getconf CLK_TCK)" -v s="$seconds" \
        'BEGIN {printf "%.0f", 100 * (b - a) / hz / s}')"
    curl -fsS -H "Authorization: Bearer $token" "$base/api/v1/diagnostics" >"$tmp/diag-$tag"
    kill "$pid"; wait "$pid" 2>/dev/null || true; pid=""
    "$python" - "$tmp/diag-$tag" "$n" "$cpu" "$got" <<'EOF'
import json, sys
d = json.load(open(sys.argv[1]))["control_loop"]
got = json.loads(sys.argv[4]) if sys.argv[4] != "-" else None
fed = f"{got['messages']} msgs, /tf {got['tf_hz_per_client']} Hz/client" if got else "-"
print(f"| {sys.argv[2]:>7} | {d['jitter_p50_us']:>8.0f} | {d['jitter_p99_us']:>8.0f} | {d['jitter_max_us']:>8.0f} "
      f"| {d['overruns']:>8} | {d['ticks']:>7} | {d['realtime_priority']:>4} | {sys.argv[3]:>5} % | {fed} |")
EOF
}

echo "Foxglove bench: ${seconds} s per server, $rounds rounds, $clients clients vs none, sim speed 1, $(nproc) cores"
echo "| clients | p50 (us) | p99 (us) | max (us) | overruns |   ticks | FIFO | server CPU | clients fed |"
echo "|---------|----------|----------|----------|----------|---------|------|------------|-------------|"
for r in $(seq 1 "$rounds"); do
    if (( r % 2 )); then
        measure 0 "r$r-none"; measure "$clients" "r$r-clients"
    else
        measure "$clients" "r$r-clients"; measure 0 "r$r-none"
    fi
done
