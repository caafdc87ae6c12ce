"""Kill -9 at random points, several times: training resumes bitwise, evaluation counts every episode once.

Each kill waits for a seeded progress mark (a number of logged steps or finished episodes), then a
seeded jitter, so it lands mid-step, mid-save or mid-episode on a machine of any speed; the first
kill of each schedule lands in start-up.
"""

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from safetensors.torch import load_file

ROOT = Path(__file__).resolve().parents[1]
pytestmark = pytest.mark.slow


def _env():
    return {**os.environ, "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl"), "WANDB_MODE": "disabled"}


def _count_lines(path: Path) -> int:
    try:
        return path.read_text().count("\n")
    except FileNotFoundError:
        return 0


def _run_with_kills(cmd, done, progress, marks, jitter, rng, cwd=ROOT):
    """Start `cmd` again and again; kill it (SIGKILL) once `progress()` reaches each mark plus a jitter.

    A mark of 0 kills during start-up. Marks must rise, so every restart has new work to lose.
    Returns how many kills hit a running process; the last start runs to the end.
    """
    kills = 0
    for mark in marks:
        proc = subprocess.Popen(
            cmd, cwd=cwd, env=_env(), stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL
        )
        while proc.poll() is None and progress() < mark:
            time.sleep(0.01)
        time.sleep(rng.uniform(0.0, jitter))
        if proc.poll() is None:
            proc.send_signal(signal.SIGKILL)
            kills += 1
        proc.wait()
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
    rng = np.random.default_rng(0)
    marks = [0, *sorted(rng.choice(np.arange(1, 40), size=5, replace=False))]
    kills = _run_with_kills(
        [sys.executable, "train.py", *args, f"output_dir={killed}", "resume=true"],
        done=lambda: (killed / "checkpoints" / "000040").is_dir(),
        progress=lambda: _count_lines(killed / "metrics.jsonl"),
        marks=marks,
        jitter=0.3,  # a smoke step takes ~0.1-0.3 s: kills land in steps and saves alike
        rng=rng,
    )
    assert kills >= 4  # the schedule really interrupted it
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
    rng = np.random.default_rng(1)
    kills = _run_with_kills(
        [sys.executable, str(script), str(killed)],
        done=lambda: (
            (killed / "summary.json").is_file()
            and json.loads((killed / "summary.json").read_text())["num_episodes"] == 6
        ),
        progress=lambda: _count_lines(killed / "episodes.jsonl"),
        marks=[0, 1, 3, 4],
        jitter=0.5,  # an episode of 16 steps takes about as long: kills land mid-episode
        rng=rng,
    )
    assert kills >= 3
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
