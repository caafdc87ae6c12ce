#!/usr/bin/env bash
# Screen trace-conditioning options cheaply, before paying for closed-loop evaluation: every arm trains
# on the same demos with the same seed and budget (instruction given to every arm), then the open-loop
# trace-use check scores each on held-out demos: action MSE with the frame's own trace, with a swapped
# trace, and against DP. An option passes when swapped/own >= 1.3 and own <= 0.9 x DP's MSE.
# Resumable: training continues from its last checkpoint, finished arms are skipped.
#
#   DATA=<folder of labelled *_demo.hdf5> HELD_OUT=<another such folder> OUT=runs/screen \
#     TASKS='[1,4,7,8]' STEPS=1500 bash scripts/screen_trace_options.sh
#
# ARMS (one per line: "name train.py-overrides") defaults to the options below; GUIDANCE lists the trace
# guidance weights scored for arms trained with trace dropout; SCORE_STEPS='500 1000 1500' also scores
# those earlier budgets, each against DP at the same step (the arms then keep every checkpoint); SAMPLES
# held-out frames are scored (default 1024: differences of a few percent need that many and more than a
# handful of held-out demos per task; the intervals resample whole demos).
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
export MUJOCO_GL=${MUJOCO_GL:-egl} WANDB_MODE=${WANDB_MODE:-disabled} HF_HUB_OFFLINE=1
PY=.venv/bin/python
: "${DATA:?DATA=<folder of labelled demo files> is required}" "${HELD_OUT:?HELD_OUT=<folder> is required}"
OUT=${OUT:-runs/screen}
TASKS=${TASKS:-[1,4,7,8]}
STEPS=${STEPS:-1500}
BATCH=${BATCH:-64}
PARALLEL=${PARALLEL:-2}
GUIDANCE=${GUIDANCE:-1.5 2.0 3.0}
SAMPLES=${SAMPLES:-1024}
RQ="suite.requery_every=15"
GRIP="policy.trace_frame=gripper policy.trace_late_fusion=true policy.trace_local_cond=true"
ARMS=${ARMS:-"dp trace=none
tokens_gripper_requery trace=tokens $RQ $GRIP
tokens_gripper_requery_dropout trace=tokens $RQ $GRIP policy.trace_dropout=0.15
tokens_gripper_requery_aux trace=tokens $RQ $GRIP policy.trace_aux_weight=0.1
tokens_image_requery trace=tokens $RQ
tokens_image_once trace=tokens"}
mkdir -p "$OUT"
DEMOS=${DEMOS:-20}
# The data settings must match the files (fast profile, RES px: 64 is what scripts/experiment.sh makes;
# RES=128 needs demos generated with resolution=128 and trains every arm on 128 px images).
RES=${RES:-64}
TRAIN="suite=libero_goal suite.tasks=$TASKS data.root=$DATA data.generate=false data.demos_per_task=$DEMOS \
data.render_resolution=$RES policy.image_size=$RES data.render_profile=fast preset=cpu steps=$STEPS batch_size=$BATCH save_every=250 \
log_every=50 resume=true num_threads=1"
SCORE_STEPS=${SCORE_STEPS:-}
STEP_ARGS=()
if [ -n "$SCORE_STEPS" ]; then
  TRAIN="$TRAIN keep_checkpoints=0"
  # shellcheck disable=SC2206
  STEP_ARGS=(--steps $SCORE_STEPS "$STEPS")
fi

names=()
while read -r name overrides; do
  [ -n "$name" ] || continue
  names+=("$name")
  if [ -f "$OUT/$name/checkpoints/$(printf %06d "$STEPS")/model.safetensors" ]; then continue; fi
  while [ "$(jobs -rp | wc -l)" -ge "$PARALLEL" ]; do wait -n; done
  echo "training $name: $overrides (log: $OUT/$name.log)"
  # shellcheck disable=SC2086
  $PY train.py $TRAIN $overrides output_dir="$OUT/$name" > "$OUT/$name.log" 2>&1 &
done <<< "$ARMS"
wait
ckpts=()
for name in "${names[@]}"; do ckpts+=("$OUT/$name"); done
# shellcheck disable=SC2086
$PY -m tracepolicy.eval trace-use "${ckpts[@]}" --data "$HELD_OUT" --guidance $GUIDANCE "${STEP_ARGS[@]}" \
  --samples "$SAMPLES" --spread --out "$OUT/trace_use"
$PY -m tracepolicy.eval screen "$OUT/trace_use/trace_use.json" --baseline "$OUT/dp" --out "$OUT"
cat "$OUT/screen.md"
