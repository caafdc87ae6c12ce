"""Scripted experts on the real LIBERO simulator: planning from BDDL goals, and rollouts that succeed."""

from contextlib import contextmanager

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


@contextmanager
def _opened(suite: str, task_id: int):
    """A physics env for one test of another suite, closed afterwards."""
    env = LiberoEnv(suite, task_id, cameras=("agentview",), resolution=32, render_profile="fast")
    try:
        yield env
    finally:
        env.close()


def _expert_at(env: LiberoEnv, init_state: int):
    """The scripted expert for `env` reset to `init_state` (its rng seeded with the init state)."""
    from tracepolicy.data.experts.expert import ScriptedExpert

    env.reset(options={"init_state_id": init_state})
    spec = env.spec_task
    return ScriptedExpert(env.robosuite_env, init_state, spec.name, spec.language)


def _coverage_seed(suite: str, task_id: int, init_state: int) -> int:
    """The seed the coverage run gives its first attempt at this init state."""
    from tracepolicy.data.generate import GenerateConfig, Job, _job_seed

    return _job_seed(GenerateConfig(suite=suite), Job(task_id, init_state, 0))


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
# states is measured by `python -m tracepolicy.data generate ... coverage_only=true` (docs/EXPERTS.md). Task 5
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
    with _opened("libero_spatial", task_id) as env:
        ep = attempt(env, 0, seed=0)
    assert ep.success, ep.log
    assert [s["kind"] for s in ep.stages] == ["pick_place"]


@pytest.mark.slow
def test_far_bowl_is_taken_by_a_rim_side_within_reach():
    # libero_spatial task 6: the bowl next to the cookie box stands ~0.8 m from the robot's base.
    # Taken by its default (+y) rim side there, the arm comes down at full stretch, the elbow at
    # its joint limit, and the carry crawls out of the 220 steps (init state 3 timed out).
    from tracepolicy.data.experts import expert as expert_module

    with _opened("libero_spatial", 6) as env:
        ex = _expert_at(env, 3)
        scene, stage = ex.scene, ex.stages[0]
        bowl = scene.world_box(stage.object).center[:2]
        base = scene.robot_base_pos[:2]
        assert np.linalg.norm(bowl - base) > expert_module.PICK_REACH  # the case this is about
        g, obstacles = ex.choose_grasp(stage)
        assert np.linalg.norm(g.pos[:2] - base) <= expert_module.PICK_REACH + 1e-6
        assert ex._descent_penetration(g, obstacles) <= expert_module.GRASP_TOLERANCE
        ep = attempt(env, 3, seed=3)
    assert ep.success, ep.log


@pytest.mark.slow
def test_bowl_under_an_open_drawer_is_pinched_square_to_its_wall(monkeypatch):
    # libero_goal task 3, init state 28: the bowl stands partly under the top drawer just opened,
    # so the default rim grasp's descent meets the drawer. The clear grasp then chosen turned the
    # fingers 46 degrees off the rim's normal: they pinched the wall aslant and the bowl turned
    # out of them on the lift. Finger turns now count three times the other changes, and the
    # grasp chosen turns them 34 degrees, the hand leaning 17 degrees about them instead.
    from tracepolicy.data.experts import expert as expert_module
    from tracepolicy.data.experts.affordances import object_grasp
    from tracepolicy.data.experts.stages import pick_place

    def finger_turn(g) -> float:
        radial = (g.pos[:2] - g.centre) / np.linalg.norm(g.pos[:2] - g.centre)
        return float(np.arccos(min(1.0, abs(g.finger_dir @ radial))))

    with _opened("libero_goal", 3) as env:
        ex = _expert_at(env, 28)
        stream = ex.actions()
        while ex.current_stage < 1:  # open the drawer first
            env.step_physics(next(stream))
        stage = ex.stages[1]
        obstacles = ex.scene.obstacle_boxes(ex._scene_bodies(), exclude=[stage.object])
        g = object_grasp(ex.scene, stage.object, ex._category(stage.bddl_object), ex.rng)
        assert ex._descent_penetration(g, obstacles) > 0.02  # the case this is about
        place = ex._resting_place(stage)
        square = ex._clear_grasp(g, obstacles, place)
        monkeypatch.setattr(pick_place, "FINGER_TURN_COST", 1.0)
        aslant = ex._clear_grasp(g, obstacles, place)
        assert finger_turn(aslant) > np.radians(40)
        assert finger_turn(square) < finger_turn(aslant) - np.radians(8)
        assert ex._descent_penetration(square, obstacles) <= expert_module.GRASP_TOLERANCE
        monkeypatch.undo()
        ep = attempt(env, 28, seed=_coverage_seed("libero_goal", 3, 28))
    assert ep.success, ep.log


