"""Does a trained policy use its trace? Open-loop action error on held-out demos, true vs swapped traces.

Closed-loop success mixes many effects; this isolates one. For each checkpoint, DDIM-sample the executed
action chunk at random frames of demos it was not trained on, and compare with the demo's actions: once with
the frame's own trace label, once with the trace of another frame of the batch (mostly another task's). A
policy that relies on the trace gets clearly worse with the swapped trace; equal errors mean it learned to
ignore it. The sampling noise is seeded identically for both, so the difference is the trace's effect alone.

    python -m tracepolicy.eval trace-use runs/exp/train_dp runs/exp/train_dp_trace --data HELD_OUT_DIR
    # the same at several training budgets (step folders kept with keep_checkpoints=0)
    python -m tracepolicy.eval trace-use RUN_DP RUN_TRACE --data HELD_OUT_DIR --steps 500 1000 2000
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch

from tracepolicy.batch_keys import ACTION, DROP_INSTRUCTION, TRACE, TRACE_DEPTH, TRACE_VALID
from tracepolicy.errors import MissingFileError
from tracepolicy.io import atomic_write, atomic_write_json

# LIBERO's 7-D action: end-effector translation and rotation deltas, then the gripper command.
ACTION_DIMS = ("x", "y", "z", "rx", "ry", "rz", "gripper")


def chunk_errors(
    policy,
    dataset,
    indices: np.ndarray,
    swap: bool,
    batch_size: int = 32,
    drop_instruction: bool = False,
    noise_seed: int = 0,
    with_actions: bool = False,
):
    """Squared error (raw action units) of each sample's executed chunk, averaged over its steps:
    (N, action_dim). `noise_seed` picks another draw of the diffusion noise (0: the screen's draw);
    `with_actions` also returns the sampled chunks (N, n_action_steps, action_dim)."""
    cfg = policy.cfg
    start = cfg.n_obs_steps - 1
    errors, actions = [], []
    for i in range(0, len(indices), batch_size):
        batch = dataset.get_batch(list(indices[i : i + batch_size]))
        if drop_instruction:  # the policy's learned no-instruction vector: the trace alone
            batch = {**batch, DROP_INSTRUCTION: torch.ones(len(batch[TRACE]), dtype=torch.bool)}
        if swap:  # every sample gets its neighbour's trace (with the depth it was lifted by)
            order = torch.roll(torch.arange(len(batch[TRACE])), 1)
            keys = [k for k in (TRACE, TRACE_VALID, TRACE_DEPTH) if k in batch]
            batch = {**batch, **{k: batch[k][order] for k in keys}}
        target = batch[ACTION][:, start : start + cfg.n_action_steps]
        # the same diffusion noise for the true and the swapped pass
        torch.manual_seed(i + 1_000_003 * noise_seed)
        with torch.inference_mode():
            pred = policy.predict_action_chunk(batch)
        errors.append((pred - target).square().mean(dim=1).numpy())
        actions.append(pred.numpy())
    errors = np.concatenate(errors)
    return (errors, np.concatenate(actions)) if with_actions else errors


def _rounded(values) -> list[float]:
    return [float(f"{e:.4g}") for e in values]


def _scores(
    policy, dataset, idx: np.ndarray, drop_instruction: bool, spread: bool = False
) -> dict[str, Any]:
    """Action MSE with the own trace and, for a trace policy, with a swapped one, and their ratio;
    the per-frame errors too, so that `screen` can put intervals on the ratios; the own-trace
    error per action dimension; with `spread`, the sampler's own variance (half the mean squared
    difference of two draws of the diffusion noise): the part of the error no condition can remove
    unless it makes the policy surer."""
    own_dims, own_actions = chunk_errors(
        policy, dataset, idx, False, drop_instruction=drop_instruction, with_actions=True
    )
    own_err = own_dims.mean(axis=1)
    own = float(own_err.mean())
    scores: dict[str, Any] = {"mse_true_trace": own}
    if policy.cfg.trace_mode != "none":
        other = chunk_errors(policy, dataset, idx, True, drop_instruction=drop_instruction).mean(
            axis=1
        )
        scores["mse_swapped_trace"] = float(other.mean())
        scores["swapped_over_true"] = scores["mse_swapped_trace"] / own
        scores["frame_mse_swapped_trace"] = _rounded(other)
    scores["frame_mse_true_trace"] = _rounded(own_err)
    per_dim = _rounded(own_dims.mean(axis=0))
    names = (
        ACTION_DIMS if len(per_dim) == len(ACTION_DIMS) else [f"a{i}" for i in range(len(per_dim))]
    )
    scores["mse_by_dim_true_trace"] = dict(zip(names, per_dim, strict=True))
    if spread:
        _, again = chunk_errors(
            policy,
            dataset,
            idx,
            False,
            drop_instruction=drop_instruction,
            noise_seed=1,
            with_actions=True,
        )
        scores["sample_spread"] = float(np.square(own_actions - again).mean() / 2)
    return scores


def checkpoints_at_steps(runs: Sequence[str], steps: Sequence[int]) -> list[str]:
    """The step folders `RUN/checkpoints/{step:06d}` of every run at every step, run by run."""
    from tracepolicy.training.checkpoint import step_folders

    out = []
    for run in runs:
        folders = {int(f.name): f for f in step_folders(Path(run) / "checkpoints")}
        for step in steps:
            if step not in folders:
                raise MissingFileError(
                    f"trace-use: {run} has no checkpoint at step {step} (it has "
                    f"{sorted(folders) or 'none'}; train with keep_checkpoints=0 to keep every one)"
                )
            out.append(str(folders[step]))
    return out


def arm_and_step(checkpoint: str) -> tuple[str, int | None]:
    """`runs/s/dp` -> ("dp", None); `runs/s/dp/checkpoints/000500` -> ("dp", 500)."""
    p = Path(checkpoint)
    if p.parent.name == "checkpoints" and p.name.isdigit():
        return p.parent.parent.name, int(p.name)
    return p.name, None


def trace_use(
    checkpoints: Sequence[str],
    data: str,
    samples: int = 256,
    seed: int = 0,
    guidance: Sequence[float] = (),
    spread: bool = False,
) -> dict[str, dict]:
    """Scores per checkpoint; `guidance` also scores each policy trained with trace dropout sampled
    with those trace guidance weights (a sampling setting: the weights are the same); `spread` also
    measures each policy's sampling variance (one more pass)."""
    from tracepolicy.training.checkpoint import load_policy, read_checkpoint_config
    from tracepolicy.training.dataset import DemoDataset

    files = sorted(Path(data).glob("*_demo.hdf5"))
    if not files:
        raise FileNotFoundError(f"trace-use: no *_demo.hdf5 files in {data}")
    out, datasets = {}, {}
    for ckpt in checkpoints:
        policy = load_policy(ckpt).eval()
        cfg = policy.cfg
        layout = dict(
            cameras=tuple(cfg.cameras),
            image_size=cfg.image_size,
            n_obs_steps=cfg.n_obs_steps,
            horizon=cfg.horizon,
            # the labels of the schedule the policy was trained on (single query or every K steps)
            requery_every=(
                (read_checkpoint_config(ckpt).get("env") or {}).get("trace_schedule") or {}
            ).get("requery_every"),
            require_traces=cfg.trace_mode != "none",
            trace_depth=cfg.uses_trace_depth,
        )
        key = tuple(layout.items())
        if key not in datasets:  # checkpoints of one experiment share the frames: load them once
            datasets[key] = DemoDataset(
                files, **dict(layout, cameras=list(layout["cameras"])), progress=False
            )
        dataset = datasets[key]
        rng = np.random.default_rng(seed)
        idx = rng.choice(len(dataset), size=min(samples, len(dataset)), replace=False)
        # The frames (dataset indices) scored: equal lists let `screen` pair two checkpoints.
        # The demo of each frame: frames of one demo are alike, so `screen` resamples whole demos.
        demos = dataset.episode_of_frame[idx]
        row = {
            "trace_mode": cfg.trace_mode,
            "samples": int(len(idx)),
            "demos": int(len(np.unique(demos))),
            "frames": idx.tolist(),
            "frame_demos": demos.tolist(),
        }
        row.update(_scores(policy, dataset, idx, drop_instruction=False, spread=spread))
        if getattr(policy, "no_instruction", None) is not None:  # trained with language dropout
            row["no_instruction"] = _scores(policy, dataset, idx, drop_instruction=True)
        # Guidance needs the no-trace model that trace dropout trains; other policies are skipped.
        if cfg.trace_mode != "none" and cfg.trace_dropout > 0 and guidance:
            trained_with = cfg.trace_guidance
            row["guidance"] = {}
            for w in guidance:
                cfg.trace_guidance = float(w)
                row["guidance"][str(float(w))] = _scores(policy, dataset, idx, False, spread)
            cfg.trace_guidance = trained_with
        out[str(ckpt)] = row
    return out


