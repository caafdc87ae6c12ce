#!/usr/bin/env bash
# The DP vs DP+trace experiment in the real LIBERO simulator, at a size set by the environment.
# Every step is a public command and resumable: rerunning skips finished demos, continues training from
# the last checkpoint and skips finished episodes.
#
#   1. scripted-expert demonstrations from init states DEMO_INITS (kept apart from the evaluation's
#      init states FIRST_EVAL_INIT .. FIRST_EVAL_INIT+EPISODES-1, so no arm is tested on a training scene);
#      with LAYOUTS=sampled, from fresh layouts of the task's own placement sampler instead (layout seeds
#      DEMO_SEEDS, a count n for 0..n-1 or a list), none of which coincides with an official init state.
#      Either way the demo files are checked against the evaluation's init states before training.
#      EXTRA_SUITES (space-separated, e.g. "libero_goal_swap"): the same tasks' demos from these suites'
#      layouts too, made and checked alike (train.py data.extra_suites).
#   2. ground-truth trace labels (sidecar files)
#   3. DP (trace=none) and DP+trace ($TRACE_ARM, default trace=tokens): same data, seed and budget; trained
#      side by side with one thread each (on 2 cores this beats running them one after the other with two
#      threads each). E.g. TRACE_ARM='trace=tokens policy.language_dropout=0.5' makes the trace carry the task;
#      BOTH_ARMS (train.py overrides given to both arms), e.g. BOTH_ARMS='policy.language=none': no instruction
#      in either arm, so the trace is the DP+trace arm's only task signal.
#   4. the learned planner (image + instruction -> 8 points) on the same demos' trace labels (extra suites'
#      included)
#   5. closed loop on the same init states and seeds: DP; DP+trace with the oracle planner; DP+trace with
#      the learned planner
#   6. the comparison (markdown, JSON, bar chart) in $OUT/compare
# EVAL_SHARD=N (< EPISODES) evaluates in shards of N init states, all three arms per shard before the next
# (folders ARM/initAAAtoBBB, which `compare` merges into one arm), and compares after every shard: a run
# stopped part way still compares the arms on the same episodes. Keep N a multiple of NUM_ENVS for the
# same diffusion noise as one unsharded run (sampling is seeded per batch of envs).
# SEED: the training seed of both arms and of the learned planner (0); the evaluation's episodes (init
# states and seeds) do not depend on it, so runs of several SEEDs are compared episode for episode
# (scripts/seeds.sh).
# DRY_RUN=1 prints the commands of steps 1-6 instead of running them; the checks on the inputs still run.
#
# scripts/main.sh runs this with its short defaults; docs/RESULTS.md lists the sizes that were run.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
export MUJOCO_GL=${MUJOCO_GL:-egl} WANDB_MODE=${WANDB_MODE:-offline} HF_HUB_OFFLINE=1
PY=.venv/bin/python
# Run a step's command, or print it under DRY_RUN.
run() { if [ -n "${DRY_RUN:-}" ]; then echo "+ $*"; else "$@"; fi; }

