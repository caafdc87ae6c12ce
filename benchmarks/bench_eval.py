"""Seconds per evaluation episode (policy + simulator + planner) and the projected wall-clock
of the paper's full protocol (4 suites x 10 tasks x 50 episodes x 2 arms) on this machine.

Baseline, measured in the same run: the naive loop (`env.step` renders every step, the policy
pops actions from its queue via `PolicyRunner.select_action`). The harness renders only the frames the
policy reads (the last n_obs of each chunk), so the ratio is the saving of that design.

    python benchmarks/bench_eval.py                 # ~3 min on 2 cores
    python benchmarks/bench_eval.py --steps 48 --oracle-queries 2 --preset cpu
"""

from __future__ import annotations

import argparse
import json
import os
import tempfile
import time

os.environ.setdefault("MUJOCO_GL", "egl")

import numpy as np
import torch
from tracepolicy.envs.libero import EPISODE_LIMITS, LiberoEnv, get_task
from tracepolicy.planners import Planner, Trace

from tracepolicy.batch_keys import INSTRUCTION, STATE, TRACE, TRACE_VALID, image_key
from tracepolicy.eval.harness import EvalSettings, evaluate
from tracepolicy.policy import PolicyConfig, PolicyRunner, TracePolicy

SUITE, TASK = "libero_goal", 8
PAPER_SUITES = ("libero_goal", "libero_spatial", "libero_object", "libero_10")
REQUERY = {"libero_10": 15}  # the paper re-queries on LIBERO-Long only
STATS = {
    "action": {"min": [-1.0] * 7, "max": [1.0] * 7},
    "state": {"min": [-1.0] * 8, "max": [1.0] * 8},
}


class FixedTrace(Planner):
    """Zero-cost planner: the harness's own overhead; the oracle's cost is measured separately."""

    name = "fixed"

    def plan(self, image, instruction, context=None):
        return Trace(np.stack([np.linspace(0.3, 0.7, 8), np.full(8, 0.5)], 1).astype(np.float32))


def make_policy(preset: str, cameras: list[str]) -> TracePolicy:
    torch.manual_seed(0)
    cfg = PolicyConfig.preset(
        preset, cameras=cameras, trace_mode="tokens", instructions=[get_task(SUITE, TASK).language]
    )
    return TracePolicy(cfg, STATS).eval()


def naive_rollout(policy: TracePolicy, steps: int, resolution: int, profile: str) -> float:
    """Seconds per step of the render-every-step loop (env construction excluded)."""
    env = LiberoEnv(
        SUITE, TASK, cameras=policy.cfg.cameras, resolution=resolution, render_profile=profile
    )
    try:
        obs, _ = env.reset(options={"init_state_id": 0})
        runner = PolicyRunner(policy)
        trace = FixedTrace().plan(None, "")
        start = time.perf_counter()
        for _ in range(steps):
            obs, *_ = env.step(runner.select_action(obs, trace))
        return (time.perf_counter() - start) / steps
    finally:
        env.close()


def harness_rollout(
    policy: TracePolicy, steps: int, resolution: int, profile: str
) -> tuple[float, float]:
    """(seconds per policy step inside evaluate(), seconds per episode reset incl. 10 settle steps)."""
    policy.render_resolution = resolution
    settings = EvalSettings(
        suite=SUITE,
        tasks=[TASK],
        episodes_per_task=2,
        max_episode_steps=steps,
        videos_per_task=0,
        render_profile=profile,
    )
    with tempfile.TemporaryDirectory() as out:
        evaluate(policy, FixedTrace(), settings, out, progress=False)
        with open(os.path.join(out, "episodes.jsonl")) as f:
            wall = [
                json.loads(line)["wall_s"] for line in f
            ]  # per episode, env construction excluded
    env = LiberoEnv(
        SUITE, TASK, cameras=policy.cfg.cameras, resolution=resolution, render_profile=profile
    )
    try:
        env.reset(options={"init_state_id": 0})
        t0 = time.perf_counter()
        env.reset(options={"init_state_id": 1})
        reset_s = time.perf_counter() - t0
    finally:
        env.close()
    return (float(np.mean(wall)) - reset_s) / steps, reset_s


