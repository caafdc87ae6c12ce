"""The parallel envs of one task as the harness sees them: per-env reset, per-env chunk execution.

`SerialEnvs` keeps LiberoEnvs in this process (num_envs == 1, and tests); `VectorEnvs` drives the
env layer's gymnasium AsyncVectorEnv. A gymnasium vector env passes one `options` dict and one
`call` argument list to every worker, but each env here needs its own init state and its own
actions, so `VectorEnvs` talks to each worker through the vector env's own pipe protocol
(`reset` / `_call` commands, the same messages `AsyncVectorEnv.reset_async`/`call_async` send).
Workers stay built inside their subprocess (GL contexts do not survive fork).
"""

from __future__ import annotations

import hashlib
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np

# The env names load MuJoCo on first use (the package's lazy __getattr__), i.e. when envs are built.
from tracepolicy.envs import libero

if TYPE_CHECKING:
    from tracepolicy.envs.libero import ChunkResult


class EnvError(RuntimeError):
    """Env workers raised: `errors` maps the env index to its message. Those envs are unusable."""

    def __init__(self, errors: dict[int, str]):
        super().__init__("; ".join(f"env {i}: {m}" for i, m in sorted(errors.items())))
        self.errors = errors


@dataclass
class ChunkOutcome:
    """What one env did during one execute_chunk call."""

    frames: list[dict]  # rendered observations, oldest first (each has "images" and "state")
    steps: int  # policy steps actually run (fewer than asked when the episode ended)
    terminated: bool
    truncated: bool
    info: dict = field(default_factory=dict)

    @property
    def done(self) -> bool:
        return bool(self.terminated or self.truncated or self.info.get("sim_error"))


def chunk_outcome(ret: ChunkResult) -> ChunkOutcome:
    """The harness's view of the env layer's `execute_chunk` answer."""
    return ChunkOutcome(
        list(ret.rendered),
        int(ret.n_steps),
        bool(ret.terminated),
        bool(ret.truncated),
        dict(ret.info),
    )


def state_digest(flat_state: np.ndarray) -> str:
    """A short digest of a flattened sim state (rounded, so it survives float printing noise)."""
    arr = np.round(np.asarray(flat_state, np.float64), 8) + 0.0  # + 0.0 folds -0.0 into 0.0
    return hashlib.sha1(arr.tobytes()).hexdigest()[:16]


class SerialEnvs:
    """LiberoEnvs living in this process, stepped one after another."""

    def __init__(self, envs: Sequence[Any]):
        self.envs = list(envs)
        self.num_envs = len(self.envs)

    @classmethod
    def build(cls, suite: str, task_id: int, num_envs: int, **env_kwargs) -> SerialEnvs:
        return cls([libero.LiberoEnv(suite, task_id, **env_kwargs) for _ in range(num_envs)])

    def reset(self, i: int, init_state_id: int, seed: int) -> tuple[dict, dict]:
        try:
            return self.envs[i].reset(seed=seed, options={"init_state_id": init_state_id})
        except Exception as exc:
            raise EnvError({i: f"{type(exc).__name__}: {exc}"}) from exc

    def execute_chunks(
        self, idx: Sequence[int], actions: Sequence[np.ndarray], n_render: Sequence[int]
    ) -> list[ChunkOutcome]:
        out, errors = [], {}
        for i, a, r in zip(idx, actions, n_render, strict=True):
            try:
                out.append(chunk_outcome(self.envs[i].execute_chunk(a, n_render=r)))
            except Exception as exc:  # noqa: PERF203 - one env's crash must not hide the others'
                errors[i] = f"{type(exc).__name__}: {exc}"
        if errors:
            raise EnvError(errors)
        return out

    def sim_state(self, i: int) -> np.ndarray:
        return np.asarray(self.envs[i].get_sim_state())

    def render_depth(self, i: int, camera: str) -> np.ndarray:
        return np.asarray(self.envs[i].render_depth(camera))

    def planner_env(self, i: int):
        """The env a privileged planner may read (it must not change its state)."""
        return self.envs[i]

    def close(self, terminate: bool = False) -> None:
        for env in self.envs:
            env.close()


