"""Demo generation speed: our pipeline (attempt physics-only, render only the kept episodes by replaying
their `states`) against the naive way (render every step of every attempt), in the same run.

    python benchmarks/bench_generate.py --tasks 8 7 --init-states 2 --resolution 128

Prints demos/hour and rendered (kept) frames/s for both, and the ratio. Figures from a shared CPU
are noisy: compare only numbers from the same run.
"""

from __future__ import annotations

import argparse
import os
import time

os.environ.setdefault("MUJOCO_GL", "egl")


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--suite", default="libero_goal")
    p.add_argument("--tasks", type=int, nargs="+", default=[8, 7])
    p.add_argument("--init-states", type=int, default=2, help="init states per task (0..n-1)")
    p.add_argument("--resolution", type=int, default=128)
    p.add_argument("--cameras", nargs="+", default=["agentview", "robot0_eye_in_hand"])
    p.add_argument("--render-profile", default="libero")
    p.add_argument("--threads", type=int, default=1)
    args = p.parse_args()

    import torch

    torch.set_num_threads(args.threads)
    from tracepolicy.envs.libero import LiberoEnv

    from tracepolicy.data.experts import attempt
    from tracepolicy.data.generate import render_episode

    totals = {
        "ours": {"s": 0.0, "demos": 0, "frames": 0},
        "naive": {"s": 0.0, "demos": 0, "frames": 0},
    }
    for task_id in args.tasks:
        env = LiberoEnv(
            args.suite,
            task_id,
            cameras=tuple(args.cameras),
            resolution=args.resolution,
            render_profile=args.render_profile,
        )
        for k in range(args.init_states):
            # Ours: physics-only attempt, then render the episode only if it is kept.
            t0 = time.perf_counter()
            ep = attempt(env, k, seed=k)
            if ep.success:
                render_episode(env, ep.states)
            dt = time.perf_counter() - t0
            totals["ours"]["s"] += dt
            totals["ours"]["demos"] += ep.success
            totals["ours"]["frames"] += ep.num_steps * len(args.cameras) * ep.success
            # Naive: the same attempt (same seed: same actions) rendering every step as it goes.
            t0 = time.perf_counter()
            naive = attempt(env, k, seed=k, render=True)
            dt_naive = time.perf_counter() - t0
            totals["naive"]["s"] += dt_naive
            totals["naive"]["demos"] += naive.success
            totals["naive"]["frames"] += naive.num_steps * len(args.cameras) * naive.success
            print(
                f"task {task_id} init {k}: success {ep.success}/{naive.success}, "
                f"{ep.num_steps} steps, ours {dt:.1f} s, naive {dt_naive:.1f} s",
                flush=True,
            )
        env.close()

    print(
        f"\n{args.suite} tasks {args.tasks}, {args.init_states} init states each, "
        f"{args.resolution}px {args.cameras} profile {args.render_profile}"
    )
    rates = {}
    for name, t in totals.items():
        demos_h = 3600 * t["demos"] / t["s"]
        fps = t["frames"] / t["s"]
        rates[name] = demos_h
        print(f"{name:>6}: {demos_h:8.1f} demos/hour  {fps:7.2f} kept frames/s  ({t['s']:.1f} s)")
    if rates["naive"] > 0:
        print(f"ratio ours/naive: {rates['ours'] / rates['naive']:.2f}x demos/hour")
    print(
        "(the naive way renders the failed attempts too; with a lower expert success rate the gap grows)"
    )


if __name__ == "__main__":
    main()
