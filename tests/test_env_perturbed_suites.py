"""LIBERO-PRO's perturbed suites by name: the registry's and the unregistered BDDL folders, their
task lists, instructions and episode limits, the errors for missing files and unknown names, hydra's
`suite=<name>` without a yaml; and, in the simulator, the reset protocol, the scene camera, the
scripted expert and the evaluation harness on three of them."""

import json
from pathlib import Path

import mujoco
import numpy as np
import pytest
from hydra import compose, initialize_config_dir
from tracepolicy.envs.libero import (
    available_suites,
    counterpart_tasks,
    episode_limit,
    get_task,
    n_tasks,
    position_shift,
    task_names,
)

from tracepolicy.errors import ConfigError, MissingFileError
from tracepolicy.training.config import check_config, register_configs
from tracepolicy.training.config import episode_limit as config_episode_limit

CONFIGS = Path(__file__).resolve().parents[1] / "configs"
# (suite, task id, base suite): a registered layout swap, an unregistered graded position shift
# and a registered distractor suite whose task files carry a scene prefix.
PERTURBED = [
    ("libero_goal_swap", 8, "libero_goal"),
    ("libero_object_temp_x0.3", 0, "libero_object"),
    ("libero_goal_with_mug", 8, "libero_goal"),
]


def test_registered_and_folder_suites_are_known_with_their_base_limits():
    names = available_suites()
    assert {"libero_goal_swap", "libero_object_with_mug", "libero_object_temp_x0.3"} <= set(names)
    assert names[:5] == ("libero_spatial", "libero_object", "libero_goal", "libero_90", "libero_10")
    assert episode_limit("libero_goal_swap") == 300
    assert episode_limit("libero_object_temp_x0.3") == 280
    assert episode_limit("libero_10_with_mug") == 520 and episode_limit("libero_100") == 600


def test_graded_suite_names_give_the_shift_axis_and_size():
    assert position_shift("libero_object_temp_x0.3") == ("libero_object", "x", 0.3)
    assert position_shift("libero_object_temp_y0.5") == ("libero_object", "y", 0.5)
    assert position_shift("libero_object") == ("libero_object", None, 0.0)
    assert position_shift("libero_goal_swap") == ("libero_goal_swap", None, 0.0)


def test_a_position_shift_folder_holds_its_base_suites_tasks_in_order():
    assert task_names("libero_object_temp_x0.3") == task_names("libero_object")
    spec, base = get_task("libero_object_temp_x0.3", 3), get_task("libero_object", 3)
    assert spec.language == base.language and spec.suite == "libero_object_temp_x0.3"
    assert "/libero_object_temp_x0.3/" in spec.bddl_path
    assert Path(spec.bddl_path).read_text() != Path(base.bddl_path).read_text()  # shifted
    assert spec.init_states.shape[0] == 50 and not np.array_equal(
        spec.init_states, base.init_states
    )


def test_a_perturbed_task_has_the_instruction_its_bddl_declares():
    # The file names are the base suite's; the BDDL declares the paraphrase or the new goal.
    assert get_task("libero_goal_lan", 1).language == "place the bowl on the stove"
    assert get_task("libero_goal_task", 1).language == "put the plate on the stove"
    # A scene prefix in the file name leaves the base suite's wording.
    assert get_task("libero_object_with_mug", 0).name.startswith("FLOOR_SCENE10_pick_the_")
    assert get_task("libero_object_with_mug", 0).language == get_task("libero_object", 0).language


def test_missing_files_and_unknown_names_are_one_line_errors():
    with pytest.raises(MissingFileError, match=r"'libero_goal_temp'.*libero_goal_temp/\S+\.bddl"):
        n_tasks("libero_goal_temp")
    with pytest.raises(ConfigError, match=r"'libero_goal_swpa'.*libero_goal_swap.*temp_x0\.3"):
        get_task("libero_goal_swpa", 0)


def test_tasks_map_to_their_counterparts_by_instruction_or_name_and_goal():
    every = list(range(10))
    assert counterpart_tasks("libero_goal", every, "libero_goal_swap") == {t: t for t in every}
    assert counterpart_tasks("libero_goal", every, "libero_goal_lan") == {t: t for t in every}
    mug = counterpart_tasks("libero_object", every, "libero_object_with_mug")
    assert sorted(mug.values()) == every and mug != {t: t for t in every}  # ordered by file name
    assert all(
        get_task("libero_object_with_mug", j).language == get_task("libero_object", i).language
        for i, j in mug.items()
    )
    # The same file name with another goal is another task.
    with pytest.raises(ConfigError, match=r"task 1 of libero_goal \('put the bowl on the stove'\)"):
        counterpart_tasks("libero_goal", [1], "libero_goal_task")


