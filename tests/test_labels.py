"""Trace labels of real demo files made in the real simulator along known object paths.

The demos move objects by setting their free-joint qpos along a known 3-D path in the real
libero_goal scene and record the flattened states, exactly as a recorded demo stores them. One
file carries our ``tracepolicy_stages`` metadata, the other is upstream-style (no tracepolicy
attributes, raw images), so the labeller must find the stages from motion alone.
"""

import json

import h5py
import numpy as np
import pytest

from tracepolicy.data.hdf5 import DemoData, write_demo_file
from tracepolicy.data.labels import check_arc_length, label_file, main, stage_of_steps
from tracepolicy.data.sidecar import LabelError, is_current, query_steps, stages_from_attr
from tracepolicy.traces import make_trace, normalize

pytestmark = pytest.mark.sim

SUITE, TASK_ID = "libero_goal", 8  # put the bowl on the plate
RES = 128
BOWL, CHEESE, PLATE = "akita_black_bowl_1", "cream_cheese_1", "plate_1"


def _free_qpos_adr(model, body_name):
    body = model.body(f"{body_name}_main").id
    return int(model.jnt_qposadr[model.body_jntadr[body]])


def _segment(a, b, n):
    return a + (b - a) * np.linspace(0, 1, n, endpoint=False)[:, None]


def _carry(start, goal, lift=0.12, n=(8, 18, 22, 12)):
    """Rest, lift, carry over, lower: a pick-and-place path of the body origin."""
    up, over = start + [0, 0, lift], np.r_[goal[:2], start[2] + lift]
    return np.vstack(
        [
            np.repeat(start[None], n[0], axis=0),
            _segment(start, up, n[1]),
            _segment(up, over, n[2]),
            _segment(over, goal, n[3]),
            goal[None],
        ]
    )


@pytest.fixture(scope="module")
def scene(tmp_path_factory):
    """Two demo files (ours and upstream-style) and the known com paths of their objects."""
    from tracepolicy.envs.libero import LiberoEnv

    env = LiberoEnv(SUITE, TASK_ID, cameras=("agentview",), resolution=RES, render_profile="fast")
    env.reset(options={"init_state_id": 0})
    model, data = env.sim.model._model, env.sim.data._data
    bowl_adr, cheese_adr = _free_qpos_adr(model, BOWL), _free_qpos_adr(model, CHEESE)
    bowl0, cheese0 = (
        data.qpos[bowl_adr : bowl_adr + 3].copy(),
        data.qpos[cheese_adr : cheese_adr + 3].copy(),
    )
    plate = data.xpos[model.body(f"{PLATE}_main").id].copy()
    burner = data.xpos[model.body("flat_stove_1_burner").id].copy()
    bowl_path = _carry(bowl0, np.r_[plate[:2], bowl0[2] + 0.01])
    cheese_path = _carry(cheese0, np.r_[burner[:2], burner[2] + 0.03])
    T1, T2 = len(bowl_path), len(cheese_path)
    states, com = [], {BOWL: [], CHEESE: []}
    for t in range(T1 + T2):
        data.qpos[bowl_adr : bowl_adr + 3] = bowl_path[min(t, T1 - 1)]
        data.qpos[cheese_adr : cheese_adr + 3] = cheese_path[max(t - T1, 0)]
        data.qvel[:] = 0
        env.sim.forward()
        states.append(env.get_sim_state())
        for name in com:
            com[name].append(data.subtree_com[model.body(f"{name}_main").id].copy())
    states = np.array(states)
    cam = env.camera_model("agentview")
    com_px = {k: cam.project(np.array(v)).xy for k, v in com.items()}
    T = len(states)
    stages = [
        {"kind": "pick_place", "object": BOWL, "target": PLATE, "start": 0, "end": T1},
        {
            "kind": "pick_place",
            "object": CHEESE,
            "target": "flat_stove_1_cook_region",
            "start": T1,
            "end": T,
        },
    ]

    def demo(with_ours):
        attrs = {"init_state_id": 0, "model_file": "", "init_state": states[0]}
        if with_ours:
            attrs["tracepolicy_stages"] = stages
        frames = np.zeros((T, RES, RES, 3), np.uint8)
        return DemoData(
            actions=np.zeros((T, 7)),
            states=states,
            obs={"agentview_rgb": frames, "gripper_states": np.zeros((T, 2))},
            rewards=np.zeros(T),
            dones=np.zeros(T),
            attrs=attrs,
        )

    root = tmp_path_factory.mktemp("demos")
    name = env.spec_task.name
    ours = write_demo_file(
        root / "ours" / f"{name}_demo.hdf5",
        [demo(True), demo(True)],
        {
            "tracepolicy_image_convention": "upright",
            "tracepolicy_suite": SUITE,
            "tracepolicy_task_id": TASK_ID,
            "tracepolicy_resolution": [RES, RES],
            "bddl_file_name": f"libero/bddl_files/{SUITE}/{name}.bddl",
        },
    )
    upstream = write_demo_file(
        root / "upstream" / f"{name}_demo.hdf5",
        [demo(False)],
        {
            "bddl_file_name": f"chiliocosm/bddl_files/{SUITE}/{name}.bddl",
            "problem_info": json.dumps({"language_instruction": env.instruction}),
        },
    )
    out = {"ours": ours, "upstream": upstream, "com_px": com_px, "T1": T1, "T": T, "env": env}
    out["com_3d"] = {k: np.array(v) for k, v in com.items()}
    fallback = write_demo_file(
        root / "fallback" / f"{name}_demo.hdf5",
        [_button_demo(env)],
        {
            "tracepolicy_suite": SUITE,
            "tracepolicy_task_id": TASK_ID,
            "tracepolicy_resolution": [RES, RES],
        },
    )
    out["fallback"] = fallback
    yield out
    env.close()


