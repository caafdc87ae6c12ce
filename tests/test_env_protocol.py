"""The evaluation protocol, determinism, faults and API of LiberoEnv on one real LIBERO task."""

import warnings

import mujoco
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env
from tracepolicy.envs.libero import EPISODE_LIMITS, LiberoEnv, SceneRenderer

pytestmark = pytest.mark.sim

SUITE, TASK = "libero_goal", 8  # put the bowl on the plate
RES = 64
XY_TOLERANCE_M = 0.003  # settling drops objects a few cm but barely moves them sideways


@pytest.fixture(scope="module")
def env():
    e = LiberoEnv(SUITE, TASK, resolution=RES)
    yield e
    e.close()


def _object_xy(env, flat_state=None) -> np.ndarray:
    """(n_objects, 2) xy of every movable object, from the sim or from a flattened state."""
    model = env.sim.model
    rows = []
    for obj in env.robosuite_env.objects_dict.values():
        adr = model.get_joint_qpos_addr(obj.joints[-1])[0]
        qpos = env.sim.data.qpos if flat_state is None else flat_state[1:]  # [time, qpos, qvel]
        rows.append(np.array(qpos[adr : adr + 2]))
    return np.stack(rows)


def _actions(n, seed=0):
    return np.random.default_rng(seed).uniform(-1, 1, (n, 7))


def test_reset_restores_the_named_init_state(env):
    init_states = env.spec_task.init_states
    for k in (3, 41):
        obs, info = env.reset(options={"init_state_id": k})
        assert info["init_state_id"] == k and info["step"] == 0
        xy = _object_xy(env)
        errors = [np.abs(xy - _object_xy(env, s)).max() for s in init_states]
        assert errors[k] < XY_TOLERANCE_M
        assert int(np.argmin(errors)) == k  # the init state was applied after the reset
        assert obs["state"].shape == (8,) and obs["state"].dtype == np.float32
        assert obs["instruction"] == "put the bowl on the plate"
        for cam in env.cameras:
            assert obs["images"][cam].shape == (RES, RES, 3)
            assert obs["images"][cam].dtype == np.uint8


def test_successive_resets_use_successive_init_states(env):
    _, info = env.reset(seed=0)
    ids = [info["init_state_id"]]
    for _ in range(2):
        ids.append(env.reset()[1]["init_state_id"])
        errors = [
            np.abs(_object_xy(env) - _object_xy(env, s)).max() for s in env.spec_task.init_states
        ]
        assert int(np.argmin(errors)) == ids[-1]
    assert ids == [0, 1, 2]
    assert env.reset(seed=0)[1]["init_state_id"] == 0  # a seed restarts the cycle


def test_state_is_eef_pose_axis_angle_and_gripper(env):
    obs, _ = env.reset(options={"init_state_id": 0})
    p = env.proprio()
    robot = env.robosuite_env.robots[0]
    eef_site = robot.eef_site_id
    # robosuite reads proprio before the last physics substep's kinematics: ~1e-6 apart
    np.testing.assert_allclose(obs["state"][:3], env.sim.data.site_xpos[eef_site], atol=1e-4)
    # axis-angle of robosuite's (x, y, z, w) eef quaternion: rotating by it gives the frame of
    # the hand body (robosuite's eef_name), which upstream LIBERO data use too
    rotvec = obs["state"][3:6].astype(np.float64)
    angle = np.linalg.norm(rotvec)
    quat_wxyz = np.concatenate([[np.cos(angle / 2)], np.sin(angle / 2) * rotvec / angle])
    mat = np.zeros(9)
    mujoco.mju_quat2Mat(mat, quat_wxyz)
    np.testing.assert_allclose(
        mat.reshape(3, 3), env.sim.data.get_body_xmat(robot.robot_model.eef_name), atol=1e-4
    )
    np.testing.assert_allclose(obs["state"][6:], p["gripper_states"], atol=1e-6)


def test_same_actions_give_identical_states_with_and_without_rendering(env):
    actions = _actions(16)
    env.reset(options={"init_state_id": 5})
    physics_states = []
    for a in actions:
        env.step_physics(a)
        physics_states.append(env.get_sim_state())
    env.reset(options={"init_state_id": 5})
    for i, a in enumerate(actions[:4]):
        obs, *_ = env.step(a)
        assert np.array_equal(env.get_sim_state(), physics_states[i])
    # images from step() equal an on-demand render of the same state
    for cam, img in env.render_images().items():
        assert np.array_equal(img, obs["images"][cam])
    result = env.execute_chunk(actions[4:12], n_render=2)
    assert result.n_steps == 8 and len(result.rendered) == 2
    assert "images" not in result.observations[0] and "images" in result.observations[-2]
    assert np.array_equal(env.get_sim_state(), physics_states[11])
    for cam, img in env.render_images().items():
        assert np.array_equal(img, result.obs["images"][cam])
    for a in actions[12:]:
        env.step(a)
    assert np.array_equal(env.get_sim_state(), physics_states[-1])


