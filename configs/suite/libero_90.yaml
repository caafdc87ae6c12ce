# LIBERO suite libero_90: all tasks, the published episode limit, the paper's trace schedule.
name: libero_90
tasks: null          # a list of task ids trains on those only
episode_limit: 400
requery_every: null    # null: one trace from the first frame; K: re-query every K steps
