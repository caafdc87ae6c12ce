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
  run:  # train.log goes into output_dir when one is given (RUN/config.yaml records the resolved config)
    dir: ${tp.or:${output_dir},outputs/train/${now:%Y-%m-%d_%H-%M-%S}_${suite.name}_${trace.mode}_${preset_name}}
  output_subdir: null
  help:
    app_name: train.py
    template: |-
      Train a trace-conditioned Diffusion Policy on LIBERO demonstrations.

      usage: python train.py [key=value ...]

        python train.py suite=libero_goal trace=tokens preset=cpu      # DP + trace (demos made if missing)
        python train.py suite=libero_goal trace=none preset=cpu        # the DP baseline
        python train.py ... output_dir=RUN resume=true                 # continue a run exactly
        torchrun --standalone --nproc_per_node=4 train.py preset=paper  # DDP

      common overrides:
        suite.tasks=[0,8]          tasks to train on (default: the whole suite)
        data.demos_per_task=N      demos per task (generated in the cache when missing)
        data.root=FOLDER           train on the {task}_demo.hdf5 files there (upstream files work)
        steps=N batch_size=N save_every=N stop_after=N seed=N device=cpu|cuda
        output_dir=RUN resume=true policy.language_dropout=0.5

      config groups (group=option):
      $APP_CONFIG_GROUPS

      Every key with its value: python train.py --cfg job [overrides]
  sweep:
    dir: outputs/multirun/${now:%Y-%m-%d_%H-%M-%S}
    subdir: ${hydra.job.num}
  job:
    chdir: false
