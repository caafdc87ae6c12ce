"""The shell entry points: scripts/main.sh and scripts/experiment.sh, run with DRY_RUN=1.

A dry run executes everything but the steps' commands (which it prints): the variables' defaults, the
counterpart tasks of extra suites, the refusal of overlapping init states. It catches a script that no
longer runs at all before a user spends half an hour finding out.
"""

import os
import subprocess
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def dry_run(script, tmp_path, **variables):
    env = {
        k: v for k, v in os.environ.items() if k not in ("STEPS", "TASKS", "SUITE", "EXTRA_SUITES")
    }
    env.update(
        DRY_RUN="1",
        TRACEPOLICY_CACHE=str(tmp_path / "cache"),
        OUT=str(tmp_path / "out"),
        **variables,
    )
    result = subprocess.run(
        ["bash", str(ROOT / "scripts" / script)],
        cwd=ROOT,
        env=env,
        capture_output=True,
        text=True,
        timeout=300,
    )
    commands = [line[2:] for line in result.stdout.splitlines() if line.startswith("+ ")]
    return result, commands


def test_the_main_job_runs_every_step_at_its_default(tmp_path):
    result, commands = dry_run("main.sh", tmp_path)
    assert result.returncode == 0, result.stderr
    generate = [c for c in commands if " tracepolicy.data generate " in c]
    assert len(generate) == 1 and "suite=libero_goal tasks=[1,8] demos_per_task=10" in generate[0]
    train = [c for c in commands if " train.py " in c]
    assert len(train) == 2
    assert all(
        "policy.language=none" in c and "steps=1000" in c and "batch_size=64" in c for c in train
    )
    assert "trace=none" in train[0] and "trace=tokens_gripper suite.requery_every=null" in train[1]
    evals = [c for c in commands if " eval.py " in c]
    assert [("planner=oracle" in c, "planner=learned" in c) for c in evals] == [
        (False, False),
        (True, False),
        (False, True),
    ]
    assert all("first_init_state=0" in c and "episodes_per_task=10" in c for c in evals)
    assert any(" tracepolicy.eval compare " in c for c in commands)


def test_extra_suites_get_their_counterpart_tasks_and_join_the_planners_data(tmp_path):
    result, commands = dry_run(
        "experiment.sh",
        tmp_path,
        SUITE="libero_goal_swap",
        TASKS="[8,9]",
        EXTRA_SUITES="libero_goal",
    )
    assert result.returncode == 0, result.stderr
    generate = [c for c in commands if " tracepolicy.data generate " in c]
    assert [c.split()[4:6] for c in generate] == [
        ["suite=libero_goal_swap", "tasks=[8,9]"],
        ["suite=libero_goal", "tasks=[8,9]"],
    ]
    datasets = tmp_path / "cache" / "datasets"
    planner = next(c for c in commands if " tracepolicy.planners.learned train " in c)
    assert f"--data {datasets / 'libero_goal_swap'} {datasets / 'libero_goal'} --out" in planner
    assert all("data.extra_suites=[libero_goal]" in c for c in commands if " train.py " in c)


def test_demo_init_states_that_are_evaluated_are_refused(tmp_path):
    result, commands = dry_run("experiment.sh", tmp_path, DEMO_INITS="[3,4,12]", EPISODES="5")
    assert result.returncode != 0
    assert "DEMO_INITS and the evaluation init states overlap at [3, 4]" in result.stderr
    assert commands == []


def test_seeds_runs_the_experiment_once_per_seed_and_pools_the_arms(tmp_path):
    result, commands = dry_run("seeds.sh", tmp_path, SEEDS="0 3", STEPS="40")
    assert result.returncode == 0, result.stderr
    out = tmp_path / "out"
    train = [c for c in commands if " train.py " in c]
    assert len(train) == 4
    for c, s in zip(train, (0, 0, 3, 3), strict=True):
        assert f" seed={s} " in c and f"output_dir={out}/seed{s}/train_dp" in c
    planners = [c for c in commands if " tracepolicy.planners.learned train " in c]
    assert len(planners) == 2
    assert all(c.endswith(f"--seed {s} --threads 2") for c, s in zip(planners, (0, 3), strict=True))
    pooled = commands[-1]
    assert " tracepolicy.eval seeds " in pooled and pooled.endswith(f"--out {out}/seeds")
    arms = pooled.split(" --arm ")[1:]
    assert arms[0].split() == ["DP", f"{out}/seed0/eval_40steps_dp", f"{out}/seed3/eval_40steps_dp"]
    assert arms[1].split()[0] == "DP+oracle" and arms[2].split()[0] == "DP+learned"


def test_a_sharded_evaluation_runs_every_arm_per_init_state_range_and_compares_each(tmp_path):
    result, commands = dry_run("experiment.sh", tmp_path, EPISODES="10", EVAL_SHARD="4")
    assert result.returncode == 0, result.stderr
    ev = tmp_path / "out" / "eval_800steps"
    evals = [c for c in commands if " eval.py " in c]
    shards = [("init000to003", 0, 4), ("init004to007", 4, 4), ("init008to009", 8, 2)]
    expected = [
        (f"{ev}_{arm}/{name}", first, n)
        for name, first, n in shards
        for arm in ("dp", "dp_trace", "dp_learned")
    ]
    got = [
        (
            c.split("out_dir=")[1].split()[0],
            int(c.split("first_init_state=")[1].split()[0]),
            int(c.split("episodes_per_task=")[1].split()[0]),
        )
        for c in evals
    ]
    assert got == expected
    assert ["videos_per_task=1" in c for c in evals] == [True] * 3 + [False] * 6
    compares = [c for c in commands if " tracepolicy.eval compare " in c]
    # after the first two shards and at the end, always over the arms' folders of shards
    assert len(compares) == 3
    assert all(f" {ev}_dp {ev}_dp_trace {ev}_dp_learned " in c for c in compares)


def test_a_rerun_compares_only_after_the_shard_an_arm_has_begun(tmp_path):
    """Shards finished before are passed over; comparing right after them would set the extra
    episodes of an arm that has begun the next shard beside arms without them."""
    ev = tmp_path / "out" / "eval_800steps"
    (tmp_path / "out" / "eval_800steps_dp" / "init004to007").mkdir(parents=True)
    result, commands = dry_run("experiment.sh", tmp_path, EPISODES="10", EVAL_SHARD="4")
    assert result.returncode == 0, result.stderr
    assert "the shard from init state 4 has begun; comparing after it" in result.stdout
    order = [
        c.split("out_dir=")[1].split()[0] if " eval.py " in c else "compare"
        for c in commands
        if " eval.py " in c or " tracepolicy.eval compare " in c
    ]
    assert order.index("compare") == order.index(f"{ev}_dp_learned/init004to007") + 1
    assert order.count("compare") == 2


def test_a_shard_size_that_is_not_a_count_is_refused(tmp_path):
    result, commands = dry_run("experiment.sh", tmp_path, EVAL_SHARD="0")
    assert result.returncode == 2
    assert "EVAL_SHARD=0; expected a number of init states >= 1" in result.stderr
    assert commands == []
