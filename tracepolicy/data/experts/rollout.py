"""Physics-only expert attempts on `LiberoEnv` (the evaluation protocol): reset, run, record."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .expert import ScriptedExpert


@dataclass
class Episode:
    init_state_id: int | None  # None when the episode started from a sampled layout
    seed: int
    success: bool
    actions: np.ndarray  # (T, 7)
    states: np.ndarray  # (T, S): the state before each action
    stages: list[dict] = field(default_factory=list)
    log: list[str] = field(default_factory=list)
    frames: list[dict] = field(default_factory=list)  # per-step images, only when rendered live

    @property
    def num_steps(self) -> int:
        return len(self.actions)


def attempt(
    env, init_state_id: int | dict, seed: int, max_steps: int | None = None, render: bool = False
) -> Episode:
    """Run the expert once on a `LiberoEnv` from init state `init_state_id`, physics only.

    `init_state_id` may also be the env's reset options, e.g. ``{"layout_seed": s}``.
    The episode ends at the first success (or at the env's episode limit / `max_steps`).
    `render=True` renders every step as it goes (the naive way, kept for benchmarks).
    """
    if isinstance(init_state_id, dict):
        env.reset(options=init_state_id)
    else:
        env.reset(options={"init_state_id": int(init_state_id)})
    spec = env.spec_task
    expert = ScriptedExpert(
        env.robosuite_env, np.random.default_rng(seed), spec.name, spec.language
    )
    limit = env.max_episode_steps if max_steps is None else int(max_steps)
    actions, states, stage_of_step = [], [], []
    success = False
    log = []
    stream = expert.actions()
    frames = []
    for _ in range(limit):
        action = np.clip(next(stream), -1.0, 1.0)
        states.append(env.get_sim_state())
        actions.append(action)
        stage_of_step.append(expert.current_stage)
        if render:
            frames.append(env.render_images())  # the frame the policy sees before acting
        _, _, terminated, truncated, info = env.step_physics(action)
        if info["sim_error"]:
            log.append(info["sim_error"])
        if terminated or truncated:
            success = bool(info["is_success"])
            break
    return Episode(
        env.init_state_id,
        int(seed),
        success,
        np.asarray(actions, dtype=np.float64).reshape(-1, 7),
        np.asarray(states, dtype=np.float64),
        _stage_records(expert, stage_of_step),
        list(expert.ctx.log) + log,
        frames,
    )


def _stage_records(expert: ScriptedExpert, stage_of_step: list[int]) -> list[dict]:
    out = []
    steps = np.asarray(stage_of_step)
    for i, stage in enumerate(expert.stages):
        idx = np.flatnonzero(steps == i)
        if len(idx):
            out.append(stage.record(int(idx[0]), int(idx[-1]) + 1))
    return out