@pytest.mark.slow
def test_bowl_put_in_a_drawer_is_held_where_the_hand_clears_the_cabinet():
    # libero_10 task 3: the bowl goes into the open bottom drawer, then the drawer is pushed shut.
    # Held by its default (+y) rim side, the hand's length runs into the cabinet's front over
    # the drawer, the bowl is left hanging on the drawer's wall, and the drawer cannot close.
    from tracepolicy.data.experts import expert as expert_module
    from tracepolicy.data.experts.affordances import object_grasp

    with _opened("libero_10", 3) as env:
        ex = _expert_at(env, 0)
        stage = ex.stages[0]
        assert [s.kind for s in ex.stages] == ["pick_place", "close"]
        place = ex._resting_place(stage)
        obstacles = ex.scene.obstacle_boxes(ex._scene_bodies(), exclude=[stage.object])
        default = object_grasp(ex.scene, stage.object, ex._category(stage.bddl_object), ex.rng)
        assert ex._placing_penetration(default, place) > 0.05  # the case this is about
        g, _ = ex.choose_grasp(stage)
        assert ex._placing_penetration(g, place) <= expert_module.GRASP_TOLERANCE
        assert ex._descent_penetration(g, obstacles) <= expert_module.GRASP_TOLERANCE
        # The attempt the coverage run makes on init state 3 (0 of init states 0-4 before, 2 now).
        seed = _coverage_seed("libero_10", 3, 3)
        ep = attempt(env, 3, seed=seed)
    assert ep.success, ep.log
    assert [s["kind"] for s in ep.stages] == ["pick_place", "close"]


@pytest.mark.slow
def test_tall_bottle_is_taken_where_the_palm_clears_its_top():
    # libero_object task 4: the ketchup stands 14.6 cm tall, and the fingers reach ~3 cm past the
    # palm. Taken 5.5 cm up (the old rule), the palm came down on the cap and tipped the bottle
    # over: init state 0 failed all three grasps.
    from tracepolicy.data.experts.affordances import PALM_CLEARANCE

    with _opened("libero_object", 4) as env:
        ex = _expert_at(env, 0)
        scene, stage = ex.scene, ex.stages[0]
        box = scene.world_box(stage.object)
        assert box.hi[2] - box.lo[2] > 0.13  # the case this is about
        assert 0.02 < scene.palm_depth() < 0.05  # the Panda's fingers, measured off its geometry
        for _ in range(5):  # every draw of the randomised grasp
            g, _ = ex.choose_grasp(stage)
            assert g.kind == "body"
            assert g.pos[2] >= box.hi[2] - scene.palm_depth() - PALM_CLEARANCE - 1e-9
        seed = _coverage_seed("libero_object", 4, 0)
        ep = attempt(env, 0, seed=seed)
    assert ep.success, ep.log
    assert not any("failed" in line for line in ep.log), ep.log  # the first grasp holds


@pytest.mark.slow
def test_mugs_are_taken_by_the_rim():
    # libero_10 task 4: two mugs onto two plates. A mug is ~9.5 cm across, wider than the open hand,
    # so a grasp across its body closed on the wall's edge and let go (0 of init states 0-4). Hollow,
    # it is taken like a bowl: the fingers straddle its wall.

    with _opened("libero_10", 4) as env:
        ex = _expert_at(env, 0)
        assert [s.kind for s in ex.stages] == ["pick_place", "pick_place"]
        for stage in ex.stages:
            assert "mug" in stage.object
            g, _ = ex.choose_grasp(stage)
            assert g.kind == "rim"
        seed = _coverage_seed("libero_10", 4, 0)
        ep = attempt(env, 0, seed=seed)
    assert ep.success, ep.log


