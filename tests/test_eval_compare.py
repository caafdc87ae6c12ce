"""The compare table, JSON and chart from two small result files; episode-identity checks."""

import json

import numpy as np
import pytest
from PIL import Image

from tracepolicy.eval.compare import compare_runs, load_run, markdown, write_comparison
from tracepolicy.eval.records import EpisodeLog, EpisodeRecord
from tracepolicy.eval.report import write_reports


def _write_run(
    folder,
    label,
    successes_by_task,
    suite="libero_goal",
    seed_offset=0,
    digest="abc",
    half_done=None,  # two goal conditions per task: failures with k in half_done met one of them
    others=None,  # {init state k: the other tasks of the scene episode k did}; None: not recorded
    first_init=0,
    stack=None,  # the software it ran under (tracepolicy.stack); None: not recorded
    **settings,  # more run settings, e.g. videos_per_task
):
    log = EpisodeLog(folder / "episodes.jsonl")
    for task_id, wins in successes_by_task.items():
        for k, win in enumerate(wins):
            log.append(
                EpisodeRecord(
                    suite=suite,
                    task_id=task_id,
                    task_name=f"task_{task_id}",
                    init_state_id=first_init + k,
                    seed=1000 * task_id + first_init + k + seed_offset,
                    success=bool(win),
                    length=120 if win else 300,
                    limit=300,
                    start_state_sha1=f"{digest}{task_id}{k}",
                    goals_met_max=None if half_done is None else 2 if win else int(k in half_done),
                    goals_total=None if half_done is None else 2,
                    other_tasks_done=None if others is None else others.get(k, []),
                )
            )
    run = {
        "policy": {"trace_mode": "none"},
        "planner": None,
        "checkpoint": None,
        "label": label,
        "extra": {},
        "settings": {
            "suite": suite,
            "limit": 300,
            "seed": 0,
            "num_envs": 1,
            "render_profile": "libero",
            "requery_every": None,
            "first_init_state": first_init,
            "episodes_per_task": max(len(w) for w in successes_by_task.values()),
            **settings,
        },
    }
    if stack is not None:
        run["stack"] = stack
    write_reports(folder, run, log.records())
    return folder


@pytest.fixture
def two_runs(tmp_path):
    dp = _write_run(tmp_path / "dp", "DP", {0: [1, 0, 0, 0, 0, 1, 0, 0, 1, 0], 1: [1] * 8 + [0, 0]})
    tr = _write_run(tmp_path / "trace", "DP+trace", {0: [1] * 8 + [0, 0], 1: [1] * 10})
    return dp, tr


def test_compare_table_from_two_result_files(two_runs, tmp_path):
    result = write_comparison(list(two_runs), tmp_path / "cmp")
    assert result["labels"] == ["DP", "DP+trace"]
    assert result["identical_episodes"]["identical"]
    t0 = result["tasks"][0]["arms"]
    assert t0["DP"]["successes"] == 3 and t0["DP+trace"]["successes"] == 8
    assert t0["DP+trace"]["ci95"] == pytest.approx([0.490, 0.943], abs=5e-4)
    suite = result["suites"]["libero_goal"]
    assert suite["DP"]["success_rate"] == pytest.approx(11 / 20)
    assert suite["DP+trace"]["success_rate"] == pytest.approx(18 / 20)
    md = (tmp_path / "cmp" / "compare.md").read_text()
    assert "All arms ran the identical 20 episodes (same init states, seeds and start states)" in md
    # Paper-style suite row and the per-task delta.
    assert "| DP | 55.0 | 55.0 |" in md and "| DP+trace | 90.0 | 90.0 |" in md
    assert "| libero_goal | 0: task_0 | 30.0 [11, 60] | 80.0 [49, 94] | +50.0 |" in md
    assert "| DP (paper) | 64.3 | 64.3 |" in md  # Avg over the suites shown
    assert "Goal conditions met" not in md  # these logs do not record goal progress
    saved = json.loads((tmp_path / "cmp" / "compare.json").read_text())
    assert saved["suites"] == json.loads(json.dumps(result["suites"]))
    png = np.asarray(Image.open(tmp_path / "cmp" / "compare.png"))
    assert png.ndim == 3 and png.shape[0] > 100 and png.std() > 0


