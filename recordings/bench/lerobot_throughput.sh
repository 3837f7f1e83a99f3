#!/usr/bin/env bash
# Export throughput to LeRobot v3.0: `suture export --format lerobot` from the MCAP recordings
# against LeRobot's own writer (lerobot-dataset 0.4.4: create, add_frame, save_episode, finalize)
# writing the same episodes, same run, same machine. Prints a table.
#   recordings/bench/lerobot_throughput.sh [SUTURE_BIN] [PYTHON]
# DEMO_COUNT (2), DEMO_STITCHES (2): the `suture demo generate` sessions exported; RUNS (3): the
# suture export is timed this many times and the best run counts (LeRobot's writer runs once, it
# takes seconds).
set -euo pipefail
here="$(cd "$(dirname "$0")" && pwd)"
root="$(cd "$here/../.." && pwd)"
suture="${1:-${CARGO_TARGET_DIR:-$root/target}/release/suture}"
python="${2:-${SUTURE_LEROBOT_PYTHON:-${SUTURE_CACHE:-$HOME/.cache/suture}/venv-lerobot/bin/python}}"
count="${DEMO_COUNT:-2}"
stitches="${DEMO_STITCHES:-2}"
runs="${RUNS:-3}"
work="$(mktemp -d)"
trap 'rm -rf "$work"' EXIT
"$suture" demo generate --count "$count" --seed 7 --stitches "$stitches" --out "$work/demos" >/dev/null
size=$(du -cb "$work"/demos/*.mcap | tail -1 | cut -f1)
best=""
for _ in $(seq "$runs"); do
    rm -rf "$work/v30"
    t0=$(date +%s.%N)
    "$suture" export "$work/demos" --out "$work/v30" --format lerobot --quiet
    t1=$(date +%s.%N)
    s=$(echo "$t1 - $t0" | bc -l)
    if [ -z "$best" ] || [ "$(echo "$s < $best" | bc -l)" = 1 ]; then best=$s; fi
done
frames=$(python3 -c "import json,sys; print(json.load(open(sys.argv[1]))['total_frames'])" "$work/v30/meta/info.json")
episodes=$(python3 -c "import json,sys; print(json.load(open(sys.argv[1]))['total_episodes'])" "$work/v30/meta/info.json")
read -r lr_s lr_frames lr_eps < <("$python" "$here/lerobot_writer.py" "$work/v30" "$work/lerobot" 2>/dev/null)
[ "$lr_frames" = "$frames" ] && [ "$lr_eps" = "$episodes" ] || { echo "LeRobot wrote $lr_frames frames / $lr_eps episodes, suture $frames / $episodes" >&2; exit 1; }
echo "input: $count demo sessions x $stitches stitches, $((size / 1000000)) MB of MCAP; $episodes episodes, $frames frames"
printf "| writer | seconds | frames/s | vs LeRobot |\n|---|---|---|---|\n"
printf "| suture export --format lerobot (from MCAP, best of %s) | %.3f | %.0f | %.1fx |\n" "$runs" "$best" "$(echo "$frames / $best" | bc -l)" "$(echo "$lr_s / $best" | bc -l)"
printf "| LeRobot writer (create, add_frame, save_episode, finalize) | %.3f | %.0f | 1.0x |\n" "$lr_s" "$(echo "$frames / $lr_s" | bc -l)"
