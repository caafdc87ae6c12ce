# LIBERO suite libero_object: all tasks and the paper's trace schedule (episode limit: envs/libero/suites.py).
name: libero_object
tasks: null          # a list of task ids trains on those only
requery_every: null    # null: one trace from the first frame; K: re-query every K steps