def test_compare_measures_the_effect_against_the_first_arm(two_runs):
    result = compare_runs(list(two_runs))
    e = result["effects"]["DP+trace"]["libero_goal"]
    assert e["difference"] == pytest.approx(18 / 20 - 11 / 20)
    lo, hi = e["ci95"]
    assert 0 < lo < e["difference"] < hi < 1
    # The identical episodes are paired: 8 solved by DP+trace only, 1 by DP only.
    assert e["paired"] == {"only_this_arm": 8, "only_baseline": 1}
    assert e["mcnemar_p"] == pytest.approx(20 / 512)
    assert e["fisher_p"] == pytest.approx(0.03095, abs=1e-4)
    md = markdown(result)
    assert "## Effect against DP" in md
    assert "| DP+trace | libero_goal | +35.0 [" in md and "| 8 / 1 | 0.039 |" in md


def test_compare_does_not_pair_runs_on_different_episodes(tmp_path):
    dp = _write_run(tmp_path / "dp", "DP", {0: [1, 0, 0, 0]})
    tr = _write_run(tmp_path / "tr", "DP+trace", {0: [1, 1, 1, 0]}, seed_offset=7)
    e = compare_runs([dp, tr])["effects"]["DP+trace"]["libero_goal"]
    assert "paired" not in e and "mcnemar_p" not in e and e["fisher_p"] is not None


def test_compare_shows_goal_progress_where_the_logs_record_it(tmp_path):
    # 10 episodes; DP: 2 successes (2/2 each), 3 failures with one condition met -> (4 + 3) / 20
    dp = _write_run(tmp_path / "dp", "DP", {0: [1, 1] + [0] * 8}, half_done={2, 3, 4})
    tr = _write_run(tmp_path / "tr", "DP+trace", {0: [1] * 5 + [0] * 5}, half_done=set(range(10)))
    result = compare_runs([dp, tr])
    assert result["tasks"][0]["goal_progress"] == {"DP": 0.35, "DP+trace": 0.75}
    md = markdown(result)
    assert "## Goal conditions met" in md and "| libero_goal | 0: task_0 | 35.0 | 75.0 |" in md
    assert "| 35.0 |" in (dp / "results.md").read_text()


def test_compare_counts_failures_that_did_another_task_of_the_scene(tmp_path):
    # DP fails 3 of 4 episodes of task 1, two of them by doing task 8; its success on init state
    # 0 also did task 8 and is not a wrong task. DP+trace fails one episode, by doing nothing.
    dp = _write_run(tmp_path / "dp", "DP", {1: [1, 0, 0, 0]}, others={0: [8], 1: [8], 2: [8, 4]})
    tr = _write_run(tmp_path / "tr", "DP+trace", {1: [1, 1, 1, 0]}, others={})
    old = _write_run(tmp_path / "old", "old", {1: [1, 1, 0, 0]})  # logs without the record
    result = compare_runs([dp, tr, old])
    assert result["wrong_task"]["DP"] == {
        "episodes": 2,
        "failures": 3,
        "reported": 4,
        "tasks": {"4": 1, "8": 2},
    }
    assert result["wrong_task"]["DP+trace"]["episodes"] == 0
    assert result["wrong_task"]["old"] is None
    assert result["tasks"][0]["wrong_task"]["DP"]["episodes"] == 2
    md = markdown(result)
    assert "## Wrong task done" in md
    assert "| libero_goal | 1: task_1 | 2 / 3 (4: 1, 8: 2) | 0 / 1 | - |" in md
    assert (
        "Wrong task done (libero_goal): 2 of 3 failed episodes" in (dp / "results.md").read_text()
    )
    plain = markdown(compare_runs([old, _write_run(tmp_path / "o2", "o2", {1: [1, 0, 0, 0]})]))
    assert "## Wrong task done" not in plain


def test_compare_flags_runs_on_different_episodes(tmp_path):
    dp = _write_run(tmp_path / "dp", "DP", {0: [1, 0, 1]})
    other_seed = _write_run(tmp_path / "s", "seeded", {0: [1, 1, 1]}, seed_offset=7)
    other_state = _write_run(tmp_path / "st", "state", {0: [1, 1, 1]}, digest="xyz")
    fewer = _write_run(tmp_path / "f", "fewer", {0: [1, 1]})
    for run, what in [
        (other_seed, "seed"),
        (other_state, "start state"),
        (fewer, "lacks 1 episodes"),
    ]:
        check = compare_runs([dp, run])["identical_episodes"]
        assert not check["identical"]
        assert any(what in p for p in check["problems"]), check["problems"]
    assert "WARNING: the arms did not run identical episodes" in markdown(compare_runs([dp, fewer]))


