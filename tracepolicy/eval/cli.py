"""Turning a resolved eval config (configs/eval.yaml) into an evaluation or a sweep, and the
`python -m tracepolicy.eval` commands (compare, report, trace-use)."""

from __future__ import annotations

import argparse
import json
import sys
from dataclasses import fields
from pathlib import Path
from typing import Any

from tracepolicy.errors import ConfigError, report_user_errors

from .config import AUTO, EvalConfig, eval_config
from .harness import EvalSettings, evaluate


def settings_from_config(cfg: EvalConfig, ckpt_env: dict[str, Any]) -> EvalSettings:
    """The harness's settings: the config's protocol fields, with `auto` taken from the checkpoint."""
    requery = cfg.requery_every
    if requery == AUTO:
        requery = (ckpt_env.get("trace_schedule") or {}).get("requery_every")
    profile = cfg.render_profile
    if profile == AUTO:
        profile = ckpt_env.get("render_profile") or "libero"
    # `suite=libero_goal` on the command line selects configs/suite/<name>.yaml (the group train.py uses too).
    suite = cfg.suite.name
    protocol = {f.name: getattr(cfg, f.name) for f in fields(EvalSettings)}
    tasks = protocol["tasks"]
    trained = ckpt_env.get("suite")
    if trained and trained != suite:
        tasks = sorted(cross_suite_tasks(trained, ckpt_env.get("tasks"), suite, tasks))
        print(
            f"note: the checkpoint was trained on {trained}, evaluating on {suite}", file=sys.stderr
        )
    return EvalSettings(
        **{
            **protocol,
            "suite": suite,
            "tasks": tasks,
            "requery_every": requery,
            "render_profile": profile,
        }
    )


def cross_suite_tasks(
    trained_suite: str, trained_tasks: list[int] | None, suite: str, tasks: list[int] | None
) -> dict[int, int]:
    """{evaluated task id in `suite`: the trained task of `trained_suite` it stands for}.

    `tasks=None` evaluates the counterpart of every trained task; explicit `tasks` (ids of `suite`)
    must each stand for a trained task. Either way a task without a counterpart is refused."""
    from tracepolicy.envs.libero import counterpart_tasks, get_task, n_tasks

    if trained_tasks is None:
        trained_tasks = list(range(n_tasks(trained_suite)))
    if tasks is None:
        forward = counterpart_tasks(trained_suite, list(trained_tasks), suite)
        return {evaluated: trained for trained, evaluated in forward.items()}
    back = counterpart_tasks(suite, [int(t) for t in tasks], trained_suite)
    for evaluated, trained in back.items():
        if trained not in trained_tasks:
            raise ConfigError(
                f"tasks={list(tasks)}: task {evaluated} of {suite} "
                f"({get_task(suite, evaluated).language!r}) stands for task {trained} of "
                f"{trained_suite}, which the checkpoint was not trained on (it was on {trained_tasks})"
            )
    return back


def trained_on_record(ckpt_env: dict[str, Any], settings: EvalSettings) -> dict[str, Any] | None:
    """What run.json records of the training suite (None when the checkpoint does not say)."""
    trained = ckpt_env.get("suite")
    if not trained:
        return None
    if trained == settings.suite:
        return {"suite": trained, "tasks": None}
    pairs = cross_suite_tasks(trained, ckpt_env.get("tasks"), settings.suite, settings.tasks)
    return {"suite": trained, "tasks": {str(k): v for k, v in sorted(pairs.items())}}


def _render_resolution(cfg: EvalConfig, ckpt_env: dict[str, Any]) -> int | None:
    res = cfg.resolution
    if res == AUTO:
        res = ckpt_env.get("data_resolution") or ckpt_env.get("resolution")
    if isinstance(res, list | tuple):
        if len(set(res)) != 1:
            raise ValueError(f"resolution {res!r}: the harness renders square frames")
        res = res[0]
    return None if res is None else int(res)


def planner_name(planner_cfg: Any) -> str:
    if not planner_cfg:
        return "none"
    if isinstance(planner_cfg, str):
        return planner_cfg
    target = str(planner_cfg.get("_target_", "planner"))
    return planner_cfg.get("name") or target.rsplit(".", 1)[-1].removesuffix("Planner").lower()


def run_name(checkpoint: str) -> str:
    """`runs/dp_goal` and `runs/dp_goal/checkpoints/last` -> `dp_goal` (plus the step if named)."""
    p = Path(checkpoint).resolve()
    if p.parent.name == "checkpoints":
        return f"{p.parent.parent.name}_{p.name}"
    return p.name


