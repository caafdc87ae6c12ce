"""The LIBERO environment layer: suites/tasks, the gymnasium env, camera model, rendering.

The suite constants and task lookups (`suites.py`) import without MuJoCo; the env, camera, render
and vector names load MuJoCo and robosuite on first use (PEP 562 module `__getattr__`), so a
report, a compare table or a config check never pays for the simulator.
"""

import os

from tracepolicy.lazy import lazy_attributes

os.environ.setdefault("MUJOCO_GL", "egl")  # headless default; must be set before mujoco loads

from tracepolicy.envs.libero.suites import (  # noqa: E402
    EPISODE_LIMITS,
    SUITES,
    UPSTREAM_EPISODE_LIMIT,
    TaskSpec,
    available_suites,
    base_suite,
    check_suite_name,
    counterpart_tasks,
    episode_limit,
    get_task,
    n_tasks,
    position_shift,
    task_names,
)

# submodule -> the names it defines (each of these submodules imports MuJoCo)
_LAZY = {
    "camera": ("CameraModel", "Projection", "camera_model"),
    "env": (
        "DEFAULT_CAMERAS",
        "SETTLE_ACTION",
        "SETTLE_STEPS",
        "ChunkResult",
        "LiberoEnv",
        "fixture_seed",
    ),
    "render": ("RENDER_PROFILES", "RenderProfile", "SceneRenderer"),
    "vector": ("make_env_factory", "make_vector_env"),
}


__getattr__, __dir__ = lazy_attributes(__name__, _LAZY)

__all__ = [  # suites.py's names, then the lazy ones
    "EPISODE_LIMITS",
    "SUITES",
    "UPSTREAM_EPISODE_LIMIT",
    "TaskSpec",
    "available_suites",
    "base_suite",
    "check_suite_name",
    "counterpart_tasks",
    "episode_limit",
    "get_task",
    "n_tasks",
    "position_shift",
    "task_names",
    *(name for names in _LAZY.values() for name in names),
]
