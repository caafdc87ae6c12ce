"""Labels of a demo file made the way upstream LIBERO data is made.

The file is recorded through upstream LIBERO's own ``OffScreenRenderEnv``: a plain ``reset()``
(which places the fixtures at random), then ``set_init_state`` with one of the task's official
init states, whose objects hang a few cm above the table, and no settle steps; the scripted expert
drives it. It is written in the upstream layout: raw (upside-down) frames, ``states``, upstream
attrs and ``model_file``, no tracepolicy attributes.
"""

import json
from pathlib import Path

import h5py
import numpy as np
import pytest

from tracepolicy.data.hdf5 import DemoData, write_demo_file
from tracepolicy.data.labels import check_demo, label_demo, label_file, reset_to_demo
from tracepolicy.data.sidecar import Stage

pytestmark = [pytest.mark.sim, pytest.mark.slow]

SUITE, TASK_ID, INIT_STATE = "libero_goal", 8, 3  # put the bowl on the plate
RES = 128
BOWL = "akita_black_bowl_1_main"
CABINET, STOVE = "wooden_cabinet_1_main", "flat_stove_1_main"


def record_upstream_demo(spec, init_state_id: int, seed: int = 0, limit: int = 300):
    """One expert demo recorded through upstream's env, in the upstream HDF5 layout."""
    from libero.libero.envs import OffScreenRenderEnv
    from robosuite.utils import transform_utils

    from tracepolicy.data.experts.expert import ScriptedExpert

    env = OffScreenRenderEnv(
        bddl_file_name=spec.bddl_path,
        camera_names=["agentview"],
        camera_heights=RES,
        camera_widths=RES,
    )
    try:
        np.random.seed(seed)  # upstream's reset places the fixtures from numpy's global RNG
        env.reset()
        obs = env.set_init_state(spec.init_states[init_state_id])
        sim = env.sim
        expert = ScriptedExpert(env.env, np.random.default_rng(seed), spec.name, spec.language)
        stream = expert.actions()
        rows = {k: [] for k in ("states", "actions", "frames", "pos", "ori", "grip", "joints")}
        bowl_com = []
        bowl = sim.model.body_name2id(BOWL)
        for _ in range(limit):
            action = np.clip(next(stream), -1.0, 1.0)
            rows["states"].append(sim.get_state().flatten())
            rows["actions"].append(action)
            rows["frames"].append(obs["agentview_image"])  # raw, as upstream stores it
            rows["pos"].append(obs["robot0_eef_pos"])
            rows["ori"].append(transform_utils.quat2axisangle(obs["robot0_eef_quat"].copy()))
            rows["grip"].append(obs["robot0_gripper_qpos"])
            rows["joints"].append(obs["robot0_joint_pos"])
            bowl_com.append(sim.data.subtree_com[bowl].copy())
            obs, _, done, _ = env.step(action)
            if done:
                break
        assert done, "the expert failed the task: pick another init state"
        fixtures = {
            name: sim.data.body_xpos[sim.model.body_name2id(name)].copy()
            for name in (CABINET, STOVE)
        }
        T = len(rows["actions"])
        pos, ori = np.array(rows["pos"]), np.array(rows["ori"])
        dones = np.zeros(T, np.uint8)
        dones[-1] = 1
        demo = DemoData(
            actions=np.array(rows["actions"]),
            states=np.array(rows["states"]),
            obs={
                "agentview_rgb": np.array(rows["frames"], dtype=np.uint8),
                "gripper_states": np.array(rows["grip"]),
                "joint_states": np.array(rows["joints"]),
                "ee_pos": pos,
                "ee_ori": ori,
                "ee_states": np.concatenate([pos, ori], axis=1),
            },
            rewards=dones.copy(),
            dones=dones,
            attrs={
                "num_samples": T,
                "model_file": sim.model.get_xml(),
                "init_state": spec.init_states[init_state_id],
            },
        )
    finally:
        env.close()
    return demo, np.array(bowl_com), fixtures


