"""The learned planner on small files in the real formats (official HDF5 layout + label sidecar)."""

import json
import zlib

import h5py
import numpy as np
import pytest
import torch
from tracepolicy.planners import PlanContext, make_planner
from tracepolicy.planners.learned import (
    LearnedPlanner,
    load_model,
    load_samples,
    main,
    parse_id_list,
    pixel_errors,
    predict,
)

from tracepolicy.data.hdf5 import DemoData, write_demo_file
from tracepolicy.images import from_upright
from tracepolicy.paths import trace_sidecar

K, T, SIZE = 15, 45, 128
TASKS = {
    "put_the_block_on_the_left_plate": ("put the red block on the left plate", (0.2, 0.75)),
    "put_the_block_on_the_right_plate": ("put the red block on the right plate", (0.8, 0.75)),
}


YY, XX = np.mgrid[0:SIZE, 0:SIZE] + 0.5  # pixel centres
TABLE = np.stack([90 + 20 * np.sin(XX / 9.0), 80 + 10 * np.cos(YY / 7.0), 70 + 0 * XX], -1).astype(
    np.uint8
)
for _px in (0.2, 0.8):
    TABLE[np.hypot(XX - _px * SIZE, YY - 0.75 * SIZE) < 12] = (220, 220, 220)


def _frame(obj_xy):
    """A 128x128 upright frame: textured table, two plates, the red block at obj_xy (normalised)."""
    img = TABLE.copy()
    x, y = obj_xy[0] * SIZE, obj_xy[1] * SIZE
    img[(abs(XX - x) < 5) & (abs(YY - y) < 5)] = (230, 30, 30)
    return img


