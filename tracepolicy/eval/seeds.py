"""Arms trained with several seeds: per-seed success rates, their spread, and each arm's difference
to the baseline with an interval that counts the training seed as well as the episodes.

Two training runs of one arm, on the same demos and the same evaluation episodes, can differ by tens
of points closed loop. Pooling a single run's episodes (Fisher, Wilson) then measures the episodes
and not the arm. Here each arm is a list of evaluation folders, one per training seed, all on the
identical episodes; the difference's interval comes from a two-level bootstrap (resample the seeds,
then each drawn seed's episodes), the standard way to keep both levels of noise in a nested design.

    python -m tracepolicy.eval seeds --arm DP S0/dp S1/dp S2/dp --arm DP+oracle S0/oracle ... --out DIR
"""

from __future__ import annotations

import math
import os
from pathlib import Path
from typing import Any

import numpy as np

from tracepolicy.errors import ConfigError
from tracepolicy.io import atomic_write, atomic_write_json

from .compare import _checkpoint_config, arm_info, check_identical_episodes, load_run
from .stats import effect_summary, rate_summary

BOOTSTRAP_DRAWS = 20000


def _outcomes(run: dict[str, Any]) -> dict[tuple, bool]:
    if not run["episodes"] or "success" not in run["episodes"][0]:
        raise ConfigError(f"{run['path']}: no episodes.jsonl with outcomes (needed per seed)")
    return {
        (e["suite"], e["task_id"], e["init_state_id"]): bool(e["success"]) for e in run["episodes"]
    }


def _weights_sha256(run: dict[str, Any]) -> str | None:
    return (run["summary"]["run"].get("weights") or {}).get("sha256")


def _training_seed(run: dict[str, Any]) -> int | None:
    info = run["summary"]["run"]
    config = _checkpoint_config(info.get("checkpoint"), (info.get("weights") or {}).get("step"))
    return None if config is None else (config.get("train") or {}).get("seed")


def two_level_bootstrap(
    base: np.ndarray, other: np.ndarray, draws: int = BOOTSTRAP_DRAWS, rng_seed: int = 0
) -> np.ndarray:
    """Bootstrap differences mean(other) - mean(base) of two (seeds x episodes) 0/1 matrices.

    Each draw resamples the seeds of each arm with replacement, then the episodes within each drawn
    seed, so the spread between seeds and the spread between episodes both enter."""
    rng = np.random.default_rng(rng_seed)

    def means(m: np.ndarray) -> np.ndarray:
        k, n = m.shape
        seeds = rng.integers(0, k, size=(draws, k, 1))
        episodes = rng.integers(0, n, size=(draws, k, n))
        return m[seeds, episodes].mean(axis=(1, 2))

    return means(other.astype(float)) - means(base.astype(float))


def seed_comparison(
    arms: list[tuple[str, list[str | os.PathLike]]], draws: int = BOOTSTRAP_DRAWS
) -> dict[str, Any]:
    """Each arm (label, one evaluation folder per training seed) against the first arm."""
    if len(arms) < 2:
        raise ConfigError(
            "seeds: give at least two arms (--arm LABEL RUN [RUN ...], twice or more)"
        )
    labels = [label for label, _ in arms]
    if len(set(labels)) != len(labels):
        raise ConfigError(f"seeds: arm labels must be distinct, got {labels}")
    loaded = {label: [load_run(p) for p in paths] for label, paths in arms}
    for label, runs in loaded.items():
        if not runs:
            raise ConfigError(f"seeds: arm {label!r} has no runs")
        weights = [_weights_sha256(r) for r in runs]
        twice = sorted({w for w in weights if w and weights.count(w) > 1})
        if twice:  # the same weights twice would pass for two seeds
            raise ConfigError(
                f"seeds: arm {label!r} evaluates the same weights (sha256 {twice[0][:12]}) in "
                "more than one run; each run of an arm must be another training seed"
            )
    every = [r for runs in loaded.values() for r in runs]
    check = check_identical_episodes(every)
    if not check["identical"]:
        raise ConfigError(
            "seeds: every run of every arm must evaluate the identical episodes (suite, task, "
            "init state, seed): " + "; ".join(check["problems"][:3])
        )
    keys = sorted(_outcomes(every[0]))

    def outcome_row(run):
        outcomes = _outcomes(run)
        return [outcomes[k] for k in keys]

    matrix = {
        label: np.array([outcome_row(r) for r in runs], dtype=bool)
        for label, runs in loaded.items()
    }
    result_arms = {}
    for label, runs in loaded.items():
        m = matrix[label]
        rates = m.mean(axis=1)
        result_arms[label] = {
            "seeds": [
                {
                    "run": r["path"],
                    "training_seed": _training_seed(r),
                    "weights_sha256": _weights_sha256(r),
                    **rate_summary(int(row.sum()), row.size),
                }
                for r, row in zip(runs, m, strict=True)
            ],
            "pooled": rate_summary(int(m.sum()), m.size),
            "seed_mean": float(rates.mean()),
            "seed_std": float(rates.std(ddof=1)) if len(rates) > 1 else None,
            "seed_range": [float(rates.min()), float(rates.max())],
            "arm_info": arm_info(runs[0]),
        }
    base = labels[0]
    effects = {}
    for label in labels[1:]:
        a, b = matrix[base], matrix[label]
        boot = two_level_bootstrap(a, b, draws)
        lo, hi = np.quantile(boot, [0.025, 0.975])
        pooled = effect_summary(int(a.sum()), a.size, int(b.sum()), b.size)
        effects[label] = {
            "difference": float(b.mean() - a.mean()),
            "ci95_two_level_bootstrap": [float(lo), float(hi)],
            # Share of bootstrap draws at or below zero: how often seed and episode noise alone
            # leave this arm no better than the baseline.
            "bootstrap_share_not_above": float((boot <= 0).mean()),
            "welch_p": _welch_p(a.mean(axis=1), b.mean(axis=1)),
            # Episodes of all seeds pooled as if independent: ignores the seed, shown for reference.
            "pooled_episodes_fisher_p": pooled["fisher_p"],
        }
    per_task = []
    for suite, task in sorted({k[:2] for k in keys}):
        cols = [i for i, k in enumerate(keys) if k[:2] == (suite, task)]
        arms_of_task = {
            label: rate_summary(int(matrix[label][:, cols].sum()), matrix[label][:, cols].size)
            for label in labels
        }
        per_task.append({"suite": suite, "task_id": task, "arms": arms_of_task})
    return {
        "labels": labels,
        "baseline": base,
        "episodes_per_seed": len(keys),
        "identical_episodes": check,
        "bootstrap_draws": draws,
        "arms": result_arms,
        "effects": effects,
        "tasks": per_task,
    }


