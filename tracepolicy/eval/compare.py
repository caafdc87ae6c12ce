"""Runs side by side: per-task and per-suite tables (the paper's appendix form), a bar chart with
Wilson intervals, and the check that every arm ran the identical episodes (init states, seeds and
the simulator state at t = 0)."""

from __future__ import annotations

import io
import json
import os
from pathlib import Path
from typing import Any

from tracepolicy.errors import ConfigError
from tracepolicy.io import atomic_write, atomic_write_json, read_json
from tracepolicy.stack import describe_stack, stack_differences

from .report import build_summary
from .stats import (
    effect_summary,
    planner_failure_warning,
    rate_summary,
    summarize_episodes,
)

# Column order and names of the Embodied-R1 appendix table.
SUITE_COLUMNS = [
    ("libero_goal", "Goal"),
    ("libero_spatial", "Spatial"),
    ("libero_object", "Object"),
    ("libero_10", "Long"),
]
PAPER_ROWS = {  # Embodied-R1 appendix, 50 demos per task (success %)
    "DP (paper)": {
        "libero_goal": 64.3,
        "libero_spatial": 76.1,
        "libero_object": 71.4,
        "libero_10": 45.9,
        "avg": 64.4,
    },
    "DP + Embodied-R1 trace (paper)": {
        "libero_goal": 80.7,
        "libero_spatial": 89.6,
        "libero_object": 78.7,
        "libero_10": 68.7,
        "avg": 79.4,
    },
}


# Settings that may differ between the shards of one arm: a multirun over suites or task lists, or
# one evaluation split by init-state range (e.g. init states 0-24 and 25-49 on two machines); and
# how many episodes are filmed, which records frames but changes no action or outcome.
SHARD_SETTINGS = (
    "suite",
    "tasks",
    "limit",
    "max_episode_steps",
    "first_init_state",
    "episodes_per_task",
    "videos_per_task",
)


def load_run(path: str | os.PathLike) -> dict[str, Any]:
    """A run folder (or its summary.json) -> {"summary", "episodes", "path"}.

    A folder without a summary.json whose subfolders are runs (the shards of a multirun, e.g.
    `eval.py -m suite=a,b 'out_dir=ARM/${suite.name}'`) is one arm: its shards are merged."""
    p = Path(path)
    if p.is_dir() and not (p / "summary.json").exists():
        shards = sorted(q for q in p.iterdir() if (q / "summary.json").is_file())
        if shards:
            return _merge_shards(p, [load_run(q) for q in shards])
    folder = p if p.is_dir() else p.parent
    summary_path = p / "summary.json" if p.is_dir() else p
    summary = read_json(summary_path)
    for key in ("run", "tasks", "suites"):
        if key not in summary:
            raise ValueError(f"{summary_path}: not an evaluation summary (missing key {key!r})")
    episodes = []
    log = folder / "episodes.jsonl"
    if log.exists():
        episodes = [
            json.loads(ln) for ln in log.read_text().splitlines() if ln.strip().startswith("{")
        ]
    else:  # a summary alone still carries init states and seeds per task
        for t in summary["tasks"]:
            for k, seed in zip(t["init_state_ids"], t["seeds"], strict=True):
                episodes.append(
                    {"suite": t["suite"], "task_id": t["task_id"], "init_state_id": k, "seed": seed}
                )
    return {"summary": summary, "episodes": episodes, "path": str(folder)}


