import numpy as np
import pytest
from tracepolicy.envs.libero import make_vector_env

pytestmark = [pytest.mark.sim, pytest.mark.slow]


def test_async_vector_env_builds_envs_in_spawned_workers():
    venv = make_vector_env(
        "libero_goal", 8, num_envs=2, cameras=("agentview",), resolution=32, render_profile="fast"
    )
    try:
        obs, info = venv.reset(seed=0)
        assert obs["images"]["agentview"].shape == (2, 32, 32, 3)
        assert obs["state"].shape == (2, 8)
        assert list(obs["instruction"]) == ["put the bowl on the plate"] * 2
        assert list(info["init_state_id"]) == [0, 1]  # workers cover disjoint init states
        obs, reward, terminated, truncated, info = venv.step(np.zeros((2, 7)))
        assert list(info["step"]) == [1, 1] and not terminated.any()
        assert list(info["render_profile"]) == ["fast", "fast"]
        _, info = venv.reset()
        assert list(info["init_state_id"]) == [2, 3]
    finally:
        venv.close()


def test_vector_env_needs_an_init_state_per_worker():
    with pytest.raises(ValueError, match="at least one init state per worker"):
        make_vector_env("libero_goal", 8, num_envs=3, init_state_ids=[0, 1])
