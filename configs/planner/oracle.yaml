# Privileged upper bound: the trace the ground-truth labeller would give, from the live simulator state.
_target_: tracepolicy.planners.oracle.OraclePlanner
max_steps: 300                 # expert steps simulated ahead to the end of the current stage
seed: 0
render_profile: fast
workers: ${oc.select:num_envs,1}   # processes that plan a batch of queries at once (eval: one per env)