def run_from_config(cfg: dict[str, Any]) -> dict[str, Any]:
    """Evaluate (or sweep) as a resolved eval config (configs/eval.yaml, as a dict) asks."""
    from tracepolicy.planners import make_planner
    from tracepolicy.training.checkpoint import load_policy, read_checkpoint_config

    from .policies import policy_meta

    if cfg.get("checkpoint") in (None, "", "???"):
        raise ConfigError(
            "checkpoint= is required: a run folder, its checkpoints/ folder, a step folder or `last` "
            "(e.g. python eval.py checkpoint=runs/dp_goal)"
        )
    cfg = eval_config(cfg)
    checkpoint = str(cfg.checkpoint)
    ckpt_env = dict(read_checkpoint_config(checkpoint).get("env") or {})
    settings = settings_from_config(cfg, ckpt_env)
    policy = load_policy(checkpoint, device=settings.device).eval()
    res = _render_resolution(cfg, ckpt_env)
    if res is not None:
        policy.render_resolution = res  # read by policy_meta: render the frames it was trained on
    meta = policy_meta(policy)
    pname = planner_name(cfg.planner)
    planner = (
        make_planner(cfg.planner, cache=cfg.planner_cache or None)
        if meta.uses_trace and cfg.planner not in (None, "", "none", "null")
        else None
    )
    if meta.uses_trace and planner is None:
        raise ValueError(
            f"{checkpoint}: a trace policy (trace_mode={meta.trace_mode!r}) needs planner=<name>"
        )
    label = cfg.label or ("DP" if not meta.uses_trace else f"DP+{pname}")
    out_dir = cfg.out_dir or str(
        Path("outputs")
        / "eval"
        / run_name(checkpoint)
        / (pname if meta.uses_trace else "none")
        / settings.suite
    )
    try:
        if cfg.mode == "sweep":
            from .robustness import run_sweep

            if planner is None:
                raise ValueError(
                    "mode=sweep needs a trace policy and planner=<name> (normally oracle)"
                )
            result = run_sweep(
                policy,
                planner,
                settings,
                out_dir,
                noise_px=cfg.sweep.noise_px,
                point_dropout=cfg.sweep.point_dropout,
                trace_dropout=cfg.sweep.trace_dropout,
                seed=cfg.sweep.seed,
                checkpoint=checkpoint,
                progress=cfg.progress,
                trained_on=trained_on_record(ckpt_env, settings),
            )
            print(Path(out_dir, "sweep.md").read_text())
            return result
        summary = evaluate(
            policy,
            planner,
            settings,
            out_dir,
            checkpoint=checkpoint,
            label=label,
            progress=cfg.progress,
            trained_on=trained_on_record(ckpt_env, settings),
        )
        print(Path(out_dir, "results.md").read_text())
        print(f"results: {out_dir}/summary.json")
        return summary
    finally:
        if planner is not None:
            planner.close()