SUITE=${SUITE:-libero_goal}
TASKS=${TASKS:-[1,8]}
DEMOS=${DEMOS:-10}
DEMO_INITS=${DEMO_INITS:-[10,11,12,13,14,15,16,17,18,19,20,21,22,23,24,25,26,27,28,29]}
LAYOUTS=${LAYOUTS:-official}
DEMO_SEEDS=${DEMO_SEEDS:-20}
STEPS=${STEPS:-800}
BATCH=${BATCH:-32}
EPISODES=${EPISODES:-5}
TRACE_ARM=${TRACE_ARM:-trace=tokens}
BOTH_ARMS=${BOTH_ARMS:-}
FIRST_EVAL_INIT=${FIRST_EVAL_INIT:-0}
PLANNER_STEPS=${PLANNER_STEPS:-1000}
NUM_ENVS=${NUM_ENVS:-2}
EVAL_SHARD=${EVAL_SHARD:-$EPISODES}
OUT=${OUT:-runs/main}
SEED=${SEED:-0}
EXTRA_SUITES=${EXTRA_SUITES:-}
case "$EVAL_SHARD" in
'' | *[!0-9]* | 0) echo "experiment: EVAL_SHARD=$EVAL_SHARD; expected a number of init states >= 1" >&2; exit 2 ;;
esac
case "$LAYOUTS" in
official) SUFFIX=""; STARTS="init_states=$DEMO_INITS" ;;
sampled) SUFFIX="-sampled"; STARTS="layout_seeds=$DEMO_SEEDS" ;;
*) echo "experiment: LAYOUTS=$LAYOUTS; expected official or sampled" >&2; exit 2 ;;
esac
DATASETS=${TRACEPOLICY_CACHE:-$HOME/.cache/tracepolicy}/datasets
mkdir -p "$OUT"

# Evaluation init states must not be demo init states (a demo's scene would be a training example).
if [ "$LAYOUTS" = official ]; then
$PY - "$DEMO_INITS" "$FIRST_EVAL_INIT" "$EPISODES" <<'EOF'
import json, sys
demo, first, n = set(json.loads(sys.argv[1])), int(sys.argv[2]), int(sys.argv[3])
both = sorted(demo & set(range(first, first + n)))
if both:
    sys.exit(f"experiment: DEMO_INITS and the evaluation init states overlap at {both}")
EOF
fi

EXTRA="[$(echo $EXTRA_SUITES | tr ' ' ',')]"
DATA="suite=$SUITE suite.tasks=$TASKS data.demos_per_task=$DEMOS data.render_resolution=64 data.render_profile=fast data.layouts=$LAYOUTS data.extra_suites=$EXTRA"
TRAIN="$DATA preset=cpu steps=$STEPS batch_size=$BATCH save_every=200 log_every=50 resume=true num_threads=1 seed=$SEED $BOTH_ARMS"

