"""The LIBERO environment layer: suites/tasks, the gymnasium env, camera model, rendering."""

import os

os.environ.setdefault("MUJOCO_GL", "egl")  # headless default; must be set before mujoco loads

from tracepolicy.envs.libero.quiet import import_robosuite_quietly  # noqa: E402

import_robosuite_quietly()  # before anything else imports robosuite

from tracepolicy.envs.libero.camera import CameraModel, Projection, camera_model  # noqa: E402
from tracepolicy.envs.libero.env import (  # noqa: E402
    DEFAULT_CAMERAS,
    SETTLE_ACTION,
    SETTLE_STEPS,
    ChunkResult,
    LiberoEnv,
    fixture_seed,
)
from tracepolicy.envs.libero.render import RENDER_PROFILES, RenderProfile, SceneRenderer  # noqa: E402
from tracepolicy.envs.libero.suites import (  # noqa: E402
    EPISODE_LIMITS,
    SUITES,
    UPSTREAM_EPISODE_LIMIT,
    TaskSpec,
    get_task,
    n_tasks,
    task_names,
)
from tracepolicy.envs.libero.vector import make_env_factory, make_vector_env  # noqa: E402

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
