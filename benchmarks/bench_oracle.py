"""Wall-clock of a batch of oracle queries (one per eval env) in one process against N worker processes.

A re-queried evaluation asks the oracle once per env every K steps, and each query simulates the
expert to the end of its stage, so on libero_10 (K = 15) the oracle is most of an episode's time.
The queries come from N envs at different init states, as the harness would send them; the traces of
both forms are checked to be identical.

    python benchmarks/bench_oracle.py --suite libero_10 --task 4 --envs 2 --repeats 2
"""

from __future__ import annotations

import argparse
import os
import time

os.environ.setdefault("MUJOCO_GL", "egl")

import numpy as np
from tracepolicy.envs.libero import LiberoEnv
from tracepolicy.planners.base import PlanContext, PlanRequest
from tracepolicy.planners.oracle import OraclePlanner


def requests(suite: str, task: int, n: int, resolution: int) -> list[PlanRequest]:
    env = LiberoEnv(
        suite, task, cameras=("agentview",), resolution=resolution, render_profile="fast"
    )
    try:
        out = []
        for k in range(n):
            obs, _ = env.reset(options={"init_state_id": k})
            ctx = PlanContext(
                suite=suite, task_id=task, init_state_id=k, sim_state=env.get_sim_state()
            )
            out.append(PlanRequest(obs["images"]["agentview"], obs["instruction"], ctx))
        return out
    finally:
        env.close()


def timed(planner: OraclePlanner, batch: list[PlanRequest], repeats: int):
    planner.plan_batch(batch)  # warm-up: shadow envs (and worker processes) are built once
    times, traces = [], None
    for _ in range(repeats):
        start = time.perf_counter()
        traces = planner.plan_batch(batch)
        times.append(time.perf_counter() - start)
    return min(times), traces


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--suite", default="libero_10")
    parser.add_argument("--task", type=int, default=4)
    parser.add_argument("--envs", type=int, default=2, help="queries per batch = worker processes")
    parser.add_argument("--repeats", type=int, default=2)
    parser.add_argument("--resolution", type=int, default=64)
    args = parser.parse_args()
    batch = requests(args.suite, args.task, args.envs, args.resolution)
    serial, parallel = OraclePlanner(), OraclePlanner(workers=args.envs)
    try:
        one_s, one = timed(serial, batch, args.repeats)
        many_s, many = timed(parallel, batch, args.repeats)
    finally:
        serial.close()
        parallel.close()
    for a, b in zip(one, many, strict=True):
        if not (a.valid and b.valid) or not np.allclose(a.points, b.points, atol=1e-6):
            raise RuntimeError("worker processes planned a different trace")
    steps = [t.meta["rollout_steps"] for t in one]
    print(
        f"{args.suite} task {args.task}: {args.envs} queries per batch (init states 0-{args.envs - 1}, "
        f"expert steps simulated {steps}), best of {args.repeats}"
    )
    print(f"one process (baseline)   {one_s:6.2f} s per batch")
    print(
        f"{args.envs} worker processes      {many_s:6.2f} s per batch   x{one_s / many_s:.2f} faster"
    )


if __name__ == "__main__":
    main()
