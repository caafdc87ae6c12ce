"""Goal progress: each condition of a task's BDDL goal, counted as it comes to hold (real simulator)."""

import numpy as np
import pytest
from tracepolicy.envs.libero import LiberoEnv

from tracepolicy.data.experts import attempt
from tracepolicy.data.generate import GenerateConfig, Job, _job_seed

pytestmark = pytest.mark.sim


def test_goal_progress_counts_each_condition_of_a_two_stage_goal():
    # libero_10 task 4: the white mug onto the left plate AND the yellow-and-white mug onto the right
    # one. Replaying the expert's demo chunk by chunk, the count must go 0 -> 1 -> 2, never back.
    env = LiberoEnv("libero_10", 4, cameras=("agentview",), resolution=32, render_profile="fast")
    try:
        ep = attempt(env, 0, seed=_job_seed(GenerateConfig(suite="libero_10"), Job(4, 0, 0)))
        assert ep.success, ep.log
        env.reset(options={"init_state_id": 0})
        assert env.goal_conditions() == [False, False]
        counts, result = [], None
        for start in range(0, len(ep.actions), 8):
            result = env.execute_chunk(ep.actions[start : start + 8], n_render=0)
            assert result.info["goals_total"] == 2
            counts.append(result.info["goals_met"])
        assert result.terminated and result.info["is_success"]
        assert counts[0] == 0 and counts[-1] == 2 and 1 in counts
        assert np.all(np.diff(counts) >= 0), counts
        assert env.goal_conditions() == [True, True]
    finally:
        env.close()
