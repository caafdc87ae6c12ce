"""The fixed camera of a task's scene as a (3, 4) normalised projection matrix, measured once and cached.

LIBERO's `agentview` camera is mounted in the scene, not on the robot, so one matrix per task maps any
world point (the end effector in the policy's state, say) to normalised upright image xy. Measuring it
builds the task's env (seconds); the answer is cached in `$TRACEPOLICY_CACHE/scene_cameras.json` so
training and evaluation pay for it once per task.
"""

from __future__ import annotations

import json

import numpy as np

from tracepolicy.io import atomic_write
from tracepolicy.paths import cache_dir

CACHE_NAME = "scene_cameras.json"


def _cache_path():
    return cache_dir() / CACHE_NAME


def _read_cache() -> dict:
    path = _cache_path()
    if not path.is_file():
        return {}
    try:
        data = json.loads(path.read_text())
    except json.JSONDecodeError:
        return {}  # a damaged cache is only a cache: measure again and rewrite it
    return data if isinstance(data, dict) else {}


def _write_cache(data: dict) -> None:
    atomic_write(_cache_path(), json.dumps(data, indent=1))


def measure_scene_projection(suite: str, task_id: int, camera: str = "agentview") -> np.ndarray:
    """Build the task's env and read the camera's normalised projection (no caching)."""
    from tracepolicy.envs.libero import LiberoEnv

    env = LiberoEnv(suite, task_id, cameras=(camera,), resolution=64, render_profile="fast")
    try:
        env.reset(options={"init_state_id": 0})
        return env.camera_model(camera).normalized_projection_matrix
    finally:
        env.close()


def scene_projection(suite: str, task_id: int, camera: str = "agentview") -> np.ndarray:
    """(3, 4) float64: normalised upright xy ~ P @ [X, Y, Z, 1] for `camera` of the task's scene."""
    key = f"{suite}/{int(task_id)}/{camera}"
    cached = _read_cache()
    if key in cached:
        matrix = np.asarray(cached[key], dtype=np.float64)
        if matrix.shape == (3, 4) and np.isfinite(matrix).all():
            return matrix
    matrix = measure_scene_projection(suite, task_id, camera)
    cached = _read_cache()  # another process may have added tasks meanwhile
    cached[key] = matrix.tolist()
    _write_cache(cached)
    return matrix