def oracle_latency(queries: int, resolution: int) -> float:
    from tracepolicy.planners import PlanContext
    from tracepolicy.planners.oracle import OraclePlanner

    planner = OraclePlanner()
    env = LiberoEnv(
        SUITE, TASK, cameras=("agentview",), resolution=resolution, render_profile="fast"
    )
    try:
        planner.plan(
            env.reset(options={"init_state_id": 0})[0]["images"]["agentview"],
            "",
            PlanContext(env=env, suite=SUITE, task_id=TASK, init_state_id=0),
        )  # builds its shadow env
        times = []
        for k in range(1, queries + 1):
            obs, _ = env.reset(options={"init_state_id": k})
            t0 = time.perf_counter()
            planner.plan(
                obs["images"]["agentview"],
                "",
                PlanContext(env=env, suite=SUITE, task_id=TASK, init_state_id=k),
            )
            times.append(time.perf_counter() - t0)
        return float(np.mean(times))
    finally:
        planner.close()
        env.close()


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--steps", type=int, default=40, help="policy steps per measured episode")
    ap.add_argument("--preset", default="cpu", help="policy preset (smoke | cpu | paper)")
    ap.add_argument("--resolution", type=int, default=64)
    ap.add_argument("--cameras", nargs="+", default=["agentview", "robot0_eye_in_hand"])
    ap.add_argument("--render-profile", default="libero")
    ap.add_argument("--oracle-queries", type=int, default=2)
    ap.add_argument("--threads", type=int, default=1)
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    policy = make_policy(args.preset, args.cameras)
    print(
        f"policy preset {args.preset}, cameras {args.cameras} at {args.resolution}px, "
        f"render profile {args.render_profile}, torch threads {args.threads}"
    )

    # Policy alone: one chunk.
    b = {
        image_key(c): torch.zeros(1, 2, args.resolution, args.resolution, 3, dtype=torch.uint8)
        for c in args.cameras
    }
    b.update(
        {
            STATE: torch.zeros(1, 2, 8),
            TRACE: torch.zeros(1, 8, 2),
            TRACE_VALID: torch.ones(1, dtype=torch.bool),
            INSTRUCTION: [policy.cfg.instructions[0]],
        }
    )
    policy.predict_action_chunk(b)
    t0 = time.perf_counter()
    for _ in range(5):
        policy.predict_action_chunk(b)
    chunk_s = (time.perf_counter() - t0) / 5
    print(
        f"policy: {chunk_s * 1000:.0f} ms per 8-action chunk ({chunk_s / 8 * 1000:.1f} ms per step)"
    )

    naive = naive_rollout(policy, args.steps, args.resolution, args.render_profile)
    harness_step, reset_s = harness_rollout(
        policy, args.steps, args.resolution, args.render_profile
    )
    print(
        f"baseline, naive loop (env.step renders every step + select_action): {naive * 1000:.0f} ms per step"
    )
    print(
        f"harness evaluate() (8-action chunks, renders the 2 frames the policy reads): "
        f"{harness_step * 1000:.0f} ms per step"
    )
    print(f"ratio naive / harness: {naive / harness_step:.2f}x")
    print(f"episode reset (init state + 10 settle steps + render): {reset_s:.2f} s")
    oracle_s = oracle_latency(args.oracle_queries, 128) if args.oracle_queries else 0.0
    if args.oracle_queries:
        print(f"oracle planner: {oracle_s:.2f} s per query (mean of {args.oracle_queries})")

    print(
        "\nseconds per episode at the suite's full episode limit (upper bound; successes end earlier):"
    )
    hours = 0.0
    for suite in PAPER_SUITES:
        limit = EPISODE_LIMITS[suite]
        queries = 1 + (limit - 1) // REQUERY[suite] if suite in REQUERY else 1
        dp = reset_s + limit * harness_step
        trace = dp + queries * oracle_s
        hours += 10 * 50 * (dp + trace) / 3600
        print(
            f"  {suite:15s} limit {limit}: DP {dp:6.1f} s, DP+oracle trace {trace:6.1f} s ({queries} queries)"
        )
    print(
        f"\nprojected full paper protocol (4 suites x 10 tasks x 50 episodes x 2 arms), one env: {hours:.1f} h; "
        f"with the naive loop: {hours * naive / harness_step:.1f} h (ratio {naive / harness_step:.2f}x)"
    )
    print("parallel envs divide this by at most the number of free cores (2 here).")


if __name__ == "__main__":
    main()
