"""The harness's only contact points with the other layers: one small adapter per dependency.

Everything the evaluation needs from the env layer, the policy/training layer and the planner
layer goes through the functions here, so a change in one of those layers is fixed in one place.
Imports are lazy so `tracepolicy.eval` (statistics, reports, compare) works without a simulator.
"""

from __future__ import annotations

from typing import Any

import numpy as np

# Used only when the env layer is not importable (e.g. compare on a machine without MuJoCo).
_FALLBACK_EPISODE_LIMITS = {
    "libero_spatial": 220,
    "libero_object": 280,
    "libero_goal": 300,
    "libero_10": 520,
    "libero_90": 400,
}
SETTLE_STEPS = 10  # ARCHITECTURE.md "Episode timing": done by LiberoEnv.reset


def episode_limit(suite: str) -> int:
    try:
        from tracepolicy.envs.libero import EPISODE_LIMITS
    except ImportError:
        EPISODE_LIMITS = _FALLBACK_EPISODE_LIMITS
    if suite not in EPISODE_LIMITS:
        raise ValueError(f"unknown suite {suite!r}; expected one of {sorted(EPISODE_LIMITS)}")
    return int(EPISODE_LIMITS[suite])


def task_spec(suite: str, task_id: int):
    """TaskSpec(suite, task_id, name, language, bddl_path, init_states (50, S))."""
    from tracepolicy.envs.libero import get_task

    return get_task(suite, task_id)


def num_tasks(suite: str) -> int:
    from tracepolicy.envs.libero.suites import n_tasks

    return int(n_tasks(suite))


def make_env(suite: str, task_id: int, **env_kwargs):
    """One in-process LiberoEnv (the main process; used for num_envs == 1 and for shadow envs)."""
    from tracepolicy.envs.libero import LiberoEnv

    return LiberoEnv(suite, task_id, **env_kwargs)


def make_vector_env(suite: str, task_id: int, num_envs: int, **env_kwargs):
    """A gymnasium AsyncVectorEnv of LiberoEnvs, each built inside its worker process."""
    from tracepolicy.envs.libero import make_vector_env as _make

    return _make(suite, task_id, num_envs=num_envs, **env_kwargs)


def load_policy(path: str, device: str = "cpu"):
    """A self-describing checkpoint -> a ready policy in eval mode."""
    from tracepolicy.training.checkpoint import load_policy as _load

    return _load(path, device=device).eval()


def build_planner(cfg, cache: bool | str = True, **overrides: Any):
    """A planner from its name (`oracle`, `learned`, ...) or a hydra node with `_target_`, wrapped
    in the planner layer's disk cache unless `cache` is False. None / 'none' -> no planner."""
    if cfg is None or (isinstance(cfg, str) and cfg in ("", "none", "null")):
        return None
    from tracepolicy.planners.registry import make_planner

    return make_planner(cfg, cache=cache if cache else None, **overrides)


def query_step(t: int, requery_every: int | None) -> int:
    """q(t): the step whose query supplies the trace at step t (ARCHITECTURE.md)."""
    try:
        from tracepolicy.planners import TraceSchedule

        return int(TraceSchedule(requery_every=requery_every).query_step(t))
    except ImportError:
        return 0 if not requery_every else (t // requery_every) * requery_every


def planner_needs_env(planner) -> bool:
    """Privileged planners (the oracle) read the simulator through PlanContext.env."""
    inner = planner
    while inner is not None:
        for attr in ("needs_env", "requires_env", "privileged"):
            if getattr(inner, attr, False):
                return True
        if getattr(inner, "name", None) == "oracle":
            return True
        inner = getattr(inner, "inner", None) or getattr(inner, "planner", None)
    return False


def plan_context(env, suite: str, task_id: int, init_state_id: int, step: int, sim_state=None):
    """A PlanContext; `sim_state` (the flattened live state) is what the oracle reads for envs
    that live in worker processes."""
    from tracepolicy.planners import PlanContext

    ctx = PlanContext(env=env, suite=suite, task_id=task_id, init_state_id=init_state_id, step=step)
    if sim_state is not None:
        ctx.sim_state = sim_state  # a field of PlanContext once the planner layer declares it
    return ctx


def plan_request(image: np.ndarray, instruction: str, context):
    from tracepolicy.planners import PlanRequest

    return PlanRequest(image=image, instruction=instruction, context=context)


def failed_trace(kind: str, **meta):
    from tracepolicy.planners import Trace

    return Trace.failed(kind, **meta)


def draw_trace(img: np.ndarray, trace_norm: np.ndarray) -> np.ndarray:
    from tracepolicy.traces import draw_trace as _draw

    return _draw(img, trace_norm)


def resample_arc_length(points: np.ndarray, n_points: int = 8) -> np.ndarray:
    from tracepolicy.traces import resample_arc_length as _resample

    return _resample(points, n_points)


def checkpoint_env(path: str) -> dict[str, Any]:
    """The `env` entry a checkpoint recorded (suite, resolution, render profile, trace schedule)."""
    from tracepolicy.training.checkpoint import read_checkpoint_config

    return dict(read_checkpoint_config(path).get("env") or {})


def checkpoint_step(path: str) -> int | None:
    """The training step a checkpoint path (a run folder, `last`, a step folder) resolves to now."""
    from tracepolicy.training.checkpoint import read_checkpoint_config

    return read_checkpoint_config(path).get("step")
