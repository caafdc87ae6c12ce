"""Hydra structured configs for training: typed dataclasses registered in hydra's ConfigStore.

``configs/train.yaml`` composes the groups ``suite``, ``policy``, ``trace``, ``planner`` (optional) and
``preset`` over the ``train_schema`` node registered here, so a misspelt key fails at composition.
``check_config`` validates the values that a type cannot.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

from hydra.core.config_store import ConfigStore
from omegaconf import MISSING, DictConfig, OmegaConf

from tracepolicy.envs.libero import available_suites, base_suite
from tracepolicy.envs.libero import episode_limit as suite_episode_limit
from tracepolicy.envs.libero.layouts import LAYOUT_KINDS
from tracepolicy.errors import ConfigError
from tracepolicy.paths import config_dir
from tracepolicy.policy.config import TRACE_MODES, PolicyConfig
from tracepolicy.training.augment import TraceAugmentation

WANDB_MODES = ("online", "offline", "disabled")
DATA_SOURCES = ("hdf5", "lerobot")


@dataclass
class SuiteConfig:
    name: str = "libero_goal"
    tasks: list[int] | None = None  # task ids; None = every task of the suite
    episode_limit: int | None = None  # None = the suite's limit (envs/libero/suites.py)
    requery_every: int | None = None  # the paper's trace schedule for the suite (libero_10: 15)


@dataclass
class TraceConfig:
    mode: str = "tokens"  # none | tokens | raster | overlay (copied into policy.trace_mode)
    augmentation: TraceAugmentation = field(default_factory=TraceAugmentation)


@dataclass
class DataConfig:
    source: str = "hdf5"  # hdf5 (official layout + sidecars) | lerobot (LeRobotDataset)
    root: str | None = None  # folder with {task}_demo.hdf5; None = the cache's datasets/{suite}
    demos_per_task: int = 50
    max_demos_per_task: int | None = None  # train on the first N demos of each file only
    generate: bool = True  # generate + label missing demo files (real simulator)
    # A task whose scripted expert cannot make demos_per_task successes (an expert below 100% on too few init
    # states) is trained on with the demos there are, or left out when there are none, with a warning;
    # false makes that an error instead.
    allow_short: bool = True
    render_resolution: int = 128  # resolution of generated demos (the policy resizes)
    render_profile: str = "libero"
    # official: demos from the official init states (datasets/<suite>); sampled: from fresh layouts of
    # the env's placement sampler (datasets/<suite>-sampled), none of them an official init state
    layouts: str = "official"
    # More suites whose counterparts of the trained tasks give demos too (same data.* settings), e.g.
    # [libero_goal_swap] beside suite=libero_goal: the same tasks in other layouts.
    extra_suites: list[str] = field(default_factory=list)
    generate_workers: int = 1  # simulator processes for generation
    # LeRobot source: repo id, local root, and the trace sidecar keyed by episode and frame.
    lerobot_repo_id: str = "lerobot/libero"
    lerobot_root: str | None = None
    lerobot_traces: str | None = None


@dataclass
class OptimConfig:
    lr: float = 1e-4
    betas: list[float] = field(default_factory=lambda: [0.95, 0.999])
    eps: float = 1e-8
    weight_decay: float = 1e-6
    scheduler: str = "cosine"  # any diffusers.optimization.get_scheduler name
    warmup_steps: int = 500
    grad_clip_norm: float = 10.0


@dataclass
class EMAConfig:
    enabled: bool = True
    decay: float = 0.9999  # max decay; warmup ramps it up (Diffusion Policy's settings)
    power: float = 0.75
    use_warmup: bool = True
    update_after_step: int = 0


@dataclass
class WandbConfig:
    mode: str = "offline"  # online | offline | disabled; $WANDB_MODE overrides
    project: str = "tracepolicy"
    entity: str | None = None
    name: str | None = None


@dataclass
class TrainConfig:
    suite: SuiteConfig = field(default_factory=SuiteConfig)
    policy: PolicyConfig = MISSING  # from configs/policy; instructions are filled from the data
    trace: TraceConfig = field(default_factory=TraceConfig)
    planner: Any = None  # configs/planner (optional); its requery_every picks the trace labels
    data: DataConfig = field(default_factory=DataConfig)
    optim: OptimConfig = field(default_factory=OptimConfig)
    ema: EMAConfig = field(default_factory=EMAConfig)
    wandb: WandbConfig = field(default_factory=WandbConfig)
    preset_name: str = "custom"
    batch_size: int = 64  # per process
    steps: int = 100_000  # the schedule's length
    stop_after: int | None = (
        None  # end this invocation at this step (time-boxed jobs); resume=true goes on
    )
    seed: int = 0
    log_every: int = 100
    save_every: int = 10_000
    # Held-out demos: this fraction of the demos (whole demos, chosen by seed) never trains; their
    # denoising loss (fixed noise) is logged as val_loss every eval_every steps. 0 = train on all.
    val_fraction: float = 0.0
    eval_every: int = 1000
    val_samples: int = 512  # held-out samples scored each time (evenly spread, the same each time)
    keep_checkpoints: int = 0  # keep the newest N step folders; 0 keeps all
    resume: bool = False  # continue from output_dir/checkpoints/last
    output_dir: str | None = None  # None = hydra's run directory
    device: str = "auto"  # auto | cpu | cuda | cuda:N
    num_threads: int | None = None  # torch intra-op threads (None = torch's default)
    progress: bool = True


def register_suite_configs() -> None:
    """`suite=<name>` for every suite without its own configs/suite/<name>.yaml: its base suite's
    yaml (the trace schedule of libero_10 holds for libero_10_swap too) under its own name."""
    folder = config_dir() / "suite"
    store = ConfigStore.instance()
    for suite in available_suites():
        if (folder / f"{suite}.yaml").is_file():
            continue
        base = base_suite(suite)
        node = OmegaConf.load(folder / f"{base}.yaml") if base else OmegaConf.create({})
        node.name = suite
        store.store(group="suite", name=suite, node=node)


def register_configs() -> None:
    ConfigStore.instance().store(name="train_schema", node=TrainConfig)
    register_suite_configs()
    # `${tp.or:${output_dir},default}`: hydra's run dir (train.log) is output_dir when one is given.
    OmegaConf.register_new_resolver(
        "tp.or", lambda value, default: default if value is None else value, replace=True
    )


def requery_every(cfg: DictConfig) -> int | None:
    """The trace schedule the data uses: the planner's when it names one, else the suite's."""
    planner = cfg.get("planner")
    if planner is not None and "requery_every" in planner:
        return planner.requery_every
    return cfg.suite.requery_every


def episode_limit(cfg: DictConfig) -> int:
    return cfg.suite.episode_limit or suite_episode_limit(cfg.suite.name)


def check_config(cfg: DictConfig) -> None:
    """Fail early, naming the key, on values the schema's types cannot rule out."""

    def fail(key: str, value: Any, expected: str) -> None:
        raise ConfigError(f"train config {key}={value!r}: expected {expected}")

    if cfg.suite.name not in available_suites():
        fail("suite.name", cfg.suite.name, f"one of {', '.join(available_suites())}")
    if cfg.trace.mode not in TRACE_MODES:
        fail("trace.mode", cfg.trace.mode, f"one of {TRACE_MODES}")
    if cfg.data.source not in DATA_SOURCES:
        fail("data.source", cfg.data.source, f"one of {DATA_SOURCES}")
    if cfg.data.layouts not in LAYOUT_KINDS:
        fail("data.layouts", cfg.data.layouts, f"one of {LAYOUT_KINDS}")
    for extra in cfg.data.extra_suites:
        if extra not in available_suites() or extra == cfg.suite.name:
            fail(
                "data.extra_suites",
                list(cfg.data.extra_suites),
                f"suites other than {cfg.suite.name!r}",
            )
    if cfg.data.extra_suites and (cfg.data.root or cfg.data.source != "hdf5"):
        fail(
            "data.extra_suites",
            list(cfg.data.extra_suites),
            "[] with data.root or data.source=lerobot (one folder or set holds one suite's files)",
        )
    if cfg.wandb.mode not in WANDB_MODES:
        fail("wandb.mode", cfg.wandb.mode, f"one of {WANDB_MODES}")
    if not 0.0 <= cfg.val_fraction < 1.0:
        fail("val_fraction", cfg.val_fraction, "a fraction of the demos in [0, 1)")
    for key in ("batch_size", "steps", "log_every", "save_every", "eval_every", "val_samples"):
        if cfg[key] < 1:
            fail(key, cfg[key], "a positive integer")
    if cfg.data.demos_per_task < 1:
        fail("data.demos_per_task", cfg.data.demos_per_task, "a positive number of demos per task")
    if cfg.data.max_demos_per_task is not None and cfg.data.max_demos_per_task < 1:
        fail(
            "data.max_demos_per_task",
            cfg.data.max_demos_per_task,
            "null (all of data.demos_per_task) or a positive number of demos",
        )
    if cfg.optim.lr <= 0:
        fail("optim.lr", cfg.optim.lr, "a positive learning rate")
    k = requery_every(cfg)
    if k is not None and k < 1:
        fail("requery_every", k, "None (one query) or a positive number of steps")
    # Building the dataclasses runs their own validation (TraceAugmentation, ...).
    OmegaConf.to_object(cfg.trace)


def policy_config(
    cfg: DictConfig, instructions: list[str], scene_projections: dict | None = None
) -> PolicyConfig:
    """The validated PolicyConfig of a training config, with the dataset's instruction vocabulary
    (and, for the gripper trace frame, the scenes' trace-camera projections)."""
    data = OmegaConf.to_container(cfg.policy, resolve=True)
    data["trace_mode"] = cfg.trace.mode
    if not data.get("instructions"):
        data["instructions"] = list(instructions)
    if scene_projections and not data.get("scene_projections"):
        data["scene_projections"] = dict(scene_projections)
    return PolicyConfig.from_dict(data)
