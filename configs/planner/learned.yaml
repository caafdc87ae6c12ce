# The small CPU trace predictor: `python -m tracepolicy.planners.learned train ...` writes the checkpoint.
_target_: tracepolicy.planners.learned.LearnedPlanner
checkpoint: ${oc.env:TRACEPOLICY_CACHE,${oc.env:HOME}/.cache/tracepolicy}/planners/learned_libero_goal
device: cpu