def _merge_shards(folder: Path, shards: list[dict[str, Any]]) -> dict[str, Any]:
    """One arm from several runs of the same weights, planner and protocol."""

    def identity(run):
        info = run["summary"]["run"]
        settings = {k: v for k, v in info["settings"].items() if k not in SHARD_SETTINGS}
        # trained_on maps each shard's own task ids: shards of other tasks or suites differ there;
        # the stack may differ (another commit, another machine): a warning, not another arm
        free = ("settings", "trained_on", "stack", "mixed_stack")
        same = {k: v for k, v in info.items() if k not in free}
        return {**same, "settings": settings}

    ref = identity(shards[0])
    for shard in shards[1:]:
        if identity(shard) != ref:
            diff = sorted(
                k for k in {**ref, **identity(shard)} if ref.get(k) != identity(shard).get(k)
            )
            raise ValueError(
                f"{shard['path']}: not a shard of the arm in {shards[0]['path']} "
                f"(they differ in {', '.join(diff)}); one folder of shards is one arm"
            )
    episodes, seen = [], {}
    for shard in shards:
        for e in shard["episodes"]:
            key = (e["suite"], e["task_id"], e["init_state_id"])
            if key in seen:
                raise ValueError(
                    f"episode {key} is in two shards of {folder}: {seen[key]} and {shard['path']}"
                )
            seen[key] = shard["path"]
            episodes.append(e)
    if not all("success" in e for e in episodes):
        raise ValueError(f"{folder}: merging shards needs each shard's episodes.jsonl")
    run = dict(shards[0]["summary"]["run"])
    suites = sorted({e["suite"] for e in episodes})
    run["settings"] = {
        **run["settings"],
        "suite": ",".join(suites),  # one name for an arm over several suites
        "tasks": sorted({e["task_id"] for e in episodes}),
        # the episodes, not one shard's range, say which init states ran
        "first_init_state": None,
        "episodes_per_task": None,
    }
    run["shards"] = [s["path"] for s in shards]
    # What differs among the arm's episodes: between its shards, and within a resumed shard.
    infos = [sh["summary"]["run"] for sh in shards]
    mixed = {d for i in infos[1:] for d in stack_differences(infos[0].get("stack"), i.get("stack"))}
    run["mixed_stack"] = sorted(mixed.union(*(i.get("mixed_stack") or [] for i in infos)))
    return {"summary": build_summary(run, episodes), "episodes": episodes, "path": str(folder)}


def arm_info(run: dict[str, Any]) -> dict[str, Any]:
    """What an arm was: the policy's trace and language modes, whether the evaluation gave the
    instruction, the planner, the evaluated weights (step, hash) and their training budget.

    The policy and budget come from the checkpoint's config.json at the evaluated step; when that
    folder is gone they are None and `checkpoint_found` says so."""
    info = run["summary"]["run"]
    settings = info.get("settings") or {}
    weights = info.get("weights") or {}
    planner = info.get("planner") or {}
    out: dict[str, Any] = {
        "suite": settings.get("suite"),
        "trained_on": (info.get("trained_on") or {}).get("suite"),
        "extra_suites": None,  # the suites whose demos joined trained_on's (data.extra_suites)
        "instruction": bool(settings.get("instruction", True)),
        "planner": planner.get("name") if planner else None,
        "checkpoint": info.get("checkpoint"),
        "step": weights.get("step"),
        "weights_sha256": weights.get("sha256"),
        "trace_mode": (info.get("policy") or {}).get("trace_mode"),
        "language": None,
        "trace_options": None,
        "training": None,
        "checkpoint_found": False,
        "stack": info.get("stack"),  # evaluated under (tracepolicy.stack); None before it was kept
        "training_stack": None,  # trained under (the checkpoint's config.json)
        "mixed_stack": info.get("mixed_stack") or [],  # differences among its episodes
    }
    config = _checkpoint_config(info.get("checkpoint"), weights.get("step"))
    if config is None:
        return out
    policy, train, env = config.get("policy", {}), config.get("train", {}), config.get("env", {})
    out["trained_on"] = out["trained_on"] or env.get("suite")
    out["extra_suites"] = list(env.get("extra_suites") or [])
    tasks = env.get("tasks") or []
    batch = train.get("batch_size")
    step = out["step"] if out["step"] is not None else train.get("steps")
    out.update(
        checkpoint_found=True,
        training_stack=config.get("stack"),
        language=policy.get("language"),
        # A policy without a language input is never given the instruction, whatever the setting.
        instruction=out["instruction"] and policy.get("language") != "none",
        trace_options={
            k: policy.get(k)
            for k in (
                "trace_frame",
                "trace_late_fusion",
                "trace_local_cond",
                "trace_aux_weight",
                "trace_dropout",
                "trace_guidance",
                "language_dropout",
            )
        },
        training={
            "steps": step,
            "batch_size": batch,
            "tasks": tasks,
            "requery_every": (env.get("trace_schedule") or {}).get("requery_every"),
            "samples_per_task": (step * batch / len(tasks)) if step and batch and tasks else None,
        },
    )
    return out