@pytest.fixture(scope="module")
def upstream(tmp_path_factory):
    from tracepolicy.envs.libero import LiberoEnv, get_task

    spec = get_task(SUITE, TASK_ID)
    demo, bowl_com, fixtures = record_upstream_demo(spec, INIT_STATE)
    path = write_demo_file(
        tmp_path_factory.mktemp("upstream") / f"{spec.name}_demo.hdf5",
        [demo],
        {
            "env_args": {"env_name": "Libero_Kitchen_Tabletop_Manipulation", "type": 1},
            "problem_info": {"language_instruction": spec.language},
            "bddl_file_name": f"chiliocosm/bddl_files/{SUITE}/{spec.name}.bddl",
            "bddl_file_content": Path(spec.bddl_path).read_text(),
        },
    )
    env = LiberoEnv(SUITE, TASK_ID, cameras=("agentview",), resolution=RES, render_profile="fast")
    bowl_px = env.camera_model("agentview").project(bowl_com).xy
    yield {"path": path, "demo": demo, "bowl_px": bowl_px, "fixtures": fixtures, "env": env}
    env.close()


def test_the_recorded_demo_starts_with_the_bowl_in_the_air(upstream):
    # The premise of the tests below: the official init state drops the bowl onto the table.
    bowl_px = upstream["bowl_px"]
    assert np.linalg.norm(bowl_px[10] - bowl_px[0]) > 4.0


def test_settling_fall_is_no_stage_and_the_trace_ends_where_the_bowl_ends(upstream):
    sidecar, checks = label_file(upstream["path"], check=True, progress=False, env=upstream["env"])
    bowl_px = upstream["bowl_px"]
    with h5py.File(sidecar, "r") as f:
        g = f["demo_0"]
        stages = json.loads(g.attrs["stages"])
        once, requery = g["trace_once"][()], g["trace_requery"][()]
    assert [s["object"] for s in stages] == [BOWL], stages
    assert stages[0]["target"] == "plate_1" and stages[0]["start"] > 10
    # What libero_goal trains on: the single query's trace runs to where the bowl is put down.
    end_px = once[0, -1] * RES
    assert np.linalg.norm(end_px - bowl_px[-1]) < 3.0, (end_px, bowl_px[-1])
    assert np.linalg.norm(once[0, -1] - once[0, 0]) * RES > 20  # a carry, not an 8 px drop
    np.testing.assert_allclose(requery[20, -1] * RES, bowl_px[-1], atol=3.0)
    failed = [c for c in checks if c.passed is False]
    assert not failed, failed
    names = {c.name for c in checks if c.passed}
    assert {"stage_length", "end_at_rest", "start_on_object", "end_on_goal"} <= names


def test_checks_flag_a_settling_fall_taken_for_a_stage(upstream):
    from tracepolicy.data.hdf5 import DemoFileReader

    env = upstream["env"]
    with DemoFileReader(upstream["path"]) as reader:
        attrs, states = reader.demo_attrs("demo_0"), reader.demo("demo_0").states
    reset_to_demo(env, attrs)
    T = len(states)
    # The stages the motion-only detection used to find: the fall (steps 1-5), then the carry.
    stages = [Stage("move", BOWL, "plate_1", 1, 5), Stage("move", BOWL, "plate_1", 40, T)]
    labels = label_demo(env.sim, env.camera_model("agentview"), states, stages)
    checks = check_demo(env, states, labels)
    failed = {(c.name, c.query_step) for c in checks if c.passed is False}
    assert ("stage_length", 1) in failed
    assert ("end_at_rest", 0) in failed  # the drop's end is far from the bowl on the plate
    assert ("stage_length", 40) not in failed and ("end_at_rest", 15) not in failed


