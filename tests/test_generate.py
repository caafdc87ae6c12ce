"""Demo generation end to end on the real simulator: shards, the assembled file, replay, resume."""

import dataclasses
import json

import numpy as np
import pytest
from tracepolicy.envs.libero import LiberoEnv

from tracepolicy.data.generate import (
    REPORT_NAME,
    GenerateConfig,
    generate,
    held_out_violations,
    parse_config,
)
from tracepolicy.data.hdf5 import DemoFileReader


def test_parse_config_rejects_typos_and_bad_values():
    cfg = parse_config(["suite=libero_goal", "tasks=[1,8]", "demos_per_task=3", "workers=2"])
    assert cfg.tasks == [1, 8] and cfg.demos_per_task == 3 and cfg.workers == 2
    with pytest.raises(SystemExit, match="demos_per_tsk"):
        parse_config(["demos_per_tsk=3"])
    with pytest.raises(SystemExit, match="workers"):
        parse_config(["workers=two"])
    with pytest.raises(ValueError, match="demos_per_task"):
        GenerateConfig(demos_per_task=0)


def test_unknown_suite_or_task_is_a_clear_error(tmp_path):
    with pytest.raises(ValueError, match="libero_nope"):
        generate(GenerateConfig(suite="libero_nope", out_dir=str(tmp_path), progress=False))
    with pytest.raises(ValueError, match="task id 42"):
        generate(GenerateConfig(tasks=[42], out_dir=str(tmp_path), progress=False))


