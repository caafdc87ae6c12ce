"""How good must a planner be? Corrupt a planner's traces on purpose and measure success.

`CorruptedPlanner` wraps any planner (normally the oracle). Per query it can
- add Gaussian noise to every point, sigma given in pixels of a reference frame (LIBERO's
  128 x 128 agentview by default, so a level means the same whatever the policy renders at);
- drop points: a dropped point is refilled by linear interpolation between its kept neighbours
  (the start and the end are always kept), so the trace keeps 8 points but loses its detail;
- drop the whole trace: the query returns no trace (counted as a planner failure, `error`),
  and the harness's failure policy applies.
A noisy trace that lands more than `TRACE_MARGIN` (half an image) outside the frame is an `invalid`
failure, as it would be from any planner in deployment (at 32 px noise a few percent of queries).
The randomness is seeded by (seed, suite, task, init state, step): a query gets the same corruption
in every run, whatever the batching. Each trace records `meta["trace_error_px"]`, the mean point
distance to the clean trace in reference-frame pixels.
"""

from __future__ import annotations

import hashlib
import json
from collections.abc import Sequence
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np

from tracepolicy.io import atomic_write, atomic_write_json
from tracepolicy.planners import PlanContext, Planner, PlanRequest, Trace

from .compare import save_figure
from .harness import EvalSettings, evaluate

REFERENCE_SIZE = 128  # LIBERO's agentview frame: noise levels are pixels of this frame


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
        self,
        planner: Planner,
        noise_px: float = 0.0,
        point_dropout: float = 0.0,
        trace_dropout: float = 0.0,
        seed: int = 0,
        reference_size: int = REFERENCE_SIZE,
    ):
        if noise_px < 0:
            raise ValueError(f"noise_px must be >= 0 pixels, got {noise_px}")
        for key, p in (("point_dropout", point_dropout), ("trace_dropout", trace_dropout)):
            if not 0.0 <= p < 1.0:
                raise ValueError(f"{key} must be a probability in [0, 1), got {p}")
        if reference_size < 1:
            raise ValueError(
                f"reference_size must be a positive frame size in pixels, got {reference_size}"
            )
        self.planner = planner
        self.noise_px = float(noise_px)
        self.point_dropout = float(point_dropout)
        self.trace_dropout = float(trace_dropout)
        self.seed = int(seed)
        self.reference_size = int(reference_size)
        self.name = planner.name
        self.max_concurrency = planner.max_concurrency
        self.needs_env = planner.needs_env  # a corrupted oracle still reads the live env

    def settings(self) -> dict[str, Any]:
        return {
            "noise_px": self.noise_px,
            "point_dropout": self.point_dropout,
            "trace_dropout": self.trace_dropout,
            "seed": self.seed,
            "reference_size": self.reference_size,
        }

    def identity(self) -> dict[str, Any]:
        return {
            "name": f"{self.planner.name}+corrupted",
            "settings": self.settings(),
            "inner": self.planner.identity(),
        }

    def corrupt(self, trace: Trace, context: PlanContext | None) -> Trace:
        if not trace.valid:
            return trace
        rng = _query_rng(self.seed, context)
        px = float(self.reference_size)
        clean = trace.points
        pts = clean + rng.normal(0.0, self.noise_px / px, clean.shape).astype(np.float32)
        keep = rng.random(len(pts)) >= self.point_dropout
        keep[[0, -1]] = True  # the start and the goal anchor the interpolation
        pts = drop_points(pts, keep)
        if rng.random() < self.trace_dropout:
            return Trace.failed("error", latency_s=trace.latency_s, trace_dropout=True)
        err = float(np.linalg.norm((pts - clean) * px, axis=1).mean())
        meta = {**trace.meta, "trace_error_px": err, "dropped_points": int((~keep).sum())}
        return replace(trace, points=pts, meta=meta)

    def plan(
        self, image: np.ndarray, instruction: str, context: PlanContext | None = None
    ) -> Trace:
        return self.corrupt(self.planner.safe_plan(image, instruction, context), context)

    def plan_batch(self, requests: Sequence[PlanRequest]) -> list[Trace]:
        requests = list(requests)
        answers = self.planner.plan_batch(requests)
        return [self.corrupt(t, r.context) for t, r in zip(answers, requests, strict=True)]

    def close(self) -> None:
        self.planner.close()


KINDS = ("noise_px", "point_dropout", "trace_dropout")


def sweep_levels(
    noise_px: Sequence[float],
    point_dropout: Sequence[float] = (),
    trace_dropout: Sequence[float] = (),
) -> list[dict[str, float]]:
    """The clean level first, then one corruption at a time."""
    levels = [dict.fromkeys(KINDS, 0.0)]
    for key, values in zip(KINDS, (noise_px, point_dropout, trace_dropout), strict=True):
        levels += [{**dict.fromkeys(KINDS, 0.0), key: float(v)} for v in values if v > 0]
    return levels


def level_name(level: dict[str, float]) -> str:
    return f"noise{level['noise_px']:g}px_pdrop{level['point_dropout']:g}_tdrop{level['trace_dropout']:g}"


