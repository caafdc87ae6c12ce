"""How good must a planner be? Corrupt a planner's traces on purpose and measure success.

`CorruptedPlanner` wraps any planner (normally the oracle) and, per query, adds Gaussian noise of
a given size in pixels to every point and/or drops points (a dropped point is refilled by linear
interpolation between the kept neighbours, so the trace keeps 8 points but loses its shape). The
noise is seeded by (seed, suite, task, init state, step): the same query gets the same corruption
in every run, whatever the batching. Each trace records its error against the clean trace in
`meta["trace_error_px"]` (mean point distance in pixels of the planner's image).
"""

from __future__ import annotations

import hashlib
from collections.abc import Sequence
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np

from tracepolicy.planners import PlanContext, Planner, PlanRequest, Trace

from .compare import save_figure
from .harness import EvalSettings, evaluate
from .records import atomic_write_json, atomic_write_text


def _query_rng(seed: int, context: PlanContext | None) -> np.random.Generator:
    ctx = context or PlanContext()
    blob = f"{seed}|{ctx.suite}|{ctx.task_id}|{ctx.init_state_id}|{ctx.step}".encode()
    return np.random.default_rng(int.from_bytes(hashlib.sha256(blob).digest()[:8], "little"))


def drop_points(points: np.ndarray, keep: np.ndarray) -> np.ndarray:
    """Refill the dropped points by interpolating along the point index between kept ones."""
    idx = np.arange(len(points))
    kept = idx[keep]
    return np.stack([np.interp(idx, kept, points[kept, d]) for d in range(2)], axis=1).astype(
        np.float32
    )


class CorruptedPlanner(Planner):
    def __init__(
        self, planner: Planner, noise_px: float = 0.0, point_dropout: float = 0.0, seed: int = 0
    ):
        if noise_px < 0:
            raise ValueError(f"noise_px must be >= 0 pixels, got {noise_px}")
        if not 0.0 <= point_dropout < 1.0:
            raise ValueError(f"point_dropout must be a probability in [0, 1), got {point_dropout}")
        self.planner = planner
        self.noise_px = float(noise_px)
        self.point_dropout = float(point_dropout)
        self.seed = int(seed)
        self.name = planner.name
        self.max_concurrency = planner.max_concurrency
        # Privileged planners stay privileged through the wrapper.
        self.needs_env = (
            getattr(planner, "needs_env", False) or getattr(planner, "name", "") == "oracle"
        )

    def settings(self) -> dict[str, Any]:
        return {"noise_px": self.noise_px, "point_dropout": self.point_dropout, "seed": self.seed}

    def identity(self) -> dict[str, Any]:
        return {
            "name": f"{self.planner.name}+corrupted",
            "settings": self.settings(),
            "inner": self.planner.identity(),
        }

    def corrupt(
        self, trace: Trace, image_hw: tuple[int, int], context: PlanContext | None
    ) -> Trace:
        if not trace.valid:
            return trace
        h, w = image_hw
        rng = _query_rng(self.seed, context)
        scale = np.array([w, h], np.float32)
        clean = trace.points
        pts = clean + rng.normal(0.0, self.noise_px, clean.shape).astype(np.float32) / scale
        keep = rng.random(len(pts)) >= self.point_dropout
        keep[[0, -1]] = True  # the start and the goal anchor the interpolation
        pts = drop_points(pts, keep)
        err = float(np.linalg.norm((pts - clean) * scale, axis=1).mean())
        return replace(
            trace,
            points=pts,
            meta={**trace.meta, "trace_error_px": err, "dropped": int((~keep).sum())},
        )

    def plan(
        self, image: np.ndarray, instruction: str, context: PlanContext | None = None
    ) -> Trace:
        return self.corrupt(
            self.planner.safe_plan(image, instruction, context), image.shape[:2], context
        )

    def plan_batch(self, requests: Sequence[PlanRequest]) -> list[Trace]:
        requests = list(requests)
        answers = self.planner.plan_batch(requests)
        return [
            self.corrupt(t, r.image.shape[:2], r.context)
            for t, r in zip(answers, requests, strict=True)
        ]

    def close(self) -> None:
        self.planner.close()


