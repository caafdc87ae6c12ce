#!/usr/bin/env bash
# The main job on the built-in default: a short but complete DP vs DP+trace experiment in the real LIBERO
# simulator, with nothing downloaded. Every step is a public command, resumable: rerunning this script
# skips finished demos, continues training from the last checkpoint and skips finished episodes.
#
#   1. scripted-expert demonstrations of two libero_goal tasks (same scene and bowl, different goal)
#   2. ground-truth trace labels (done by train.py on demand)
#   3. train DP (trace=none) and DP+trace (trace=tokens) with the same data, seed and budget
#   4. train the small learned planner (image + instruction -> 8 points) on the same demos' trace labels
#   5. evaluate closed loop on the same init states: DP; DP+trace with the oracle planner; DP+trace with the
#      learned planner
#   6. print the comparison table (also written as markdown, JSON and a bar chart)
#
# Size knobs (environment): DEMOS, STEPS, EPISODES. The defaults fit ~30 minutes on 2 idle cores; they are
# far below the paper's budget, so expect low absolute success rates (see README, "Results").
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
export MUJOCO_GL=${MUJOCO_GL:-egl} WANDB_MODE=${WANDB_MODE:-offline} HF_HUB_OFFLINE=1
PY=.venv/bin/python
OUT=${OUT:-runs/main}
DEMOS=${DEMOS:-10}
STEPS=${STEPS:-800}
EPISODES=${EPISODES:-5}
DATA_DIR=${TRACEPOLICY_CACHE:-$HOME/.cache/tracepolicy}/datasets/libero_goal
TASKS='[1,8]'  # put the bowl on the stove / put the bowl on the plate
DATA="suite=libero_goal suite.tasks=$TASKS data.demos_per_task=$DEMOS data.render_resolution=64 data.render_profile=fast"
TRAIN="$DATA preset=cpu steps=$STEPS batch_size=32 optim.warmup_steps=50 save_every=200 log_every=50 resume=true"

$PY -m tracepolicy.data generate suite=libero_goal "tasks=$TASKS" demos_per_task="$DEMOS" \
    resolution=64 render_profile=fast workers=2
$PY train.py $TRAIN trace=none output_dir="$OUT/train_dp"
$PY train.py $TRAIN trace=tokens output_dir="$OUT/train_dp_trace"
$PY -m tracepolicy.planners.learned train --data "$DATA_DIR" --out "$OUT/planner" --steps 1000 --threads 2
$PY eval.py checkpoint="$OUT/train_dp" suite=libero_goal "tasks=$TASKS" episodes_per_task="$EPISODES" \
    num_envs=2 videos_per_task=1 label=DP out_dir="$OUT/eval_dp"
$PY eval.py checkpoint="$OUT/train_dp_trace" planner=oracle suite=libero_goal "tasks=$TASKS" \
    episodes_per_task="$EPISODES" num_envs=2 videos_per_task=1 label=DP+oracle out_dir="$OUT/eval_dp_trace"
$PY eval.py checkpoint="$OUT/train_dp_trace" planner=learned planner.checkpoint="$OUT/planner" suite=libero_goal \
    "tasks=$TASKS" episodes_per_task="$EPISODES" num_envs=2 videos_per_task=1 label=DP+learned \
    out_dir="$OUT/eval_dp_learned"
$PY -m tracepolicy.eval compare "$OUT/eval_dp" "$OUT/eval_dp_trace" "$OUT/eval_dp_learned" \
    --labels DP DP+oracle DP+learned --out "$OUT/compare"
cat "$OUT/compare/compare.md"
