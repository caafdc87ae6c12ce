"""Success rates with Wilson score intervals, and the per-task / per-suite aggregates of a run."""

from __future__ import annotations

import math
from collections.abc import Iterable
from typing import Any

Z_95 = 1.959963984540054  # two-sided 95% normal quantile


def wilson_interval(successes: int, n: int, z: float = Z_95) -> tuple[float, float]:
    """Wilson score interval for a binomial proportion; (0, 1) when there are no trials.

    Unlike the normal approximation it stays inside [0, 1] and is not degenerate at 0/n or n/n,
    which matters for the small per-task counts of LIBERO (50 episodes).
    """
    if n < 0 or successes < 0 or successes > n:
        raise ValueError(
            f"wilson_interval: need 0 <= successes <= n, got successes={successes}, n={n}"
        )
    if n == 0:
        return 0.0, 1.0
    p = successes / n
    denom = 1.0 + z * z / n
    centre = (p + z * z / (2 * n)) / denom
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / denom
    lo = 0.0 if successes == 0 else max(0.0, centre - half)
    hi = 1.0 if successes == n else min(1.0, centre + half)
    return lo, hi


def rate_summary(successes: int, n: int) -> dict[str, Any]:
    lo, hi = wilson_interval(successes, n)
    return {
        "successes": int(successes),
        "episodes": int(n),
        "success_rate": successes / n if n else None,
        "ci95": [lo, hi],
    }


def _sum_kinds(dicts: Iterable[dict[str, int] | None]) -> dict[str, int]:
    total: dict[str, int] = {}
    for d in dicts:
        for k, v in (d or {}).items():
            total[k] = total.get(k, 0) + int(v)
    return dict(sorted(total.items()))


# Planner failures above this share of queries are flagged in results and comparisons.
PLANNER_FAILURE_WARN = 0.05


def planner_failure_warning(label: str, summary: dict[str, Any]) -> str | None:
    """A one-line warning when an arm's planner failed on more than 5% of its queries."""
    q, f = summary.get("planner_queries", 0), summary.get("planner_failures", 0)
    if not q or f <= PLANNER_FAILURE_WARN * q:
        return None
    kinds = ", ".join(f"{k} {v}" for k, v in (summary.get("planner_failure_kinds") or {}).items())
    return (
        f"{label}: the planner failed on {f} of {q} queries ({100 * f / q:.0f}%: {kinds}); "
        "its episodes ran on held or missing traces"
    )


def wrong_task_summary(episodes: Iterable[dict[str, Any]]) -> dict[str, Any] | None:
    """Failed episodes that completed another task of their scene instead (libero_goal's ten tasks
    share one scene): {"episodes": how many, "failures": failed episodes that report it,
    "reported": episodes that report it, "tasks": {other task id: episodes}}; None when no episode
    reports its scene's tasks (logs from before they were recorded, envs without a scene)."""
    reported = [e for e in episodes if e.get("other_tasks_done") is not None]
    if not reported:
        return None
    failures = [e for e in reported if not e["success"]]
    wrong = [e for e in failures if e["other_tasks_done"]]
    tasks: dict[int, int] = {}
    for e in wrong:
        for tid in e["other_tasks_done"]:
            tasks[int(tid)] = tasks.get(int(tid), 0) + 1
    return {
        "episodes": len(wrong),
        "failures": len(failures),
        "reported": len(reported),
        "tasks": {str(k): tasks[k] for k in sorted(tasks)},
    }


def summarize_episodes(episodes: Iterable[dict[str, Any]]) -> dict[str, Any]:
    """Aggregate episode records (see records.EpisodeRecord) of one task or one suite."""
    episodes = list(episodes)
    n = len(episodes)
    wins = sum(1 for e in episodes if e["success"])
    lengths = [e["length"] for e in episodes]
    success_lengths = [e["length"] for e in episodes if e["success"]]
    queries = sum(e.get("planner_queries", 0) for e in episodes)
    latency = sum(e.get("planner_latency_s", 0.0) for e in episodes)
    with_goals = [e for e in episodes if e.get("goals_total")]
    out = rate_summary(wins, n)
    out.update(
        {
            "mean_length": sum(lengths) / n if n else None,
            "mean_success_length": (
                sum(success_lengths) / len(success_lengths) if success_lengths else None
            ),
            "planner_queries": queries,
            "planner_failures": sum(e.get("planner_failures", 0) for e in episodes),
            # Per kind (timeout, error, unparseable, invalid) and the answers resampled to 8 points.
            "planner_failure_kinds": _sum_kinds(e.get("planner_failure_kinds") for e in episodes),
            "planner_repaired": sum(e.get("planner_repaired", 0) for e in episodes),
            "planner_mean_latency_s": latency / queries if queries else None,
            "sim_errors": sum(1 for e in episodes if e.get("sim_error")),
            "policy_errors": sum(1 for e in episodes if e.get("policy_error")),
            "wall_s": sum(e.get("wall_s", 0.0) for e in episodes),
            # Mean over episodes of the largest fraction of goal conditions that held at once;
            # None for logs from before it was recorded.
            "goal_progress": (
                sum(e["goals_met_max"] / e["goals_total"] for e in with_goals) / len(with_goals)
                if with_goals and len(with_goals) == n
                else None
            ),
            "wrong_task": wrong_task_summary(episodes),
        }
    )
    return out


def difference_interval(s1: int, n1: int, s2: int, n2: int) -> tuple[float, float]:
    """95% interval of p2 - p1 for two independent proportions (Newcombe's hybrid score method).

    Built from the two Wilson intervals, so it keeps their good behaviour at 0/n and n/n where the
    normal (Wald) interval of a difference collapses.
    """
    if n1 == 0 or n2 == 0:
        return -1.0, 1.0
    p1, p2 = s1 / n1, s2 / n2
    l1, u1 = wilson_interval(s1, n1)
    l2, u2 = wilson_interval(s2, n2)
    d = p2 - p1
    lo = d - math.sqrt((p2 - l2) ** 2 + (u1 - p1) ** 2)
    hi = d + math.sqrt((u2 - p2) ** 2 + (p1 - l1) ** 2)
    return max(-1.0, lo), min(1.0, hi)


def effect_summary(
    s1: int, n1: int, s2: int, n2: int, paired: tuple[int, int] | None = None
) -> dict[str, Any]:
    """Arm 2 against arm 1: the difference in success rate, its 95% interval and two p-values.

    Fisher's exact test treats the arms as independent samples. When both arms ran the identical
    episodes, `paired` = (episodes only arm 2 solved, episodes only arm 1 solved) gives the exact
    McNemar test, which uses the pairing and is the sharper test of the two.
    """
    from scipy.stats import binomtest, fisher_exact

    lo, hi = difference_interval(s1, n1, s2, n2)
    fisher_p = float(fisher_exact([[s2, n2 - s2], [s1, n1 - s1]]).pvalue) if n1 and n2 else None
    out: dict[str, Any] = {
        "difference": (s2 / n2 - s1 / n1) if n1 and n2 else None,
        "ci95": [lo, hi],
        "fisher_p": fisher_p,
    }
    if paired is not None:
        gained, lost = paired
        out["paired"] = {"only_this_arm": int(gained), "only_baseline": int(lost)}
        out["mcnemar_p"] = (
            float(binomtest(gained, gained + lost, 0.5).pvalue) if gained + lost else 1.0
        )
    return out
