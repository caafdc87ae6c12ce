"""A checkpoint evaluated on another suite (a perturbation of its own): its tasks are mapped to the
evaluated suite's by instruction (or name and goal), a task without a counterpart is refused, and
run.json / results.md record both suites."""

import json
from pathlib import Path

import pytest
from fixtures import save_tiny_checkpoint
from hydra import compose, initialize_config_dir
from omegaconf import OmegaConf
from tracepolicy.envs.libero import get_task

from tracepolicy.errors import ConfigError
from tracepolicy.eval.cli import cross_suite_tasks, run_from_config
from tracepolicy.eval.config import register_configs

CONFIGS = Path(__file__).resolve().parents[1] / "configs"
TRAINED, TASK = "libero_goal", 8  # put the bowl on the plate


def test_trained_tasks_map_to_their_counterparts_and_back():
    assert cross_suite_tasks(TRAINED, [1, TASK], "libero_goal_swap", None) == {1: 1, TASK: TASK}
    # libero_object_with_mug orders its tasks by file name: evaluated id 4 is trained task 1.
    mug = cross_suite_tasks("libero_object", [0, 1], "libero_object_with_mug", None)
    assert mug == {0: 0, 4: 1}
    assert cross_suite_tasks("libero_object", [0, 1], "libero_object_with_mug", [4]) == {4: 1}
    with pytest.raises(
        ConfigError, match=r"task 1 of libero_object_with_mug .*task 3 of libero_object"
    ):
        cross_suite_tasks("libero_object", [0, 1], "libero_object_with_mug", [1])
    # libero_goal_task keeps the file names but changes every goal: no counterpart.
    with pytest.raises(ConfigError, match=r"task 8 of libero_goal \('put the bowl on the plate'\)"):
        cross_suite_tasks(TRAINED, [TASK], "libero_goal_task", None)


def _eval(checkpoint, out_dir, *overrides):
    register_configs()
    with initialize_config_dir(config_dir=str(CONFIGS), version_base="1.3"):
        cfg = compose(
            config_name="eval",
            overrides=[
                f"checkpoint={checkpoint}",
                "episodes_per_task=1",
                "max_episode_steps=8",
                "videos_per_task=0",
                f"out_dir={out_dir}",
                "progress=false",
                *overrides,
            ],
        )
    return run_from_config(OmegaConf.to_container(cfg, resolve=True))


@pytest.fixture
def goal_checkpoint(tmp_path):
    env = {
        "suite": TRAINED,
        "tasks": [TASK],
        "resolution": 32,
        "data_resolution": 32,
        "render_profile": "fast",
        "trace_schedule": {"requery_every": None},
    }
    save_tiny_checkpoint(tmp_path / "run", env, [get_task(TRAINED, TASK).language])
    return tmp_path / "run"


def test_a_task_without_a_counterpart_is_refused_before_any_episode(goal_checkpoint, tmp_path):
    with pytest.raises(ConfigError, match=r"task 8 of libero_goal .* libero_goal_task"):
        _eval(goal_checkpoint, tmp_path / "out", "suite=libero_goal_task")
    assert not (tmp_path / "out").exists()


@pytest.mark.sim
def test_a_libero_goal_checkpoint_runs_on_libero_goal_swap(goal_checkpoint, tmp_path):
    summary = _eval(goal_checkpoint, tmp_path / "out", "suite=libero_goal_swap")
    assert summary["suites"]["libero_goal_swap"]["episodes"] == 1
    (ep,) = [
        json.loads(ln) for ln in (tmp_path / "out" / "episodes.jsonl").read_text().splitlines()
    ]
    assert (ep["suite"], ep["task_id"], ep["length"]) == ("libero_goal_swap", TASK, 8)
    run = json.loads((tmp_path / "out" / "run.json").read_text())
    assert run["settings"]["suite"] == "libero_goal_swap" and run["settings"]["tasks"] == [TASK]
    assert run["trained_on"] == {"suite": TRAINED, "tasks": {str(TASK): TASK}}
    md = (tmp_path / "out" / "results.md").read_text()
    assert (
        "trained on: `libero_goal`, evaluated on: `libero_goal_swap` (evaluated task <- trained task: 8 <- 8)"
        in md
    )
