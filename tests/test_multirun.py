"""`eval.py -m`: a multirun of evaluations through the shipped launcher configs, merged by compare."""

import os
import subprocess
import sys
from pathlib import Path

import pytest
import torch

from tracepolicy.eval.compare import compare_runs, load_run
from tracepolicy.policy import PolicyConfig, TracePolicy
from tracepolicy.training.checkpoint import save_checkpoint

pytestmark = [pytest.mark.sim, pytest.mark.slow]
ROOT = Path(__file__).resolve().parents[1]
STATS = {k: {"min": [-1.0] * d, "max": [1.0] * d} for k, d in (("action", 7), ("state", 8))}


def _tiny_checkpoint(path: Path) -> Path:
    torch.manual_seed(0)
    cfg = PolicyConfig.preset(
        "smoke", cameras=["agentview"], trace_mode="none", language="none", num_inference_steps=2
    )
    env = {
        "suite": "libero_goal",
        "resolution": 32,
        "data_resolution": 32,
        "render_profile": "fast",
        "trace_schedule": {"requery_every": None},
    }
    save_checkpoint(path, 1, TracePolicy(cfg, STATS).eval(), {"env": env, "train": {}}, STATS)
    return path


def _multirun(tmp_path: Path, launcher: list[str], arms: Path) -> subprocess.CompletedProcess:
    ckpt = _tiny_checkpoint(tmp_path / "ckpt")
    cmd = [
        sys.executable,
        "eval.py",
        "-m",
        *launcher,
        f"checkpoint={ckpt}",
        "tasks=[8],[1]",  # two shards of one arm
        "label=A,B",  # two arms
        "episodes_per_task=1",
        "max_episode_steps=8",
        "videos_per_task=0",
        "progress=false",
        f"hydra.sweep.dir={tmp_path / 'sweep'}",
        f"out_dir={arms}/${{label}}/task${{tasks.0}}",
    ]
    env = {**os.environ, "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl"), "WANDB_MODE": "disabled"}
    return subprocess.run(cmd, cwd=ROOT, env=env, capture_output=True, text=True, timeout=600)


def _check_arms(arms: Path):
    assert sorted(p.name for p in arms.iterdir()) == ["A", "B"]
    assert sorted(p.name for p in (arms / "A").iterdir()) == ["task1", "task8"]
    merged = load_run(arms / "A")  # the two shards are one arm
    assert sorted(e["task_id"] for e in merged["episodes"]) == [1, 8]
    assert merged["summary"]["suites"]["libero_goal"]["episodes"] == 2
    result = compare_runs([arms / "A", arms / "B"])
    assert result["labels"] == ["A", "B"] and result["identical_episodes"]["identical"]
    assert [t["task_id"] for t in result["tasks"]] == [1, 8]


def test_multirun_in_parallel_with_the_joblib_launcher(tmp_path):
    arms = tmp_path / "arms"
    done = _multirun(tmp_path, ["hydra/launcher=parallel"], arms)
    assert done.returncode == 0, done.stderr[-3000:]
    assert "Joblib" in done.stdout + done.stderr  # hydra's joblib launcher ran the jobs
    _check_arms(arms)
    # Shards of two arms in one folder are refused, not merged.
    mixed = tmp_path / "mixed"
    mixed.mkdir()
    (arms / "A" / "task8").rename(mixed / "a8")
    (arms / "B" / "task1").rename(mixed / "b1")
    with pytest.raises(ValueError, match="not a shard of the arm .* differ in label"):
        load_run(mixed)


def test_multirun_through_submitit_with_its_local_executor(tmp_path):
    arms = tmp_path / "arms"
    done = _multirun(
        tmp_path, ["hydra/launcher=submitit_local", "hydra.launcher.timeout_min=10"], arms
    )
    assert done.returncode == 0, done.stderr[-3000:]
    assert list((tmp_path / "sweep" / ".submitit").iterdir())  # submitit's job folders
    _check_arms(arms)