def _variants(ckpt: str, r: dict) -> list[tuple[str, dict]]:
    """A checkpoint's scored variants: as trained, without the instruction, at each guidance weight."""
    rows = [(ckpt, r), (f"{ckpt}, no instruction", r.get("no_instruction"))]
    rows += [(f"{ckpt}, guidance {w}", g) for w, g in r.get("guidance", {}).items()]
    return [(name, scores) for name, scores in rows if scores is not None]


def markdown(result: dict[str, dict]) -> str:
    lines = [
        "| checkpoint | trace | samples | action MSE, own trace | action MSE, swapped trace | ratio "
        "| sampling spread |",
        "| --- | --- | ---: | ---: | ---: | ---: | ---: |",
    ]
    for ckpt, r in result.items():
        for name, scores in _variants(ckpt, r):
            swapped = f"{scores['mse_swapped_trace']:.5f}" if "mse_swapped_trace" in scores else "-"
            ratio = f"{scores['swapped_over_true']:.3f}" if "swapped_over_true" in scores else "-"
            spread = f"{scores['sample_spread']:.5f}" if "sample_spread" in scores else "-"
            lines.append(
                f"| {name} | {r['trace_mode']} | {r['samples']} | {scores['mse_true_trace']:.5f} "
                f"| {swapped} | {ratio} | {spread} |"
            )
    by_dim = [
        (name, s["mse_by_dim_true_trace"])
        for ckpt, r in result.items()
        for name, s in _variants(ckpt, r)
        if "mse_by_dim_true_trace" in s
    ]
    if by_dim:
        names = list(by_dim[0][1])
        lines += [
            "",
            "Own-trace action MSE by action dimension (the mean of these is the MSE above):",
            "",
            "| checkpoint | " + " | ".join(names) + " |",
            "| --- |" + " ---: |" * len(names),
        ]
        for name, dims in by_dim:
            lines.append(f"| {name} | " + " | ".join(f"{v:.5f}" for v in dims.values()) + " |")
    return "\n".join(lines)


