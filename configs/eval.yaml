# Closed-loop LIBERO evaluation: `python eval.py checkpoint=RUN_DIR planner=oracle suite=libero_goal`.
# Every key, its type and its default: the schema tracepolicy.eval.config.EvalConfig (a misspelt key
# fails here); `python eval.py --cfg job checkpoint=RUN` prints them all. The protocol fields default
# to what the checkpoint recorded where they say `auto` (resolution, render profile, trace schedule).
defaults:
  - eval_schema
  - suite: libero_goal     # any suite name (configs/suite/*.yaml or registered; only its name is used)
  - planner: null          # a configs/planner/*.yaml (oracle, learned, embodied_r1); null = no trace
  - _self_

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

      groups: suite=<any LIBERO suite, e.g. libero_goal_swap>   planner=<configs/planner/*.yaml> (oracle, learned, embodied_r1)
      keys: checkpoint (required), out_dir, label, tasks (a list), episodes_per_task, first_init_state,
        num_envs, max_episode_steps, seed, requery_every, on_planner_failure, instruction, trace_guidance,
        planner_cache,
        videos_per_task, render_profile, resolution, device, mode (eval|sweep)

      Every key with its value: python eval.py --cfg job checkpoint=RUN
      Reports over finished runs (compare, report, trace-use): python -m tracepolicy.eval --help
  job:
    chdir: false