@pytest.mark.slow
def test_hand_leaving_a_basket_crosses_above_its_rim():
    # libero_10 task 7: the soup, then the cream cheese, into the basket. Let go of the soup, the
    # hand went for the cheese at the grasp's approach height, below the basket's rim, and dragged
    # the basket 20 cm along; the cheese was then set down where the basket had been.

    with _opened("libero_10", 7) as env:
        seed = _coverage_seed("libero_10", 7, 0)
        ep = attempt(env, 0, seed=seed)
    assert ep.success, ep.log
    assert [s["kind"] for s in ep.stages] == ["pick_place", "pick_place"]
    assert any(line.startswith("crossing at") for line in ep.log), ep.log  # the case this is about


@pytest.mark.slow
def test_expert_plans_once_things_thrown_up_at_reset_have_landed():
    # libero_10 task 1, init state 0: the milk starts 2.7 cm into the table, and after the settle
    # steps it, the ketchup and the orange juice are in the air. Planned at once, the first grasp
    # of the cream cheese ignored the milk (still in the air); the hand then knocked it over onto
    # the box.
    from tracepolicy.data.experts.expert import REST_SPEED
    from tracepolicy.data.experts.scene import Scene

    with _opened("libero_10", 1) as env:
        env.reset(options={"init_state_id": 0})
        assert Scene(env.robosuite_env).max_free_body_speed() > 1.0  # the case this is about
        ex = _expert_at(env, 0)
        stream, waited = ex.actions(), 0
        while ex.scene.max_free_body_speed() >= REST_SPEED:
            action = next(stream)
            assert np.abs(action[:3]).max() < 0.05  # it holds still meanwhile
            env.step_physics(action)
            waited += 1
        assert waited > 3
        seed = _coverage_seed("libero_10", 1, 0)
        ep = attempt(env, 0, seed=seed)
    assert ep.success, ep.log


@pytest.mark.slow
def test_bowl_leaning_on_its_edge_is_drawn_clear_and_falls_level():
    # libero_spatial task 5 ("the black bowl on the ramekin"): at reset the bowl slides off the
    # ramekin and rests on its edge, leaning on it at ~50 degrees. The rim grasp's height used to
    # come from the bowl's world box, whose top is the high side: on the wall a quarter turn round,
    # that put the fingers 2 cm above the rim, closing on nothing.
    from tracepolicy.data.experts.affordances import TILTED_DISH, object_grasp
    from tracepolicy.data.experts.expert import REST_SPEED

    with _opened("libero_spatial", 5) as env:
        ex = _expert_at(env, 0)
        stream = ex.actions()
        while ex.scene.max_free_body_speed() >= REST_SPEED:
            env.step_physics(next(stream))
        stage = ex.stages[0]
        category = ex._category(stage.bddl_object)
        assert ex._dish_tilt(stage.object, category) > np.radians(40)  # the case this is about
        g = object_grasp(ex.scene, stage.object, category, ex.rng)
        rim_z = g.pos[2] + g.rim.drop
        assert ex.scene.world_box(stage.object).hi[2] - g.rim.drop > rim_z + 0.01  # the old height
        # A quarter turn from the lean, where the wall stands upright: the fingers close across it.
        lean = ex.scene.body_mat(stage.object)[:2, 2]
        assert abs(g.finger_dir @ lean) / np.linalg.norm(lean) < np.sin(0.2) + 1e-6
        assert ex._dish_tilt(stage.object, category) > TILTED_DISH
        ep = attempt(env, 0, seed=_coverage_seed("libero_spatial", 5, 0))
    assert ep.success, ep.log
    assert any(line.startswith("drew the leaning") for line in ep.log), ep.log