def test_compare_rejects_bad_input(tmp_path, two_runs):
    (tmp_path / "bad.json").write_text('{"tasks": []}')
    with pytest.raises(ValueError, match="missing key 'run'"):
        compare_runs([two_runs[0], tmp_path / "bad.json"])
    with pytest.raises(FileNotFoundError, match="nothing"):
        compare_runs([two_runs[0], tmp_path / "nothing" / "summary.json"])
    with pytest.raises(ValueError, match="distinct label"):
        compare_runs(list(two_runs), labels=["a", "a"])


def test_compare_cli_exit_code(two_runs, tmp_path):
    from tracepolicy.eval.cli import main

    assert main(["compare", str(two_runs[0]), str(two_runs[1]), "--out", str(tmp_path / "c")]) == 0
    fewer = _write_run(tmp_path / "f", "fewer", {0: [1, 1]})
    assert main(["compare", str(two_runs[0]), str(fewer), "--out", str(tmp_path / "c2")]) == 1


def test_paper_form_table_over_four_suites(tmp_path):
    suites = ["libero_goal", "libero_spatial", "libero_object", "libero_10"]
    runs = []
    for label, wins in [("DP", [5, 6, 7, 4]), ("DP+trace", [8, 9, 8, 7])]:
        folder = tmp_path / label
        for suite, w in zip(suites, wins, strict=True):
            _write_run(folder, label, {0: [1] * w + [0] * (10 - w)}, suite=suite)
        runs.append(folder)
    result = compare_runs(runs)
    assert result["average_over_suites"]["DP"] == pytest.approx(0.55)
    assert result["average_over_suites"]["DP+trace"] == pytest.approx(0.8)
    md = markdown(result)
    assert "| arm | Goal | Spatial | Object | Long | Avg |" in md
    assert "| DP | 50.0 | 60.0 | 70.0 | 40.0 | 55.0 |" in md
    assert "| DP (paper) | 64.3 | 76.1 | 71.4 | 45.9 | 64.4 |" in md
    assert "| DP + Embodied-R1 trace (paper) | 80.7 | 89.6 | 78.7 | 68.7 | 79.4 |" in md


def test_compare_records_what_each_arm_was(tmp_path):
    """arm_info: the checkpoint's trace/language modes and budget at the evaluated step, the
    planner, and whether the instruction was given; a vanished checkpoint is said to be missing."""
    import torch

    from tracepolicy.policy import PolicyConfig, TracePolicy
    from tracepolicy.training.checkpoint import save_checkpoint

    stats = {k: {"min": [-1.0] * d, "max": [1.0] * d} for k, d in (("action", 7), ("state", 8))}
    cfg = PolicyConfig.preset(
        "smoke", trace_mode="tokens", instructions=["a", "b"], trace_late_fusion=True
    )
    torch.manual_seed(0)
    meta = {"env": {"tasks": [0, 1]}, "train": {"steps": 30, "batch_size": 8}}
    save_checkpoint(tmp_path / "ckpt", 20, TracePolicy(cfg, stats), meta, stats)
    dp = _write_run(tmp_path / "dp", "DP", {0: [1, 0]})
    tr = _write_run(tmp_path / "tr", "DP+oracle", {0: [1, 1]})
    run = json.loads((tr / "summary.json").read_text())["run"]
    run.update(
        checkpoint=str(tmp_path / "ckpt"),
        planner={"name": "oracle"},
        weights={"step": 20, "sha256": "f00"},
        policy={"trace_mode": "tokens"},
    )
    run["settings"]["instruction"] = False
    write_reports(tr, run, EpisodeLog(tr / "episodes.jsonl").records())
    result = compare_runs([dp, tr], ["DP", "DP+oracle"])
    a = result["arm_info"]["DP+oracle"]
    assert a["checkpoint_found"] and a["planner"] == "oracle" and a["instruction"] is False
    assert a["language"] == "learned" and a["trace_options"]["trace_late_fusion"] is True
    assert a["training"]["samples_per_task"] == 20 * 8 / 2 and a["step"] == 20
    assert result["arm_info"]["DP"]["checkpoint_found"] is False
    row = "| DP+oracle | libero_goal | - | tokens | image | learned | no | oracle | 20 | 80 |"
    assert row in markdown(result)
    # A policy without a language input was never given the instruction, whatever the setting said.
    blind = PolicyConfig.preset("smoke", trace_mode="none", language="none")
    save_checkpoint(tmp_path / "blind", 20, TracePolicy(blind, stats), meta, stats)
    run = json.loads((dp / "summary.json").read_text())["run"]
    run.update(checkpoint=str(tmp_path / "blind"), weights={"step": 20, "sha256": "b1d"})
    assert run["settings"].get("instruction", True)
    write_reports(dp, run, EpisodeLog(dp / "episodes.jsonl").records())
    a = compare_runs([dp, tr], ["DP", "DP+oracle"])["arm_info"]["DP"]
    assert a["language"] == "none" and a["instruction"] is False
    # Demos of other suites in training (data.extra_suites) are named beside the training suite.
    mixed = {
        **meta,
        "env": {"suite": "libero_goal", "tasks": [0, 1], "extra_suites": ["libero_goal_swap"]},
    }
    save_checkpoint(tmp_path / "mixed", 20, TracePolicy(cfg, stats), mixed, stats)
    run = json.loads((tr / "summary.json").read_text())["run"]
    run.update(checkpoint=str(tmp_path / "mixed"))
    write_reports(tr, run, EpisodeLog(tr / "episodes.jsonl").records())
    result = compare_runs([dp, tr], ["DP", "DP+oracle"])
    assert result["arm_info"]["DP+oracle"]["extra_suites"] == ["libero_goal_swap"]
    assert result["arm_info"]["DP"]["extra_suites"] == []
    assert "| DP+oracle | libero_goal | libero_goal + libero_goal_swap | tokens |" in markdown(
        result
    )


