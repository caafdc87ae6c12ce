"""Scripted experts on the real LIBERO simulator: planning from BDDL goals, and rollouts that succeed."""

import numpy as np
import pytest
from tracepolicy.envs.libero import LiberoEnv

from tracepolicy.data.experts import STAGE_KINDS, UnsupportedGoalError, attempt, plan_task

pytestmark = pytest.mark.sim

_ENVS = {}


def _env(task_id: int) -> LiberoEnv:
    """One physics env per task for the whole module (building one takes seconds)."""
    if task_id not in _ENVS:
        _ENVS[task_id] = LiberoEnv(
            "libero_goal", task_id, cameras=("agentview",), resolution=32, render_profile="fast"
        )
    return _ENVS[task_id]


@pytest.fixture(scope="module", autouse=True)
def _close_envs():
    yield
    for env in _ENVS.values():
        env.close()
    _ENVS.clear()


def test_plan_open_drawer_then_place_inside():
    env = _env(3)  # "open the top drawer and put the bowl inside": goal is only In(bowl, drawer)
    env.reset(options={"init_state_id": 0})
    stages = plan_task(env.robosuite_env, env.spec_task.name)
    assert [s.kind for s in stages] == ["open", "pick_place"]
    assert stages[0].object == "wooden_cabinet_1_cabinet_top"  # the drawer body that moves
    assert stages[0].joint == "wooden_cabinet_1_top_level"
    assert stages[1].object == "akita_black_bowl_1_main"
    assert stages[1].target == "wooden_cabinet_1_top_region"
    assert all(s.kind in STAGE_KINDS for s in stages)


def test_plan_knob_and_push():
    env = _env(7)
    env.reset(options={"init_state_id": 0})
    (stage,) = plan_task(env.robosuite_env, env.spec_task.name)
    assert (stage.kind, stage.object, stage.joint) == (
        "turn_on",
        "flat_stove_1_button",
        "flat_stove_1_button",
    )

    env = _env(5)  # "push the plate ...": On(plate, region) done by pushing, not carrying
    env.reset(options={"init_state_id": 0})
    (push,) = plan_task(env.robosuite_env, env.spec_task.name)
    assert (push.kind, push.object, push.target) == (
        "push",
        "plate_1_main",
        "main_table_stove_front_region",
    )
    # The same goal with another instruction is a pick-and-place.
    (place,) = plan_task(env.robosuite_env, "carry", language="put the plate in front of the stove")
    assert place.kind == "pick_place"


def test_unsupported_goal_names_task_and_predicate():
    env = _env(8)
    env.reset(options={"init_state_id": 0})
    problem = env.robosuite_env.parsed_problem
    saved = problem["goal_state"]
    problem["goal_state"] = [["stack", "akita_black_bowl_1", "plate_1"]]
    try:
        with pytest.raises(UnsupportedGoalError, match=r"put_the_bowl_on_the_plate.*stack"):
            plan_task(env.robosuite_env, env.spec_task.name)
        problem["goal_state"] = [["on", "no_such_bowl_1", "plate_1"]]
        with pytest.raises(UnsupportedGoalError, match="no_such_bowl_1"):
            plan_task(env.robosuite_env, env.spec_task.name)
    finally:
        problem["goal_state"] = saved


# libero_goal tasks whose experts reach the goal, and two init states each; the rate over all 50 init
# states is measured by `python -m tracepolicy.data generate ... coverage_only=true` (README). Task 5
# (the plate towed by its rim round the cream cheese) succeeds on 40 of 50 and is seed-sensitive.
WORKING = dict.fromkeys([0, 1, 2, 3, 4, 6, 7, 8, 9], (0, 1)) | {5: (5, 10)}


