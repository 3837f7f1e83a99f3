#!/usr/bin/env bash
# The learning-quality table of issue 8, after `make models`:
#
#   scripts/sim-eval.sh SUTURE_BIN MODELS_DIR WORK_DIR
#
# 1. ProMPs for every primitive and arm from the same export the CNMPs in MODELS_DIR were
#    trained on (WORK_DIR/../training/export, as scripts/train-models.sh leaves it),
# 2. 50 held-out plans from the plan page's distribution (`suture demo plans --seed 99`, seeds
#    the demonstrations never used) plus the default plan, and 6 held-out demonstration sessions
#    (seed 99; the models were trained on seed $DEMO_SEED, default 1),
# 3. scripts/sim-eval.py: each of geometric / ProMP / CNMP / DMP runs every held-out plan in a
#    real `suture serve`, the learned ones blended with the plan by (32)-(33) as the thesis
#    (k 0.1: the model leads between key configurations) and alone (`--lfd alone`: w = 1);
#    prints and writes WORK_DIR/table.md,
# 4. data efficiency: `suture demo generate` of the largest of EVAL_SESSIONS sessions (seed
#    $DEMO_SEED), CNMPs and ProMPs trained on the first 10, 20, 40, 80 of them, each run alone
#    on the same held-out plans: WORK_DIR/data-efficiency.md (EVAL_SESSIONS="" skips it; the
#    80-session generation takes about 20 min and each CNMP set about 10 on this machine).
# Environment: EVAL_PLANS (50), EVAL_SEED (99), SIM_SPEED (200), EVAL_SESSIONS ("10 20 40 80"),
# DEMO_SEED (1), CNMP_ITERATIONS (5000).
set -euo pipefail

suture="$1"
models="$2"
work="$3"
plans="${EVAL_PLANS:-50}"
seed="${EVAL_SEED:-99}"
speed="${SIM_SPEED:-200}"
sessions="${EVAL_SESSIONS-10 20 40 80}"
demo_seed="${DEMO_SEED:-1}"
iterations="${CNMP_ITERATIONS:-5000}"
pairs="approach:primary grasp:primary insert:primary localize_tip:primary pull_out:secondary handover:primary handover:secondary knot:primary knot:secondary"
# train METHOD DATA OUT: every primitive and arm, two at a time; a failed pair is reported.
train() {
    printf '%s\n' $pairs | xargs -P 2 -I{} sh -c '
        p="${1%%:*}"; a="${1##*:}"
        "$2" train --data "$3" --primitive "$p" --arm "$a" --method "$4" --out "$5" \
            --iterations "$6" >"$5-$p-$a.log" 2>&1 || echo "  $p/$a: $4 NOT trained"' \
        _ {} "$suture" "$2" "$1" "$3" "$iterations"
}
export_dir="$(dirname "$work")/training/export"
[[ -d "$export_dir" ]] || { echo "sim-eval: no training export at $export_dir (run make models)" >&2; exit 2; }
rm -rf "$work"
mkdir -p "$work"
echo "sim-eval: ProMPs and DMPs from $export_dir"
train promp "$export_dir" "$work/promp"
train dmp "$export_dir" "$work/dmp"
echo "sim-eval: $plans held-out plans and 6 held-out sessions (seed $seed)"
"$suture" demo plans --count "$plans" --seed "$seed" --out "$work/plans" >/dev/null
"$suture" plan default >"$work/plans/plan-default.json"
"$suture" demo generate --count 6 --seed "$seed" --out "$work/demos" | tail -n 1
"$suture" export "$work"/demos/*.mcap --out "$work/export" --format parquet --quiet
python3 "$(dirname "$0")/sim-eval.py" --suture "$suture" --plans "$work/plans" \
    --method geometric= --method "promp=$work/promp" --method "cnmp=$models" \
    --method "dmp=$work/dmp" --method "promp-alone=$work/promp@alone" \
    --method "cnmp-alone=$models@alone" --method "dmp-alone=$work/dmp@alone" \
    --held "$work/export" --sim-speed "$speed" | tee "$work/table.md"
[[ -n "$sessions" ]] || exit 0
most=$(printf '%s\n' $sessions | sort -n | tail -n 1)
echo "sim-eval: data efficiency, $most sessions (seed $demo_seed), models on the first $sessions"
"$suture" demo generate --count "$most" --seed "$demo_seed" --out "$work/de/demos" | tail -n 1
methods=()
for n in $sessions; do
    "$suture" export $(ls "$work"/de/demos/*.mcap | sort | head -n "$n") --out "$work/de/export$n" \
        --format parquet --quiet
    train cnmp "$work/de/export$n" "$work/de/cnmp$n"
    train promp "$work/de/export$n" "$work/de/promp$n"
    methods+=(--method "cnmp$n-alone=$work/de/cnmp$n@alone" --method "promp$n-alone=$work/de/promp$n@alone")
done
python3 "$(dirname "$0")/sim-eval.py" --suture "$suture" --plans "$work/plans" "${methods[@]}" \
    --sim-speed "$speed" | tee "$work/data-efficiency.md"
