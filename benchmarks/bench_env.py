"""Env throughput on a CPU: upstream LIBERO rendering every step vs. this layer's chunked rollout.

On libero_goal with two 128x128 cameras and one fixed action sequence:
  (a) upstream `OffScreenRenderEnv`, robosuite rendering both cameras after every step;
  (b) `LiberoEnv.execute_chunk` over 8-action chunks, rendering only the last 2 frames of each
      chunk (what a policy with n_obs=2 reads), in each render profile;
  (c) physics only (`step_physics`).
Prints steps/s, the ratios (b)/(a) and (b)/(c), per-frame render cost of each profile, and checks
that (a), (b) and (c) end in identical simulator states.

    python benchmarks/bench_env.py --steps 160
"""

from __future__ import annotations

import argparse
import os
import time

os.environ.setdefault("MUJOCO_GL", "egl")

import numpy as np
from tracepolicy.envs.libero import (
    SETTLE_ACTION,
    SETTLE_STEPS,
    LiberoEnv,
    SceneRenderer,
    fixture_seed,
    get_task,
)

CAMERAS = ("agentview", "robot0_eye_in_hand")
CHUNK, N_RENDER = 8, 2


def run_upstream(spec, init_state_id: int, actions: np.ndarray, res: int):
    from libero.libero.envs import OffScreenRenderEnv

    env = OffScreenRenderEnv(
        bddl_file_name=spec.bddl_path,
        camera_names=list(CAMERAS),
        camera_heights=res,
        camera_widths=res,
    )
    try:
        # The same fixture layout as LiberoEnv uses for this init state.
        np.random.seed(fixture_seed(spec.task_id, init_state_id))
        env.reset()
        env.set_init_state(spec.init_states[init_state_id])
        for _ in range(SETTLE_STEPS):
            env.step(SETTLE_ACTION)
        start = time.perf_counter()
        for a in actions:
            obs, *_ = env.step(a)
        elapsed = time.perf_counter() - start
        assert obs["agentview_image"].shape == (res, res, 3)
        return elapsed, env.get_sim_state()
    finally:
        env.close()


def run_chunked(env: LiberoEnv, init_state_id: int, actions: np.ndarray):
    env.reset(options={"init_state_id": init_state_id})
    start = time.perf_counter()
    frames = 0
    for i in range(0, len(actions), CHUNK):
        result = env.execute_chunk(actions[i : i + CHUNK], n_render=N_RENDER)
        frames += len(result.rendered)
        if result.terminated or result.truncated:
            raise RuntimeError(f"episode ended inside the benchmark: {result.info}")
    return time.perf_counter() - start, env.get_sim_state(), frames


def run_physics(env: LiberoEnv, init_state_id: int, actions: np.ndarray):
    env.reset(options={"init_state_id": init_state_id})
    start = time.perf_counter()
    for a in actions:
        env.step_physics(a)
    return time.perf_counter() - start, env.get_sim_state()


def frame_cost_ms(env: LiberoEnv, profile: str, res: int, repeats: int) -> float:
    renderer = SceneRenderer(env.sim.model._model, res, res, profile)
    try:
        data = env.sync_kinematics()
        for cam in CAMERAS:
            renderer.render(data, cam)  # warm-up
        start = time.perf_counter()
        for _ in range(repeats):
            for cam in CAMERAS:
                renderer.render(data, cam)
        return (time.perf_counter() - start) / (repeats * len(CAMERAS)) * 1000
    finally:
        renderer.close()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--steps", type=int, default=160, help="policy steps (multiple of 8)")
    parser.add_argument("--task", type=int, default=8, help="libero_goal task id")
    parser.add_argument("--init-state", type=int, default=0)
    parser.add_argument("--resolution", type=int, default=128)
    parser.add_argument("--render-repeats", type=int, default=10)
    parser.add_argument("--threads", type=int, default=1, help="torch/numpy threads")
    args = parser.parse_args()
    if args.steps <= 0 or args.steps % CHUNK:
        parser.error(f"--steps must be a positive multiple of {CHUNK}, got {args.steps}")
    try:
        import torch

        torch.set_num_threads(args.threads)
    except ImportError:
        pass

    spec = get_task("libero_goal", args.task)
    # Small random actions: the arm moves in every axis without leaving the workspace.
    actions = np.random.default_rng(0).uniform(-0.5, 0.5, (args.steps, 7))
    print(
        f"libero_goal task {args.task} ({spec.language}), init state {args.init_state}, "
        f"{args.steps} steps, cameras {CAMERAS} at {args.resolution}x{args.resolution}"
    )

    t_a, state_a = run_upstream(spec, args.init_state, actions, args.resolution)
    results = {}
    envs = {}
    try:
        for profile in ("libero", "fast"):
            envs[profile] = LiberoEnv(
                "libero_goal",
                args.task,
                cameras=CAMERAS,
                resolution=args.resolution,
                render_profile=profile,
            )
            t_b, state_b, frames = run_chunked(envs[profile], args.init_state, actions)
            results[profile] = (t_b, state_b, frames)
        t_c, state_c = run_physics(envs["libero"], args.init_state, actions)
        costs = {
            p: frame_cost_ms(envs["libero"], p, args.resolution, args.render_repeats)
            for p in ("libero", "fast")
        }
    finally:
        for env in envs.values():
            env.close()

    sps_a, sps_c = args.steps / t_a, args.steps / t_c
    print(f"(a) upstream OffScreenRenderEnv, render every step : {sps_a:8.2f} steps/s")
    for profile, (t_b, _, frames) in results.items():
        sps_b = args.steps / t_b
        print(
            f"(b) chunks of {CHUNK}, render last {N_RENDER} [{profile:6s}]     : {sps_b:8.2f} steps/s"
            f"   (b)/(a) = {sps_b / sps_a:5.2f}x   (b)/(c) = {sps_b / sps_c:5.2f}"
            f"   ({frames} frame sets rendered)"
        )
    print(f"(c) physics only                                   : {sps_c:8.2f} steps/s")
    for p, ms in costs.items():
        print(f"render profile {p:6s}: {ms:7.1f} ms per {args.resolution}x{args.resolution} frame")
    print(f"fast/libero frame cost ratio: {costs['fast'] / costs['libero']:.2f}")

    same = {
        "(a) vs (b) libero": np.array_equal(state_a, results["libero"][1]),
        "(a) vs (b) fast": np.array_equal(state_a, results["fast"][1]),
        "(a) vs (c)": np.array_equal(state_a, state_c),
    }
    print("identical final states:", same)
    assert all(same.values()), f"final states differ: {same}"


if __name__ == "__main__":
    main()
