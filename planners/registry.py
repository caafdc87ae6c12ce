"""`planner=<name>` -> a Planner: each `configs/planner/<name>.yaml` names its class with `_target_`.

Adding a planner is one class plus one yaml; nothing here changes.
"""

from __future__ import annotations

import os
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from hydra.utils import instantiate
from omegaconf import DictConfig, OmegaConf

from tracepolicy.paths import config_dir

from .base import Planner
from .cache import CachedPlanner, TraceCache

CONFIG_DIR = config_dir() / "planner"


def available_planners(config_dir: str | os.PathLike = CONFIG_DIR) -> list[str]:
    return sorted(p.stem for p in Path(config_dir).glob("*.yaml"))


def planner_config(
    name: str, config_dir: str | os.PathLike = CONFIG_DIR, **overrides: Any
) -> DictConfig:
    path = Path(config_dir) / f"{name}.yaml"
    if not path.is_file():
        raise ValueError(
            f"unknown planner {name!r}: no {path}; available: {', '.join(available_planners(config_dir)) or 'none'}"
        )
    cfg = OmegaConf.load(path)
    if "_target_" not in cfg:
        raise ValueError(f"{path}: a planner config needs a `_target_` naming the Planner class")
    return OmegaConf.merge(cfg, overrides) if overrides else cfg


def make_planner(
    cfg: str | Mapping | DictConfig,
    cache: TraceCache | str | os.PathLike | bool | None = None,
    **overrides: Any,
) -> Planner:
    """Build a planner from a name (`"embodied_r1"`) or a config node with `_target_` (hydra's `cfg.planner`).

    `cache`: None/False = no cache; True = the default cache directory; a path or TraceCache.
    """
    if isinstance(cfg, str):
        node = planner_config(cfg, **overrides)
    else:
        # A node of a larger config resolves its interpolations (the oracle's `${num_envs}`)
        # against that config before it is detached from it.
        plain = OmegaConf.to_container(cfg, resolve=True) if isinstance(cfg, DictConfig) else cfg
        node = OmegaConf.create(dict(plain))
        if "_target_" not in node:
            raise ValueError(
                f"planner config needs a `_target_` naming the Planner class, got keys {list(node)}"
            )
        if overrides:
            node = OmegaConf.merge(node, overrides)
    planner = instantiate(node, _convert_="all")
    if not isinstance(planner, Planner):
        raise TypeError(
            f"{node._target_} built a {type(planner).__name__}, not a tracepolicy Planner"
        )
    if cache is None or cache is False:
        return planner
    return CachedPlanner(planner, None if cache is True else cache)