@pytest.mark.slow
@pytest.mark.parametrize("task_id", sorted(WORKING))
def test_expert_succeeds(task_id):
    env = _env(task_id)
    results = [attempt(env, k, seed=k) for k in WORKING[task_id]]
    assert [ep.success for ep in results] == [True, True], [ep.log for ep in results]
    for ep in results:
        assert ep.num_steps < env.max_episode_steps
        assert np.all(np.abs(ep.actions) <= 1.0)
        assert set(np.unique(ep.actions[:, 6])) <= {-1.0, 1.0}  # gripper fully open or closed
        assert ep.states.shape == (ep.num_steps, env.get_sim_state().shape[0])
        # Stages tile the episode in order and name the moved body.
        assert ep.stages[0]["start"] == 0 and ep.stages[-1]["end"] == ep.num_steps
        for a, b in zip(ep.stages, ep.stages[1:], strict=False):
            assert a["end"] == b["start"]


@pytest.mark.slow
@pytest.mark.parametrize("task_id", [0, 7])
def test_expert_succeeds_on_libero_spatial(task_id):
    # The same skills on another suite's scene, planned from its BDDL goal with no per-task code.
    # Task 7 (the bowl on the stove, set down on the plate) needs the placement to hold the bowl
    # over the plate's origin while lowering: the carry's momentum used to move it ~3 cm off,
    # outside LIBERO's 3 cm On tolerance.
    env = LiberoEnv(
        "libero_spatial", task_id, cameras=("agentview",), resolution=32, render_profile="fast"
    )
    try:
        ep = attempt(env, 0, seed=0)
    finally:
        env.close()
    assert ep.success, ep.log
    assert [s["kind"] for s in ep.stages] == ["pick_place"]


def test_demos_differ_across_seeds():
    env = _env(8)
    a = attempt(env, 0, seed=1)
    b = attempt(env, 0, seed=2)
    assert a.success and b.success
    n = min(a.num_steps, b.num_steps)
    assert not np.allclose(a.actions[:n], b.actions[:n])


def test_push_route_goes_round_an_obstacle():
    """The planner routes a disc round a box between it and the goal, ending inside the region."""
    from tracepolicy.data.experts import push

    start, radius = np.array([0.0, 0.0]), 0.05
    goal_lo, goal_hi = np.array([-0.03, 0.27]), np.array([0.03, 0.33])
    wall = (np.array([-0.08, 0.12]), np.array([0.08, 0.16]))  # right across the straight line
    route = push.plan_route(start, goal_lo, goal_hi, [wall], radius)
    assert np.allclose(route[0], start)
    assert np.all(route[-1] >= goal_lo) and np.all(route[-1] <= goal_hi)
    samples = np.concatenate(
        [np.linspace(a, b, 20) for a, b in zip(route, route[1:], strict=False)]
    )
    assert push.clearance(samples, [wall], radius).min() > 0.0
    # Nothing in the way: one straight segment.
    assert len(push.plan_route(start, goal_lo, goal_hi, [], radius)) == 2


def test_push_route_keeps_within_the_arms_reach():
    """Round an obstacle, the shorter way is out of reach (the arm crawls at full stretch): the
    route must take the longer way on the robot's side and never leave the reach."""
    from tracepolicy.data.experts import push

    start, radius = np.array([0.0, 0.0]), 0.05
    goal_lo, goal_hi = np.array([-0.03, 0.27]), np.array([0.03, 0.33])
    wall = (np.array([-0.12, 0.12]), np.array([0.06, 0.16]))  # the way round is shorter at +x
    free_route = push.plan_route(start, goal_lo, goal_hi, [wall], radius)
    assert max(p[0] for p in free_route) > 0.06  # unconstrained, it goes round the +x end
    base, limit = np.array([-1.0, 0.15]), 1.02
    route = push.plan_route(start, goal_lo, goal_hi, [wall], radius, reach=(base, limit))
    samples = np.concatenate(
        [np.linspace(a, b, 20) for a, b in zip(route, route[1:], strict=False)]
    )
    assert np.linalg.norm(samples - base, axis=1).max() <= limit + push.CELL
    assert np.all(route[-1] >= goal_lo) and np.all(route[-1] <= goal_hi)
    assert push.clearance(samples, [wall], radius).min() > 0.0
