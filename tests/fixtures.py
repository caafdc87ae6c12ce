"""Small demo files in the official layout, with trace sidecars, for the tests and benchmarks.

The files are real (``write_demo_file``, the sidecar layout of docs/ARCHITECTURE.md) with the real
array shapes; only the content is synthetic: a bright square that moves with a smooth action signal,
so a policy can learn something from the images and the state.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from tracepolicy.data import sidecar
from tracepolicy.data.hdf5 import DemoData, write_demo_file
from tracepolicy.images import from_upright
from tracepolicy.paths import trace_sidecar

STATE_SIZE = 79  # flattened MuJoCo state length of a libero_goal scene (any length is valid)


def synthetic_demo(
    length: int, size: int, seed: int, task_id: int = 0
) -> tuple[DemoData, np.ndarray]:
    """One upright demo and its per-step object trace (normalised), deterministic in ``seed``."""
    rng = np.random.default_rng(seed)
    t = np.arange(length)
    phase = rng.uniform(0, 2 * np.pi)
    actions = np.stack(
        [np.sin(0.2 * t + phase + k) * (0.3 + 0.1 * task_id) for k in range(6)]
        + [np.where(t < length // 2, -1.0, 1.0)],
        axis=1,
    )
    ee_pos = 0.01 * np.cumsum(actions[:, :3], axis=0) + np.array([0.0, 0.0, 1.0])
    ee_ori = 0.01 * np.cumsum(actions[:, 3:6], axis=0)
    gripper = np.stack([0.04 - 0.02 * (actions[:, 6] > 0)] * 2, axis=1) * np.array([1, -1])
    # A square at a position driven by the end effector: images carry the state.
    centre = np.clip((0.5 + 5 * (ee_pos[:, :2] - ee_pos[0, :2])) * size, 4, size - 4)
    images = np.full((length, size, size, 3), 40, dtype=np.uint8)
    images[:, : size // 4, : size // 4, 0] = 200  # a fixed marker: tells the orientation apart
    for i, (x, y) in enumerate(centre.astype(int)):
        images[i, y - 3 : y + 3, x - 3 : x + 3] = (60, 220, 60 + 20 * task_id)
    wrist = np.ascontiguousarray(images[:, ::-1, :, :] // 2 + 30)
    demo = DemoData(
        actions=actions,
        states=rng.normal(size=(length, STATE_SIZE)),
        obs={
            "agentview_rgb": images,
            "eye_in_hand_rgb": wrist,
            "ee_pos": ee_pos,
            "ee_ori": ee_ori,
            "gripper_states": gripper,
            "joint_states": rng.normal(size=(length, 7)),
            "ee_states": np.concatenate([ee_pos, ee_ori], axis=1),
        },
        rewards=(t == length - 1).astype(np.uint8),
        dones=(t == length - 1).astype(np.uint8),
        robot_states=rng.normal(size=(length, 9)),
        attrs={
            "num_samples": length,
            "model_file": "<mujoco/>",
            "init_state": rng.normal(size=STATE_SIZE),
        },
    )
    path = centre / size
    return demo, path.astype(np.float32)


def _traces_from_path(path: np.ndarray, requery_every: int | None) -> tuple[np.ndarray, np.ndarray]:
    from tracepolicy.traces import resample_arc_length

    query = sidecar.query_steps(len(path), requery_every)
    out = np.empty((len(path), 8, 2), np.float32)
    for q in np.unique(query):
        rest = path[q:] if len(path[q:]) > 1 else np.repeat(path[q:], 2, axis=0)
        out[query == q] = resample_arc_length(rest, 8)
    return out, query


def write_sidecar(
    demo_path: str | os.PathLike,
    paths: list[np.ndarray],
    requery_every: int = 15,
    depth: float | None = None,
) -> Path:
    """A trace sidecar in the documented layout for per-demo object paths (normalised, upright);
    with ``depth``, first-point depths too (demo i's: depth + 0.1 i metres at every step)."""
    out = trace_sidecar(demo_path)
    attrs = {
        **sidecar.FORMAT,
        sidecar.ATTR_REQUERY_EVERY: requery_every,
        "source_file": str(demo_path),
        sidecar.ATTR_LABELLER_VERSION: 0,
    }
    if depth is not None:
        attrs[sidecar.ATTR_DEPTH] = True
    with sidecar.writer(out, attrs) as f:
        for i, path in enumerate(paths):
            trace_requery, query_requery = _traces_from_path(path, requery_every)
            trace_once, query_once = _traces_from_path(path, None)
            no_fallback = np.zeros(len(path), bool)
            labels = sidecar.DemoLabels(
                trace_requery,
                query_requery,
                trace_once,
                query_once,
                stage_id=np.zeros(len(path), np.int32),
                fallback=no_fallback,
                fallback_once=no_fallback,
                stages=[sidecar.Stage("move", "square", None, 0, len(path))],
            )
            if depth is not None:
                labels.depth_requery = labels.depth_once = np.full(len(path), depth + 0.1 * i)
            sidecar.write_group(f, f"demo_{i}", labels)
    return out


def write_tiny_suite(
    root: str | os.PathLike,
    suite: str = "libero_goal",
    tasks: tuple[int, ...] = (0, 1),
    demos_per_task: int = 2,
    lengths: tuple[int, ...] = (20, 27),
    size: int = 64,
    convention: str = "upright",
    requery_every: int = 15,
    sidecars: bool = True,
    depth: float | None = None,
) -> list[Path]:
    """Demo files named like the upstream ones (``{task_name}_demo.hdf5``) for the given tasks.

    ``convention="raw"`` writes upstream-style files (images upside-down, no tracepolicy attrs).
    """
    from tracepolicy.envs.libero.suites import get_task

    root = Path(root)
    files = []
    for task_id in tasks:
        spec = get_task(suite, task_id)
        demos, paths = [], []
        for i in range(demos_per_task):
            demo, path = synthetic_demo(
                lengths[i % len(lengths)], size, seed=100 * task_id + i, task_id=task_id
            )
            if convention != "upright":
                for key in ("agentview_rgb", "eye_in_hand_rgb"):
                    demo.obs[key] = from_upright(demo.obs[key], convention)
            demos.append(demo)
            paths.append(path)
        attrs = {
            "env_args": {
                "env_name": "Libero_Kitchen_Tabletop_Manipulation",
                "type": 1,
                "env_kwargs": {},
            },
            "problem_info": {
                "problem_name": "libero_kitchen_tabletop_manipulation",
                "domain_name": "robosuite",
                "language_instruction": spec.language,
            },
            "bddl_file_name": spec.bddl_path,
            "bddl_file_content": Path(spec.bddl_path).read_text(),
        }
        if convention == "upright":
            attrs.update(
                tracepolicy_image_convention="upright",
                tracepolicy_resolution=[size, size],
                tracepolicy_cameras=["agentview", "robot0_eye_in_hand"],
                tracepolicy_render_profile="fast",
                tracepolicy_suite=suite,
                tracepolicy_task_id=task_id,
            )
        path = write_demo_file(root / f"{spec.name}_demo.hdf5", demos, attrs)
        if sidecars:
            write_sidecar(path, paths, requery_every, depth)
        files.append(path)
    return files


# Normalisation statistics of a tiny policy: actions and states in [-1, 1].
TINY_STATS = {
    "action": {"min": [-1.0] * 7, "max": [1.0] * 7},
    "state": {"min": [-1.0] * 8, "max": [1.0] * 8},
}


def save_tiny_checkpoint(run_dir, env_meta: dict, instructions: list[str], trace_mode="none"):
    """An untrained smoke-size TracePolicy (agentview only, 2 denoising steps) saved as step 1 of
    `run_dir`, with `env_meta` as its config.json `env` (what training records: suite, tasks, ...)."""
    import torch

    from tracepolicy.policy import PolicyConfig, TracePolicy
    from tracepolicy.training.checkpoint import save_checkpoint

    torch.manual_seed(0)
    cfg = PolicyConfig.preset(
        "smoke",
        cameras=["agentview"],
        trace_mode=trace_mode,
        instructions=list(instructions),
        num_inference_steps=2,
    )
    policy = TracePolicy(cfg, TINY_STATS).eval()
    return save_checkpoint(run_dir, 1, policy, {"env": env_meta, "train": {}}, TINY_STATS)