def _button_demo(env, T=50):
    """The gripper reaches over the stove's button (real OSC control) while the button turns in
    place: a part that barely moves, so its label must follow the gripper."""
    env.reset(options={"init_state_id": 0})
    model, data = env.sim.model._model, env.sim.data._data
    button = model.body("flat_stove_1_button").id
    hinge = int(model.jnt_qposadr[model.body_jntadr[button]])
    site = model.site("gripper0_grip_site").id
    goal = data.xpos[button] + [0, 0, 0.08]
    states, grip = [], []
    for t in range(T):
        data.qpos[hinge] = np.clip((t - 20) / 20, 0, 1) * 1.2
        env.sim.forward()
        states.append(env.get_sim_state())
        grip.append(data.site_xpos[site].copy())
        action = np.r_[np.clip(15 * (goal - data.site_xpos[site]), -1, 1), 0, 0, 0, -1]
        env.step_physics(action)
    stages = [
        {
            "kind": "turn_on",
            "object": "flat_stove_1_button",
            "target": "flat_stove_1",
            "start": 0,
            "end": T,
        }
    ]
    demo = DemoData(
        actions=np.zeros((T, 7)),
        states=np.array(states),
        obs={},
        rewards=np.zeros(T),
        dones=np.zeros(T),
        attrs={"init_state_id": 0, "tracepolicy_stages": stages},
    )
    env._grip_px = env.camera_model("agentview").project(np.array(grip)).xy  # for the test
    return demo


def _expected(com_px, q, stop):
    return normalize(make_trace(com_px[q:stop]), RES)