def _write_report(out: str | Path, stem: str, data: Any, md: str) -> None:
    """`{stem}.json` and `{stem}.md` in `out`."""
    atomic_write_json(Path(out) / f"{stem}.json", data)
    atomic_write(Path(out) / f"{stem}.md", md + "\n")


def write(result: dict[str, dict], out: str | Path) -> None:
    _write_report(out, "trace_use", result, markdown(result))


# An option passes the screen when the policy reads its trace and the trace lowers the error.
PASS_RATIO = 1.3
PASS_MSE_VS_BASELINE = 0.9
BOOTSTRAP_RESAMPLES = 2000


def ratio_interval(
    numerator: Sequence[float],
    denominator: Sequence[float],
    paired: bool,
    seed: int = 0,
    clusters: tuple[Sequence[int], Sequence[int]] | None = None,
) -> list[float]:
    """95% percentile-bootstrap interval of mean(numerator) / mean(denominator): resampled jointly
    when both are errors on the same frames, independently otherwise. With `clusters` (the demo of
    each numerator and each denominator frame) whole demos are resampled, not frames: consecutive
    frames of one demo are alike, and a frame bootstrap then understates the spread."""
    num, den = np.asarray(numerator, dtype=float), np.asarray(denominator, dtype=float)
    if clusters is None:  # every frame its own cluster: the plain frame bootstrap
        clusters = (np.arange(len(num)), np.arange(len(den)))

    def cluster_sums(values: np.ndarray, ids: Sequence[int]) -> tuple[np.ndarray, np.ndarray]:
        _, inverse = np.unique(np.asarray(ids), return_inverse=True)
        return np.bincount(inverse, weights=values), np.bincount(inverse).astype(float)

    (num_sum, num_n), (den_sum, den_n) = (
        cluster_sums(num, clusters[0]),
        cluster_sums(den, clusters[1]),
    )
    rng = np.random.default_rng(seed)
    i = rng.integers(0, len(num_sum), size=(BOOTSTRAP_RESAMPLES, len(num_sum)))
    j = i if paired else rng.integers(0, len(den_sum), size=(BOOTSTRAP_RESAMPLES, len(den_sum)))
    ratios = (num_sum[i].sum(axis=1) / num_n[i].sum(axis=1)) / (
        den_sum[j].sum(axis=1) / den_n[j].sum(axis=1)
    )
    return [float(np.percentile(ratios, 2.5)), float(np.percentile(ratios, 97.5))]


