"""The oracle planner against the real simulator: libero_goal task 8, put the bowl on the plate."""

import numpy as np
import pytest
from tracepolicy.planners.base import PlanContext

pytestmark = pytest.mark.sim

SUITE, TASK_ID, RES = "libero_goal", 8, 128


@pytest.fixture(scope="module")
def live():
    from tracepolicy.envs.libero import LiberoEnv
    from tracepolicy.planners.oracle import OraclePlanner

    env = LiberoEnv(SUITE, TASK_ID, cameras=("agentview",), resolution=RES, render_profile="fast")
    obs, _ = env.reset(options={"init_state_id": 1})
    planner = OraclePlanner(max_steps=250)
    before = env.get_sim_state()
    trace = planner.plan(obs["images"]["agentview"], obs["instruction"], PlanContext(env=env))
    # Planning happens in a copy: the live episode is untouched.
    np.testing.assert_array_equal(env.get_sim_state(), before)
    yield env, obs, planner, trace
    planner.close()
    env.close()


def test_oracle_trace_runs_from_the_bowl_to_the_plate(live):
    import mujoco

    from tracepolicy.data.labels import point_on_mask, subtree_geoms

    env, obs, planner, trace = live
    assert trace.valid and trace.points.shape == (8, 2) and not trace.meta["fallback"]
    assert trace.meta["stage"]["object"] == "akita_black_bowl_1_main"
    assert trace.meta["rollout_steps"] > 20
    model, data = env.sim.model._model, env.sim.data._data
    cam = env.camera_model("agentview")
    bowl = cam.project(data.subtree_com[model.body("akita_black_bowl_1_main").id]).xy / RES
    np.testing.assert_allclose(trace.points[0], bowl, atol=1e-4)
    # The last point lands on the plate as the live camera sees it.
    seg = env.render_segmentation("agentview")
    plate = np.isin(seg[..., 0], subtree_geoms(model, model.body("plate_1_main").id))
    plate &= seg[..., 1] == int(mujoco.mjtObj.mjOBJ_GEOM)
    ok, dist = point_on_mask(trace.points[-1] * RES, plate, tol_px=2.0)
    assert ok, f"last point {dist:.1f} px from the plate"
    # The path moves: it is not a static trace.
    assert np.linalg.norm(trace.points[-1] - trace.points[0]) * RES > 10


def test_oracle_from_a_flat_state_matches_the_env_context(live):
    env, obs, planner, trace = live
    ctx = PlanContext(suite=SUITE, task_id=TASK_ID, init_state_id=1)
    ctx.sim_state = env.get_sim_state()  # what a harness passes for an env in another process
    again = planner.plan(obs["images"]["agentview"], obs["instruction"], ctx)
    np.testing.assert_allclose(again.points, trace.points, atol=1e-6)  # deterministic per query


def test_oracle_without_env_is_a_counted_error_not_a_crash(live):
    _, obs, planner, _ = live
    trace = planner.safe_plan(obs["images"]["agentview"], obs["instruction"], PlanContext())
    assert not trace.valid and trace.failure == "error" and "oracle needs" in trace.meta["error"]
