# LIBERO suite libero_goal: all tasks, the published episode limit, the paper's trace schedule.
name: libero_goal
tasks: null          # a list of task ids trains on those only
episode_limit: 300
requery_every: null    # null: one trace from the first frame; K: re-query every K steps
