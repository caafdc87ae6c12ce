"""Physics-only expert attempts: reset with the project's protocol, run the expert, record the episode."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .expert import ScriptedExpert

SETTLE_STEPS = 10
SETTLE_ACTION = np.array([0, 0, 0, 0, 0, 0, -1.0])


class PhysicsEnv:
    """A LIBERO task without cameras or renderer (~10x faster steps than a rendering env)."""

    def __init__(self, suite: str, task_id: int):
        from libero.libero.envs import OffScreenRenderEnv

        from tracepolicy.envs.libero.suites import get_task

        self.spec = get_task(suite, task_id)
        self._env = OffScreenRenderEnv(
            bddl_file_name=self.spec.bddl_path,
            camera_heights=128,
            camera_widths=128,
            has_renderer=False,
            has_offscreen_renderer=False,
            use_camera_obs=False,
            # The init state overwrites the whole MuJoCo state, so rebuilding the model on every
            # reset (robosuite's default, ~3 s here) buys nothing.
            hard_reset=False,
        )

    @property
    def robosuite_env(self):
        return self._env.env

    def reset(self, init_state_id: int) -> None:
        """robosuite reset, then the fixed init state, then the settle steps (ARCHITECTURE.md)."""
        self._env.reset()
        self._env.set_init_state(self.spec.init_states[init_state_id])
        for _ in range(SETTLE_STEPS):
            self._env.step(SETTLE_ACTION)

    def step(self, action) -> bool:
        """One control step; True once the task's goal holds."""
        _, _, done, _ = self._env.step(np.asarray(action, dtype=np.float64))
        return bool(done)

    def get_sim_state(self) -> np.ndarray:
        return self.robosuite_env.sim.get_state().flatten()

    def is_success(self) -> bool:
        return bool(self.robosuite_env._check_success())

    def close(self) -> None:
        self._env.close()


@dataclass
class Episode:
    init_state_id: int
    seed: int
    success: bool
    actions: np.ndarray  # (T, 7)
    states: np.ndarray  # (T, S): the state before each action
    stages: list[dict] = field(default_factory=list)
    log: list[str] = field(default_factory=list)

    @property
    def num_steps(self) -> int:
        return len(self.actions)


def attempt(env: PhysicsEnv, init_state_id: int, seed: int, max_steps: int) -> Episode:
    """Run the expert once from init state `init_state_id`; the episode ends at the first success."""
    env.reset(init_state_id)
    expert = ScriptedExpert(
        env.robosuite_env, np.random.default_rng(seed), env.spec.name, env.spec.language
    )
    actions, states, stage_of_step = [], [], []
    success = False
    stream = expert.actions()
    for _ in range(max_steps):
        action = np.clip(next(stream), -1.0, 1.0)
        states.append(env.get_sim_state())
        actions.append(action)
        stage_of_step.append(expert.current_stage)
        if env.step(action):
            success = True
            break
    return Episode(
        init_state_id,
        seed,
        success,
        np.asarray(actions, dtype=np.float64).reshape(-1, 7),
        np.asarray(states, dtype=np.float64),
        _stage_records(expert, stage_of_step),
        list(expert.ctx.log),
    )


def _stage_records(expert: ScriptedExpert, stage_of_step: list[int]) -> list[dict]:
    out = []
    steps = np.asarray(stage_of_step)
    for i, stage in enumerate(expert.stages):
        idx = np.flatnonzero(steps == i)
        if len(idx):
            out.append(stage.record(int(idx[0]), int(idx[-1]) + 1))
    return out