def _write_task(folder, name, instruction, target, convention, n_demos=10):
    rng = np.random.default_rng(zlib.crc32(name.encode()))  # stable across runs
    demos, labels = [], []
    for i in range(n_demos):
        start = rng.uniform([0.3, 0.2], [0.7, 0.45])
        alpha = np.linspace(0, 1, T)[:, None]
        path = start + alpha * (np.asarray(target) - start)  # object position at every step
        frames = np.stack([_frame(p) for p in path])
        q = (np.arange(T) // K) * K
        traces = np.stack([np.linspace(path[t], target, 8) for t in q]).astype(np.float32)
        obs = {
            "agentview_rgb": from_upright(frames, convention),
            "eye_in_hand_rgb": np.zeros((T, 32, 32, 3), np.uint8),
            "gripper_states": np.zeros((T, 2)),
            "joint_states": np.zeros((T, 7)),
            "ee_states": np.zeros((T, 6)),
            "ee_pos": np.zeros((T, 3)),
            "ee_ori": np.zeros((T, 3)),
        }
        attrs = {
            "num_samples": T,
            "model_file": "<mujoco/>",
            "init_state": np.zeros(10),
            "init_state_id": i,
        }
        demos.append(
            DemoData(
                np.zeros((T, 7)),
                np.zeros((T, 10)),
                obs,
                np.zeros(T),
                np.zeros(T),
                np.zeros((T, 9)),
                attrs,
            )
        )
        labels.append((traces, q, np.repeat(traces[:1], T, 0)))
    data_attrs = {
        "env_args": {"env_name": "Libero_Tabletop_Manipulation"},
        "problem_info": {
            "problem_name": "libero_tabletop_manipulation",
            "language_instruction": instruction,
        },
        "bddl_file_name": f"libero_goal/{name}.bddl",
        "bddl_file_content": "(define)",
    }
    if convention == "upright":
        data_attrs["tracepolicy_image_convention"] = "upright"
    path = write_demo_file(folder / f"{name}_demo.hdf5", demos, data_attrs)
    with h5py.File(trace_sidecar(path), "w") as f:
        f.attrs.update(
            camera="agentview",
            image_convention="upright",
            coords="normalized_xy",
            requery_every=K,
            source_file=path.name,
            labeller_version="test",
        )
        for i, (tr, q, once) in enumerate(labels):
            g = f.create_group(f"demo_{i}")
            g["trace_requery"], g["query_step_requery"] = tr, q.astype(np.int32)
            g["trace_once"], g["query_step_once"] = once, np.zeros(T, np.int32)
            g["stage_id"], g["fallback"] = np.zeros(T, np.int32), np.zeros(T, bool)
            g.attrs["stages"] = "[]"
            g.attrs["complete"] = True
    return path


@pytest.fixture(scope="module")
def data_dir(tmp_path_factory):
    folder = tmp_path_factory.mktemp("libero_goal")
    # One file in our upright convention, one upstream-style (raw, no convention attribute).
    for (name, (instr, target)), conv in zip(TASKS.items(), ("upright", "raw"), strict=True):
        _write_task(folder, name, instr, target, conv)
    return folder


def test_samples_are_query_frames_upright_with_their_labels(data_dir):
    s = load_samples([data_dir], image_size=SIZE)
    assert len(s) == 2 * 10 * 3 and sorted(set(s.steps.tolist())) == [0, 15, 30]
    assert s.resolution == (SIZE, SIZE)
    # The red block sits at the trace's first point in every frame, in both conventions.
    for img, tr in zip(s.images[::7], s.traces[::7], strict=True):
        ys, xs = np.nonzero((img[..., 0] > 200) & (img[..., 1] < 60))
        np.testing.assert_allclose([xs.mean() + 0.5, ys.mean() + 0.5], tr[0] * SIZE, atol=1.0)
    assert set(s.instructions) == {instr for instr, _ in TASKS.values()}


def test_missing_sidecar_is_a_clear_error(tmp_path, data_dir):
    lone = tmp_path / "x_demo.hdf5"
    lone.write_bytes((data_dir / "put_the_block_on_the_left_plate_demo.hdf5").read_bytes())
    with pytest.raises(FileNotFoundError, match="x_demo.traces.hdf5"):
        load_samples([lone], image_size=32)


def test_train_reduces_error_checkpoint_reloads_and_resumes(data_dir, tmp_path, capsys):
    torch.set_num_threads(1)
    ckpt = tmp_path / "ckpt"
    args = [
        "train",
        "--data",
        str(data_dir),
        "--out",
        str(ckpt),
        "--image-size",
        "32",
        "--batch-size",
        "32",
        "--lr",
        "3e-3",
        "--val-init-states",
        "8-9",
        "--eval-every",
        "0",
    ]
    assert main([*args, "--steps", "1"]) == 0
    untrained = json.loads((ckpt / "config.json").read_text())["metrics"]
    assert main([*args, "--steps", "100"]) == 0  # resumes from step 1
    config = json.loads((ckpt / "config.json").read_text())
    m = config["metrics"]
    assert config["step"] == 100 and config["val_init_states"] == [8, 9]
    assert m["val"]["num_traces"] == 2 * 2 * 3
    assert m["train"]["rmse_px"] < 0.5 * untrained["train"]["rmse_px"]
    assert m["val"]["rmse_px"] < 0.7 * untrained["val"]["rmse_px"]
    assert m["val"]["mae_px"] <= m["val"]["rmse_px"] + 1e-6
    assert (
        m["val"]["rmse_px"] < m["val_mean_trace_baseline"]["rmse_px"]
    )  # better than a constant trace
    assert m["latency"]["median_s"] < 0.5

    # The checkpoint evaluates alone, and as a planner built by name.
    model, _ = load_model(ckpt)
    s = load_samples([data_dir], image_size=32)
    val = s.subset(np.isin(s.init_state_ids, [8, 9]))
    again = pixel_errors(predict(model, val.images, val.instructions), val.traces, s.resolution)
    assert again["rmse_px"] == pytest.approx(m["val"]["rmse_px"], rel=1e-4)
    planner = make_planner("learned", checkpoint=str(ckpt))
    assert isinstance(planner, LearnedPlanner)
    full = load_samples([data_dir], image_size=SIZE)
    trace = planner.plan(full.images[0], full.instructions[0], PlanContext(step=0))
    assert trace.valid and trace.points.shape == (8, 2) and trace.latency_s > 0
    batch = planner.plan_batch([planner_request(full, i) for i in range(4)])
    np.testing.assert_allclose(batch[0].points, trace.points, atol=1e-5)
    assert planner.identity()["settings"]["weights_sha256"]

    capsys.readouterr()
    assert main(["evaluate", "--checkpoint", str(ckpt), "--data", str(data_dir)]) == 0
    report = json.loads(capsys.readouterr().out)
    assert report["val_init_states"] == [8, 9] and report["rmse_px"] == pytest.approx(
        m["val"]["rmse_px"], rel=1e-4
    )
    # Init states the data does not hold: one line naming the option and what the data holds.
    with pytest.raises(SystemExit) as stop:
        main(
            [
                "evaluate",
                "--checkpoint",
                str(ckpt),
                "--data",
                str(data_dir),
                "--val-init-states",
                "40-41",
            ]
        )
    errors = [ln for ln in capsys.readouterr().err.splitlines() if ln.startswith("error:")]
    assert stop.value.code == 2 and len(errors) == 1, errors
    assert errors[0].startswith("error: --val-init-states: no frames from init states [40, 41]")
    assert "(found [0, 1," in errors[0]


def planner_request(samples, i):
    from tracepolicy.planners import PlanRequest

    return PlanRequest(
        samples.images[i], samples.instructions[i], PlanContext(step=int(samples.steps[i]))
    )


def test_id_lists():
    assert parse_id_list("40-44,48") == [40, 41, 42, 43, 44, 48]
    assert parse_id_list("auto") is None
    with pytest.raises(ValueError, match="init-state list"):
        parse_id_list("forty")


def test_shift_augmentation_moves_the_trace_with_the_image():
    from tracepolicy.planners.learned import random_shift

    img = np.zeros((4, 32, 32, 3), np.uint8)
    img[:, 10:12, 20:22] = 255  # marker centred at continuous (21, 11)
    trace = np.tile(np.array([[21 / 32, 11 / 32]], np.float32), (4, 8, 1))
    out, moved = random_shift(
        torch.from_numpy(img), torch.from_numpy(trace), 3, torch.Generator().manual_seed(1)
    )
    for im, tr in zip(out.numpy(), moved.numpy(), strict=True):
        ys, xs = np.nonzero(im[..., 0] > 127)
        np.testing.assert_allclose([xs.mean() + 0.5, ys.mean() + 0.5], tr[0] * 32, atol=1e-5)
    assert not np.allclose(moved.numpy(), trace)  # it did move something