def _checkpoint_config(checkpoint: str | None, step: int | None) -> dict[str, Any] | None:
    """config.json of the evaluated step folder of a run (or of the given step folder)."""
    if not checkpoint:
        return None
    path = Path(checkpoint)
    candidates = [path / "config.json"]
    if step is not None:
        candidates.insert(0, path / "checkpoints" / f"{int(step):06d}" / "config.json")
    for c in candidates:
        if c.is_file():
            try:
                return json.loads(c.read_text())
            except json.JSONDecodeError:
                return None
    return None


def check_identical_episodes(runs: list[dict[str, Any]]) -> dict[str, Any]:
    """Did every run evaluate the same (suite, task, init state) with the same seed and start state?"""

    def table(run):
        return {
            (e["suite"], e["task_id"], e["init_state_id"]): (
                e.get("seed"),
                e.get("start_state_sha1"),
            )
            for e in run["episodes"]
        }

    ref = table(runs[0])
    problems: list[str] = []
    for run in runs[1:]:
        other = table(run)
        only_ref, only_other = sorted(set(ref) - set(other)), sorted(set(other) - set(ref))
        if only_ref:
            problems.append(
                f"{run['path']} lacks {len(only_ref)} episodes of {runs[0]['path']}, e.g. {only_ref[0]}"
            )
        if only_other:
            problems.append(
                f"{run['path']} has {len(only_other)} episodes {runs[0]['path']} lacks, e.g. {only_other[0]}"
            )
        for key in sorted(set(ref) & set(other)):
            (s1, d1), (s2, d2) = ref[key], other[key]
            if s1 != s2:
                problems.append(f"{key}: seed {s1} in {runs[0]['path']} but {s2} in {run['path']}")
            elif d1 and d2 and d1 != d2:
                problems.append(
                    f"{key}: start state {d1} in {runs[0]['path']} but {d2} in {run['path']}"
                )
    settings = [
        {
            k: r["summary"]["run"]["settings"].get(k)
            for k in ("limit", "seed", "num_envs", "render_profile")
        }
        for r in runs
    ]
    if any(s != settings[0] for s in settings[1:]):
        problems.append(f"protocol settings differ between runs: {settings}")
    digests = all(e.get("start_state_sha1") for r in runs for e in r["episodes"])
    return {
        "identical": not problems,
        "episodes": len(ref),
        "start_states_checked": digests,
        "problems": problems[:20],
    }


def run_suite(run: dict[str, Any]) -> str | None:
    """The suite a run evaluated."""
    return (run["summary"]["run"].get("settings") or {}).get("suite")


def check_identical_episodes_per_suite(runs: list[dict[str, Any]]) -> dict[str, Any]:
    """`check_identical_episodes` among the arms of each evaluated suite: arms on different suites
    run other scenes (and seeds) by design, so only arms on the same suite can match."""
    groups: dict[str | None, list[dict[str, Any]]] = {}
    for r in runs:
        groups.setdefault(run_suite(r), []).append(r)
    checks = [check_identical_episodes(g) for g in groups.values() if len(g) > 1]
    return {
        "identical": all(c["identical"] for c in checks),
        "episodes": sum(c["episodes"] for c in checks),
        "start_states_checked": all(c["start_states_checked"] for c in checks),
        "problems": [p for c in checks for p in c["problems"]][:20],
        "per_suite": True,
    }


def _label(run: dict[str, Any], i: int) -> str:
    r = run["summary"]["run"]
    return r.get("label") or f"run{i}:{Path(run['path']).name}"


