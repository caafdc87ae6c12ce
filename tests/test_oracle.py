"""The oracle planner against the real simulator: libero_goal task 8, put the bowl on the plate."""

import json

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
    # What a harness passes for an env that lives in another process.
    ctx = PlanContext(suite=SUITE, task_id=TASK_ID, init_state_id=1, sim_state=env.get_sim_state())
    again = planner.plan(obs["images"]["agentview"], obs["instruction"], ctx)
    np.testing.assert_allclose(again.points, trace.points, atol=1e-6)  # deterministic per query


def test_oracle_without_env_is_a_counted_error_not_a_crash(live):
    _, obs, planner, _ = live
    trace = planner.safe_plan(obs["images"]["agentview"], obs["instruction"], PlanContext())
    assert not trace.valid and trace.failure == "error" and "oracle needs" in trace.meta["error"]


def test_worker_processes_plan_the_same_traces_as_one_process(live):
    from tracepolicy.planners.base import PlanRequest
    from tracepolicy.planners.oracle import OraclePlanner

    env, obs, planner, trace = live
    image, text = obs["images"]["agentview"], obs["instruction"]
    flat = PlanContext(
        suite=SUITE, task_id=TASK_ID, init_state_id=1, sim_state=env.get_sim_state(), step=15
    )
    requests = [
        PlanRequest(image, text, PlanContext(env=env)),  # the live env: sent as its flat state
        PlanRequest(image, text, flat),
        PlanRequest(image, text, None),  # no live state at all
    ]
    pool = OraclePlanner(max_steps=250, workers=2)
    assert pool.identity() == planner.identity()  # same traces, so the same cache entries
    try:
        first, second, broken = pool.plan_batch(requests)
        again = pool.plan_batch(requests[:2])  # the worker processes are kept between batches
    finally:
        pool.close()
    np.testing.assert_allclose(first.points, trace.points, atol=1e-6)
    np.testing.assert_allclose(second.points, planner.plan(image, text, flat).points, atol=1e-6)
    np.testing.assert_allclose(again[1].points, second.points, atol=1e-6)
    assert first.meta["stage"] == trace.meta["stage"]
    assert not broken.valid and broken.failure == "error" and "oracle needs" in broken.meta["error"]


def _expert_demo(env, init_state_id, seed=3, max_steps=300):
    """A real scripted-expert episode in the live env, in the official layout with our stages."""
    from tracepolicy.data.experts import ScriptedExpert
    from tracepolicy.data.hdf5 import DemoData

    env.reset(options={"init_state_id": init_state_id})
    expert = ScriptedExpert(env.robosuite_env, seed, env.spec_task.name, env.instruction)
    stream = expert.actions()
    states, actions, stage_of_step = [], [], []
    for _ in range(max_steps):
        action = np.clip(next(stream), -1, 1)
        states.append(env.get_sim_state())
        actions.append(action)
        stage_of_step.append(expert.current_stage)
        _, _, terminated, _, info = env.step_physics(action)
        if terminated:
            break
    assert info["is_success"], "the expert failed this episode; pick another seed"
    steps = np.asarray(stage_of_step)
    stages = []
    for i, stage in enumerate(expert.stages):
        idx = np.flatnonzero(steps == i)
        if len(idx):
            stages.append(stage.record(int(idx[0]), int(idx[-1]) + 1))
    T = len(states)
    return DemoData(
        actions=np.array(actions),
        states=np.array(states),
        obs={},
        rewards=np.zeros(T),
        dones=np.zeros(T),
        attrs={"init_state_id": init_state_id, "tracepolicy_stages": stages},
    )


def test_labels_of_a_real_expert_demo_pass_the_checks_and_agree_with_the_oracle(live, tmp_path):
    import h5py

    from tracepolicy.data.hdf5 import write_demo_file
    from tracepolicy.data.labels import label_file

    env, _, _, trace = live
    path = write_demo_file(
        tmp_path / f"{env.spec_task.name}_demo.hdf5",
        [_expert_demo(env, init_state_id=1)],
        {
            "tracepolicy_suite": SUITE,
            "tracepolicy_task_id": TASK_ID,
            "tracepolicy_resolution": [RES, RES],
        },
    )
    sidecar, checks = label_file(path, check=True, progress=False, env=env)
    failed = [c for c in checks if c.passed is False]
    assert checks and not failed, failed
    with h5py.File(sidecar, "r") as f:
        label = f["demo_0"]["trace_once"][0]
    # Same scene, same expert, other random waypoints: the same start, nearly the same trace.
    np.testing.assert_allclose(label[0], trace.points[0], atol=1e-4)
    assert np.abs(label - trace.points).max() * RES < 8.0

    # The same demo as an upstream file (no stage metadata): stages come from motion and contact.
    with h5py.File(path, "a") as f:
        del f["data/demo_0"].attrs["tracepolicy_stages"]
    up_sidecar, _ = label_file(path, tmp_path / "upstream.traces.hdf5", progress=False, env=env)
    with h5py.File(up_sidecar, "r") as f:
        stages = json.loads(f["demo_0"].attrs["stages"])
        up_label = f["demo_0"]["trace_once"][0]
    assert stages[0]["object"] == "akita_black_bowl_1_main" and stages[0]["target"] == "plate_1"
    np.testing.assert_allclose(up_label[0], label[0], atol=1e-4)
    assert np.abs(up_label[-1] - label[-1]).max() * RES < 2.0


def test_the_cache_identity_changes_with_the_expert(monkeypatch):
    from tracepolicy.planners import oracle
    from tracepolicy.planners.cache import TraceCache

    image = np.zeros((8, 8, 3), np.uint8)
    ctx = PlanContext(suite=SUITE, task_id=TASK_ID, init_state_id=0, step=0)
    before = oracle.OraclePlanner().identity()
    monkeypatch.setattr(oracle, "GENERATOR_VERSION", "expert-next")
    after = oracle.OraclePlanner().identity()
    assert after["settings"]["expert_version"] == "expert-next"
    assert TraceCache.key(before, image, "x", ctx) != TraceCache.key(after, image, "x", ctx)
