"""The LIBERO environment layer: suites/tasks, the gymnasium env, camera model, rendering.

The suite constants and task lookups (`suites.py`) import without MuJoCo; the env, camera, render
and vector names load MuJoCo and robosuite on first use (PEP 562 module `__getattr__`), so a
report, a compare table or a config check never pays for the simulator.
"""

import importlib
import os

os.environ.setdefault("MUJOCO_GL", "egl")  # headless default; must be set before mujoco loads

from tracepolicy.envs.libero.suites import (  # noqa: E402
    EPISODE_LIMITS,
    SUITES,
    UPSTREAM_EPISODE_LIMIT,
    TaskSpec,
    get_task,
    n_tasks,
    task_names,
)

# name -> the submodule that defines it (each of these imports MuJoCo)
_LAZY = {
    "CameraModel": "camera",
    "Projection": "camera",
    "camera_model": "camera",
    "DEFAULT_CAMERAS": "env",
    "SETTLE_ACTION": "env",
    "SETTLE_STEPS": "env",
    "ChunkResult": "env",
    "LiberoEnv": "env",
    "fixture_seed": "env",
    "RENDER_PROFILES": "render",
    "RenderProfile": "render",
    "SceneRenderer": "render",
    "make_env_factory": "vector",
    "make_vector_env": "vector",
}


def __getattr__(name: str):
    module = _LAZY.get(name)
    if module is None:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    value = getattr(importlib.import_module(f"{__name__}.{module}"), name)
    globals()[name] = value  # later lookups skip __getattr__
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(_LAZY))


__all__ = [
    "CameraModel",
    "ChunkResult",
    "DEFAULT_CAMERAS",
    "EPISODE_LIMITS",
    "LiberoEnv",
    "Projection",
    "RENDER_PROFILES",
    "RenderProfile",
    "SETTLE_ACTION",
    "SETTLE_STEPS",
    "SUITES",
    "SceneRenderer",
    "TaskSpec",
    "UPSTREAM_EPISODE_LIMIT",
    "camera_model",
    "fixture_seed",
    "get_task",
    "make_env_factory",
    "make_vector_env",
    "n_tasks",
    "task_names",
]
