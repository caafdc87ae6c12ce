#!/usr/bin/env bash
# The main job on the built-in default: a complete DP vs DP+trace experiment in the real LIBERO
# simulator, nothing downloaded, ~25 min on 2 cores. Two libero_goal tasks share one scene and one bowl
# ("put the bowl on the stove" / "on the plate"); neither policy is given the instruction, only the
# planner is (the protocol of ATM: the planner reads the instruction, the policy follows the trace).
# DP then cannot tell the two tasks apart; DP+trace is told by its trace where the bowl goes.
#   10 demos per task (init states 10-29), both arms 1000 steps at batch 64 side by side, trace in the
#   gripper's frame (trace=tokens_gripper, one query per episode), the learned planner 1000 steps,
#   10 evaluation episodes per task and arm on the held-out init states 0-9.
# Every step is scripts/experiment.sh (resumable: rerun to continue); its variables resize it, and
# setting one here replaces the default below (e.g. BOTH_ARMS='' gives both arms the instruction).
set -euo pipefail
export STEPS=${STEPS:-1000} BATCH=${BATCH:-64} EPISODES=${EPISODES:-10}
export TRACE_ARM=${TRACE_ARM:-trace=tokens_gripper suite.requery_every=null}
# No instruction to either policy, and a warmup to fit 1000 steps (the cpu preset's 500 is for its 8000).
export BOTH_ARMS=${BOTH_ARMS-policy.language=none optim.warmup_steps=100}
exec bash "$(dirname "$0")/experiment.sh" "$@"
