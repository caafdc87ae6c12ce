"""Parallel LIBERO envs: gymnasium's AsyncVectorEnv with the MuJoCo env built inside each worker.

GL contexts do not survive fork, so workers are spawned and receive a picklable factory, never an
env. One vector env runs one task; worker i cycles through init states i, i + n, i + 2n, ... so the
workers together cover the task's init states without repeats.
"""

from __future__ import annotations

import functools

import gymnasium as gym
from tracepolicy.envs.libero.env import LiberoEnv
from tracepolicy.envs.libero.suites import get_task


def make_env_factory(suite: str, task_id: int, **env_kwargs):
    """A picklable callable that builds a `LiberoEnv` (for spawned workers)."""
    return functools.partial(LiberoEnv, suite, task_id, **env_kwargs)


def make_vector_env(
    suite: str,
    task_id: int,
    num_envs: int = 4,
    init_state_ids=None,
    shared_memory: bool = False,
    **env_kwargs,
) -> gym.vector.AsyncVectorEnv:
    """`num_envs` LiberoEnv workers for one task. `init_state_ids` (default: all of the task's)
    are dealt out round-robin over the workers. Autoreset follows gymnasium's default (next step).

    Observations travel through pipes by default: gymnasium 1.x's shared memory garbles `Text`
    spaces (the instruction came back as '000...'), and pickling two small images per step costs
    little next to rendering them."""
    if num_envs < 1:
        raise ValueError(f"num_envs must be >= 1, got {num_envs}")
    ids = (
        list(range(get_task(suite, task_id).n_init_states))
        if init_state_ids is None
        else list(init_state_ids)
    )
    if len(ids) < num_envs:
        raise ValueError(
            f"need at least one init state per worker: {len(ids)} ids for {num_envs} envs"
        )
    factories = [
        make_env_factory(suite, task_id, init_state_ids=ids[i::num_envs], **env_kwargs)
        for i in range(num_envs)
    ]
    return gym.vector.AsyncVectorEnv(factories, context="spawn", shared_memory=shared_memory)
