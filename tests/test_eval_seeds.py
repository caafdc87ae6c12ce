"""Arms over several training seeds: per-seed rates, spread, and an interval that counts the seed."""

import json

import numpy as np
import pytest
from test_eval_compare import _write_run

from tracepolicy.errors import ConfigError
from tracepolicy.eval.cli import main
from tracepolicy.eval.records import EpisodeLog
from tracepolicy.eval.report import write_reports
from tracepolicy.eval.seeds import seed_comparison, two_level_bootstrap


def _wins(k, n=10):
    return [1] * k + [0] * (n - k)


def _arm(tmp_path, label, wins_per_seed):
    """One folder per seed, two tasks of 10 episodes each (the same wins on both tasks)."""
    return [
        _write_run(tmp_path / f"{label}_s{i}", label, {0: _wins(k), 1: _wins(k)})
        for i, k in enumerate(wins_per_seed)
    ]


def test_per_seed_rates_spread_and_the_difference(tmp_path):
    dp = _arm(tmp_path, "DP", [2, 9, 4])
    tr = _arm(tmp_path, "DP+trace", [7, 8, 6])
    r = seed_comparison([("DP", dp), ("DP+trace", tr)], draws=4000)
    assert r["episodes_per_seed"] == 20 and r["identical_episodes"]["identical"]
    a = r["arms"]["DP"]
    assert [s["success_rate"] for s in a["seeds"]] == pytest.approx([0.2, 0.9, 0.4])
    assert a["pooled"]["successes"] == 30 and a["pooled"]["episodes"] == 60
    assert a["seed_mean"] == pytest.approx(0.5)
    assert a["seed_std"] == pytest.approx(np.std([0.2, 0.9, 0.4], ddof=1))
    assert a["seed_range"] == pytest.approx([0.2, 0.9])
    e = r["effects"]["DP+trace"]
    assert e["difference"] == pytest.approx(0.7 - 0.5)
    lo, hi = e["ci95_two_level_bootstrap"]
    assert lo < e["difference"] < hi
    # DP's seeds disagree by 70 points: the interval over seeds is wider than the one that pools
    # all 60 episodes as if they were independent (Newcombe, from the pooled counts).
    from tracepolicy.eval.stats import difference_interval

    plo, phi = difference_interval(30, 60, 42, 60)
    assert hi - lo > phi - plo
    assert e["welch_p"] is not None and e["pooled_episodes_fisher_p"] < e["welch_p"]
    t0 = next(t for t in r["tasks"] if t["task_id"] == 0)
    assert t0["arms"]["DP"]["successes"] == 15 and t0["arms"]["DP+trace"]["successes"] == 21


def test_arms_apart_on_every_seed_exclude_zero(tmp_path):
    dp = _arm(tmp_path, "DP", [1, 2, 1])
    tr = _arm(tmp_path, "DP+trace", [9, 10, 9])
    e = seed_comparison([("DP", dp), ("DP+trace", tr)], draws=4000)["effects"]["DP+trace"]
    assert e["ci95_two_level_bootstrap"][0] > 0.5
    assert e["bootstrap_share_not_above"] == 0.0


def test_the_bootstrap_grows_with_the_spread_between_seeds():
    even = np.array([_wins(5), _wins(5), _wins(5), _wins(5)], dtype=bool)
    split = np.array([_wins(0), _wins(10), _wins(0), _wins(10)], dtype=bool)
    assert even.mean() == split.mean()
    zero = np.zeros((1, 10), dtype=bool)
    assert two_level_bootstrap(zero, split).std() > 2 * two_level_bootstrap(zero, even).std()


def test_runs_on_other_episodes_are_refused(tmp_path):
    dp = _arm(tmp_path, "DP", [2, 3])
    other = _write_run(tmp_path / "shifted", "DP+trace", {0: _wins(5), 1: _wins(5)}, first_init=5)
    tr = [_write_run(tmp_path / "tr0", "DP+trace", {0: _wins(5), 1: _wins(5)}), other]
    with pytest.raises(ConfigError, match="identical episodes"):
        seed_comparison([("DP", dp), ("DP+trace", tr)])


def test_the_same_weights_twice_are_not_two_seeds(tmp_path):
    dp = _arm(tmp_path, "DP", [2, 3])
    tr = _arm(tmp_path, "DP+trace", [5, 6])
    for folder in tr:
        run = json.loads((folder / "summary.json").read_text())["run"]
        run["weights"] = {"step": 800, "sha256": "ab" * 32}
        write_reports(folder, run, EpisodeLog(folder / "episodes.jsonl").records())
    with pytest.raises(ConfigError, match="same weights"):
        seed_comparison([("DP", dp), ("DP+trace", tr)])


def test_cli_writes_the_table_and_refuses_an_arm_without_runs(tmp_path, capsys):
    dp = _arm(tmp_path, "DP", [2, 9, 4])
    tr = _arm(tmp_path, "DP+trace", [7, 8, 6])
    out = tmp_path / "seeds"
    argv = ["seeds", "--arm", "DP", *map(str, dp), "--arm", "DP+trace", *map(str, tr)]
    assert main([*argv, "--out", str(out)]) == 0
    saved = json.loads((out / "seeds.json").read_text())
    assert saved["effects"]["DP+trace"]["difference"] == pytest.approx(0.2)
    md = (out / "seeds.md").read_text()
    assert "| DP | 3 | 20.0 / 90.0 / 40.0 | 50.0 (" in md and "| DP+trace | 3 |" in md
    with pytest.raises(SystemExit) as exc:
        main(["seeds", "--arm", "DP", *map(str, dp), "--arm", "DP+trace", "--out", str(out)])
    assert exc.value.code == 2
    assert "--arm DP+trace: give the label, then at least one run folder" in capsys.readouterr().err