class VectorEnvs:
    """The env layer's AsyncVectorEnv, addressed one worker at a time."""

    def __init__(self, vec):
        self.vec = vec
        self.num_envs = vec.num_envs

    @classmethod
    def build(cls, suite: str, task_id: int, num_envs: int, **env_kwargs) -> VectorEnvs:
        return cls(libero.make_vector_env(suite, task_id, num_envs=num_envs, **env_kwargs))

    def _send(self, items: Sequence[tuple[int, str, Any]]) -> list[Any]:
        """Send (worker, command, data) messages, then collect the answers in the same order."""
        pipes = self.vec.parent_pipes
        for i, command, data in items:
            pipes[i].send((command, data))
        answers, failed = [], 0
        for i, _, _ in items:
            try:
                result, ok = pipes[i].recv()
            except (EOFError, ConnectionError) as exc:  # the worker process died outright
                raise EnvError({i: f"worker died: {type(exc).__name__}: {exc}"}) from exc
            answers.append(result)
            failed += not ok
        if failed:
            # A failing gymnasium worker queues (index, type, value, traceback) and exits.
            errors = {}
            for _ in range(failed):
                index, exctype, value, _trace = self.vec.error_queue.get()
                errors[index] = f"{exctype.__name__}: {value}"
            raise EnvError(errors)
        return answers

    def _call(
        self, idx: Sequence[int], name: str, args_per_env: Sequence[tuple], kwargs_per_env=None
    ):
        kwargs_per_env = kwargs_per_env or [{}] * len(idx)
        return self._send(
            [
                (i, "_call", (name, a, k))
                for i, a, k in zip(idx, args_per_env, kwargs_per_env, strict=True)
            ]
        )

    def reset(self, i: int, init_state_id: int, seed: int) -> tuple[dict, dict]:
        ((obs, info),) = self._send(
            [(i, "reset", {"seed": seed, "options": {"init_state_id": init_state_id}})]
        )
        if obs is None:  # the vector env uses shared memory: read the observation from there
            from gymnasium.vector.utils import read_from_shared_memory

            batched = read_from_shared_memory(
                self.vec.single_observation_space, self.vec.shared_memory, self.num_envs
            )
            obs = _index_obs(batched, i)
        return obs, info

    def execute_chunks(
        self, idx: Sequence[int], actions: Sequence[np.ndarray], n_render: Sequence[int]
    ) -> list[ChunkOutcome]:
        rets = self._call(
            idx,
            "execute_chunk",
            [(np.asarray(a),) for a in actions],
            [{"n_render": r} for r in n_render],
        )
        return [chunk_outcome(r) for r in rets]

    def sim_state(self, i: int) -> np.ndarray:
        (state,) = self._call([i], "get_sim_state", [()])
        return np.asarray(state)

    def render_depth(self, i: int, camera: str) -> np.ndarray:
        (depth,) = self._call([i], "render_depth", [(camera,)])
        return np.asarray(depth)

    def planner_env(self, i: int):
        """Worker envs cannot be handed over: privileged planners read `sim_state` instead."""
        return None

    def close(self, terminate: bool = False) -> None:
        self.vec.close(terminate=terminate)


def _index_obs(batched: Any, i: int) -> Any:
    if isinstance(batched, dict):
        return {k: _index_obs(v, i) for k, v in batched.items()}
    if isinstance(batched, tuple | list):
        return batched[i]
    return np.asarray(batched)[i]


def make_envs(suite: str, task_id: int, num_envs: int, **env_kwargs) -> SerialEnvs | VectorEnvs:
    if num_envs <= 1:
        return SerialEnvs.build(suite, task_id, 1, **env_kwargs)
    return VectorEnvs.build(suite, task_id, num_envs, **env_kwargs)