def test_set_sim_state_round_trip(env):
    env.reset(options={"init_state_id": 1})
    saved = env.get_sim_state()
    images = env.render_images()
    for a in _actions(5, seed=1):
        env.step_physics(a)
    assert not np.array_equal(env.get_sim_state(), saved)
    env.set_sim_state(saved)
    assert np.array_equal(env.get_sim_state(), saved)
    for cam, img in env.render_images().items():
        assert np.array_equal(img, images[cam])
    with pytest.raises(ValueError, match="sim state must be shaped"):
        env.set_sim_state(saved[:-1])


def test_truncation_at_the_episode_limit(env):
    assert env.max_episode_steps == EPISODE_LIMITS[SUITE] == 300
    limit = env.max_episode_steps
    try:
        env.max_episode_steps = 3
        env.reset(options={"init_state_id": 0})
        flags = [env.step_physics(np.zeros(7))[3] for _ in range(3)]
        assert flags == [False, False, True]
    finally:
        env.max_episode_steps = limit


def test_divergence_ends_the_episode_with_sim_error(env):
    env.reset(options={"init_state_id": 0})
    env.sim.data.qvel[:] = 1e12  # beyond mjMAXVAL: MuJoCo would silently reset the scene
    obs, reward, terminated, truncated, info = env.step_physics(np.zeros(7))
    assert terminated and not truncated and reward == 0.0
    assert info["sim_error"] and "bad qvel" in info["sim_error"]
    assert not info["is_success"]
    _, info = env.reset(options={"init_state_id": 0})
    assert info["sim_error"] is None


def test_camera_model_reports_points_outside_and_behind(env):
    env.reset(options={"init_state_id": 0})
    cam = env.camera_model("agentview")
    assert cam.K.shape == (3, 3) and cam.world_to_camera.shape == (4, 4)
    c2w = cam.camera_to_world
    origin, forward, right = c2w[:3, 3], c2w[:3, 2], c2w[:3, 0]
    p = cam.project(np.stack([origin + forward, origin - forward, origin + forward + 5 * right]))
    np.testing.assert_allclose(p.xy[0], [RES / 2, RES / 2], atol=1e-9)  # optical axis -> centre
    assert p.depth[0] == pytest.approx(1.0) and p.in_image[0]
    assert p.depth[1] < 0 and not p.in_image[1]  # behind the camera
    assert p.xy[2, 0] > RES and not p.in_image[2]  # far right: reported, not clipped
    # the projection matrix agrees with K and the extrinsics
    homog = cam.projection_matrix @ np.append(origin + forward, 1.0)
    np.testing.assert_allclose(homog[:2] / homog[2], p.xy[0])
    # another resolution scales the pixels
    big = env.camera_model("agentview", resolution=2 * RES).project(origin + forward + 0.1 * right)
    small = cam.project(origin + forward + 0.1 * right)
    np.testing.assert_allclose(big.xy, 2 * small.xy)


def test_fast_render_profile_is_cheaper_but_close(env):
    env.reset(options={"init_state_id": 0})
    fast = SceneRenderer(env.sim.model._model, RES, RES, "fast")
    try:
        a = fast.render(env.sim.data._data, "agentview").astype(int)
    finally:
        fast.close()
    b = env.render_images()["agentview"].astype(int)
    assert a.shape == b.shape
    assert 0 < np.abs(a - b).mean() < 12  # a different render, of the same scene
    assert env.metadata["render_profile"] == "libero"


def test_gymnasium_env_checker_passes(env):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # the unbounded state Box only warns
        check_env(env, skip_render_check=True)


def test_bad_inputs_name_the_value(env):
    env.reset(options={"init_state_id": 0})
    with pytest.raises(ValueError, match=r"init_state_id.*\[0, 50\).*50"):
        env.reset(options={"init_state_id": 50})
    with pytest.raises(ValueError, match="unknown reset options"):
        env.reset(options={"init_state": 1})
    with pytest.raises(ValueError, match=r"action must be shaped \(7,\)"):
        env.step(np.zeros(6))
    with pytest.raises(ValueError, match=r"actions must be shaped \(N >= 1, 7\)"):
        env.execute_chunk(np.zeros(7))
    with pytest.raises(ValueError, match="unknown camera 'no_such_camera'"):
        env.camera_model("no_such_camera")
