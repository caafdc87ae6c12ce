"""Every file kind the library reads, damaged, gives one line naming the file (a UserError); the
command lines print user errors as one line with exit status 2, and bugs keep their traceback."""

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
from fixtures import write_tiny_suite

from tracepolicy.errors import BadFileError, UserError, report_user_errors
from tracepolicy.eval.records import EpisodeLog
from tracepolicy.policy import PolicyConfig, TracePolicy
from tracepolicy.training.checkpoint import load_checkpoint, save_checkpoint
from tracepolicy.training.dataset import DemoDataset

ROOT = Path(__file__).resolve().parents[1]
STATS = {
    "action": {"min": [-1.0] * 7, "max": [1.0] * 7},
    "state": {"min": [-1.0] * 8, "max": [1.0] * 8},
}


def _truncate(path: Path, keep: float = 0.5) -> None:
    data = path.read_bytes()
    path.write_bytes(data[: int(len(data) * keep)])


def _one_line_naming(exc: BaseException, path: Path) -> None:
    assert isinstance(exc, UserError), type(exc)
    msg = str(exc)
    assert "\n" not in msg and str(path) in msg, msg


@pytest.fixture()
def demo(tmp_path):
    (path,) = write_tiny_suite(tmp_path / "demos", tasks=(0,), size=32)
    return path


@pytest.fixture()
def checkpoint(tmp_path):
    torch.manual_seed(0)
    cfg = PolicyConfig.preset("smoke", cameras=["agentview"], trace_mode="none", language="none")
    return save_checkpoint(tmp_path / "run", 1, TracePolicy(cfg, STATS), {"env": {}}, STATS)


def test_a_truncated_demo_file_names_the_file(demo):
    _truncate(demo)
    with pytest.raises(BadFileError) as err:
        DemoDataset([demo], image_size=32, require_traces=False, progress=False)
    _one_line_naming(err.value, demo)


def test_a_truncated_trace_sidecar_names_the_file(demo):
    sidecar = demo.with_name(demo.stem + ".traces.hdf5")
    _truncate(sidecar)
    with pytest.raises(BadFileError) as err:
        DemoDataset([demo], image_size=32, require_traces=True, progress=False)
    _one_line_naming(err.value, sidecar)


@pytest.mark.parametrize("name", ["model.safetensors", "config.json", "stats.json"])
def test_a_damaged_checkpoint_file_names_the_file(checkpoint, name):
    _truncate(checkpoint / name, keep=0.3)
    with pytest.raises(BadFileError) as err:
        load_checkpoint(checkpoint)
    _one_line_naming(err.value, checkpoint / name)


def test_a_corrupt_episode_log_names_the_line(tmp_path):
    log = tmp_path / "episodes.jsonl"
    good = json.dumps({"suite": "libero_goal", "task_id": 0, "init_state_id": 0})
    log.write_text(
        good + "\n{not json\n" + good.replace('"init_state_id": 0', '"init_state_id": 1') + "\n"
    )
    with pytest.raises(BadFileError, match=":2: corrupt episode record") as err:
        EpisodeLog(log)
    _one_line_naming(err.value, log)
    log.write_text(good + "\n" + good + "\n")
    with pytest.raises(BadFileError, match="recorded twice"):
        EpisodeLog(log)


def test_user_errors_exit_2_in_one_line_and_bugs_keep_their_traceback(capsys):
    @report_user_errors
    def refuses():
        raise BadFileError("x.json: not valid JSON")

    with pytest.raises(SystemExit) as stop:
        refuses()
    assert stop.value.code == 2 and capsys.readouterr().err == "error: x.json: not valid JSON\n"

    @report_user_errors
    def bug():
        return np.zeros(2)[5]

    with pytest.raises(IndexError):
        bug()


def _run(*args, cwd=ROOT):
    env = {**os.environ, "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl"), "WANDB_MODE": "disabled"}
    return subprocess.run([sys.executable, *args], cwd=cwd, capture_output=True, text=True, env=env)


@pytest.mark.slow  # each case starts a Python with torch and hydra (~10 s on 2 cores)
@pytest.mark.parametrize(
    ("args", "words"),
    [
        (["train.py", "preset=smoke", "batch_size=0"], "batch_size=0: expected a positive integer"),
        (["train.py", "preset=smoke", "data.demos_per_task=0"], "data.demos_per_task=0"),
        (["eval.py"], "checkpoint= is required"),
        (["eval.py", "checkpoint=/nonexistent/run"], "no checkpoint at /nonexistent/run"),
    ],
)
def test_command_line_user_errors_are_one_line(args, words, tmp_path):
    out = _run(*args, f"hydra.run.dir={tmp_path}")
    assert out.returncode == 2, out.stderr
    lines = [ln for ln in out.stderr.splitlines() if ln.startswith("error:")]
    assert len(lines) == 1 and words in lines[0], out.stderr
    assert "Traceback" not in out.stderr


@pytest.mark.slow
def test_eval_command_line_names_bad_tasks_and_truncated_weights(checkpoint, tmp_path):
    out = _run("eval.py", f"checkpoint={checkpoint}", "tasks=7", f"hydra.run.dir={tmp_path}")
    assert out.returncode == 2 and "tasks=7: expected null (every task) or a list" in out.stderr
    _truncate(checkpoint / "model.safetensors")
    out = _run("eval.py", f"checkpoint={checkpoint}", f"hydra.run.dir={tmp_path}")
    assert out.returncode == 2 and "model.safetensors: not a readable safetensors" in out.stderr
    assert "Traceback" not in out.stderr


@pytest.mark.slow
def test_planner_command_line_with_the_server_down_is_one_line(tmp_path):
    from PIL import Image

    Image.fromarray(np.zeros((32, 32, 3), np.uint8)).save(tmp_path / "f.png")
    out = _run(
        "-m",
        "tracepolicy.planners.embodied_r1",
        "--image",
        str(tmp_path / "f.png"),
        "--instruction",
        "x",
        "--base-url",
        "http://127.0.0.1:9/v1",
    )
    assert out.returncode == 2 and out.stderr.startswith("error:") and "Traceback" not in out.stderr
    assert len(out.stderr.strip().splitlines()) == 1