def test_labels_of_our_demo_follow_the_known_paths(scene):
    sidecar, checks = label_file(scene["ours"], check=True, progress=False, env=scene["env"])
    T1, T = scene["T1"], scene["T"]
    bowl, cheese = scene["com_px"][BOWL], scene["com_px"][CHEESE]
    with h5py.File(sidecar, "r") as f:
        assert f.attrs["camera"] == "agentview" and f.attrs["image_convention"] == "upright"
        assert f.attrs["coords"] == "normalized_xy" and f.attrs["requery_every"] == 15
        g = f["demo_1"]
        tr, q = g["trace_requery"][()], g["query_step_requery"][()]
        assert tr.shape == (T, 8, 2) and tr.dtype == np.float32
        np.testing.assert_array_equal(q, (np.arange(T) // 15) * 15)
        np.testing.assert_array_equal(g["query_step_once"][()], 0)
        np.testing.assert_array_equal(g["stage_id"][()], (np.arange(T) >= T1).astype(np.int32))
        assert not g["fallback"][()].any()
        # Single query: the bowl's whole path; re-query at 30 (still stage 0): from step 30 on.
        np.testing.assert_allclose(g["trace_once"][T - 1], _expected(bowl, 0, T1), atol=1e-5)
        np.testing.assert_allclose(tr[37], _expected(bowl, 30, T1), atol=1e-5)
        # The query at 60 falls in stage 1 (starts at T1 = 61): still the bowl's last step.
        q_stage1 = (T1 // 15 + 1) * 15
        np.testing.assert_allclose(tr[q_stage1], _expected(cheese, q_stage1, T), atol=1e-5)
        assert json.loads(g.attrs["stages"])[1]["object"] == CHEESE
    # The bowl ends on the plate, the cheese on the stove, each starts on its own mask.
    failed = [c for c in checks if c.passed is False]
    assert not failed, failed
    names = {(c.name, c.passed) for c in checks}
    assert {("arc_length", True), ("start_on_object", True), ("end_on_goal", True)} <= names


def test_upstream_demo_stages_come_from_motion(scene):
    sidecar, _ = label_file(scene["upstream"], progress=False, env=scene["env"])
    T1 = scene["T1"]
    with h5py.File(sidecar, "r") as f:
        g = f["demo_0"]
        stages = json.loads(g.attrs["stages"])
        assert [s["object"] for s in stages] == [f"{BOWL}_main", f"{CHEESE}_main"]
        # The bowl stops moving at its last path step; the goal's target comes from the BDDL goal.
        assert abs(stages[0]["end"] - T1) <= 1 and stages[0]["target"] == PLATE
        assert stages[1]["end"] == scene["T"]
        once = g["trace_once"][0]
    np.testing.assert_allclose(once, _expected(scene["com_px"][BOWL], 0, T1), atol=0.01)


def test_part_that_barely_moves_falls_back_to_the_gripper_path(scene):
    sidecar, checks = label_file(scene["fallback"], check=True, progress=False, env=scene["env"])
    grip_px = scene["env"]._grip_px
    with h5py.File(sidecar, "r") as f:
        g = f["demo_0"]
        assert g["fallback"][()].all() and g["fallback_once"][()].all()
        # Fingers never touch the button here, so the path runs to the end of the stage.
        np.testing.assert_allclose(
            g["trace_once"][0], _expected(grip_px, 0, len(grip_px)), atol=1e-5
        )
        np.testing.assert_allclose(
            g["trace_requery"][31], _expected(grip_px, 30, len(grip_px)), atol=1e-5
        )
    starts = [c for c in checks if c.name == "start_on_object"]
    assert starts and all(c.passed for c in starts), starts
    # The gripper stops 8 cm above the button, so "ends on the goal" must fail here.
    ends = [c for c in checks if c.name == "end_on_goal"]
    assert ends and not any(c.passed for c in ends), ends


def test_sidecar_is_skipped_when_current_and_redone_when_source_changes(scene, tmp_path):
    import os
    import shutil

    src = tmp_path / scene["ours"].name
    shutil.copy(scene["ours"], src)
    sidecar, _ = label_file(src, progress=False, env=scene["env"])
    assert is_current(src)
    mtime = sidecar.stat().st_mtime_ns
    label_file(src, progress=False, env=scene["env"])  # up to date: not rewritten
    assert sidecar.stat().st_mtime_ns == mtime
    assert not sidecar.with_name(sidecar.name + ".partial").exists()
    os.utime(src, ns=(mtime + 10**9, mtime + 10**9))  # the demo file changed
    assert not is_current(src)
    assert main([f"path={src}"]) == 0
    assert is_current(src)


def test_interrupted_run_resumes_from_partial_file(scene, tmp_path):
    import shutil

    src = tmp_path / scene["ours"].name
    shutil.copy(scene["ours"], src)
    sidecar, _ = label_file(src, progress=False, env=scene["env"])
    # Simulate a run killed after demo_0: a partial file with demo_0 done, demo_1 half written.
    partial = sidecar.with_name(sidecar.name + ".partial")
    shutil.move(sidecar, partial)
    with h5py.File(partial, "a") as f:
        f["demo_0"]["trace_once"][0] = 0.123  # marker: a resumed run must keep this demo as is
        del f["demo_1"].attrs["complete"]
    label_file(src, progress=False, env=scene["env"])
    assert not partial.exists()
    with h5py.File(sidecar, "r") as f:
        assert f["demo_0"]["trace_once"][0, 0, 0] == pytest.approx(0.123)
        assert f["demo_1"].attrs["complete"]


def test_bad_stage_metadata_and_unknown_tasks_are_named():
    with pytest.raises(LabelError, match=r"f.hdf5: .*\[0\] has steps \[5, 70\)"):
        stages_from_attr(
            [{"kind": "x", "object": "a", "start": 5, "end": 70}], 60, "f.hdf5: demo_0"
        )
    with pytest.raises(LabelError, match="lacks"):
        stages_from_attr('[{"kind": "x"}]', 60)
    with pytest.raises(LabelError, match="bddl_file_name 'x/y/not_a_task.bddl'"):
        from pathlib import Path

        from tracepolicy.data.sidecar import task_of_file

        task_of_file({"bddl_file_name": "x/y/not_a_task.bddl"}, Path("f.hdf5"))


def test_schedule_and_stage_helpers():
    np.testing.assert_array_equal(query_steps(35, 15), [0] * 15 + [15] * 15 + [30] * 5)
    np.testing.assert_array_equal(query_steps(4, None), [0, 0, 0, 0])
    stages = stages_from_attr(
        [
            {"kind": "a", "object": "x", "start": 2, "end": 5},
            {"kind": "b", "object": "y", "start": 6, "end": 8},
        ],
        10,
    )
    np.testing.assert_array_equal(stage_of_steps(stages, 10), [0, 0, 0, 0, 0, 1, 1, 1, 1, 1])


def test_arc_length_check_fails_on_a_wrongly_sampled_trace():
    # An object that accelerates: its recorded positions bunch up at the start of the path.
    u = np.linspace(0, 1, 40) ** 2
    path = np.stack([10 + 90 * u, 20 + 60 * u**2], axis=1)
    good = normalize(make_trace(path), RES)
    assert check_arc_length(path, good, RES)[0]
    # Sampling by step index instead of arc length puts the points far from equal spacing.
    by_index = normalize(path[np.linspace(0, 39, 8).round().astype(int)], RES)
    assert not check_arc_length(path, by_index, RES)[0]
    swapped = good.copy()
    swapped[[2, 3]] = swapped[[3, 2]]
    assert not check_arc_length(path, swapped, RES)[0]


def test_contact_sheet_draws_each_first_frame_with_its_trace(scene, tmp_path):
    import imageio.v3 as iio

    from tracepolicy.data.contact_sheet import ContactSheetConfig, contact_sheet

    cfg = ContactSheetConfig(columns=2, scale=2)
    out = contact_sheet([scene["ours"]], tmp_path / "sheet.png", cfg, env=scene["env"])
    sheet = iio.imread(out)
    assert sheet.shape == (RES * 2, RES * 2 * 2, 3)  # two demos side by side, upscaled x2
    # The start dot (blue) sits where the bowl's centre of mass projects in the first frame.
    x, y = (scene["com_px"][BOWL][0] * 2).astype(int)
    r, g, b = sheet[y, x].astype(int)
    assert b > 150 and r < 100, (r, g, b)


def test_depth_labels_hold_the_rendered_depth_under_each_first_point(scene, tmp_path):
    from tracepolicy.traces import depth_at_point

    env, T1 = scene["env"], scene["T1"]
    with_depth = tmp_path / "depth.traces.hdf5"
    label_file(scene["ours"], with_depth, progress=False, env=env, depth=True)
    plain = tmp_path / "plain.traces.hdf5"
    label_file(scene["ours"], plain, progress=False, env=env)
    assert is_current(scene["ours"], with_depth, depth=True) and is_current(
        scene["ours"], with_depth
    )
    assert is_current(scene["ours"], plain) and not is_current(scene["ours"], plain, depth=True)
    with h5py.File(with_depth, "r") as f, h5py.File(scene["ours"], "r") as demos:
        assert (
            f.attrs["first_point_depth"] and "first_depth_requery" not in h5py.File(plain)["demo_0"]
        )
        g, states = f["demo_0"], demos["data/demo_0/states"][()]
        depth, q, traces = (
            g[k][()] for k in ("first_depth_requery", "query_step_requery", "trace_requery")
        )
        once = g["first_depth_once"][()]
        assert np.isfinite(depth).all() and np.all(once == once[0])
        for qs in (0, 30, T1 + 15):
            env.sim.set_state_from_flattened(states[qs])
            env.sim.forward()
            expected = depth_at_point(env.render_depth("agentview"), traces[qs, 0])
            np.testing.assert_allclose(depth[q == qs], expected, rtol=1e-6)
        # Under the bowl's image position the depth is the bowl's own surface (its inside, seen
        # from above): within the bowl's size of its centre of mass, not the table or wall behind.
        env.sim.set_state_from_flattened(states[0])
        env.sim.forward()
        model, data = env.sim.model._model, env.sim.data._data
        com = data.subtree_com[model.body(f"{BOWL}_main").id]
        gap = env.camera_model("agentview").project(com).depth - depth[0]
        assert abs(gap) < 0.06, gap
        assert depth[0] == once[0]


def test_lift_error_measures_lifted_labels_against_the_objects_paths(scene, tmp_path, monkeypatch):
    import shutil

    from tracepolicy.data import lift_error
    from tracepolicy.data.sidecar import SidecarError

    monkeypatch.setenv("TRACEPOLICY_CACHE", str(tmp_path / "cache"))
    demo = tmp_path / "demos" / scene["ours"].name
    demo.parent.mkdir()
    shutil.copy2(scene["ours"], demo)
    label_file(demo, progress=False, env=scene["env"])
    with pytest.raises(SidecarError, match="depth=true"):
        lift_error.file_errors(demo)
    label_file(demo, progress=False, env=scene["env"], depth=True)
    e = lift_error.file_errors(demo)
    T, T1 = scene["T"], scene["T1"]
    # every query of both demos follows an object (no gripper fallback here)
    assert len(e["first_m"]) == 2 * len(np.unique(query_steps(T, 15)))
    # The first point is lifted by the depth under it: on the object, within its size.
    assert np.median(e["first_m"]) < 0.05 and max(e["first_m"]) < 0.1
    # The path measured is the object's own: the bowl's whole carry from the first query.
    com = scene["com_3d"][BOWL]
    assert e["travel_m"][0] == pytest.approx(np.linalg.norm(com[T1 - 1] - com[0]), rel=1e-6)
    assert lift_error.main([f"path={demo}", f"out={tmp_path / 'out'}"]) == 0
    saved = json.loads((tmp_path / "out" / "lift_error.json").read_text())
    assert saved["files"][demo.name]["queries"] == len(e["first_m"])
    assert demo.name in (tmp_path / "out" / "lift_error.md").read_text()