def test_runs_on_different_suites_are_compared_only_when_asked(tmp_path):
    from tracepolicy.errors import ConfigError
    from tracepolicy.eval.cli import main

    goal = _write_run(tmp_path / "goal", "DP", {8: [1, 0, 1, 1]})
    swap = _write_run(tmp_path / "swap", "DP swap", {8: [0, 0, 1, 0]}, suite="libero_goal_swap")
    again = _write_run(tmp_path / "again", "DP again", {8: [1, 0, 1, 1]})
    with pytest.raises(ConfigError, match=r"different suites .*libero_goal_swap.*--allow-suites"):
        compare_runs([goal, swap])
    with pytest.raises(SystemExit) as refused:  # a user error: one line, exit status 2
        main(["compare", str(goal), str(swap), "--out", str(tmp_path / "c0")])
    assert refused.value.code == 2
    assert (
        main(
            [
                "compare",
                str(goal),
                str(swap),
                str(again),
                "--allow-suites",
                "--out",
                str(tmp_path / "c"),
            ]
        )
        == 0
    )
    saved = json.loads((tmp_path / "c" / "compare.json").read_text())
    assert saved["suite_of_arm"] == {
        "DP": "libero_goal",
        "DP swap": "libero_goal_swap",
        "DP again": "libero_goal",
    }
    assert saved["suites"]["libero_goal"]["DP"]["successes"] == 3
    assert saved["suites"]["libero_goal_swap"]["DP swap"]["successes"] == 1
    assert saved["suites"]["libero_goal_swap"]["DP"] is None
    # The two arms on libero_goal are checked against each other; the swap arm is not.
    assert saved["identical_episodes"]["identical"] and saved["identical_episodes"]["episodes"] == 4
    md = (tmp_path / "c" / "compare.md").read_text()
    assert "DP on libero_goal, DP swap on libero_goal_swap, DP again on libero_goal" in md
    assert "| DP swap | libero_goal_swap | - |" in md  # the Arms table names the evaluated suite
    assert "| libero_goal_swap | 8: task_8 | - | 25.0 [5, 70] | - |" in md


