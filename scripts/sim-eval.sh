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
# 3. scripts/sim-eval.py: each of geometric / ProMP / CNMP runs every held-out plan in a real
#    `suture serve`, the learned ones blended with the plan by (32)-(33) as the thesis (k 0.1:
#    the model leads between key configurations) and alone (`--lfd alone`: w = 1);
#    prints and writes WORK_DIR/table.md.
# Environment: EVAL_PLANS (50), EVAL_SEED (99), SIM_SPEED (200).
set -euo pipefail

suture="$1"
models="$2"
work="$3"
plans="${EVAL_PLANS:-50}"
seed="${EVAL_SEED:-99}"
speed="${SIM_SPEED:-200}"
export_dir="$(dirname "$work")/training/export"
[[ -d "$export_dir" ]] || { echo "sim-eval: no training export at $export_dir (run make models)" >&2; exit 2; }
rm -rf "$work"
mkdir -p "$work/promp"
echo "sim-eval: ProMPs from $export_dir"
for pa in approach:primary grasp:primary insert:primary localize_tip:primary pull_out:secondary \
    handover:primary handover:secondary knot:primary knot:secondary; do
    p="${pa%%:*}" a="${pa##*:}"
    "$suture" train --data "$export_dir" --primitive "$p" --arm "$a" --method promp \
        --out "$work/promp" >"$work/promp-$p-$a.log" 2>&1 || echo "  $p/$a: ProMP NOT trained"
done
echo "sim-eval: $plans held-out plans and 6 held-out sessions (seed $seed)"
"$suture" demo plans --count "$plans" --seed "$seed" --out "$work/plans" >/dev/null
"$suture" plan default >"$work/plans/plan-default.json"
"$suture" demo generate --count 6 --seed "$seed" --out "$work/demos" | tail -n 1
"$suture" export "$work"/demos/*.mcap --out "$work/export" --format parquet --quiet
python3 "$(dirname "$0")/sim-eval.py" --suture "$suture" --plans "$work/plans" \
    --method geometric= --method "promp=$work/promp" --method "cnmp=$models" \
    --method "promp-alone=$work/promp@alone" --method "cnmp-alone=$models@alone" \
    --held "$work/export" --sim-speed "$speed" | tee "$work/table.md"