def _welch_p(a: np.ndarray, b: np.ndarray) -> float | None:
    """Welch's t-test on the per-seed rates (None below two seeds per arm or with no spread)."""
    if len(a) < 2 or len(b) < 2:
        return None
    from scipy.stats import ttest_ind

    p = ttest_ind(b, a, equal_var=False).pvalue
    return None if p is None or math.isnan(p) else float(p)


def _pct(x: float) -> str:
    return f"{100 * x:.1f}"


def markdown(result: dict[str, Any]) -> str:
    base = result["baseline"]
    lines = [
        f"{result['episodes_per_seed']} identical episodes per training seed; intervals of the "
        f"difference: two-level bootstrap over seeds and episodes ({result['bootstrap_draws']} draws).",
        "",
        f"| arm | seeds | success per seed | seed mean (sd) | pooled [Wilson 95%] | vs {base} "
        "[95%] | Welch p (seeds) | Fisher p (pooled episodes) |",
        "| --- | ---: | --- | --- | --- | --- | ---: | ---: |",
    ]
    for label in result["labels"]:
        arm = result["arms"][label]
        per_seed = " / ".join(
            f"{_pct(s['success_rate'])} (seed {s['training_seed']})"
            if s["training_seed"] is not None
            else _pct(s["success_rate"])
            for s in arm["seeds"]
        )
        sd = "-" if arm["seed_std"] is None else _pct(arm["seed_std"])
        lo, hi = arm["pooled"]["ci95"]
        pooled = f"{_pct(arm['pooled']['success_rate'])} [{100 * lo:.0f}, {100 * hi:.0f}]"
        eff = result["effects"].get(label)
        if eff is None:
            vs, welch, fisher = "-", "-", "-"
        else:
            elo, ehi = eff["ci95_two_level_bootstrap"]
            vs = f"{100 * eff['difference']:+.1f} [{100 * elo:+.0f}, {100 * ehi:+.0f}]"
            welch = "-" if eff["welch_p"] is None else f"{eff['welch_p']:.3f}"
            fisher = f"{eff['pooled_episodes_fisher_p']:.3f}"
        lines.append(
            f"| {label} | {len(arm['seeds'])} | {per_seed} | {_pct(arm['seed_mean'])} ({sd}) | "
            f"{pooled} | {vs} | {welch} | {fisher} |"
        )
    lines += ["", "| suite | task | " + " | ".join(result["labels"]) + " |"]
    lines.append("| --- | ---: | " + " | ".join("---:" for _ in result["labels"]) + " |")
    for row in result["tasks"]:
        cells = [
            f"{_pct(row['arms'][lb]['success_rate'])} ({row['arms'][lb]['successes']}/"
            f"{row['arms'][lb]['episodes']})"
            for lb in result["labels"]
        ]
        lines.append(f"| {row['suite']} | {row['task_id']} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def write_seed_comparison(
    arms: list[tuple[str, list[str | os.PathLike]]], out: str | os.PathLike
) -> dict[str, Any]:
    result = seed_comparison(arms)
    folder = Path(out)
    folder.mkdir(parents=True, exist_ok=True)
    atomic_write_json(folder / "seeds.json", result)
    atomic_write(folder / "seeds.md", markdown(result))
    return result
