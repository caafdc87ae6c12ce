# Closed-loop LIBERO evaluation: `python eval.py checkpoint=RUN_DIR planner=oracle suite=libero_goal`.
# The protocol fields default to what the checkpoint recorded (resolution, render profile, trace
# re-query schedule); set them here only to override.
defaults:
  - suite: libero_goal     # configs/suite/*.yaml (its name is used; tasks/episode limit come from below)
  - planner: null          # a configs/planner/*.yaml (oracle, learned, embodied_r1); null = no trace
  - _self_

checkpoint: ???            # a run folder, its checkpoints/ folder, a step folder or `last`
mode: eval                 # eval | sweep (trace robustness sweep: needs a trace policy and a planner)
label: null                # the arm's name in compare tables (default: "DP" / "DP+<planner>")
out_dir: null              # default: outputs/eval/<checkpoint name>/<planner>/<suite>
tasks: null                # null = every task of the suite, or a list: [0, 3, 8]
episodes_per_task: 50
first_init_state: 0        # init states first_init_state .. first_init_state + episodes_per_task - 1
num_envs: 1                # parallel envs per task (one subprocess each when > 1)
max_episode_steps: null    # null = the suite's limit (goal 300, ...); 600 = upstream LIBERO
seed: 0
requery_every: auto        # auto = the checkpoint's schedule; null = query once; K = every K steps
on_planner_failure: keep_last   # keep_last | none
instruction: true          # false: the trace alone (policies trained with policy.language_dropout > 0)
planner_cache: true        # true = the default cache dir, false = off, or a directory
videos_per_task: 2
video_camera: agentview
render_profile: auto       # auto = the checkpoint's; libero | fast
resolution: auto           # auto = the checkpoint's training frames (data_resolution); or an int
device: cpu
progress: true

sweep:                     # mode=sweep only; the clean trace is always evaluated first
  noise_px: [2, 4, 8, 16, 32]      # gaussian sigma per point, pixels of a 128-px agentview frame
  point_dropout: [0.25, 0.5, 0.75] # dropped points refilled by interpolation (ends kept)
  trace_dropout: [0.25, 0.5]       # probability a query returns no trace at all
  seed: 0

hydra:
  run:
    dir: outputs/hydra/eval/${now:%Y-%m-%d_%H-%M-%S}
  help:
    app_name: eval.py
    template: |-
      Closed-loop LIBERO evaluation of a checkpoint (resumable: rerunning skips finished episodes).

      usage: python eval.py checkpoint=RUN [key=value ...]

        python eval.py checkpoint=RUN_DP suite=libero_goal num_envs=2 out_dir=EVAL_DP
        python eval.py checkpoint=RUN_TRACE planner=oracle tasks=[0,8] episodes_per_task=10
        python eval.py checkpoint=RUN_TRACE planner=oracle mode=sweep

      groups: suite=<configs/suite/*.yaml>   planner=<configs/planner/*.yaml> (oracle, learned, embodied_r1)
      keys: checkpoint (required), out_dir, label, tasks (a list), episodes_per_task, first_init_state,
        num_envs, max_episode_steps, seed, requery_every, on_planner_failure, instruction, planner_cache,
        videos_per_task, render_profile, resolution, device, mode (eval|sweep)

      Every key with its value: python eval.py --cfg job checkpoint=RUN
      Reports over finished runs (compare, report, trace-use): python -m tracepolicy.eval --help
  job:
    chdir: false