@pytest.mark.slow
def test_two_things_put_into_one_region_go_side_by_side():
    # libero_10 task 8: both moka pots onto the stove's cook region (15 cm square; a pot is 8 x 15
    # cm). Both used to be aimed at its centre: the second came down on the first and shoved it
    # off the stove (init states 1 and 2 failed).
    from tracepolicy.data.experts.expert import PLACE_GAP

    with _opened("libero_10", 8) as env:
        ex = _expert_at(env, 2)
        first, second = [s for s in ex.stages if s.kind == "pick_place"]
        assert first.target == second.target  # the case this is about
        feet = []
        for stage in (first, second):
            box, origin = ex.scene.world_box(stage.object), ex.scene.body_pos(stage.object)[:2]
            xy = ex._place(stage).xy
            feet.append((xy + box.lo[:2] - origin, xy + box.hi[:2] - origin))
        (lo1, hi1), (lo2, hi2) = feet
        gap = np.maximum(lo2 - hi1, lo1 - hi2).max()  # > 0: apart along some axis
        assert gap >= PLACE_GAP - 1e-6
        seed = _coverage_seed("libero_10", 8, 2)
        ep = attempt(env, 2, seed=seed)
    assert ep.success, ep.log


def test_a_stage_whose_goal_already_holds_is_skipped():
    # libero_10 task 8 starts with the stove already on; turning it anyway swept the hand through
    # the pots just set down on it.
    with _opened("libero_10", 8) as env:
        ex = _expert_at(env, 0)
        (turn,) = [s for s in ex.stages if s.kind == "turn_on"]
        assert ex._predicate_holds(turn)
        ex.stages = [turn]
        stream = ex.actions()
        for _ in range(5):
            action = next(stream)
            assert np.abs(action[:3]).max() < 0.05  # holds still: nothing left to do
            env.step_physics(action)
    assert any("already holds" in line for line in ex.ctx.log), ex.ctx.log


def test_drawer_is_pushed_shut_beside_what_rides_in_it():
    # libero_10 task 3, init state 7: pushed at its handle, the 20 cm hand came down onto the bowl
    # just put into the drawer, and pushing from beside it at full stretch left the drawer 6 mm
    # open (LIBERO's Close for this cabinet needs q >= 0).
    with _opened("libero_10", 3) as env:
        ep = attempt(env, 7, seed=_coverage_seed("libero_10", 3, 7))
        assert ep.success, ep.log
        assert any("off its handle" in line for line in ep.log), ep.log
        assert [s["kind"] for s in ep.stages] == ["pick_place", "close"]


def test_drawer_is_pushed_shut_clear_of_the_handle_above(monkeypatch):
    # libero_10 task 3, init state 27: the bottom drawer's handle looked clear to push at, but as
    # the drawer shut, the hand's lower edge met the middle drawer's handle, 3 cm proud of the
    # front, and the drawer stopped 4 mm short. The check now keeps a 1 cm margin to the cabinet.
    from tracepolicy.data.experts import expert as expert_module
    from tracepolicy.data.experts.stages import articulation

    with _opened("libero_10", 3) as env:
        ex = _expert_at(env, 27)
        stream = ex.actions()
        while ex.current_stage < 1:  # the bowl into the drawer first
            env.step_physics(next(stream))
        stage = ex.stages[1]
        pull, _ = ex._open_direction(stage)
        handle = expert_module.handle_grasp(ex.scene, stage.object, pull).pos
        mat = expert_module.skills.pitched_orientation(
            -pull,
            expert_module.CLOSE_PITCH,
            expert_module.skills.yaw_for_fingers(np.array([-pull[1], pull[0]])),
        )
        monkeypatch.setattr(articulation, "SHUT_MARGIN", 0.0)
        assert np.allclose(
            ex._push_spot(stage, handle, pull, mat), handle
        )  # the case this is about
        monkeypatch.undo()
        assert not np.allclose(ex._push_spot(stage, handle, pull, mat), handle)
        ep = attempt(env, 27, seed=_coverage_seed("libero_10", 3, 27))
    assert ep.success, ep.log
    assert any("off its handle" in line for line in ep.log), ep.log


