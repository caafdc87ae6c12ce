"""eval.py's path end to end: configs/eval.yaml -> a saved (untrained, tiny) TracePolicy
checkpoint -> the real simulator -> results; and a trace-conditioned TracePolicy in the harness."""

import json
from pathlib import Path

import numpy as np
import pytest
import torch
from hydra import compose, initialize_config_dir
from tracepolicy.envs.libero import get_task
from tracepolicy.planners import Planner, Trace

from tracepolicy.eval.cli import run_from_config
from tracepolicy.eval.config import register_configs
from tracepolicy.eval.harness import EvalSettings, evaluate
from tracepolicy.policy import PolicyConfig, TracePolicy
from tracepolicy.training.checkpoint import save_checkpoint

pytestmark = pytest.mark.sim

CONFIGS = Path(__file__).resolve().parents[1] / "configs"
SUITE, TASK = "libero_goal", 8
STATS = {
    "action": {"min": [-1.0] * 6 + [-1.0], "max": [1.0] * 7},
    "state": {"min": [-1.0] * 8, "max": [1.0] * 8},
}


class LinePlanner(Planner):
    """A fixed horizontal line across the image centre."""

    name = "line"

    def __init__(self):
        self.calls = []

    def plan(self, image, instruction, context=None):
        self.calls.append(context.step)
        return Trace(np.stack([np.linspace(0.3, 0.7, 8), np.full(8, 0.5)], 1).astype(np.float32))


def _tiny_policy(trace_mode):
    torch.manual_seed(0)
    cfg = PolicyConfig.preset(
        "smoke",
        cameras=["agentview"],
        trace_mode=trace_mode,
        instructions=[get_task(SUITE, TASK).language],
        num_inference_steps=2,
    )
    return TracePolicy(cfg, STATS).eval()


def test_eval_config_runs_a_saved_checkpoint(tmp_path):
    torch.set_num_threads(1)
    policy = _tiny_policy("none")
    env_meta = {
        "suite": SUITE,
        "resolution": 32,
        "data_resolution": 32,
        "render_profile": "fast",
        "trace_schedule": {"requery_every": None},
    }
    save_checkpoint(tmp_path / "run", 1, policy, {"env": env_meta, "train": {}}, STATS)
    overrides = [
        f"checkpoint={tmp_path / 'run'}",
        f"tasks=[{TASK}]",
        "episodes_per_task=2",
        "max_episode_steps=16",
        "videos_per_task=0",
        f"out_dir={tmp_path / 'out'}",
        "progress=false",
    ]
    register_configs()
    with initialize_config_dir(config_dir=str(CONFIGS), version_base="1.3"):
        cfg = compose(config_name="eval", overrides=overrides)
    from omegaconf import OmegaConf

    summary = run_from_config(OmegaConf.to_container(cfg, resolve=True))
    assert summary["suites"][SUITE]["episodes"] == 2
    run = json.loads((tmp_path / "out" / "run.json").read_text())
    assert run["label"] == "DP" and run["planner"] is None
    assert run["policy"]["resolution"] == 32 and run["settings"]["render_profile"] == "fast"
    eps = [json.loads(ln) for ln in (tmp_path / "out" / "episodes.jsonl").read_text().splitlines()]
    assert [e["init_state_id"] for e in eps] == [0, 1] and all(e["length"] == 16 for e in eps)
    assert "| **libero_goal** | all |" in (tmp_path / "out" / "results.md").read_text()


def test_trace_policy_runs_with_a_planner(tmp_path):
    torch.set_num_threads(1)
    policy = _tiny_policy("tokens")
    planner = LinePlanner()
    settings = EvalSettings(
        suite=SUITE,
        tasks=[TASK],
        episodes_per_task=1,
        max_episode_steps=16,
        videos_per_task=1,
        render_profile="fast",
    )
    policy.render_resolution = 32
    summary = evaluate(policy, planner, settings, tmp_path, progress=False)
    assert policy.inference_count == 2 and len(planner.calls) == 1
    (ep,) = [json.loads(ln) for ln in (tmp_path / "episodes.jsonl").read_text().splitlines()]
    assert ep["length"] == 16 and ep["planner_queries"] == 1 and (tmp_path / ep["video"]).exists()
    assert summary["tasks"][0]["videos"] == [ep["video"]]
    # Missing a planner for a trace policy is a clear error, not a silent trace-free run.
    with pytest.raises(ValueError, match="reads traces"):
        evaluate(policy, None, settings, tmp_path / "x", progress=False)
    assert np.isfinite(summary["suites"][SUITE]["mean_length"])
