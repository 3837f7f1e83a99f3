#!/usr/bin/env bash
# The control loop with `--backend crtk` against the Python fake CRTK arms
# (tests/python/crtk_fake_arms.py, Eclipse Cyclone DDS) on loopback.
#
#   server/bench/crtk.sh [SUTURE_BIN] [STITCHES] [RATE_HZ]   (defaults: target/release/suture, 1, 500)
#
# Starts the fake arm pair (measured_js at 500 Hz) and `suture serve --backend crtk`, runs a plan
# of STITCHES stitches (POST /plan/go: enable, home, the run), then prints:
# - the control loop's period jitter (p50/p99/max) and overruns (GET /api/v1/diagnostics);
# - the servo_jp rate achieved, as the fake arms received it, and as the server published it;
# - measured_js -> servo_jp latency: at each servo_jp publish, the age of the newest measurement
#   the loop's target followed (publish time minus that measured_js's stamp, which includes its
#   DDS transit), plus servo_jp's own transit to the arm (its stamp to the fake's receipt);
#   p50/p99 of each.
# Needs SUTURE_CYCLONEDDS_PYTHON (make setup-cyclonedds-venv) and a binary with the ros2 feature.
set -euo pipefail

root="$(cd "$(dirname "${BASH_SOURCE[0]}")/../.." && pwd)"
suture="${1:-${CARGO_TARGET_DIR:-$root/target}/release/suture}"
stitches="${2:-1}"
rate="${3:-500}"
py="${SUTURE_CYCLONEDDS_PYTHON:-${SUTURE_CACHE:-$HOME/.cache/suture}/venv-cyclonedds/bin/python}"
[[ -x "$py" ]] || { echo "no Python with cyclonedds at $py (make setup-cyclonedds-venv)" >&2; exit 2; }
domain=$((100 + RANDOM % 100))
tmp="$(mktemp -d)"
token="bench-$RANDOM$RANDOM"
fake_pid="" server_pid=""
cleanup() {
    [[ -n "$server_pid" ]] && { kill "$server_pid" 2>/dev/null || true; wait "$server_pid" 2>/dev/null || true; }
    [[ -n "$fake_pid" ]] && { kill "$fake_pid" 2>/dev/null || true; wait "$fake_pid" 2>/dev/null || true; }
    rm -rf "$tmp"
}
trap cleanup EXIT

# The built-in panda-wrist's joints and home (kinematics/src/robot.rs; the server refuses other
# names at start, and a home outside the limits would fault the first tick).
joints="panda_joint1,panda_joint2,panda_joint3,panda_joint4,panda_joint5,panda_joint6,panda_joint7,instrument_roll,instrument_pitch,instrument_yaw"
q0="0.042,-1.068,0.123,-2.345,-0.004,1.194,0.832,0.047,-0.031,0.138"

mkfifo "$tmp/fake.in"
(cd "$root/tests/python" && exec "$py" crtk_fake_arms.py --domain "$domain" --ns /bench/PSM1 --ns /bench/PSM2 \
    --joints "$joints" --q0 "$q0" --rate 500 <"$tmp/fake.in" >"$tmp/fake.out") &
fake_pid=$!
exec 3>"$tmp/fake.in"
for _ in $(seq 1 200); do grep -q '"ready"' "$tmp/fake.out" 2>/dev/null && break; sleep 0.05; done

RUST_LOG="${RUST_LOG:-warn,suture_crtk=info,suture::ros2_crtk=info}" "$suture" serve --addr 127.0.0.1:0 --token "$token" \
    --data-dir "$tmp/data" --models "$tmp/none" --backend crtk \
    --crtk primary=/bench/PSM1,secondary=/bench/PSM2 --ros-domain-id "$domain" --crtk-rate "$rate" \
    >"$tmp/stdout" 2>"$tmp/stderr" &
server_pid=$!
base=""
for _ in $(seq 1 300); do
    kill -0 "$server_pid" 2>/dev/null || { cat "$tmp/stderr" >&2; exit 2; }
    base="$(grep -o 'http://[0-9.:]*' "$tmp/stdout" | head -n 1 || true)"
    [[ -n "$base" ]] && break
    sleep 0.1
done
api() { curl -sf -H "Authorization: Bearer $token" "$@"; }
plan="$(api "$base/api/v1/plan" | "$py" -c "import json,sys; p=json.load(sys.stdin); p['stitches']=p['stitches'][:$stitches]; print(json.dumps(p))")"
api -X PUT -H 'Content-Type: application/json' -d "$plan" "$base/api/v1/plan" >/dev/null
t0=$(date +%s.%N)
api -X POST "$base/api/v1/plan/go" >/dev/null
while :; do
    task="$(api "$base/api/v1/task")"
    outcome="$(echo "$task" | "$py" -c 'import json,sys; print(json.load(sys.stdin)["run_outcome"] or "")')"
    [[ -n "$outcome" ]] && break
    sleep 0.5
done
t1=$(date +%s.%N)
diag="$(api "$base/api/v1/diagnostics")"
crtk="$(api "$base/api/v1/robot/crtk")"
echo stats >&3
sleep 0.5
"$py" - "$diag" "$crtk" "$tmp/fake.out" "$outcome" "$t0" "$t1" "$rate" <<'PY'
import json, sys
diag, crtk = json.loads(sys.argv[1]), json.loads(sys.argv[2])
stats = [json.loads(l) for l in open(sys.argv[3]) if '"stats"' in l][-1]["arms"]
outcome, t0, t1, rate = sys.argv[4], float(sys.argv[5]), float(sys.argv[6]), sys.argv[7]
loop = diag.get("control_loop", diag)
f = lambda v, d=3: "-" if v is None else f"{v:.{d}f}"
print(f"run: {outcome} in {t1 - t0:.1f} s (--crtk-rate {rate}); realtime priority {loop.get('realtime_priority')}")
print(f"control loop: period jitter p50 {f(loop.get('jitter_p50_us'),1)} us, p99 {f(loop.get('jitter_p99_us'),1)} us, max {f(loop.get('jitter_max_us'),1)} us; tick work p99 {f(loop.get('exec_p99_us'),1)} us; overruns {loop.get('overruns')} of {loop.get('ticks')} ticks")
s = crtk["servo_jp"]
print(f"server: servo_jp published {s['published']} ({s['cycles']} cycles), rate while streaming {f(s['rate_hz'],1)} Hz; measured_js age at publish p50 {f(s['age_p50_ms'])} ms, p99 {f(s['age_p99_ms'])} ms")
for ns, a in stats.items():
    print(f"fake {ns}: servo_jp received {a['servo_jp']}, rate {f(a['servo_jp_rate_hz'],1)} Hz, transit p50 {f(a['servo_jp_transit_p50_ms'])} ms, p99 {f(a['servo_jp_transit_p99_ms'])} ms, ignored {a['servo_ignored']}")
PY
