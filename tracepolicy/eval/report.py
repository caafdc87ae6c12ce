"""summary.json and results.md of one run, rebuilt from its episode log."""

from __future__ import annotations

from collections import defaultdict
from pathlib import Path
from typing import Any

from tracepolicy.io import atomic_write, atomic_write_json
from tracepolicy.stack import describe_stack

from .stats import planner_failure_warning, summarize_episodes


def build_summary(run: dict[str, Any], episodes: list[dict[str, Any]]) -> dict[str, Any]:
    by_task: dict[tuple[str, int], list[dict]] = defaultdict(list)
    by_suite: dict[str, list[dict]] = defaultdict(list)
    for e in episodes:
        by_task[(e["suite"], e["task_id"])].append(e)
        by_suite[e["suite"]].append(e)
    tasks = []
    for (suite, task_id), eps in sorted(by_task.items()):
        eps = sorted(eps, key=lambda e: e["init_state_id"])
        tasks.append(
            {
                "suite": suite,
                "task_id": task_id,
                "task_name": eps[0]["task_name"],
                **summarize_episodes(eps),
                "init_state_ids": [e["init_state_id"] for e in eps],
                "seeds": [e["seed"] for e in eps],
                "videos": [e["video"] for e in eps if e.get("video")],
            }
        )
    suites = {suite: summarize_episodes(eps) for suite, eps in sorted(by_suite.items())}
    label = run.get("label") or run.get("checkpoint") or "policy"
    warnings = [w for s in suites.values() if (w := planner_failure_warning(label, s))]
    return {
        "run": run,
        "suites": suites,
        "tasks": tasks,
        "num_episodes": len(episodes),
        "warnings": warnings,
    }


def _pct(x: float | None) -> str:
    return "-" if x is None else f"{100 * x:.1f}"


def _ci(ci: list[float]) -> str:
    return f"[{100 * ci[0]:.1f}, {100 * ci[1]:.1f}]"


def markdown_table(summary: dict[str, Any]) -> str:
    run = summary["run"]
    title = run.get("label") or (run.get("checkpoint") or "policy")
    planner = (run.get("planner") or {}).get("name", "none")
    lines = [
        f"# Evaluation: {title}",
        "",
        f"planner: `{planner}`, trace mode: `{run['policy']['trace_mode']}`, "
        f"episode limit: {run['settings']['limit']}, seed: {run['settings']['seed']}, "
        f"re-query every: {run['settings']['requery_every'] or 'never'}",
        "",
        *_suites_line(run),
        *_stack_lines(run),
        "Goal conditions %: per episode, the largest share of the task's BDDL goal conditions that "
        "held at once (checked at every chunk end), averaged over episodes.",
        "",
        "Planner failures: timeouts / errors / unparseable / invalid (non-finite or far outside the "
        "image) answers; repaired: answers resampled to 8 points.",
        "",
        "| suite | task | success % | 95% CI | goal conditions % | n | mean length | planner queries "
        "| planner failures | repaired | sim errors | policy errors |",
        "| --- | --- | ---: | --- | ---: | ---: | ---: | ---: | --- | ---: | ---: | ---: |",
    ]
    for t in summary["tasks"]:
        ml = "-" if t["mean_length"] is None else f"{t['mean_length']:.0f}"
        lines.append(
            f"| {t['suite']} | {t['task_id']}: {t['task_name']} | {_pct(t['success_rate'])} | {_ci(t['ci95'])} "
            f"| {_pct(t.get('goal_progress'))} | {t['episodes']} | {ml} | {t['planner_queries']} "
            f"| {_failures(t)} | {t.get('planner_repaired', 0)} | {t['sim_errors']} | {t.get('policy_errors', 0)} |"
        )
    for suite, s in summary["suites"].items():
        ml = "-" if s["mean_length"] is None else f"{s['mean_length']:.0f}"
        lines.append(
            f"| **{suite}** | all | **{_pct(s['success_rate'])}** | {_ci(s['ci95'])} "
            f"| {_pct(s.get('goal_progress'))} | {s['episodes']} | {ml} "
            f"| {s['planner_queries']} | {_failures(s)} | {s.get('planner_repaired', 0)} "
            f"| {s['sim_errors']} | {s.get('policy_errors', 0)} |"
        )
    for suite, s in summary["suites"].items():
        w = s.get("wrong_task")
        if w:
            other = ", ".join(f"task {k}: {v}" for k, v in w["tasks"].items())
            lines += [
                "",
                f"Wrong task done ({suite}): {w['episodes']} of {w['failures']} failed episodes "
                "completed another task of their scene" + (f" ({other})" if other else "") + ".",
            ]
    warnings = summary.get("warnings") or []
    if warnings:
        lines += ["", *[f"**WARNING: {w}**" for w in warnings]]
    return "\n".join(lines) + "\n"


def _suites_line(run: dict[str, Any]) -> list[str]:
    """`trained on X, evaluated on Y` (with the task correspondence when they differ)."""
    trained = run.get("trained_on") or {}
    if not trained.get("suite"):
        return []
    line = f"trained on: `{trained['suite']}`, evaluated on: `{run['settings']['suite']}`"
    pairs = trained.get("tasks") or {}
    if pairs:
        line += " (evaluated task <- trained task: " + ", ".join(
            f"{k} <- {v}" for k, v in pairs.items()
        )
        line += ")"
    return [line, ""]


def _stack_lines(run: dict[str, Any]) -> list[str]:
    """The software the episodes ran under (tracepolicy.stack), and what changed within them."""
    if not run.get("stack"):
        return []
    lines = [f"evaluated under: {describe_stack(run['stack'])}", ""]
    if run.get("mixed_stack"):
        lines += [f"**WARNING: resumed under other software: {'; '.join(run['mixed_stack'])}**", ""]
    return lines


def _failures(row: dict[str, Any]) -> str:
    """`12 (timeout 10, invalid 2)`: the total and its kinds."""
    kinds = row.get("planner_failure_kinds") or {}
    detail = ", ".join(f"{k} {v}" for k, v in kinds.items() if v)
    return f"{row['planner_failures']} ({detail})" if detail else str(row["planner_failures"])


def write_reports(
    out_dir: Path, run: dict[str, Any], episodes: list[dict[str, Any]]
) -> dict[str, Any]:
    summary = build_summary(run, episodes)
    atomic_write_json(Path(out_dir) / "summary.json", summary)
    atomic_write(Path(out_dir) / "results.md", markdown_table(summary))
    return summary
