# LIBERO suite libero_10: all tasks, the published episode limit, the paper's trace schedule.
name: libero_10
tasks: null          # a list of task ids trains on those only
episode_limit: 520
requery_every: 15    # null: one trace from the first frame; K: re-query every K steps