def test_an_evaluation_split_by_init_state_range_is_one_arm(tmp_path):
    """Shards of one arm over init states 0-1 and 30-32 merge into one arm of five episodes per task;
    an arm whose shards cover the same init states twice is refused."""
    for label in ("DP", "DP+oracle"):
        _write_run(tmp_path / label / "first", label, {8: [1, 0]})
        _write_run(tmp_path / label / "second", label, {8: [1, 1, 0]}, first_init=30)
    merged = load_run(tmp_path / "DP")
    assert sorted(e["init_state_id"] for e in merged["episodes"]) == [0, 1, 30, 31, 32]
    assert merged["summary"]["run"]["settings"]["first_init_state"] is None
    result = compare_runs([tmp_path / "DP", tmp_path / "DP+oracle"])
    assert (
        result["identical_episodes"]["identical"] and result["identical_episodes"]["episodes"] == 5
    )
    assert result["tasks"][0]["arms"]["DP"]["successes"] == 3
    _write_run(tmp_path / "DP" / "again", "DP", {8: [1, 1]}, first_init=31)
    with pytest.raises(ValueError, match=r"episode \('libero_goal', 8, 31\) is in two shards"):
        load_run(tmp_path / "DP")


def test_shards_that_differ_only_in_filming_are_one_arm_and_other_settings_are_not(tmp_path):
    """A sharded experiment films only its first shard; the number of envs, which sets how the
    diffusion noise is drawn, is part of the arm, so shards that differ in it stay refused."""
    _write_run(tmp_path / "DP" / "a", "DP", {8: [1, 0]}, videos_per_task=1)
    _write_run(tmp_path / "DP" / "b", "DP", {8: [1, 1]}, first_init=2, videos_per_task=0)
    assert len(load_run(tmp_path / "DP")["episodes"]) == 4
    _write_run(tmp_path / "X" / "a", "DP", {8: [1, 0]}, videos_per_task=1)
    _write_run(tmp_path / "X" / "b", "DP", {8: [1, 1]}, first_init=2, num_envs=2)
    with pytest.raises(ValueError, match="not a shard of the arm .* differ in settings"):
        load_run(tmp_path / "X")


def test_compare_shows_the_software_of_the_arms_and_warns_where_it_differs(tmp_path):
    """The same code and seed compute other numbers under other package versions or CPUs, so a
    comparison names the stack and warns about arms, shards or resumed runs under different ones;
    a different commit of this library alone is no warning."""
    import copy

    from tracepolicy.stack import software_stack

    here = software_stack()
    other = copy.deepcopy(here)
    other["packages"]["mujoco"] = "0.0.1"
    later_code = {**copy.deepcopy(here), "code": "0123456789ab"}
    dp = _write_run(tmp_path / "dp", "DP", {8: [1, 0]}, stack=here)
    same = _write_run(tmp_path / "same", "DP+oracle", {8: [1, 1]}, stack=later_code)
    result = compare_runs([dp, same], ["DP", "DP+oracle"])
    assert result["warnings"] == [] and result["arm_info"]["DP+oracle"]["stack"] == later_code
    assert f"Evaluated under: torch {here['packages']['torch']}, " in markdown(result)
    diff = _write_run(tmp_path / "diff", "DP+oracle", {8: [1, 1]}, stack=other)
    result = compare_runs([dp, diff], ["DP", "DP+oracle"])
    mujoco = f"mujoco {here['packages']['mujoco']} vs 0.0.1"
    assert result["warnings"] == [f"DP+oracle was evaluated under other software than DP: {mujoco}"]
    assert "**WARNING: DP+oracle was evaluated under other software" in markdown(result)
    # Shards of one arm under two stacks are still one arm, with a warning.
    _write_run(tmp_path / "sh" / "a", "DP", {8: [1, 0]}, stack=here)
    _write_run(tmp_path / "sh" / "b", "DP", {8: [1, 1]}, first_init=2, stack=other)
    merged = load_run(tmp_path / "sh")
    assert merged["summary"]["run"]["mixed_stack"] == [mujoco]
    dp4 = _write_run(tmp_path / "dp4", "DP", {8: [1, 0, 0, 1]}, stack=here)
    result = compare_runs([dp4, tmp_path / "sh"], ["DP", "DP+sharded"])
    assert any(
        w.startswith("DP+sharded: its episodes were evaluated under different") and mujoco in w
        for w in result["warnings"]
    )
    # Records from before stacks were kept compare without a warning and say so nowhere.
    old = _write_run(tmp_path / "old", "DP+oracle", {8: [1, 1]})
    result = compare_runs([dp, old], ["DP", "DP+oracle"])
    assert result["warnings"] == [] and result["arm_info"]["DP+oracle"]["stack"] is None
