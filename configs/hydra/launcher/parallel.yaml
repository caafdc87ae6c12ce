# Jobs of a multirun (`eval.py -m ...`) in parallel on this machine, through hydra's joblib launcher:
#   python eval.py -m hydra/launcher=parallel suite=libero_goal,libero_goal_swap checkpoint=RUN \
#     'out_dir=EVALS/dp/${suite.name}'
# One job per process; each evaluation already steps num_envs envs, so n_jobs x num_envs ~ cores.
defaults:
  - joblib

n_jobs: 2