def screen(result: dict[str, dict], baseline: str) -> list[dict]:
    """One row per trace checkpoint (and per guidance weight): its scores against the baseline's
    (a trace-free DP of the same data and budget) own-trace MSE, and whether it passes. Where the
    scores hold step folders, each is held against the baseline's checkpoint at the same step."""
    if baseline in result:
        base_by_step = {arm_and_step(baseline)[1]: result[baseline]}
    else:
        name = arm_and_step(baseline)[0]
        base_by_step = {
            arm_and_step(k)[1]: v for k, v in result.items() if arm_and_step(k)[0] == name
        }
    if not base_by_step:
        raise KeyError(f"screen: baseline {baseline!r} is not among {sorted(result)}")
    rows = []
    for ckpt, r in result.items():
        arm, step = arm_and_step(ckpt)
        if step in base_by_step:
            base = base_by_step[step]
        elif len(base_by_step) == 1:  # one baseline for every budget
            base = next(iter(base_by_step.values()))
        else:
            raise KeyError(
                f"screen: baseline {baseline!r} has no checkpoint at step {step} of {ckpt} "
                f"(it has steps {sorted(s for s in base_by_step if s is not None)})"
            )
        base_mse = base["mse_true_trace"]
        paired = r.get("frames") is not None and r.get("frames") == base.get("frames")
        # Demo-level resampling where both files name each frame's demo (older files: frames).
        own_demos, base_demos = r.get("frame_demos"), base.get("frame_demos")
        by_demo = own_demos is not None and base_demos is not None
        variants = [("", r)] + [(f"guidance {w}", g) for w, g in r.get("guidance", {}).items()]
        for variant, s in variants:
            ratio = s.get("swapped_over_true")
            vs_base = s["mse_true_trace"] / base_mse
            own_f, base_f = s.get("frame_mse_true_trace"), base.get("frame_mse_true_trace")
            swapped_f = s.get("frame_mse_swapped_trace")
            rows.append(
                {
                    "arm": arm,
                    "step": step,
                    "variant": variant,
                    "trace_mode": r["trace_mode"],
                    "mse_own": s["mse_true_trace"],
                    "mse_swapped": s.get("mse_swapped_trace"),
                    "ratio": ratio,
                    "ratio_ci95": ratio_interval(
                        swapped_f,
                        own_f,
                        paired=True,
                        clusters=(own_demos, own_demos) if own_demos is not None else None,
                    )
                    if swapped_f and own_f
                    else None,
                    "mse_vs_baseline": vs_base,
                    "mse_vs_baseline_ci95": ratio_interval(
                        own_f, base_f, paired, clusters=(own_demos, base_demos) if by_demo else None
                    )
                    if own_f and base_f
                    else None,
                    "interval_unit": "demos" if by_demo else "frames",
                    "passes": bool(
                        ratio is not None
                        and ratio >= PASS_RATIO
                        and vs_base <= PASS_MSE_VS_BASELINE
                    ),
                }
            )
    return rows


def _with_interval(value: float | None, interval: list[float] | None) -> str:
    if value is None:
        return "-"
    return f"{value:.3f}" + ("" if interval is None else f" [{interval[0]:.3f}, {interval[1]:.3f}]")


def screen_markdown(rows: list[dict]) -> str:
    steps = any(r.get("step") is not None for r in rows)
    lines = [
        f"| arm |{' step |' if steps else ''} sampling | action MSE, own trace | swapped trace "
        f"| ratio (>= {PASS_RATIO}) | own / DP (<= {PASS_MSE_VS_BASELINE}) | passes |",
        f"| --- |{' ---: |' if steps else ''} --- | ---: | ---: | ---: | ---: | --- |",
    ]
    for r in rows:
        swapped = "-" if r["mse_swapped"] is None else f"{r['mse_swapped']:.5f}"
        ratio = _with_interval(r["ratio"], r.get("ratio_ci95"))
        vs_base = _with_interval(r["mse_vs_baseline"], r.get("mse_vs_baseline_ci95"))
        step = f" {r['step']} |" if steps else ""
        lines.append(
            f"| {r['arm']} |{step} {r['variant'] or 'plain'} | {r['mse_own']:.5f} | {swapped} "
            f"| {ratio} | {vs_base} | {'yes' if r['passes'] else 'no'} |"
        )
    units = {r.get("interval_unit", "frames") for r in rows if r.get("mse_vs_baseline_ci95")}
    unit = " or ".join(
        {"demos": "the held-out demos (whole demos resampled)", "frames": "the scored frames"}[u]
        for u in sorted(units)
    )
    lines.append(
        f"\nIntervals: 95% bootstrap over {unit or 'the scored frames'}, paired where two "
        "checkpoints scored the same frames; an option passes on the point estimates."
    )
    return "\n".join(lines)


def write_screen(rows: list[dict], out: str | Path) -> None:
    _write_report(out, "screen", rows, screen_markdown(rows))