def sweep_levels(noise_px: Sequence[float], dropout: Sequence[float]) -> list[dict[str, float]]:
    levels = [{"noise_px": float(n), "point_dropout": 0.0} for n in noise_px]
    levels += [{"noise_px": 0.0, "point_dropout": float(p)} for p in dropout if p > 0]
    return levels


def level_name(level: dict[str, float]) -> str:
    return f"noise{level['noise_px']:g}px_drop{level['point_dropout']:g}"


def run_sweep(
    policy,
    planner: Planner,
    settings: EvalSettings,
    out_dir: str | Path,
    noise_px: Sequence[float] = (0, 2, 4, 8, 16, 32),
    dropout: Sequence[float] = (0.25, 0.5, 0.75),
    seed: int = 0,
    checkpoint: str | None = None,
    progress: bool = True,
) -> dict[str, Any]:
    """One evaluation per corruption level (each resumable in its own folder), then sweep.json/.md/.png."""
    out_dir = Path(out_dir)
    rows = []
    for level in sweep_levels(noise_px, dropout):
        wrapped = CorruptedPlanner(planner, seed=seed, **level)
        summary = evaluate(
            policy,
            wrapped,
            settings,
            out_dir / level_name(level),
            checkpoint=checkpoint,
            label=level_name(level),
            progress=progress,
        )
        errors = [
            e["trace_error_px"]
            for e in _episodes(out_dir / level_name(level))
            if e["trace_error_px"] is not None
        ]
        for suite, s in summary["suites"].items():
            rows.append(
                {
                    **level,
                    "suite": suite,
                    "mean_trace_error_px": float(np.mean(errors)) if errors else 0.0,
                    "success_rate": s["success_rate"],
                    "ci95": s["ci95"],
                    "episodes": s["episodes"],
                    "planner_failures": s["planner_failures"],
                }
            )
    result = {"checkpoint": checkpoint, "seed": seed, "rows": rows}
    atomic_write_json(out_dir / "sweep.json", result)
    atomic_write_text(out_dir / "sweep.md", sweep_markdown(result))
    plot_sweep(result, out_dir / "sweep.png")
    return result


def _episodes(folder: Path) -> list[dict]:
    import json

    log = folder / "episodes.jsonl"
    return (
        [json.loads(ln) for ln in log.read_text().splitlines() if ln.strip()]
        if log.exists()
        else []
    )


def sweep_markdown(result: dict[str, Any]) -> str:
    lines = [
        "# Trace robustness sweep",
        "",
        "| suite | noise (px) | point dropout | mean trace error (px) | success % | 95% CI | n |",
        "| --- | ---: | ---: | ---: | ---: | --- | ---: |",
    ]
    for r in result["rows"]:
        lines.append(
            f"| {r['suite']} | {r['noise_px']:g} | {r['point_dropout']:g} | {r['mean_trace_error_px']:.1f} "
            f"| {100 * r['success_rate']:.1f} | [{100 * r['ci95'][0]:.1f}, {100 * r['ci95'][1]:.1f}] | {r['episodes']} |"
        )
    return "\n".join(lines) + "\n"


def plot_sweep(result: dict[str, Any], path: str | Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(5.5, 3.8))
    for kind, key, marker in (
        ("gaussian noise", "noise_px", "o"),
        ("point dropout", "point_dropout", "s"),
    ):
        rows = [
            r
            for r in result["rows"]
            if r[key] > 0 or (kind == "gaussian noise" and r["point_dropout"] == 0)
        ]
        for suite in sorted({r["suite"] for r in rows}):
            rs = sorted(
                (r for r in rows if r["suite"] == suite), key=lambda r: r["mean_trace_error_px"]
            )
            x = [r["mean_trace_error_px"] for r in rs]
            y = [100 * r["success_rate"] for r in rs]
            lo = [100 * (r["success_rate"] - r["ci95"][0]) for r in rs]
            hi = [100 * (r["ci95"][1] - r["success_rate"]) for r in rs]
            ax.errorbar(x, y, yerr=[lo, hi], marker=marker, capsize=3, label=f"{suite}: {kind}")
    ax.set_xlabel("mean trace point error (px, planner image)")
    ax.set_ylabel("success % (Wilson 95% CI)")
    ax.set_ylim(0, 105)
    ax.legend(fontsize=8)
    fig.tight_layout()
    save_figure(fig, path)
    plt.close(fig)
