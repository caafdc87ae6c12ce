# Jobs of a multirun (`eval.py -m ...`) as a SLURM job array, through hydra's submitit launcher:
#   python eval.py -m hydra/launcher=slurm hydra.launcher.partition=cpu \
#     suite=libero_object,libero_object_temp_x0.1,libero_object_temp_x0.3 checkpoint=RUN \
#     'out_dir=EVALS/dp/${suite.name}'
# A rerun after preemption resumes each evaluation (finished episodes are skipped). Size it to the
# cluster: an evaluation is CPU-bound (rendering and physics), one process per env.
defaults:
  - submitit_slurm

partition: null
timeout_min: 240
nodes: 1
tasks_per_node: 1
cpus_per_task: 8
gpus_per_node: 0
mem_gb: 32
array_parallelism: 64
setup:
  - export MUJOCO_GL=egl
