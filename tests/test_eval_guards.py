"""What an evaluation refuses instead of giving a wrong result: other weights in a resumed folder,
init states or tasks that do not exist or were never trained, a second writer in the same folder;
and what it counts: planner failures per kind in results and compare."""

import json
from importlib import metadata

import numpy as np
import pytest
import torch
from tracepolicy.envs.libero import get_task
from tracepolicy.planners import Planner, Trace

from tracepolicy.errors import ConfigError, OutputExistsError
from tracepolicy.eval.compare import markdown, write_comparison
from tracepolicy.eval.harness import EvalSettings, evaluate
from tracepolicy.eval.policies import ScriptedPolicy
from tracepolicy.eval.records import EpisodeRecord
from tracepolicy.eval.report import write_reports
from tracepolicy.policy import PolicyConfig, TracePolicy
from tracepolicy.training.checkpoint import load_policy, save_checkpoint

SUITE, TASK = "libero_goal", 8
STATS = {
    "action": {"min": [-1.0] * 7, "max": [1.0] * 7},
    "state": {"min": [-1.0] * 8, "max": [1.0] * 8},
}


def _settings(**kw):
    base = dict(
        suite=SUITE,
        tasks=[TASK],
        episodes_per_task=1,
        max_episode_steps=8,
        videos_per_task=0,
        render_profile="fast",
    )
    return EvalSettings(**{**base, **kw})


def _scripted():
    return ScriptedPolicy(np.zeros((8, 7), np.float32), cameras=("agentview",), resolution=32)


def _tiny_policy(seed, **overrides):
    torch.manual_seed(seed)
    cfg = PolicyConfig.preset(
        "smoke",
        **{
            "cameras": ["agentview"],
            "trace_mode": "none",
            "instructions": [get_task(SUITE, TASK).language],
            "num_inference_steps": 2,
        }
        | overrides,
    )
    return TracePolicy(cfg, STATS).eval()


def test_init_states_and_tasks_that_do_not_exist_are_refused_before_running(tmp_path):
    with pytest.raises(
        ConfigError, match=r"up to 50; task 8 of libero_goal has init states 0\.\.49"
    ):
        evaluate(_scripted(), None, _settings(first_init_state=49, episodes_per_task=2), tmp_path)
    with pytest.raises(ConfigError, match=r"tasks=\[99\]: \[99\] not in \[0, 10\)"):
        evaluate(_scripted(), None, _settings(tasks=[99]), tmp_path)
    assert not any(tmp_path.iterdir())  # nothing written


def test_a_task_the_policy_never_trained_on_is_refused(tmp_path):
    with pytest.raises(ConfigError, match="not trained on task 3"):
        evaluate(_tiny_policy(0), None, _settings(tasks=[3]), tmp_path)


def _trace_policy(**overrides):
    return _tiny_policy(0, trace_mode="tokens", **overrides)


class _FixedPlanner(Planner):
    name = "fixed"

    def plan(self, image, instruction, context=None):
        return Trace(np.linspace([0.3, 0.6], [0.6, 0.4], 8).astype(np.float32))


def test_trace_guidance_needs_a_policy_trained_with_trace_dropout(tmp_path):
    with pytest.raises(ConfigError, match="trace_guidance=2.0: guidance needs .*trace_dropout > 0"):
        evaluate(_trace_policy(), _FixedPlanner(), _settings(trace_guidance=2.0), tmp_path)
    assert not any(tmp_path.iterdir())  # refused before anything was written
    with pytest.raises(ConfigError, match="trace_guidance"):
        _settings(trace_guidance=-1.0)


@pytest.mark.sim
def test_trace_guidance_is_applied_and_recorded(tmp_path):
    policy = _trace_policy(trace_dropout=0.2)
    summary = evaluate(policy, _FixedPlanner(), _settings(trace_guidance=2.0), tmp_path)
    assert policy.cfg.trace_guidance == 2.0
    assert summary["run"]["settings"]["trace_guidance"] == 2.0
    # Another weight is another evaluation: the folder refuses to mix them.
    with pytest.raises(ConfigError, match=r"differs in .*settings\.trace_guidance"):
        evaluate(policy, _FixedPlanner(), _settings(trace_guidance=3.0), tmp_path)


def test_a_second_evaluation_into_the_same_folder_is_refused(tmp_path):
    import fcntl

    # Another evaluation holds the folder's OS lock (flock on its own open file description).
    with open(tmp_path / ".lock", "a") as other:
        fcntl.flock(other.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)
        with pytest.raises(OutputExistsError, match="another evaluation"):
            evaluate(_scripted(), None, _settings(), tmp_path, progress=False)
    assert not (tmp_path / "episodes.jsonl").exists()


