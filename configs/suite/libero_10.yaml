# LIBERO suite libero_10: all tasks and the paper's trace schedule (episode limit: envs/libero/suites.py).
name: libero_10
tasks: null          # a list of task ids trains on those only
requery_every: 15    # null: one trace from the first frame; K: re-query every K steps
