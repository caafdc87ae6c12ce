"""Closed-loop LIBERO evaluation of a checkpoint (hydra entry point; config: configs/eval.yaml).

    python eval.py checkpoint=runs/dp_goal suite=libero_goal num_envs=2
    python eval.py checkpoint=runs/dp_trace_goal planner=oracle tasks=[0,8] episodes_per_task=10
    python eval.py checkpoint=runs/dp_trace_goal planner=oracle mode=sweep episodes_per_task=10
    python -m tracepolicy.eval compare outputs/eval/A outputs/eval/B --labels DP DP+trace

Rerunning the same command resumes: finished episodes are skipped.
"""

from __future__ import annotations

import os

os.environ.setdefault("MUJOCO_GL", "egl")

import hydra
from omegaconf import DictConfig, OmegaConf

from tracepolicy.errors import report_user_errors
from tracepolicy.eval.config import register_configs

register_configs()


@hydra.main(version_base="1.3", config_path="configs", config_name="eval")
@report_user_errors  # a bad value or file: one line and exit status 2; a bug keeps its traceback
def main(cfg: DictConfig) -> None:
    from tracepolicy.eval.cli import run_from_config

    run_from_config(OmegaConf.to_container(cfg, resolve=True))


if __name__ == "__main__":
    main()