def test_hinged_door_is_pushed_round_until_shut():
    # libero_90 task 33, "close the microwave": the door turns on a vertical hinge (not a slide
    # joint like a drawer's) and starts ~86 degrees open, its face towards the robot.
    from tracepolicy.data.experts.affordances import door_push

    with _opened("libero_90", 33) as env:
        ex = _expert_at(env, 0)
        (close,) = ex.stages
        scene = ex.scene
        hinge = scene.joint_anchor_world(close.joint)
        q0 = scene.joint_qpos(close.joint)
        assert close.kind == "close" and q0 < -1.3  # open, by LIBERO's own ranges
        p = door_push(scene, close.object, hinge, 1.0, 0.15)
        # Shut, the door spans the opening along +x from its hinge; open, it is turned by q0 (it
        # shuts turning counter-clockwise), so its face is pushed from the robot's side, towards
        # +x. Only the panel counts as the face, not the handle sticking out of it.
        c, s_ = np.cos(q0), np.sin(q0)
        assert np.allclose(p.radial, [c, s_], atol=0.01) and np.allclose(
            p.along, [-s_, c], atol=0.01
        )
        out = np.array([*-p.along, 0.0])
        face = (p.point - hinge) @ out
        corners = scene.geom_corners(scene.collision_geoms(close.object, subtree=False))
        handle = ((corners - hinge) @ out).max()  # the handle sticks out furthest
        assert 0.01 < face < handle - 0.01, (face, handle)
        assert np.isclose((p.point - hinge)[:2] @ p.radial, 0.15, atol=1e-6)
        ep = attempt(env, 0, seed=_coverage_seed("libero_90", 33, 0))
        assert ep.success, ep.log
        assert scene.joint_qpos(close.joint) > -0.005


def test_mug_goes_into_the_microwave_by_its_handle_and_the_door_is_shut():
    # libero_10 task 9. The heating region lies under the microwave's roof: set down from above,
    # the mug landed on the roof. The cavity is 14.4 cm high and the mug 10.3 cm tall, so a hand
    # over its rim cannot follow it in; held by the handle, the hand stays in front of the opening.
    from tracepolicy.data.experts.cavity import find_cavity

    with _opened("libero_10", 9) as env:
        ex = _expert_at(env, 0)
        put, close = ex.stages
        assert (put.kind, close.kind) == ("pick_place", "close")
        cav = ex._cavity(put)
        assert cav is not None and np.allclose(cav.out, [0, -1])  # open towards the robot's side
        assert cav.floor < ex.scene.site_pos(put.target)[2] < cav.ceiling
        g, _ = ex.choose_grasp(put)
        assert g.kind == "handle"
        holder = ex.scene.site_body(put.target)
        # Above the roof there is no cavity (a region must be roofed, floored and open on one side).
        assert find_cavity(ex.scene, ex.scene.site_pos(put.target) + [0, 0, 0.2], holder) is None
        ep = attempt(env, 0, seed=_coverage_seed("libero_10", 9, 0))
        assert ep.success, ep.log
        assert any("into microwave_1_heating_region" in line for line in ep.log), ep.log
        # The hand put the mug in without touching the microwave (its roof, frame or door).
        (rec,) = [r for r in ep.stages if r["kind"] == "pick_place"]
        held = 0
        for t in range(rec["start"], rec["end"], 3):
            env.set_sim_state(ep.states[t])  # re-runs the physics' forward pass: fresh contacts
            assert not ex.scene.gripper_touches(holder), t
            held += ex.scene.gripper_touches(put.object)
        assert held > 10  # the replay does see contacts: the hand holds the mug for most of it


def test_pitched_orientation_leans_the_fingers_forward():
    from scipy.spatial.transform import Rotation

    from tracepolicy.data.experts import skills

    forward, pitch = np.array([0.6, 0.8]), np.radians(35)
    yaw = skills.yaw_for_fingers(np.array([-forward[1], forward[0]]))  # fingers across the push
    mat = skills.pitched_orientation(forward, pitch, yaw)
    assert np.allclose(mat.T @ mat, np.eye(3), atol=1e-9) and np.isclose(np.linalg.det(mat), 1.0)
    pointing = mat[:, 2]  # the eef z axis: where the fingers point
    assert np.isclose(pointing[2], -np.cos(pitch))
    assert np.allclose(pointing[:2], np.sin(pitch) * forward)
    # The fingers (closing along the eef x axis) still close horizontally across the push, as
    # the top-down hand's at `yaw` do.
    down = Rotation.from_euler("z", yaw).as_matrix() @ skills.TOP_DOWN
    assert abs(mat[2, 0]) < 1e-9 and np.isclose(abs(mat[:, 0] @ down[:, 0]), 1.0)
    assert abs(mat[:2, 0] @ forward) < 1e-9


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
