"""Kill -9 at random points, several times: training resumes bitwise, evaluation counts every episode once.

The kill times come from a seeded generator spread over start-up, the steps and the saves, so each
run of the test hits the same mix of phases.
"""

import json
import os
import signal
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from safetensors.torch import load_file

ROOT = Path(__file__).resolve().parents[1]
pytestmark = pytest.mark.slow


def _env():
    return {**os.environ, "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl"), "WANDB_MODE": "disabled"}


def _run_with_kills(cmd, done, delays, cwd=ROOT):
    """Start `cmd` again and again, killing it (SIGKILL) after each delay, then once to the end."""
    kills = 0
    for delay in delays:
        proc = subprocess.Popen(
            cmd, cwd=cwd, env=_env(), stdout=subprocess.DEVNULL, stderr=subprocess.PIPE
        )
        try:
            proc.wait(timeout=delay)
        except subprocess.TimeoutExpired:
            proc.send_signal(signal.SIGKILL)
            proc.wait()
            kills += 1
        if done():
            break
    final = subprocess.run(cmd, cwd=cwd, env=_env(), capture_output=True, text=True)
    assert final.returncode == 0, final.stderr[-2000:]
    return kills


def test_training_killed_at_random_points_resumes_bitwise(tmp_path):
    from fixtures import write_tiny_suite

    write_tiny_suite(tmp_path / "demos", tasks=(0, 1), lengths=(20, 27), size=64)
    args = [
        "preset=smoke",
        f"data.root={tmp_path / 'demos'}",
        "data.generate=false",
        "suite.tasks=[0,1]",
        "steps=40",
        "save_every=4",
        "progress=false",
    ]
    straight = tmp_path / "straight"
    subprocess.run(
        [sys.executable, "train.py", *args, f"output_dir={straight}"],
        cwd=ROOT,
        env=_env(),
        check=True,
        capture_output=True,
    )
    killed = tmp_path / "killed"
    delays = np.random.default_rng(0).uniform(4.0, 16.0, size=6)
    kills = _run_with_kills(
        [sys.executable, "train.py", *args, f"output_dir={killed}", "resume=true"],
        done=lambda: (killed / "checkpoints" / "000040").is_dir(),
        delays=delays,
    )
    assert kills >= 3  # the schedule really interrupted it
    for rel in ("model.safetensors", "training_state/model.safetensors"):
        a = load_file(straight / "checkpoints" / "000040" / rel)
        b = load_file(killed / "checkpoints" / "000040" / rel)
        assert a.keys() == b.keys() and all((a[k] == b[k]).all() for k in a), rel
    lines = [json.loads(x) for x in (killed / "metrics.jsonl").read_text().splitlines()]
    assert [x["step"] for x in lines] == list(range(1, 41))  # every step logged once
    ref = [json.loads(x)["loss"] for x in (straight / "metrics.jsonl").read_text().splitlines()]
    assert [x["loss"] for x in lines] == ref
    leftovers = [p.name for p in (killed / "checkpoints").iterdir() if p.name.startswith(".")]
    assert leftovers == []  # killed saves' temporary folders were cleaned on restart


EVAL_SCRIPT = """
import sys
import numpy as np
from tracepolicy.eval.harness import EvalSettings, evaluate
from tracepolicy.eval.policies import ScriptedPolicy

acts = np.zeros((16, 7), np.float32)
acts[:, 2] = 0.5
acts[:, 6] = -1.0
settings = EvalSettings(suite="libero_goal", tasks=[8], episodes_per_task=6, max_episode_steps=16,
                        videos_per_task=0, render_profile="fast")
evaluate(ScriptedPolicy(acts, cameras=("agentview",), resolution=32), None, settings, sys.argv[1],
         label="DP", progress=False)
"""


@pytest.mark.sim
def test_evaluation_killed_at_random_points_counts_each_episode_once(tmp_path):
    script = tmp_path / "run_eval.py"
    script.write_text(EVAL_SCRIPT)
    straight, killed = tmp_path / "straight", tmp_path / "killed"
    subprocess.run(
        [sys.executable, str(script), str(straight)],
        cwd=ROOT,
        env=_env(),
        check=True,
        capture_output=True,
    )
    delays = np.random.default_rng(1).uniform(6.0, 14.0, size=5)
    kills = _run_with_kills(
        [sys.executable, str(script), str(killed)],
        done=lambda: (
            (killed / "summary.json").is_file()
            and json.loads((killed / "summary.json").read_text())["num_episodes"] == 6
        ),
        delays=delays,
    )
    assert kills >= 2
    episodes = [json.loads(x) for x in (killed / "episodes.jsonl").read_text().splitlines()]
    assert sorted(e["init_state_id"] for e in episodes) == list(range(6))  # each once, none lost
    ref = {
        e["init_state_id"]: e
        for e in (json.loads(x) for x in (straight / "episodes.jsonl").read_text().splitlines())
    }
    for e in episodes:
        r = ref[e["init_state_id"]]
        assert (e["seed"], e["start_state_sha1"], e["success"], e["length"]) == (
            r["seed"],
            r["start_state_sha1"],
            r["success"],
            r["length"],
        )
    assert json.loads((killed / "summary.json").read_text())["num_episodes"] == 6
