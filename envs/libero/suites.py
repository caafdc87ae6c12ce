"""LIBERO suites, tasks and their fixed init states, looked up by (suite, task id)."""

from __future__ import annotations

import functools
import os
from dataclasses import dataclass, field

import numpy as np

SUITES = ("libero_spatial", "libero_object", "libero_goal", "libero_10", "libero_90")

# Policy steps per episode used by OpenVLA/openpi; upstream LIBERO's own evaluation uses 600.
EPISODE_LIMITS = {
    "libero_spatial": 220,
    "libero_object": 280,
    "libero_goal": 300,
    "libero_10": 520,
    "libero_90": 400,
}
UPSTREAM_EPISODE_LIMIT = 600


@dataclass(frozen=True)
class TaskSpec:
    suite: str
    task_id: int
    name: str
    language: str
    bddl_path: str
    init_states: np.ndarray = field(repr=False)  # (50, S) flattened MuJoCo states

    @property
    def n_init_states(self) -> int:
        return len(self.init_states)


@functools.cache
def _benchmark(suite: str):
    if suite not in SUITES:
        raise ValueError(f"unknown LIBERO suite {suite!r}; expected one of {', '.join(SUITES)}")
    from libero.libero import benchmark

    return benchmark.get_benchmark_dict()[suite]()


def n_tasks(suite: str) -> int:
    return _benchmark(suite).n_tasks


def task_names(suite: str) -> list[str]:
    bench = _benchmark(suite)
    return [bench.get_task(i).name for i in range(bench.n_tasks)]


def get_task(suite: str, task_id: int) -> TaskSpec:
    """The task `task_id` of `suite` with its BDDL file and its fixed init states."""
    # Checked before the cache: 1.0 == 1 hashes alike, so a cached lookup would accept a float id.
    bench = _benchmark(suite)
    if not isinstance(task_id, int | np.integer) or not 0 <= task_id < bench.n_tasks:
        raise ValueError(
            f"unknown task id {task_id!r} for suite {suite!r}; expected an int in [0, {bench.n_tasks})"
        )
    return _load_task(suite, int(task_id))


@functools.cache
def _load_task(suite: str, task_id: int) -> TaskSpec:
    from libero.libero import get_libero_path

    bench = _benchmark(suite)
    task = bench.get_task(task_id)
    bddl_path = os.path.join(get_libero_path("bddl_files"), task.problem_folder, task.bddl_file)
    if not os.path.exists(bddl_path):
        raise FileNotFoundError(f"BDDL file of {suite} task {task_id} is missing: {bddl_path}")
    init_states = np.asarray(bench.get_task_init_states(task_id), dtype=np.float64)
    init_states.setflags(write=False)
    return TaskSpec(suite, task_id, task.name, task.language, bddl_path, init_states)