@pytest.mark.sim
@pytest.mark.slow
def test_generate_two_demos_replay_and_resume(tmp_path):
    cfg = GenerateConfig(
        suite="libero_goal",
        tasks=[8],
        demos_per_task=2,
        init_states=[0, 1, 2],
        resolution=32,
        cameras=["agentview"],
        render_profile="fast",
        out_dir=str(tmp_path),
        progress=False,
    )
    table = generate(cfg)
    assert table[8]["status"] == "written" and table[8]["demos"] == 2
    path = tmp_path / "put_the_bowl_on_the_plate_demo.hdf5"
    with DemoFileReader(path) as r:
        assert r.num_demos == 2 and r.image_convention == "upright"
        a = r.data_attrs
        assert list(a["tracepolicy_resolution"]) == [32, 32]
        assert a["tracepolicy_cameras"] == ["agentview"]
        assert a["tracepolicy_task_id"] == 8 and a["tracepolicy_suite"] == "libero_goal"
        assert a["problem_info"]["language_instruction"] == "put the bowl on the plate"
        demo = r.demo(r.demo_keys[1])
    T = demo.num_samples
    assert demo.obs["agentview_rgb"].shape == (T, 32, 32, 3)
    assert demo.obs["ee_pos"].shape == (T, 3) and demo.robot_states.shape == (T, 9)
    assert demo.rewards[-1] == 1 and demo.dones[-1] == 1 and demo.rewards[:-1].sum() == 0
    stages = demo.attrs["tracepolicy_stages"]
    assert stages == [
        {
            "kind": "pick_place",
            "object": "akita_black_bowl_1_main",
            "target": "plate_1",
            "start": 0,
            "end": T,
        }
    ]

    # Replaying `states` in a fresh env reproduces the stored frames and ends in success.
    env = LiberoEnv("libero_goal", 8, cameras=("agentview",), resolution=32, render_profile="fast")
    try:
        obs, _ = env.reset(options={"init_state_id": int(demo.attrs["init_state_id"])})
        # What a policy sees at step 0 of an evaluation from this init state is the demo's first frame.
        np.testing.assert_array_equal(obs["images"]["agentview"], demo.obs["agentview_rgb"][0])
        first_state = np.concatenate(
            [demo.obs[k][0] for k in ("ee_pos", "ee_ori", "gripper_states")]
        )
        np.testing.assert_allclose(obs["state"], first_state, atol=1e-3)
        for t in (0, T // 2, T - 1):
            env.set_sim_state(demo.states[t])
            np.testing.assert_array_equal(
                env.render_images()["agentview"], demo.obs["agentview_rgb"][t]
            )
        env.set_sim_state(demo.states[-1])
        env.step_physics(demo.actions[-1])
        assert env.check_success()
    finally:
        env.close()

    report = json.loads((tmp_path / REPORT_NAME).read_text())
    assert report["libero_goal"]["8"]["successes"] == 2
    # Held out: evaluating on init states 3-4 is clear of these demos, on 0-2 it is not.
    assert held_out_violations(path, [3, 4]) == []
    ids = sorted({int(d.attrs["init_state_id"]) for d in (demo,)})
    assert held_out_violations(path, [0, 1, 2])[-1].endswith(f"official init state {ids[-1]}")

    # A rerun with the file in place does nothing; with the file gone it rebuilds from the shards
    # without a single new attempt.
    assert generate(cfg)[8]["status"] == "exists"
    path.unlink()
    shards = sorted((tmp_path / ".shards").rglob("*.*"))
    mtimes = [p.stat().st_mtime_ns for p in shards]
    again = generate(cfg)
    assert again[8]["status"] == "written" and again[8]["attempts"] == table[8]["attempts"]
    assert sorted((tmp_path / ".shards").rglob("*.*")) == shards
    assert [p.stat().st_mtime_ns for p in shards] == mtimes
    with DemoFileReader(path) as r:
        np.testing.assert_array_equal(r.demo(r.demo_keys[1]).actions, demo.actions)


@pytest.mark.sim
def test_coverage_saves_each_attempt_and_a_rerun_only_runs_the_missing_ones(tmp_path, monkeypatch):
    from tracepolicy.data import generate as gen

    # 30 steps cannot finish the task, so both attempts are real (short) failures.
    cfg = GenerateConfig(
        suite="libero_goal",
        tasks=[7],
        init_states=[0, 1],
        max_steps=30,
        coverage_only=True,
        out_dir=str(tmp_path),
        progress=False,
    )
    first = gen.coverage(cfg)[7]
    assert first["attempts"] == 2 and first["successes"] == 0
    assert first["failed_init_states"] == [0, 1]
    saved = sorted((tmp_path / ".coverage").rglob("*.json"))
    assert len(saved) == 2 and all(json.loads(p.read_text())["steps"] == 30 for p in saved)

    # Interrupted after init state 0: a rerun attempts init state 1 only and reports both.
    saved[1].unlink()
    ran = []
    real = gen.run_attempt_only
    monkeypatch.setattr(gen, "run_attempt_only", lambda c, j: ran.append(j) or real(c, j))
    again = gen.coverage(cfg)[7]
    assert [(j.task_id, j.init_state_id) for j in ran] == [(7, 1)]
    assert again["attempts"] == 2 and again["init_states"] == [0, 1]
    # Another step limit is another measurement: nothing is reused.
    ran.clear()
    gen.coverage(dataclasses.replace(cfg, max_steps=20, init_states=[0]))
    assert [(j.task_id, j.init_state_id) for j in ran] == [(7, 0)]
    report = json.loads((tmp_path / "expert_coverage.json").read_text())
    assert report["libero_goal"]["7"]["init_states"] == [0]
    row = report["libero_goal"]["7"]  # merged reports say what each row measured
    assert (row["generator"], row["seed"], row["max_steps"]) == (gen.GENERATOR_VERSION, 0, 20)


def test_sampled_layouts_config():
    cfg = parse_config(["layouts=sampled", "layout_seeds=50"])
    assert cfg.layout_seeds == list(range(50))
    assert parse_config(["layouts=sampled", "layout_seeds=[7,3]"]).layout_seeds == [7, 3]
    assert parse_config(["layouts=sampled"]).layout_seeds == list(range(50))
    with pytest.raises(SystemExit, match="not init_states"):
        parse_config(["layouts=sampled", "init_states=[1]"])
    with pytest.raises(SystemExit, match="layout_seeds needs layouts=sampled"):
        parse_config(["layout_seeds=5"])
    with pytest.raises(SystemExit, match="layouts must be one of"):
        parse_config(["layouts=fresh"])
    with pytest.raises(SystemExit, match="repeats"):
        parse_config(["layouts=sampled", "layout_seeds=[1,1]"])


@pytest.mark.sim
@pytest.mark.slow
def test_sampled_layout_demos_label_and_train(tmp_path):
    from tracepolicy.envs.libero import layouts
    from tracepolicy.planners.learned import load_samples

    from tracepolicy.data import labels
    from tracepolicy.data.generate import demo_file_mismatch
    from tracepolicy.training.dataset import DemoDataset

    cfg = GenerateConfig(
        suite="libero_goal",
        tasks=[8],
        demos_per_task=2,
        layouts="sampled",
        layout_seeds=[0, 1, 2],
        resolution=32,
        cameras=["agentview"],
        render_profile="fast",
        out_dir=str(tmp_path),
        progress=False,
    )
    table = generate(cfg)
    assert table[8]["status"] == "written" and table[8]["layouts"] == "sampled"
    path = tmp_path / "put_the_bowl_on_the_plate_demo.hdf5"
    env = LiberoEnv("libero_goal", 8, cameras=("agentview",), resolution=32, render_profile="fast")
    try:
        with DemoFileReader(path) as r:
            assert r.data_attrs["tracepolicy_layouts"] == "sampled"
            demos = [r.demo(k) for k in r.demo_keys]
        for demo in demos:
            a = demo.attrs
            assert a["tracepolicy_layout"] == "sampled" and "init_state_id" not in a
            # The demo's init_state is the state its layout seed gives, as for official init states.
            obs, _ = env.reset(options={"layout_seed": int(a["tracepolicy_layout_seed"])})
            np.testing.assert_array_equal(a["init_state"], env.start_state)
            np.testing.assert_array_equal(obs["images"]["agentview"], demo.obs["agentview_rgb"][0])
            np.testing.assert_array_equal(demo.states[0], env.get_sim_state())
            assert a["tracepolicy_layout_nearest_distance_m"] > layouts.OVERLAP_TOLERANCE_M
            assert a["tracepolicy_layout_refused"] == []
    finally:
        env.close()
    # Never taken for official demos, and cached apart from them.
    assert demo_file_mismatch(path, 2, 32, ["agentview"], "fast", layouts="sampled") is None
    assert "holds sampled layouts" in demo_file_mismatch(path, 2, 32, ["agentview"], "fast")
    shards = sorted(p.name for p in (tmp_path / ".shards").rglob("*.hdf5"))
    assert shards and all(p.startswith("layout") for p in shards)
    assert all("layouts-1" in p.parent.name for p in (tmp_path / ".shards").rglob("*.hdf5"))
    assert generate(cfg)[8]["status"] == "exists"
    assert held_out_violations(path, list(range(50))) == []  # no official init state is near

    # The labeller, the training dataset and the learned planner take the file as it is.
    _, checks = labels.label_file(path, check=True, progress=False)
    failed = [c for c in checks if c.passed is False]
    assert not failed, failed
    ds = DemoDataset([path], cameras=["agentview"], image_size=32, progress=False)
    assert ds.num_episodes == 2 and ds.trace_valid.all()
    seeds = [int(d.attrs["tracepolicy_layout_seed"]) for d in demos]
    assert ds.source_info["layouts"] == {path.name: {"init_states": [], "layout_seeds": seeds}}
    samples = load_samples([path], image_size=32)
    assert len(samples.traces) > 0