def compare_runs(
    paths: list[str | os.PathLike], labels: list[str] | None = None, allow_suites: bool = False
) -> dict[str, Any]:
    """The comparison of runs; runs that evaluated different suites only with `allow_suites`."""
    runs = [load_run(p) for p in paths]
    if len(runs) < 2:
        raise ValueError("compare needs at least two runs")
    suites_of = [run_suite(r) for r in runs]
    mixed = len(set(suites_of)) > 1
    if mixed and not allow_suites:
        raise ConfigError(
            "the runs evaluated different suites ("
            + ", ".join(f"{r['path']}: {s}" for r, s in zip(runs, suites_of, strict=True))
            + "); pass --allow-suites to put them side by side"
        )
    if labels is None:
        labels = [_label(r, i) for i, r in enumerate(runs)]
        labels = [lb if labels.count(lb) == 1 else f"{lb} ({i})" for i, lb in enumerate(labels)]
    if len(labels) != len(runs) or len(set(labels)) != len(labels):
        raise ValueError(f"need one distinct label per run, got {labels} for {len(runs)} runs")
    check = check_identical_episodes_per_suite(runs) if mixed else check_identical_episodes(runs)
    task_keys = sorted({(t["suite"], t["task_id"]) for r in runs for t in r["summary"]["tasks"]})
    names = {
        (t["suite"], t["task_id"]): t["task_name"] for r in runs for t in r["summary"]["tasks"]
    }
    tasks = []
    for key in task_keys:
        row = {
            "suite": key[0],
            "task_id": key[1],
            "task_name": names[key],
            "arms": {},
            "goal_progress": {},
            "wrong_task": {},
        }
        for label, r in zip(labels, runs, strict=True):
            t = next((t for t in r["summary"]["tasks"] if (t["suite"], t["task_id"]) == key), None)
            row["arms"][label] = None if t is None else rate_summary(t["successes"], t["episodes"])
            row["goal_progress"][label] = None if t is None else t.get("goal_progress")
            row["wrong_task"][label] = None if t is None else t.get("wrong_task")
        tasks.append(row)
    suites = {}
    for suite in sorted({k[0] for k in task_keys}):
        suites[suite] = {
            label: (
                rate_summary(
                    r["summary"]["suites"][suite]["successes"],
                    r["summary"]["suites"][suite]["episodes"],
                )
                if suite in r["summary"]["suites"]
                else None
            )
            for label, r in zip(labels, runs, strict=True)
        }
    # Per arm, over all its episodes: how far its traces can be trusted, and its wrong tasks.
    planner, wrong_task = {}, {}
    for label, r in zip(labels, runs, strict=True):
        arm = (
            summarize_episodes(r["episodes"])
            if r["episodes"] and "success" in r["episodes"][0]
            else {}
        )
        wrong_task[label] = arm.get("wrong_task")
        planner[label] = {
            k: arm.get(k)
            for k in (
                "planner_queries",
                "planner_failures",
                "planner_failure_kinds",
                "planner_repaired",
                "sim_errors",
                "policy_errors",
            )
        }
    infos = {label: arm_info(r) for label, r in zip(labels, runs, strict=True)}
    warnings = [w for lb in labels if (w := planner_failure_warning(lb, planner[lb]))]
    warnings += stack_warnings(infos)
    effects = _effects(runs, labels, suites, paired=check["identical"])
    averages = {}
    for label in labels:
        rates = [suites[s][label]["success_rate"] for s in suites if suites[s][label]]
        averages[label] = sum(rates) / len(rates) if rates else None
    return {
        "labels": labels,
        "runs": [r["path"] for r in runs],
        "suite_of_arm": dict(zip(labels, suites_of, strict=True)),
        "identical_episodes": check,
        "tasks": tasks,
        "suites": suites,
        "average_over_suites": averages,
        "effects": effects,
        "planner": planner,
        "wrong_task": wrong_task,
        "arm_info": infos,
        "warnings": warnings,
        "paper": PAPER_ROWS,
    }


def stack_warnings(infos: dict[str, dict[str, Any]]) -> list[str]:
    """Arms trained or evaluated under other software than the first arm that records it, and arms
    whose episodes ran under different software (shards, a resumed run): the same code and seed
    compute other numbers there (tracepolicy.stack), so part of such a difference may be the stack's."""
    out = []
    for key, what in (("training_stack", "trained"), ("stack", "evaluated")):
        known = [(label, a[key]) for label, a in infos.items() if a.get(key)]
        for label, stack in known[1:]:
            if differ := stack_differences(known[0][1], stack):
                out.append(
                    f"{label} was {what} under other software than {known[0][0]}: "
                    + "; ".join(differ)
                )
    for label, a in infos.items():
        if a.get("mixed_stack"):
            out.append(
                f"{label}: its episodes were evaluated under different software (shards or a "
                "resumed run): " + "; ".join(a["mixed_stack"])
            )
    return out


