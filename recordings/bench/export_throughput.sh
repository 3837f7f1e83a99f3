#!/usr/bin/env bash
# Export throughput: `suture export` (Parquet) vs Python mcap-ros2-support decoding the same file.
#   recordings/bench/export_throughput.sh [SECONDS] [SUTURE_BIN] [PYTHON]
# Prints MB/s of both, the ratio, and the export's peak RSS.
set -euo pipefail
here="$(cd "$(dirname "$0")" && pwd)"
root="$(cd "$here/../.." && pwd)"
seconds="${1:-60}"
suture="${2:-$root/target/release/suture}"
python="${3:-${SUTURE_RECORDINGS_PYTHON:-${SUTURE_CACHE:-$HOME/.cache/suture}/venv-recordings/bin/python}}"
work="$(mktemp -d)"
trap 'rm -rf "$work"' EXIT
cargo run --release -q -p suture-recordings --example make_demo -- "$work/demo.mcap" "$seconds"
size=$(stat -c %s "$work/demo.mcap")
echo "input: $seconds s of both arms at 1 kHz, $((size / 1000000)) MB"
t0=$(date +%s.%N)
/usr/bin/time -f "%M" -o "$work/rss" "$suture" export "$work/demo.mcap" --out "$work/out" --format parquet --quiet
t1=$(date +%s.%N)
ours=$(echo "$size / 1000000 / ($t1 - $t0)" | bc -l)
read -r py n py_s < <("$python" "$here/py_decode_all.py" "$work/demo.mcap")
printf "suture export (parquet): %8.2f MB/s  (%.2f s, peak RSS %d MB)\n" "$ours" "$(echo "$t1 - $t0" | bc -l)" "$(( $(cat "$work/rss") / 1024 ))"
printf "python mcap-ros2-support: %8.2f MB/s  (%s s, %s messages)\n" "$py" "$py_s" "$n"
printf "ratio: %.1fx\n" "$(echo "$ours / $py" | bc -l)"
