#!/usr/bin/env bash
# The demonstrations -> export -> training loop of `make run` (issue 8), cached:
#
#   scripts/train-models.sh SUTURE_BIN MODELS_DIR WORK_DIR
#
# 1. `suture demo generate --count $DEMO_COUNT --seed $DEMO_SEED --out WORK_DIR/demos`
#    (synthetic teleoperated sessions, each of a plan drawn from the plan page's distribution
#    and kept when it validates; DEMO_PLANS=default for the default plan's neighbourhood),
# 2. `suture export WORK_DIR/demos/*.mcap --out WORK_DIR/export --format parquet`,
# 3. `suture train --method cnmp` for every primitive and arm (two at a time), into MODELS_DIR,
# 4. MODELS_DIR/.trained records what was done. With it present nothing runs again (delete
#    the folder, or the file, to retrain).
#
# A model that fails its own validation is reported and skipped: the server then runs that
# primitive on the planner's geometric motion, and says so in the stream (`sources`).
# Environment: DEMO_COUNT (40), DEMO_SEED (1), DEMO_PLANS (page), CNMP_ITERATIONS (5000),
# TRAIN_JOBS (2).
set -euo pipefail

suture="$1"
models="$2"
work="$3"
count="${DEMO_COUNT:-40}"
seed="${DEMO_SEED:-1}"
iterations="${CNMP_ITERATIONS:-5000}"
jobs="${TRAIN_JOBS:-2}"
plans="${DEMO_PLANS:-page}"

if [[ -f "$models/.trained" ]]; then
    echo "models: $models is trained ($(head -n 1 "$models/.trained")); delete $models/.trained to retrain"
    exit 0
fi
t0=$(date +%s)
rm -rf "$work/demos" "$work/export"
mkdir -p "$work" "$models"
echo "models: generating $count demonstration sessions (seed $seed, plans: $plans) into $work/demos"
"$suture" demo generate --count "$count" --seed "$seed" --plans "$plans" --out "$work/demos" | tail -n 1
echo "models: exporting them to Parquet ($work/export)"
"$suture" export "$work"/demos/*.mcap --out "$work/export" --format parquet --quiet
t1=$(date +%s)
echo "models: training a CNMP for every primitive and arm ($iterations iterations, $jobs at a time)"
pairs="approach:primary grasp:primary insert:primary localize_tip:primary pull_out:secondary handover:primary handover:secondary knot:primary knot:secondary"
log="$work/train-logs"
mkdir -p "$log"
# One job per pair; a failed one leaves no model (the server falls back for it).
printf '%s\n' $pairs | xargs -P "$jobs" -I{} sh -c '
    p="${1%%:*}"; a="${1##*:}"
    if "$2" train --data "$3" --primitive "$p" --arm "$a" --method cnmp --out "$4" \
        --iterations "$5" >"$6/$p-$a.log" 2>&1; then
        echo "  $p/$a: trained"
    else
        rm -rf "$4/$p/$a"
        echo "  $p/$a: NOT trained: $(tail -n 1 "$6/$p-$a.log")"
    fi' _ {} "$suture" "$work/export" "$models" "$iterations" "$log"
t2=$(date +%s)
trained=$(find "$models" -name model.json | wc -l)
echo "models: $trained of 9 trained; demonstrations + export $((t1 - t0)) s, training $((t2 - t1)) s"
printf 'count %s seed %s plans %s iterations %s: %s models, %s s\n' "$count" "$seed" "$plans" "$iterations" "$trained" "$((t2 - t0))" >"$models/.trained"