@pytest.mark.sim
def test_a_resumed_evaluation_never_mixes_two_models(tmp_path):
    run, out = tmp_path / "run", tmp_path / "eval"
    meta = {
        "env": {"suite": SUITE, "resolution": 32, "render_profile": "fast"},
        "train": {},
    }
    save_checkpoint(run, 2, _tiny_policy(0), meta, STATS)
    evaluate(load_policy(run), None, _settings(), out, checkpoint=str(run), progress=False)
    weights = json.loads((out / "run.json").read_text())["weights"]
    assert weights["step"] == 2 and len(weights["sha256"]) == 64
    # The same weights resume (more episodes); trained further, the same path is refused.
    evaluate(load_policy(run), None, _settings(episodes_per_task=2), out, checkpoint=str(run))
    save_checkpoint(run, 4, _tiny_policy(1), meta, STATS)
    with pytest.raises(
        OutputExistsError, match=r"other weights \(step 2.*now resolves to \(step 4"
    ):
        evaluate(load_policy(run), None, _settings(episodes_per_task=3), out, checkpoint=str(run))
    lines = (out / "episodes.jsonl").read_text().splitlines()
    assert len(lines) == 2


@pytest.mark.sim
def test_an_evaluation_records_its_software_and_a_resume_under_other_software_warns(
    tmp_path, capsys
):
    out = tmp_path / "eval"
    evaluate(_scripted(), None, _settings(), out, progress=False)
    run = json.loads((out / "run.json").read_text())
    assert run["stack"]["packages"]["mujoco"] == metadata.version("mujoco")
    # Resumed under another mujoco: the run goes on (same protocol), and says what differs.
    run["stack"]["packages"]["mujoco"] = "0.0.1"
    (out / "run.json").write_text(json.dumps(run))
    capsys.readouterr()
    evaluate(_scripted(), None, _settings(episodes_per_task=2), out, progress=False)
    err = capsys.readouterr().err
    assert f"mujoco 0.0.1 vs {metadata.version('mujoco')}" in err and str(out) in err
    assert len((out / "episodes.jsonl").read_text().splitlines()) == 2
    # The folder keeps the stack it started under and records what changed, for compare to warn.
    for name in ("run.json", "summary.json"):
        saved = json.loads((out / name).read_text())
        saved = saved.get("run", saved)
        assert saved["stack"]["packages"]["mujoco"] == "0.0.1", name
        assert saved["mixed_stack"] == [f"mujoco 0.0.1 vs {metadata.version('mujoco')}"], name
    assert (
        "WARNING: resumed under other software: mujoco 0.0.1 vs" in (out / "results.md").read_text()
    )


def _fake_run(folder, label, failures, queries=100, kind="error", repaired=0):
    eps = []
    for k in range(4):
        eps.append(
            EpisodeRecord(
                suite=SUITE,
                task_id=TASK,
                task_name="t",
                init_state_id=k,
                seed=k,
                success=k % 2 == 0,
                length=10,
                limit=300,
                planner_queries=queries // 4,
                planner_failures=failures // 4,
                planner_failure_kinds={kind: failures // 4} if failures else {},
                planner_repaired=repaired,
                policy_error="non-finite actions at step 3" if k == 3 else None,
            ).to_dict()
        )
    folder.mkdir()
    (folder / "episodes.jsonl").write_text("".join(json.dumps(e) + "\n" for e in eps))
    run = {"label": label, "policy": {"trace_mode": "tokens"}, "planner": {"name": "x"}}
    run["settings"] = {"limit": 300, "seed": 0, "requery_every": None, "num_envs": 1}
    return write_reports(folder, run, eps)


def test_planner_failures_show_per_arm_and_warn_above_five_percent(tmp_path, capsys):
    from tracepolicy.eval.cli import main

    ok = _fake_run(tmp_path / "ok", "DP+ok", failures=4, repaired=1)
    down = _fake_run(tmp_path / "down", "DP+down", failures=100, kind="error")
    assert not ok["warnings"] and "failed on 100 of 100 queries" in down["warnings"][0]
    results = (tmp_path / "down" / "results.md").read_text()
    assert "100 (error 100)" in results and "WARNING" in results and "policy errors" in results
    result = write_comparison([tmp_path / "ok", tmp_path / "down"], tmp_path / "cmp")
    assert result["planner"]["DP+down"]["planner_failure_kinds"] == {"error": 100}
    assert result["planner"]["DP+ok"]["planner_repaired"] == 4
    md = markdown(result)
    assert "| DP+down | 100 | 100 | 0 | 100 | 0 | 0 | 0 | 0 | 1 |" in md
    assert "WARNING: DP+down: the planner failed on 100 of 100" in md
    main(["compare", str(tmp_path / "ok"), str(tmp_path / "down"), "--out", str(tmp_path / "c2")])
    assert "warning: DP+down" in capsys.readouterr().err
