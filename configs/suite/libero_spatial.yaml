# LIBERO suite libero_spatial: all tasks, the published episode limit, the paper's trace schedule.
name: libero_spatial
tasks: null          # a list of task ids trains on those only
episode_limit: 220
requery_every: null    # null: one trace from the first frame; K: re-query every K steps