def _effects(
    runs: list[dict[str, Any]], labels: list[str], suites: dict[str, Any], paired: bool
) -> dict[str, Any]:
    """Each arm against the first (the baseline): per suite and over all episodes.

    Paired counts (McNemar) only when the arms ran the identical episodes, matched by
    (suite, task, init state)."""

    def outcomes(run, suite=None):
        return {
            (e["suite"], e["task_id"], e["init_state_id"]): bool(e["success"])
            for e in run["episodes"]
            if "success" in e and (suite is None or e["suite"] == suite)
        }

    def one(base_run, run, suite=None):
        a, b = outcomes(base_run, suite), outcomes(run, suite)
        pair = None
        if paired and a and a.keys() == b.keys():
            pair = (sum(b[k] and not a[k] for k in a), sum(a[k] and not b[k] for k in a))
        return effect_summary(sum(a.values()), len(a), sum(b.values()), len(b), pair)

    base = runs[0]
    if not base["episodes"] or "success" not in base["episodes"][0]:
        # Summaries alone (no episodes.jsonl): independent-sample figures from the suite counts.
        return {
            label: {
                s: effect_summary(
                    suites[s][labels[0]]["successes"],
                    suites[s][labels[0]]["episodes"],
                    suites[s][label]["successes"],
                    suites[s][label]["episodes"],
                )
                for s in suites
                if suites[s][labels[0]] and suites[s][label]
            }
            for label in labels[1:]
        }
    out = {}
    for label, run in zip(labels[1:], runs[1:], strict=True):
        out[label] = {s: one(base, run, s) for s in suites}
        if len(suites) > 1:
            out[label]["all"] = one(base, run)
    return out


def _p(value: float | None) -> str:
    if value is None:
        return "-"
    return "< 0.001" if value < 0.001 else f"{value:.3f}"


def _cell(rate: dict[str, Any] | None) -> str:
    if rate is None or rate["success_rate"] is None:
        return "-"
    lo, hi = rate["ci95"]
    return f"{100 * rate['success_rate']:.1f} [{100 * lo:.0f}, {100 * hi:.0f}]"


def _delta(row: dict[str, Any], labels: list[str]) -> str:
    a, b = row.get(labels[0]), row.get(labels[-1])
    if not a or not b or a["success_rate"] is None or b["success_rate"] is None:
        return "-"
    return f"{100 * (b['success_rate'] - a['success_rate']):+.1f}"


