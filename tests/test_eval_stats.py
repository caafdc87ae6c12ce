"""Wilson intervals against known values, and the per-task aggregates."""

import pytest

from tracepolicy.eval.stats import (
    difference_interval,
    effect_summary,
    rate_summary,
    summarize_episodes,
    wilson_interval,
)


@pytest.mark.parametrize(
    ("k", "n", "lo", "hi"),
    [
        (8, 10, 0.490, 0.943),
        (0, 10, 0.0, 0.278),
        (10, 10, 0.722, 1.0),
        (25, 50, 0.366, 0.634),
        (1, 1, 0.207, 1.0),
        (40, 50, 0.670, 0.888),
    ],
)
def test_wilson_interval_known_values(k, n, lo, hi):
    a, b = wilson_interval(k, n)
    assert a == pytest.approx(lo, abs=5e-4)
    assert b == pytest.approx(hi, abs=5e-4)


def test_wilson_interval_edges_and_errors():
    assert wilson_interval(0, 0) == (0.0, 1.0)  # no trials: no information
    lo, hi = wilson_interval(3, 7)
    assert 0 < lo < 3 / 7 < hi < 1
    for bad in [(-1, 5), (6, 5), (1, -1)]:
        with pytest.raises(ValueError, match="successes"):
            wilson_interval(*bad)


def test_rate_summary_and_episode_aggregates():
    assert rate_summary(0, 0)["success_rate"] is None
    eps = [
        {
            "success": True,
            "length": 100,
            "planner_queries": 2,
            "planner_latency_s": 1.0,
            "planner_failures": 1,
        },
        {
            "success": False,
            "length": 300,
            "planner_queries": 2,
            "planner_latency_s": 3.0,
            "sim_error": "diverged",
        },
    ]
    s = summarize_episodes(eps)
    assert s["successes"] == 1 and s["episodes"] == 2 and s["success_rate"] == 0.5
    assert s["mean_length"] == 200 and s["mean_success_length"] == 100
    assert s["planner_queries"] == 4 and s["planner_failures"] == 1 and s["sim_errors"] == 1
    assert s["planner_mean_latency_s"] == pytest.approx(1.0)
    assert s["ci95"] == list(wilson_interval(1, 2))


def test_goal_progress_is_the_mean_share_of_goal_conditions_met():
    eps = [
        {"success": True, "length": 100, "goals_met_max": 2, "goals_total": 2},
        {"success": False, "length": 300, "goals_met_max": 1, "goals_total": 2},
        {"success": False, "length": 300, "goals_met_max": 0, "goals_total": 2},
    ]
    assert summarize_episodes(eps)["goal_progress"] == pytest.approx(0.5)
    # a log written before goal progress was recorded: no figure rather than a wrong one
    assert summarize_episodes([*eps, {"success": False, "length": 300}])["goal_progress"] is None


def test_difference_interval_matches_newcombes_worked_example():
    # Newcombe (1998), Statistics in Medicine 17:873, example (a): 56/70 against 48/80, method 10.
    lo, hi = difference_interval(48, 80, 56, 70)
    assert lo == pytest.approx(0.0524, abs=5e-4) and hi == pytest.approx(0.3339, abs=5e-4)
    # At the edges it stays inside [-1, 1] and does not collapse to a point.
    lo, hi = difference_interval(0, 10, 10, 10)
    assert 0.5 < lo < 1.0 and hi == 1.0


def test_effect_summary_tests_the_difference_two_ways():
    e = effect_summary(2, 10, 9, 10, paired=(7, 0))
    assert e["difference"] == pytest.approx(0.7)
    assert e["fisher_p"] == pytest.approx(0.005477, abs=1e-5)  # two-sided, 2/10 against 9/10
    assert e["mcnemar_p"] == pytest.approx(2 * 0.5**7)  # 7 discordant pairs, all one way
    no_gain = effect_summary(5, 10, 5, 10, paired=(0, 0))
    assert no_gain["difference"] == 0 and no_gain["mcnemar_p"] == 1.0 and no_gain["fisher_p"] == 1.0
