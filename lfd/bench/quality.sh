#!/usr/bin/env bash
# Learning quality on held-out synthetic insert demonstrations (issue 5's target: CNMP tip RMSE
# <= 2 mm), CNMP vs ProMP vs DMP, through the real CLI:
#   lfd/bench/quality.sh [TRAIN_EPISODES] [CNMP_ITERATIONS] [SUTURE_BIN]
# Held-out conditions come from another seed: inside the training range, never in it.
set -euo pipefail
root="$(cd "$(dirname "$0")/../.." && pwd)"
episodes="${1:-400}"
iterations="${2:-15000}"
suture="${3:-${CARGO_TARGET_DIR:-$root/target}/release/suture}"
work="$(mktemp -d)"
trap 'rm -rf "$work"' EXIT
"$suture" lfd synth --out "$work/train" --episodes "$episodes" --seed 1 >/dev/null
"$suture" lfd synth --out "$work/held" --episodes 20 --seed 2 >/dev/null
for m in promp dmp; do
  "$suture" train --data "$work/train" --primitive insert --method "$m" --out "$work/$m" >/dev/null 2>&1
done
t0=$(date +%s.%N)
"$suture" train --data "$work/train" --primitive insert --method cnmp --iterations "$iterations" \
  --out "$work/cnmp" >/dev/null 2>&1
t1=$(date +%s.%N)
echo "train: $episodes demonstrations; cnmp $iterations iterations in $(echo "$t1 - $t0" | bc -l | cut -c1-5) s"
first=1
for m in cnmp promp dmp; do
  if [ $first = 1 ]; then "$suture" eval --models "$work/$m" --data "$work/held"; first=0
  else "$suture" eval --models "$work/$m" --data "$work/held" | tail -n 1; fi
done