def markdown(result: dict[str, Any]) -> str:
    labels = result["labels"]
    check = result["identical_episodes"]
    lines = ["# Comparison", ""]
    per_suite = " on the same suite" if check.get("per_suite") else ""
    if per_suite:
        lines.append(
            "The arms evaluated different suites: "
            + ", ".join(f"{lb} on {result['suite_of_arm'][lb]}" for lb in labels)
            + ". Only arms on the same suite can run identical episodes."
        )
    if not check["identical"]:
        lines.append("**WARNING: the arms did not run identical episodes:**")
        lines += [f"- {p}" for p in check["problems"]]
    elif check["episodes"]:  # zero: no two arms on one suite, nothing to match
        what = "init states, seeds" + (" and start states" if check["start_states_checked"] else "")
        lines.append(
            f"All arms{per_suite} ran the identical {check['episodes']} episodes (same {what})."
        )
    lines += [f"**WARNING: {w}**" for w in result.get("warnings", [])]
    if result.get("arm_info"):
        lines += ["", "## Arms", ""]
        lines += [
            "| arm | evaluated on | trained on | trace | trace frame | language | instruction at eval "
            "| planner | step | samples per task |",
            "| --- | --- | --- | --- | --- | --- | --- | --- | ---: | ---: |",
        ]
        for label in labels:
            a = result["arm_info"][label]
            options = a.get("trace_options") or {}
            budget = (a.get("training") or {}).get("samples_per_task")
            trained = " + ".join(
                s for s in [a.get("trained_on"), *(a.get("extra_suites") or [])] if s
            )
            lines.append(
                f"| {label} | {a.get('suite') or '-'} | {trained or '-'} "
                f"| {a.get('trace_mode') or '-'} | "
                f"{options.get('trace_frame') or '-' if a.get('trace_mode') != 'none' else '-'} | "
                f"{a.get('language') or '-'} | {'yes' if a['instruction'] else 'no'} | "
                f"{a.get('planner') or '-'} | {a.get('step') if a.get('step') is not None else '-'} | "
                f"{'-' if budget is None else f'{budget:,.0f}'} |"
            )
        # Where every arm agrees (else the warnings above say what differs), the first arm's stack.
        for key, what in (("training_stack", "Trained"), ("stack", "Evaluated")):
            stack = next((a[key] for a in result["arm_info"].values() if a.get(key)), None)
            if stack:
                lines += ["", f"{what} under: {describe_stack(stack)}."]
    lines += ["", "## Per suite (success %, paper appendix form)", ""]
    present = [(s, n) for s, n in SUITE_COLUMNS if s in result["suites"]]
    present += [(s, s) for s in result["suites"] if s not in dict(SUITE_COLUMNS)]
    header = "| arm | " + " | ".join(n for _, n in present) + " | Avg |"
    lines += [header, "|" + " --- |" * (len(present) + 2)]
    for label in labels:
        cells = []
        for s, _ in present:
            r = result["suites"][s][label]
            cells.append(
                "-" if not r or r["success_rate"] is None else f"{100 * r['success_rate']:.1f}"
            )
        avg = result["average_over_suites"][label]
        lines.append(
            f"| {label} | "
            + " | ".join(cells)
            + f" | {'-' if avg is None else f'{100 * avg:.1f}'} |"
        )
    for name, row in PAPER_ROWS.items():  # Avg over the suites shown, like the rows above
        shown = [row[s] for s, _ in present if s in row]
        avg = f"{sum(shown) / len(shown):.1f}" if shown else "-"
        lines.append(
            f"| {name} | "
            + " | ".join(f"{row[s]:.1f}" if s in row else "-" for s, _ in present)
            + f" | {avg} |"
        )
    lines += ["", "## Per task (success % [Wilson 95% CI])", ""]
    lines += [
        "| suite | task | " + " | ".join(labels) + f" | Δ ({labels[-1]} − {labels[0]}) |",
        "|" + " --- |" * (len(labels) + 3),
    ]
    for t in result["tasks"]:
        lines.append(
            _task_row(t, [*(_cell(t["arms"][lb]) for lb in labels), _delta(t["arms"], labels)])
        )
    for s, arms in result["suites"].items():
        lines.append(
            f"| **{s}** | all | "
            + " | ".join(_cell(arms[lb]) for lb in labels)
            + f" | {_delta(arms, labels)} |"
        )
    if result.get("effects"):
        base = labels[0]
        lines += [
            "",
            f"## Effect against {base} (success-rate difference, points)",
            "",
            "95% interval: Newcombe's score interval for a difference of proportions. Fisher: exact test, "
            "arms as independent samples. McNemar: exact test on the episodes only one arm solved "
            "(identical episodes only).",
            "",
            "| arm | suite | difference [95% CI] | Fisher p | only this arm / only "
            f"{base} | McNemar p |",
            "| --- | --- | --- | --- | --- | --- |",
        ]
        for label, per_suite in result["effects"].items():
            for suite, e in per_suite.items():
                lo, hi = e["ci95"]
                diff = "-" if e["difference"] is None else f"{100 * e['difference']:+.1f}"
                pair = e.get("paired")
                lines.append(
                    f"| {label} | {suite} | {diff} [{100 * lo:+.0f}, {100 * hi:+.0f}] | "
                    f"{_p(e['fisher_p'])} | "
                    f"{'-' if pair is None else f'{pair["only_this_arm"]} / {pair["only_baseline"]}'} | "
                    f"{_p(e.get('mcnemar_p'))} |"
                )
    if result.get("planner"):
        lines += [
            "",
            "## Planner and errors (all episodes of each arm)",
            "",
            "| arm | queries | failures | timeout | error | unparseable | invalid | repaired "
            "| sim errors | policy errors |",
            "|" + " --- |" * 10,
        ]
        for label in labels:
            a = result["planner"][label]
            kinds = a.get("planner_failure_kinds") or {}
            cells = [
                a.get("planner_queries"),
                a.get("planner_failures"),
                *(kinds.get(k, 0) for k in ("timeout", "error", "unparseable", "invalid")),
                a.get("planner_repaired"),
                a.get("sim_errors"),
                a.get("policy_errors"),
            ]
            lines.append(
                f"| {label} | " + " | ".join("-" if c is None else str(c) for c in cells) + " |"
            )
    if any(v is not None for t in result["tasks"] for v in t["goal_progress"].values()):
        lines += [
            "",
            "## Goal conditions met (%)",
            "",
            "Per episode, the largest share of the task's BDDL goal conditions that held at once "
            "(checked at every chunk end), averaged over episodes: partial progress on multi-stage tasks.",
            "",
            "| suite | task | " + " | ".join(labels) + " |",
            "|" + " --- |" * (len(labels) + 2),
        ]
        for t in result["tasks"]:
            cells = [t["goal_progress"][lb] for lb in labels]
            lines.append(_task_row(t, ["-" if c is None else f"{100 * c:.1f}" for c in cells]))
    lines += _wrong_task_lines(result)
    return "\n".join(lines) + "\n"


