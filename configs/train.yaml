# python train.py suite=libero_goal trace=tokens preset=cpu
# Groups: suite/ policy/ trace/ planner/ (optional; its requery_every picks the trace labels) preset/.
# The schema (tracepolicy.training.config.TrainConfig) types every key: a misspelt one fails here.
defaults:
  - train_schema
  - _self_
  - suite: libero_goal
  - policy: diffusion
  - trace: tokens
  - optional planner: oracle
  - preset: cpu

hydra:
  run:
    dir: outputs/train/${now:%Y-%m-%d_%H-%M-%S}_${suite.name}_${trace.mode}_${preset_name}
  sweep:
    dir: outputs/multirun/${now:%Y-%m-%d_%H-%M-%S}
    subdir: ${hydra.job.num}
  job:
    chdir: false