PLANNER_DATA=()
for S in $SUITE $EXTRA_SUITES; do
# The tasks of $S that stand for $TASKS of $SUITE (the same ids for the suite itself).
STASKS=$($PY -c "import json, sys; from tracepolicy.envs.libero import counterpart_tasks as c
print(json.dumps(list(c(sys.argv[1], json.loads(sys.argv[2]), sys.argv[3]).values()), separators=(',', ':')))" "$SUITE" "$TASKS" "$S")
run $PY -m tracepolicy.data generate suite="$S" "tasks=$STASKS" demos_per_task="$DEMOS" \
    layouts="$LAYOUTS" "$STARTS" resolution=64 render_profile=fast workers=2
# What the files hold, not only what was asked: a file made earlier from other starts is refused too.
$PY - "$DATASETS/$S$SUFFIX" "$S" "$STASKS" "$FIRST_EVAL_INIT" "$EPISODES" <<'EOF'
import json, sys
from pathlib import Path
from tracepolicy.data.generate import held_out_violations
from tracepolicy.envs.libero import get_task
root, suite, tasks = Path(sys.argv[1]), sys.argv[2], json.loads(sys.argv[3])
first, n = int(sys.argv[4]), int(sys.argv[5])
files = [root / f"{get_task(suite, t).name}_demo.hdf5" for t in tasks]
bad = [v for f in files if f.is_file() for v in held_out_violations(f, list(range(first, first + n)))]
if bad:
    sys.exit(f"experiment: demos start at the evaluation init states {first}..{first + n - 1}: "
             f"{bad[:5]} (delete those files to make them again)")
EOF
run $PY -m tracepolicy.data label path="$DATASETS/$S$SUFFIX"
PLANNER_DATA+=("$DATASETS/$S$SUFFIX")
done

# Both arms at once, one thread each; a failure of either stops the script.
if [ -n "${DRY_RUN:-}" ]; then
run $PY train.py $TRAIN trace=none output_dir="$OUT/train_dp"
run $PY train.py $TRAIN $TRACE_ARM output_dir="$OUT/train_dp_trace"
else
$PY train.py $TRAIN trace=none output_dir="$OUT/train_dp" > "$OUT/train_dp.log" 2>&1 &
dp=$!
$PY train.py $TRAIN $TRACE_ARM output_dir="$OUT/train_dp_trace" > "$OUT/train_dp_trace.log" 2>&1 &
dpt=$!
echo "training DP and DP+trace ($STEPS steps each); progress: tail -f $OUT/train_dp*.log"
wait $dp || { echo "DP training failed: $OUT/train_dp.log" >&2; tail -20 "$OUT/train_dp.log" >&2; exit 1; }
wait $dpt || { echo "DP+trace training failed: $OUT/train_dp_trace.log" >&2; tail -20 "$OUT/train_dp_trace.log" >&2; exit 1; }
fi

run $PY -m tracepolicy.planners.learned train --data "${PLANNER_DATA[@]}" --out "$OUT/planner" --steps "$PLANNER_STEPS" --seed "$SEED" --threads 2
# One evaluation folder per training length: a rerun with a larger STEPS evaluates the new weights in
# new folders (eval.py refuses to add episodes of other weights to a folder).
EV="$OUT/eval_${STEPS}steps"
# The three arms on init states $1 .. $1+$2-1, into the folders EV_dp$3, EV_dp_trace$3, EV_dp_learned$3.
evaluate() {
  local args="suite=$SUITE tasks=$TASKS episodes_per_task=$2 first_init_state=$1 num_envs=$NUM_ENVS"
  args="$args videos_per_task=$([ "$1" = "$FIRST_EVAL_INIT" ] && echo 1 || echo 0)"
  run $PY eval.py checkpoint="$OUT/train_dp" $args label=DP out_dir="${EV}_dp$3"
  run $PY eval.py checkpoint="$OUT/train_dp_trace" planner=oracle $args label=DP+oracle out_dir="${EV}_dp_trace$3"
  run $PY eval.py checkpoint="$OUT/train_dp_trace" planner=learned planner.checkpoint="$OUT/planner" $args \
      label=DP+learned out_dir="${EV}_dp_learned$3"
}
compare() {
  run $PY -m tracepolicy.eval compare "${EV}_dp" "${EV}_dp_trace" "${EV}_dp_learned" \
      --labels DP DP+oracle DP+learned --out "$OUT/compare"
}
END=$((FIRST_EVAL_INIT + EPISODES))
# The number of init states in the shard that starts at $1, and that shard's folder name.
shard_size() { echo $((END - $1 < EVAL_SHARD ? END - $1 : EVAL_SHARD)); }
shard_dir() { printf '/init%03dto%03d' "$1" $(($1 + $(shard_size "$1") - 1)); }
for ((A = FIRST_EVAL_INIT; A < END; A += EVAL_SHARD)); do
  N=$(shard_size "$A")
  # One shard (the default) writes straight into the arms' folders; shards into subfolders of them.
  SHARD=""
  if [ "$N" -lt "$EPISODES" ]; then SHARD=$(shard_dir "$A"); fi
  evaluate "$A" "$N" "$SHARD"
  B=$((A + N))
  if [ "$B" -lt "$END" ]; then
    # A rerun passes shards finished before; when an arm has begun the next one, comparing now would
    # put its extra episodes beside arms without them: the comparison comes after that shard.
    NEXT=$(shard_dir "$B")
    if [ -e "${EV}_dp$NEXT" ] || [ -e "${EV}_dp_trace$NEXT" ] || [ -e "${EV}_dp_learned$NEXT" ]; then
      echo "the shard from init state $B has begun; comparing after it"
    else
      compare
      echo "compared the shards up to init state $((B - 1)); the next shard starts at $B"
    fi
  fi
done
compare
run cat "$OUT/compare/compare.md"