def _task_row(task: dict[str, Any], cells: list[str]) -> str:
    """One task's row of a per-task table: suite, id and name, then one cell per arm."""
    return (
        f"| {task['suite']} | {task['task_id']}: {task['task_name']} | " + " | ".join(cells) + " |"
    )


def _wrong_task_lines(result: dict[str, Any]) -> list[str]:
    """Failed episodes that did another task of the scene: what a policy that cannot tell the
    tasks apart does, and what an instruction or a trace should prevent."""
    labels, totals = result["labels"], result.get("wrong_task") or {}
    if not any(totals.get(lb) for lb in labels):
        return []
    names = {t["task_id"]: t["task_name"] for t in result["tasks"]}

    def cell(w):
        if not w:
            return "-"
        done = ", ".join(f"{k}: {v}" for k, v in w["tasks"].items())
        return f"{w['episodes']} / {w['failures']}" + (f" ({done})" if done else "")

    lines = [
        "",
        "## Wrong task done (failed episodes that completed another task of their scene)",
        "",
        "Per arm: failed episodes whose end state meets the goal of another task of the same scene "
        "(not met at t = 0) / failed episodes that record it; in brackets, the other task's id: "
        "episodes.",
        "",
        "| suite | task | " + " | ".join(labels) + " |",
        "|" + " --- |" * (len(labels) + 2),
    ]
    for t in result["tasks"]:
        if any(t.get("wrong_task", {}).get(lb) for lb in labels):
            lines.append(_task_row(t, [cell(t["wrong_task"][lb]) for lb in labels]))
    lines.append(
        "| **all** | | " + " | ".join(f"**{cell(totals.get(lb))}**" for lb in labels) + " |"
    )
    ids = sorted({int(k) for w in totals.values() if w for k in w["tasks"]})
    if ids:
        lines += ["", "Other tasks: " + "; ".join(f"{i}: {names.get(i, '?')}" for i in ids) + "."]
    return lines


def bar_chart(result: dict[str, Any], path: str | os.PathLike) -> None:
    """Grouped bars (one group per task, then one per suite) with Wilson 95% error bars."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    labels = result["labels"]
    groups = [
        (f"{t['suite'].replace('libero_', '')}/{t['task_id']}", t["arms"]) for t in result["tasks"]
    ]
    groups += [(f"{s.replace('libero_', '')}\n(all)", arms) for s, arms in result["suites"].items()]
    x = np.arange(len(groups))
    width = 0.8 / len(labels)
    fig, ax = plt.subplots(figsize=(max(6, 0.6 * len(groups) * len(labels) + 2), 4))
    for j, label in enumerate(labels):
        rates, lo, hi = [], [], []
        for _, arms in groups:
            r = arms.get(label)
            p = r["success_rate"] if r and r["success_rate"] is not None else np.nan
            rates.append(100 * p)
            lo.append(100 * (p - r["ci95"][0]) if r else 0)
            hi.append(100 * (r["ci95"][1] - p) if r else 0)
        ax.bar(
            x + (j - (len(labels) - 1) / 2) * width,
            rates,
            width,
            yerr=[lo, hi],
            capsize=2,
            label=label,
        )
    ax.set_xticks(x, [g[0] for g in groups], rotation=45, ha="right", fontsize=8)
    ax.set_ylabel("success % (Wilson 95% CI)")
    ax.set_ylim(0, 105)
    ax.legend(fontsize=8)
    fig.tight_layout()
    save_figure(fig, path)
    plt.close(fig)


def save_figure(fig, path: str | os.PathLike) -> None:
    """savefig into memory, then an atomic write (a reader never sees half a PNG)."""
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=120)
    atomic_write(path, buf.getvalue())


def write_comparison(
    paths: list[str | os.PathLike],
    out_dir: str | os.PathLike,
    labels: list[str] | None = None,
    allow_suites: bool = False,
) -> dict[str, Any]:
    """compare.json, compare.md and compare.png in `out_dir`."""
    out_dir = Path(out_dir)
    result = compare_runs(paths, labels, allow_suites)
    atomic_write_json(out_dir / "compare.json", result)
    atomic_write(out_dir / "compare.md", markdown(result))
    bar_chart(result, out_dir / "compare.png")
    return result
