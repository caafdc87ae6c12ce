#!/usr/bin/env bash
# One DP vs DP+trace experiment trained with several seeds, compared over seeds as well as episodes.
# A closed-loop success rate of one training run moves by tens of points between training seeds
# (docs/RESULTS.md), so an arm difference measured on one seed can be the seed's. This runs
# scripts/experiment.sh (sized by its variables: SUITE, TASKS, DEMOS, STEPS, ...) once per seed in
# SEEDS into $OUT/seed<S>: the demos, labels and evaluation episodes are shared, each seed trains both
# arms and the learned planner anew. Then `python -m tracepolicy.eval seeds` pools each arm over its
# seeds into $OUT/seeds (per-seed rates, their spread, and intervals that count both sources of noise).
# Resumable like experiment.sh: rerun to continue where it stopped. DRY_RUN=1 prints the commands.
set -euo pipefail
cd "$(dirname "$0")/.."
SEEDS=${SEEDS:-0 1 2}
OUT=${OUT:-runs/seeds}
export STEPS=${STEPS:-800}
DP=() ORACLE=() LEARNED=()
for S in $SEEDS; do
  SEED=$S OUT="$OUT/seed$S" bash scripts/experiment.sh
  EV="$OUT/seed$S/eval_${STEPS}steps"
  DP+=("${EV}_dp") ORACLE+=("${EV}_dp_trace") LEARNED+=("${EV}_dp_learned")
done
CMD=(.venv/bin/python -m tracepolicy.eval seeds --arm DP "${DP[@]}" --arm DP+oracle "${ORACLE[@]}"
  --arm DP+learned "${LEARNED[@]}" --out "$OUT/seeds")
if [ -n "${DRY_RUN:-}" ]; then echo "+ ${CMD[*]}"; else "${CMD[@]}"; fi
