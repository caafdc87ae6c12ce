"""Where training data comes from: the suite's demo files (generated and labelled on demand) or a
LeRobot-format dataset, and the env metadata a checkpoint records about it."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from omegaconf import DictConfig, OmegaConf

from tracepolicy.data.sidecar import trace_key
from tracepolicy.errors import ConfigError, MissingFileError
from tracepolicy.paths import dataset_dir
from tracepolicy.training.augment import TraceAugmentation
from tracepolicy.training.config import episode_limit, requery_every
from tracepolicy.training.dataset import DemoDataset


def suite_tasks(cfg: DictConfig) -> list[int]:
    from tracepolicy.envs.libero.suites import n_tasks

    count = n_tasks(cfg.suite.name)
    tasks = list(range(count)) if cfg.suite.tasks is None else [int(t) for t in cfg.suite.tasks]
    bad = [t for t in tasks if not 0 <= t < count]
    if bad:
        raise ConfigError(
            f"suite.tasks={tasks}: {bad} not in [0, {count}) for suite {cfg.suite.name!r}"
        )
    return tasks


def suite_instructions(cfg: DictConfig) -> list[str]:
    from tracepolicy.envs.libero.suites import get_task

    return [get_task(cfg.suite.name, t).language for t in suite_tasks(cfg)]


def suite_scene_projections(cfg: DictConfig, camera: str) -> dict[str, list]:
    """instruction -> the trace camera's normalised projection in that task's scene (cached)."""
    from tracepolicy.data.scene_camera import scene_projection
    from tracepolicy.envs.libero.suites import get_task

    out = {}
    for suite, t in training_tasks(cfg):
        out.setdefault(get_task(suite, t).language, scene_projection(suite, t, camera).tolist())
    return out


def training_tasks(cfg: DictConfig) -> list[tuple[str, int]]:
    """(suite, task id) of every task whose demos are trained on: the configured suite's tasks, then
    their counterparts (same instruction, or same task name and BDDL goal) in each of
    `data.extra_suites`, e.g. libero_goal's tasks in libero_goal_swap's layouts."""
    from tracepolicy.envs.libero.suites import counterpart_tasks

    tasks = suite_tasks(cfg)
    out = [(cfg.suite.name, t) for t in tasks]
    for extra in cfg.data.get("extra_suites") or []:
        try:
            pairs = counterpart_tasks(cfg.suite.name, tasks, extra)
        except ConfigError as exc:
            raise ConfigError(f"data.extra_suites: {exc}") from None
        out += [(extra, pairs[t]) for t in tasks]
    return out


def _demo_file(cfg: DictConfig, suite: str, task_id: int) -> Path:
    """A task's upstream file name under data.root (default: the cache's folder of its suite)."""
    from tracepolicy.envs.libero.suites import get_task

    root = Path(cfg.data.root) if cfg.data.root else dataset_dir(suite, cfg.data.layouts)
    return root / f"{get_task(suite, task_id).name}_demo.hdf5"


def demo_files(cfg: DictConfig) -> list[Path]:
    """The demo file of each training task (`training_tasks`)."""
    return [_demo_file(cfg, s, t) for s, t in training_tasks(cfg)]


def _mismatch(cfg: DictConfig, path: Path, demos: int | None = None) -> str | None:
    """Why an existing demo file does not hold what the config asks for (None: it does)."""
    from tracepolicy.data.generate import demo_file_mismatch
    from tracepolicy.data.hdf5 import DemoFileError

    try:
        return demo_file_mismatch(
            path,
            cfg.data.demos_per_task if demos is None else demos,
            cfg.data.render_resolution,
            list(cfg.policy.cameras),
            cfg.data.render_profile,
            require_ours=False,
            layouts=cfg.data.layouts,
        )
    except DemoFileError as exc:
        if cfg.data.root or not cfg.data.generate:
            raise  # a user's damaged file: say so, never overwrite it
        return f"{exc}"  # the own cache makes it again


def ensure_demo_files(cfg: DictConfig, need_traces: bool) -> list[Path]:
    """The configured demo files, checked against the request (demo count, render settings).

    Missing files are generated (and sidecars labelled) when allowed; a file of the own cache that
    does not match is regenerated or extended; one in a user's folder (data.root) is refused, so a
    run always trains on what its config.json records.
    """
    by_suite: dict[str, list[int]] = {}
    for suite, t in training_tasks(cfg):
        by_suite.setdefault(suite, []).append(t)
    files: list[Path] = []
    for suite, tasks in by_suite.items():
        files += _ensure_suite_files(cfg, suite, tasks, [_demo_file(cfg, suite, t) for t in tasks])
    if need_traces and cfg.data.generate:
        from tracepolicy.data import labels, sidecar

        # label_file skips an up-to-date sidecar and relabels a stale one (another requery_every,
        # or no first-point depths where the policy lifts the trace).
        k = requery_every(cfg) or sidecar.DEFAULT_REQUERY_EVERY
        depth = needs_trace_depth(cfg)
        for f in files:
            if not sidecar.is_current(f, requery_every=k, depth=depth):
                print(f"labelling traces of {f} ...")
                labels.label_file(f, requery_every=k, progress=cfg.progress, depth=depth)
    return files


def needs_trace_depth(cfg: DictConfig) -> bool:
    """The policy lifts the trace to 3-D: its labels need the first-point depths."""
    return cfg.trace.mode != "none" and cfg.policy.get("trace_frame", "image") == "gripper3d"


def _ensure_suite_files(
    cfg: DictConfig, suite: str, tasks: list[int], files: list[Path]
) -> list[Path]:
    """`ensure_demo_files` for the files of one suite's tasks."""
    own_cache = not cfg.data.root
    stale = {t: _mismatch(cfg, f) for t, f in zip(tasks, files, strict=True) if f.is_file()}
    stale = {t: why for t, why in stale.items() if why}
    if not own_cache and cfg.data.allow_short:
        # A short file in a user's folder is what allow_short accepts (the expert's shortfall): train
        # on the demos there are (config.json records how many); its render settings must still match.
        for t in list(stale):
            f = files[tasks.index(t)]
            why = _mismatch(cfg, f, demos=0)
            if why is None:
                print(f"warning: {stale.pop(t)}: training on those (data.allow_short=true)")
            else:
                stale[t] = why
    if stale and not (own_cache and cfg.data.generate):
        why = next(iter(stale.values()))
        raise ConfigError(
            f"{why} (tasks {sorted(stale)}); match the data.* overrides to the files, or point "
            "data.root elsewhere"
        )
    missing = [t for t, f in zip(tasks, files, strict=True) if not f.is_file()]
    todo = sorted(set(missing) | set(stale))
    if todo:
        if not cfg.data.generate:
            raise MissingFileError(
                f"demo files missing for {suite} tasks {missing}: "
                f"{[str(files[tasks.index(t)]) for t in missing][:3]}... (data.generate=true makes them "
                "in the simulator; or point data.root at a folder with the upstream files)"
            )
        from tracepolicy.data.generate import ensure_dataset

        for t, why in stale.items():
            print(f"regenerating task {t}: {why}")
        print(f"generating {cfg.data.demos_per_task} demos for {suite} tasks {todo} ...")
        ensure_dataset(
            suite,
            tasks=todo,
            demos_per_task=cfg.data.demos_per_task,
            resolution=cfg.data.render_resolution,
            render_profile=cfg.data.render_profile,
            cameras=list(cfg.policy.cameras),
            layouts=cfg.data.layouts,
            out_dir=cfg.data.root,
            workers=cfg.data.generate_workers,
            seed=cfg.seed,
            progress=cfg.progress,
            allow_short=cfg.data.allow_short,
        )
        absent = [t for t, f in zip(tasks, files, strict=True) if not f.is_file()]
        if absent:
            print(f"warning: no demos for {suite} tasks {absent}: training without them")
            files = [f for f in files if f.is_file()]
    return files