def test_replay_takes_the_fixture_layout_of_the_files_model(upstream):
    from tracepolicy.data.hdf5 import DemoFileReader

    env = upstream["env"]
    with DemoFileReader(upstream["path"]) as reader:
        attrs = reader.demo_attrs("demo_0")
    data, model = env.sim.data._data, env.sim.model._model
    env.reset(options={"init_state_id": 0})
    env.sim.forward()
    moved = max(
        np.linalg.norm(data.xpos[model.body(n).id] - p) for n, p in upstream["fixtures"].items()
    )
    assert moved > 1e-3  # init state 0's layout is not the file's
    assert reset_to_demo(env, attrs) > 0
    for name, pos in upstream["fixtures"].items():
        np.testing.assert_allclose(data.xpos[model.body(name).id], pos, atol=1e-5, err_msg=name)


def test_lerobot_labels_from_the_gripper_match_the_replay_labels(
    upstream, tmp_path, capsys, monkeypatch
):
    """The demo exported like the public LeRobot sets (rot180, 256 px, fps 10, no sim states),
    labelled from its state and gripper command, against the replay labels exported with it."""
    monkeypatch.setenv("TRACEPOLICY_CACHE", str(tmp_path / "cache"))  # the scene camera cache
    from tracepolicy.data.__main__ import main
    from tracepolicy.training.lerobot_io import (
        LeRobotLiberoDataset,
        export_lerobot,
        trace_pixel_errors,
    )

    label_file(upstream["path"], progress=False, env=upstream["env"])
    root = export_lerobot(
        [upstream["path"]],
        "local/upstream_like",
        tmp_path / "lerobot",
        fps=10,
        cameras=("agentview",),
        image_size=256,
        progress=False,
    )
    out = root / "from_state.hdf5"
    args = [f"root={root}", "repo_id=local/upstream_like", f"out={out}"]
    assert main(["label-lerobot", *args, f"reference={root / 'traces.hdf5'}"]) == 0
    assert f"| {SUITE} | 1 | " in capsys.readouterr().out  # the pixel-error table
    # User errors: one line naming the file or the value, exit status 2.
    with pytest.raises(SystemExit, match="2"):
        main(["label-lerobot", *args])
    assert "from_state.hdf5 exists (force=true" in capsys.readouterr().err
    with pytest.raises(SystemExit, match="2"):
        main(["label-lerobot", *args, "force=true", "suite=libero_spatial"])
    assert "no episode has an instruction of libero_spatial" in capsys.readouterr().err
    assert out.is_file() and not out.with_name(out.name + ".partial").exists()
    demo, T = upstream["demo"], upstream["demo"].num_samples
    cam = upstream["env"].camera_model("agentview")
    with h5py.File(out, "r") as f:
        assert f.attrs["image_convention"] == "upright" and f.attrs["requery_every"] == 15
        models = json.loads(f.attrs["camera_models"])
        assert list(models) == [f"{SUITE}/{TASK_ID}"]
        np.testing.assert_allclose(
            models[f"{SUITE}/{TASK_ID}"], cam.normalized_projection_matrix, rtol=1e-6
        )
        g = f["episode_000000"]
        stages = json.loads(g.attrs["stages"])
        once = g["trace_once"][()]
        assert g["trace_requery"].shape == (T, 8, 2) and not g["fallback"][()].any()
    # The missed first grasp (the gripper closes on nothing and opens again) is no stage.
    closed = np.flatnonzero(demo.actions[:, 6] > 0)
    assert len(stages) == 1 and stages[0]["start"] > closed[0], (stages, closed[:3])
    # The single query's trace ends where the fingers let go, projected with the scene camera.
    grip_end = cam.project(demo.obs["ee_pos"][-1]).xy
    np.testing.assert_allclose(once[0, -1] * RES, grip_end, atol=0.5)
    # Against the replay labels: off by where the rim was held (the bowl's centre is ~4.5 cm
    # from the fingers), never mirrored or flipped (that would be tens of pixels).
    errors = trace_pixel_errors(root / "traces.hdf5", out)[SUITE]
    assert errors["trace_requery"]["median_px"] < 10 and errors["trace_once"]["median_px"] < 10
    ds = LeRobotLiberoDataset(
        "local/upstream_like",
        root=root,
        cameras=("agentview",),
        traces_path=out,
        requery_every=15,
        image_size=64,
        progress=False,
    )
    assert ds.trace_valid.all() and len(ds) == T