def test_train_composes_any_suite_without_a_yaml_of_its_own():
    register_configs()
    assert not (CONFIGS / "suite" / "libero_goal_swap.yaml").exists()
    with initialize_config_dir(config_dir=str(CONFIGS), version_base="1.3"):
        swap = compose(config_name="train", overrides=["suite=libero_goal_swap"])
        long_swap = compose(config_name="train", overrides=["suite=libero_10_swap"])
        shift = compose(config_name="train", overrides=["suite=libero_object_temp_x0.3"])
    for cfg in (swap, long_swap, shift):
        check_config(cfg)
    assert swap.suite.name == "libero_goal_swap" and config_episode_limit(swap) == 300
    assert long_swap.suite.requery_every == 15  # libero_10's trace schedule
    assert shift.suite.name == "libero_object_temp_x0.3" and config_episode_limit(shift) == 280


# -- in the simulator ---------------------------------------------------------------------


@pytest.fixture(scope="module", params=PERTURBED, ids=[p[0] for p in PERTURBED])
def perturbed_env(request):
    from tracepolicy.envs.libero import LiberoEnv

    suite, task, base = request.param
    env = LiberoEnv(suite, task, cameras=("agentview",), resolution=64, render_profile="fast")
    yield env, base
    env.close()


def _object_xy(env, flat=None):
    qpos = env.sim.data.qpos if flat is None else flat[1:]  # [time, qpos, qvel]
    rows = []
    for obj in env.robosuite_env.objects_dict.values():
        adr = env.sim.model.get_joint_qpos_addr(obj.joints[-1])[0]
        rows.append(np.array(qpos[adr : adr + 2]))
    return np.stack(rows)


@pytest.mark.sim
def test_reset_loads_the_init_state_and_settles_as_for_the_base_suite(perturbed_env):
    from tracepolicy.envs.libero import SETTLE_STEPS

    env, base = perturbed_env
    assert env.max_episode_steps == episode_limit(base)
    k = 3
    obs, info = env.reset(options={"init_state_id": k})
    assert info["init_state_id"] == k and info["step"] == 0 and info["sim_error"] is None
    errors = [np.abs(_object_xy(env) - _object_xy(env, s)).max() for s in env.spec_task.init_states]
    assert int(np.argmin(errors)) == k and errors[k] < 0.003
    # Reset ran the settle steps: the sim clock is SETTLE_STEPS control steps past the init state.
    dt = env.robosuite_env.control_timestep
    assert env.get_sim_state()[0] - env.spec_task.init_states[k][0] == pytest.approx(
        SETTLE_STEPS * dt, abs=1e-6
    )
    assert obs["instruction"] == env.spec_task.language
    assert obs["images"]["agentview"].shape == (64, 64, 3)


@pytest.mark.sim
def test_the_scene_camera_projects_the_objects_like_the_env_camera(
    perturbed_env, tmp_path, monkeypatch
):
    from tracepolicy.data.scene_camera import scene_projection

    env, _ = perturbed_env
    monkeypatch.setenv("TRACEPOLICY_CACHE", str(tmp_path))
    spec = env.spec_task
    matrix = scene_projection(spec.suite, spec.task_id)
    assert f"{spec.suite}/{spec.task_id}/agentview" in json.loads(
        (tmp_path / "scene_cameras.json").read_text()
    )
    env.reset(options={"init_state_id": 0})
    cam = env.camera_model("agentview")
    data = env.sync_kinematics()
    model = env.sim.model._model
    for obj in env.robosuite_env.objects_dict.values():
        world = data.xipos[mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, obj.root_body)]
        uvw = matrix @ np.append(world, 1.0)
        expected = np.asarray(cam.project(world).xy) / np.array([env.width, env.height])
        np.testing.assert_allclose(uvw[:2] / uvw[2], expected, atol=1e-6)


@pytest.mark.sim
def test_one_scripted_expert_attempt_runs(perturbed_env):
    from tracepolicy.data.experts import attempt

    env, _ = perturbed_env
    ep = attempt(env, 0, seed=0, max_steps=40)
    assert ep.num_steps == 40 or ep.success  # success is not required, the stages must run
    assert not any("diverged" in line for line in ep.log)


@pytest.mark.sim
@pytest.mark.parametrize("suite,task,base", PERTURBED, ids=[p[0] for p in PERTURBED])
def test_one_eval_episode_through_the_harness(suite, task, base, tmp_path):
    from tracepolicy.eval.harness import EvalSettings, evaluate
    from tracepolicy.eval.policies import ScriptedPolicy

    assert EvalSettings(suite=suite).limit == episode_limit(base)
    policy = ScriptedPolicy(np.zeros((8, 7), np.float32), cameras=("agentview",), resolution=32)
    settings = EvalSettings(
        suite=suite,
        tasks=[task],
        episodes_per_task=1,
        max_episode_steps=8,
        videos_per_task=0,
        render_profile="fast",
    )
    summary = evaluate(policy, None, settings, tmp_path, progress=False)
    (ep,) = [json.loads(ln) for ln in (tmp_path / "episodes.jsonl").read_text().splitlines()]
    assert summary["suites"][suite]["episodes"] == 1
    assert (ep["suite"], ep["task_id"], ep["length"], ep["sim_error"]) == (suite, task, 8, None)
    assert f"| **{suite}** | all |" in (tmp_path / "results.md").read_text()
