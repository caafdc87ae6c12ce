"""The typed schema of ``configs/eval.yaml`` (`EvalConfig`), registered in hydra's ConfigStore.

``eval.py`` composes the groups ``suite`` and ``planner`` over the ``eval_schema`` node registered
here, so a misspelt key fails at composition. The protocol's defaults (episodes per task, videos,
seed, ...) are `EvalSettings`' own: the harness's Python API and the command line share them.
"""

from __future__ import annotations

from dataclasses import dataclass, field, fields
from typing import Any

from hydra.core.config_store import ConfigStore
from omegaconf import MISSING, OmegaConf

from tracepolicy.training.config import SuiteConfig, register_suite_configs

from .harness import EvalSettings

AUTO = "auto"  # take the value the checkpoint recorded

_PROTOCOL = {f.name: f.default for f in fields(EvalSettings)}


@dataclass
class SweepConfig:
    """mode=sweep: the trace-corruption levels; the clean trace is always evaluated first."""

    noise_px: list[float] = field(default_factory=lambda: [2.0, 4.0, 8.0, 16.0, 32.0])
    point_dropout: list[float] = field(default_factory=lambda: [0.25, 0.5, 0.75])
    trace_dropout: list[float] = field(default_factory=lambda: [0.25, 0.5])
    seed: int = 0


@dataclass
class EvalConfig:
    checkpoint: str = MISSING  # a run folder, its checkpoints/ folder, a step folder or `last`
    suite: SuiteConfig = field(default_factory=SuiteConfig)  # only its name is used
    planner: Any = None  # a configs/planner node (oracle, learned, embodied_r1); None = no trace
    mode: str = "eval"  # eval | sweep (needs a trace policy and a planner)
    label: str | None = None  # the arm's name in compare tables (default "DP" / "DP+<planner>")
    out_dir: str | None = None  # default: outputs/eval/<checkpoint name>/<planner>/<suite>
    # Any: EvalSettings names a wrong shape (tasks=7) in one line, which a typed list cannot.
    tasks: Any = _PROTOCOL["tasks"]  # None = every task of the suite, or a list of task ids
    episodes_per_task: int = _PROTOCOL["episodes_per_task"]
    first_init_state: int = _PROTOCOL["first_init_state"]
    num_envs: int = _PROTOCOL["num_envs"]
    max_episode_steps: int | None = _PROTOCOL["max_episode_steps"]  # None = the suite's limit
    seed: int = _PROTOCOL["seed"]
    requery_every: Any = AUTO  # auto = the checkpoint's schedule; None = query once; K
    on_planner_failure: str = _PROTOCOL["on_planner_failure"]  # keep_last | none
    instruction: bool = _PROTOCOL["instruction"]  # false: the trace alone
    # null: the checkpoint's sampling; w: classifier-free guidance on the trace (trace_dropout runs)
    trace_guidance: float | None = _PROTOCOL["trace_guidance"]
    planner_cache: Any = True  # true = the default cache dir, false = off, or a directory
    videos_per_task: int = _PROTOCOL["videos_per_task"]
    video_camera: str = _PROTOCOL["video_camera"]
    render_profile: str = AUTO  # auto = the checkpoint's; libero | fast
    resolution: Any = AUTO  # auto = the checkpoint's training frames; or an int
    device: str = _PROTOCOL["device"]
    progress: bool = True
    sweep: SweepConfig = field(default_factory=SweepConfig)


def register_configs() -> None:
    ConfigStore.instance().store(name="eval_schema", node=EvalConfig)
    register_suite_configs()


def eval_config(cfg: Any) -> EvalConfig:
    """A resolved eval config (a DictConfig or a plain dict) checked against the schema."""
    if isinstance(cfg, dict) and isinstance(cfg.get("suite"), str):
        cfg = {**cfg, "suite": {"name": cfg["suite"]}}  # Python callers may name the suite only
    return OmegaConf.to_object(OmegaConf.merge(OmegaConf.structured(EvalConfig), cfg))