def run_sweep(
    policy,
    planner: Planner,
    settings: EvalSettings,
    out_dir: str | Path,
    noise_px: Sequence[float] | None = None,
    point_dropout: Sequence[float] | None = None,
    trace_dropout: Sequence[float] | None = None,
    seed: int = 0,
    checkpoint: str | None = None,
    progress: bool = True,
    trained_on: dict[str, Any] | None = None,
) -> dict[str, Any]:
    """One evaluation per level (each resumable in its own folder), then sweep.json/.md/.png.
    A level list left None is the command line's default (`SweepConfig`)."""
    from .config import SweepConfig

    default = SweepConfig()
    noise_px = default.noise_px if noise_px is None else noise_px
    point_dropout = default.point_dropout if point_dropout is None else point_dropout
    trace_dropout = default.trace_dropout if trace_dropout is None else trace_dropout
    out_dir = Path(out_dir)
    rows = []
    for level in sweep_levels(noise_px, point_dropout, trace_dropout):
        folder = out_dir / level_name(level)
        wrapped = CorruptedPlanner(planner, seed=seed, **level)
        summary = evaluate(
            policy,
            wrapped,
            settings,
            folder,
            checkpoint=checkpoint,
            label=level_name(level),
            progress=progress,
            trained_on=trained_on,
        )
        errors = [e["trace_error_px"] for e in _episodes(folder) if e["trace_error_px"] is not None]
        for suite, s in summary["suites"].items():
            rows.append(
                {
                    **level,
                    "suite": suite,
                    "mean_trace_error_px": float(np.mean(errors)) if errors else None,
                    "success_rate": s["success_rate"],
                    "ci95": s["ci95"],
                    "episodes": s["episodes"],
                    "planner_failures": s["planner_failures"],
                }
            )
    result = {
        "checkpoint": checkpoint,
        "seed": seed,
        "reference_size": REFERENCE_SIZE,
        "rows": rows,
    }
    atomic_write_json(out_dir / "sweep.json", result)
    atomic_write(out_dir / "sweep.md", sweep_markdown(result))
    plot_sweep(result, out_dir / "sweep.png")
    return result


def _episodes(folder: Path) -> list[dict]:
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
        f"Noise and errors in pixels of a {result.get('reference_size', REFERENCE_SIZE)}-px agentview frame.",
        "",
        "| suite | noise (px) | point dropout | trace dropout | mean trace error (px) | success % | 95% CI | n |",
        "| --- | ---: | ---: | ---: | ---: | ---: | --- | ---: |",
    ]
    for r in result["rows"]:
        err = "-" if r["mean_trace_error_px"] is None else f"{r['mean_trace_error_px']:.1f}"
        lines.append(
            f"| {r['suite']} | {r['noise_px']:g} | {r['point_dropout']:g} | {r['trace_dropout']:g} | {err} "
            f"| {100 * r['success_rate']:.1f} | [{100 * r['ci95'][0]:.1f}, {100 * r['ci95'][1]:.1f}] | {r['episodes']} |"
        )
    return "\n".join(lines) + "\n"


def plot_sweep(result: dict[str, Any], path: str | Path) -> None:
    """Left: success vs mean trace error (noise, point dropout). Right: success vs trace dropout."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    def series(rows, x_of):
        rows = sorted(rows, key=x_of)
        y = [100 * r["success_rate"] for r in rows]
        lo = [100 * (r["success_rate"] - r["ci95"][0]) for r in rows]
        hi = [100 * (r["ci95"][1] - r["success_rate"]) for r in rows]
        return [x_of(r) for r in rows], y, [lo, hi]

    fig, (left, right) = plt.subplots(1, 2, figsize=(9, 3.8), sharey=True)
    for suite in sorted({r["suite"] for r in result["rows"]}):
        rows = [r for r in result["rows"] if r["suite"] == suite]
        clean = [r for r in rows if not any(r[k] for k in KINDS)]
        for key, marker, label in (
            ("noise_px", "o", "gaussian noise"),
            ("point_dropout", "s", "point dropout"),
        ):
            corrupted = [r for r in rows if r[key] > 0]
            if not corrupted:
                continue
            rs = clean + corrupted
            x, y, err = series(rs, lambda r: r["mean_trace_error_px"] or 0.0)
            left.errorbar(x, y, yerr=err, marker=marker, capsize=3, label=f"{suite}: {label}")
        dropped = [r for r in rows if r["trace_dropout"] > 0]
        if dropped:
            x, y, err = series(clean + dropped, lambda r: r["trace_dropout"])
            right.errorbar(x, y, yerr=err, marker="^", capsize=3, label=suite)
    left.set_xlabel(
        f"mean trace point error (px of a {result.get('reference_size', REFERENCE_SIZE)}-px frame)"
    )
    left.set_ylabel("success % (Wilson 95% CI)")
    left.set_ylim(0, 105)
    left.legend(fontsize=7)
    right.set_xlabel("probability that a query returns no trace")
    right.legend(fontsize=7)
    fig.tight_layout()
    save_figure(fig, path)
    plt.close(fig)