def build_dataset(cfg: DictConfig, rank: int = 0):
    """The training dataset of a config (rank 0 prepares missing files; the others wait)."""
    import torch.distributed as dist

    aug = TraceAugmentation(**OmegaConf.to_container(cfg.trace.augmentation))
    # the auxiliary trace head learns from the labels even when the policy is not given a trace
    need_traces = cfg.trace.mode != "none" or cfg.policy.get("trace_aux_weight", 0) > 0
    common = dict(
        cameras=list(cfg.policy.cameras),
        image_size=cfg.policy.image_size,
        n_obs_steps=cfg.policy.n_obs_steps,
        horizon=cfg.policy.horizon,
        requery_every=requery_every(cfg),
        require_traces=need_traces,
        trace_depth=needs_trace_depth(cfg),
        augmentation=aug,
        progress=cfg.progress and rank == 0,
    )
    if cfg.data.source == "lerobot":
        from tracepolicy.training.lerobot_io import LeRobotLiberoDataset

        return LeRobotLiberoDataset(
            cfg.data.lerobot_repo_id,
            root=cfg.data.lerobot_root,
            instructions=suite_instructions(cfg),
            traces_path=cfg.data.lerobot_traces,
            **common,
        )
    if rank == 0:
        files = ensure_demo_files(cfg, need_traces)
    if dist.is_initialized():
        dist.barrier()
    files = demo_files(cfg)
    if cfg.data.allow_short:
        files = [f for f in files if f.is_file()]
    # The first demos_per_task demos of each file (fewer only where the expert fell short).
    limit = min(cfg.data.demos_per_task, cfg.data.max_demos_per_task or cfg.data.demos_per_task)
    return DemoDataset(files, max_demos_per_file=limit, **common)


def env_metadata(cfg: DictConfig, dataset) -> dict[str, Any]:
    """What an evaluator needs to rebuild the training conditions (stored in config.json)."""
    info = getattr(dataset, "source_info", {})
    k = requery_every(cfg)
    return {
        "suite": cfg.suite.name,
        "tasks": suite_tasks(cfg),
        "resolution": int(cfg.policy.image_size),
        "data_resolution": info.get("resolution"),
        "render_profile": info.get("render_profile") or cfg.data.render_profile,
        "episode_limit": episode_limit(cfg),
        "trace_schedule": {"requery_every": k, "label": trace_key(k)},
        "trace_mode": cfg.trace.mode,
        "data_source": cfg.data.source,
        "extra_suites": list(cfg.data.get("extra_suites") or []),
        "num_demos": getattr(dataset, "num_episodes", None),
        # {file: {"init_states": [...], "layout_seeds": [...]}}: the scenes it trained on
        "layouts": info.get("layouts"),
    }