@report_user_errors
def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m tracepolicy.eval",
        description="Reports over finished evaluations. To evaluate a checkpoint closed loop, run "
        "`python eval.py checkpoint=RUN [planner=oracle] [suite=libero_goal]` (see `python eval.py "
        "--help`).",
    )
    sub = parser.add_subparsers(dest="command", required=True)
    c = sub.add_parser("compare", help="put evaluation runs side by side (table, JSON, bar chart)")
    c.add_argument(
        "runs", nargs="+", help="run folders (or their summary.json); the first is the baseline"
    )
    c.add_argument("--labels", nargs="+", help="one name per run (default: each run's label)")
    c.add_argument(
        "--out", default=None, help="output folder (default: beside the first run, compare/)"
    )
    c.add_argument(
        "--allow-mismatch",
        action="store_true",
        help="exit 0 even if the arms ran different episodes",
    )
    c.add_argument(
        "--allow-suites",
        action="store_true",
        help="compare runs that evaluated different suites (e.g. a suite and its perturbation)",
    )
    cv = sub.add_parser(
        "curve",
        help="success against a graded layout perturbation (LIBERO-PRO temp_x/y suites), per arm",
    )
    cv.add_argument(
        "runs", nargs="+", help="run folders, one per arm and suite (the base suite is size 0)"
    )
    cv.add_argument("--labels", nargs="+", help="the arm of each run (default: each run's label)")
    cv.add_argument("--out", required=True, help="folder for curve.json/.md/.png")
    sd = sub.add_parser(
        "seeds",
        help="arms trained with several seeds: per-seed rates, spread, intervals over seeds",
    )
    sd.add_argument(
        "--arm",
        nargs="+",
        action="append",
        required=True,
        metavar=("LABEL", "RUN"),
        help="an arm's label, then one evaluation folder per training seed; the first arm is the "
        "baseline",
    )
    sd.add_argument("--out", required=True, help="folder for seeds.json/.md")
    r = sub.add_parser(
        "report", help="rebuild summary.json/results.md of a run from its episodes.jsonl"
    )
    r.add_argument("run")
    t = sub.add_parser(
        "trace-use",
        help="open-loop action error on held-out demos with the own vs a swapped trace",
    )
    t.add_argument("checkpoints", nargs="+", help="run folders or checkpoints")
    t.add_argument("--data", required=True, help="folder of held-out *_demo.hdf5 files, labelled")
    t.add_argument(
        "--samples",
        type=int,
        default=1024,
        help="held-out frames scored (fewer resolve a few percent poorly: frames of a demo are alike)",
    )
    t.add_argument(
        "--steps",
        type=int,
        nargs="+",
        default=None,
        help="score each run's step folders at these training steps (a budget curve)",
    )
    t.add_argument(
        "--guidance",
        type=float,
        nargs="*",
        default=[],
        help="also score trace policies sampled with these trace guidance weights",
    )
    t.add_argument(
        "--spread",
        action="store_true",
        help="also measure each policy's sampling variance (a second draw of the diffusion noise)",
    )
    t.add_argument(
        "--out", default=None, help="folder for trace_use.json/.md (default: print only)"
    )
    sc = sub.add_parser(
        "screen",
        help="the trace-option screen: trace-use scores against a trace-free baseline, pass/fail",
    )
    sc.add_argument("trace_use_json", help="trace_use.json written by trace-use --out")
    sc.add_argument("--baseline", required=True, help="the trace-free checkpoint in that file")
    sc.add_argument("--out", required=True, help="folder for screen.json/.md")
    argv = sys.argv[1:] if argv is None else argv
    if not argv:  # most who type the bare module want eval.py: say so first
        parser.print_help()
        return 2
    args = parser.parse_args(argv)

    if args.command == "compare":
        from .compare import markdown, write_comparison

        out = args.out or str(Path(args.runs[0]).parent / "compare")
        result = write_comparison(args.runs, out, args.labels, args.allow_suites)
        print(markdown(result))
        print(f"written: {out}/compare.md, compare.json, compare.png")
        for w in result["warnings"]:
            print(f"warning: {w}", file=sys.stderr)
        if not result["identical_episodes"]["identical"] and not args.allow_mismatch:
            print("error: the runs did not evaluate identical episodes", file=sys.stderr)
            return 1
        return 0
    if args.command == "curve":
        from .curve import curve_markdown, write_curve

        print(curve_markdown(write_curve(args.runs, args.out, args.labels)))
        print(f"written: {args.out}/curve.md, curve.json, curve.png")
        return 0
    if args.command == "seeds":
        from .seeds import markdown as seeds_markdown
        from .seeds import write_seed_comparison

        bad = [a[0] for a in args.arm if len(a) < 2]
        if bad:
            parser.error(f"--arm {bad[0]}: give the label, then at least one run folder")
        result = write_seed_comparison([(a[0], a[1:]) for a in args.arm], args.out)
        print(seeds_markdown(result))
        print(f"written: {args.out}/seeds.md, seeds.json")
        return 0
    if args.command == "report":
        from tracepolicy.io import read_json

        from .records import EpisodeLog
        from .report import write_reports

        folder = Path(args.run)
        summary = write_reports(
            folder, read_json(folder / "run.json"), EpisodeLog(folder / "episodes.jsonl").records()
        )
        print(json.dumps(summary["suites"], indent=2))
        return 0
    if args.command == "screen":
        from .trace_use import screen, screen_markdown, write_screen

        rows = screen(json.loads(Path(args.trace_use_json).read_text()), args.baseline)
        write_screen(rows, args.out)
        print(screen_markdown(rows))
        return 0
    if args.command == "trace-use":
        from .trace_use import checkpoints_at_steps, markdown, trace_use, write

        if args.steps:
            args.checkpoints = checkpoints_at_steps(args.checkpoints, args.steps)
        result = trace_use(
            args.checkpoints, args.data, args.samples, guidance=args.guidance, spread=args.spread
        )
        print(markdown(result))
        if args.out:
            write(result, args.out)
        return 0
    return 2
