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


def test_scene_tasks_are_the_tasks_that_share_one_scene():
    from tracepolicy.envs.libero.suites import scene_tasks

    assert scene_tasks("libero_goal", 8) == tuple(range(10))  # one kitchen, ten goals
    assert scene_tasks("libero_10", 1) == (0, 1)  # both living-room tasks with the basket
    assert scene_tasks("libero_spatial", 3) == (3,)  # same object names, other places
    assert scene_tasks("libero_goal_swap", 9) == (2, 9)  # the swap moves objects per task


def test_the_scene_check_sees_another_task_done():
    # "Put the bowl on the plate" (task 8): the bowl set down on the stove instead does task 1
    # ("put the bowl on the stove") of the same scene, and not task 8.
    import mujoco

    env = LiberoEnv("libero_goal", 8, cameras=("agentview",), resolution=32, render_profile="fast")
    try:
        _, info = env.reset(options={"init_state_id": 0})
        assert info["scene_tasks_done"] == [] and env.scene_tasks_done() == []
        model, data = env.sim.model._model, env.sim.data._data
        joint = env.robosuite_env.objects_dict["akita_black_bowl_1"].joints[0]
        j = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, joint)
        qpos, qvel = model.jnt_qposadr[j], model.jnt_dofadr[j]
        stove = env.sim.data.get_site_xpos("flat_stove_1_cook_region")
        data.qpos[qpos : qpos + 3] = stove + np.array([0.0, 0.0, 0.04])
        data.qvel[qvel : qvel + 6] = 0.0
        mujoco.mj_forward(model, data)
        action = np.zeros(7)
        action[6] = -1.0
        result = env.execute_chunk(np.tile(action, (40, 1)), n_render=0)
        assert result.info["scene_tasks_done"] == [1]
        assert not result.info["is_success"] and result.info["goals_met"] == 0
    finally:
        env.close()
