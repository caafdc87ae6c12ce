# LIBERO suite libero_object: all tasks, the published episode limit, the paper's trace schedule.
name: libero_object
tasks: null          # a list of task ids trains on those only
episode_limit: 280
requery_every: null    # null: one trace from the first frame; K: re-query every K steps
