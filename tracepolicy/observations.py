"""The observation history of one env and the batch a policy reads, shared by the evaluation harness
and the single-env rollout wrapper (`tracepolicy.policy.rollout.PolicyRunner`). numpy only."""

from __future__ import annotations

from collections import deque
from collections.abc import Sequence
from typing import Any

import numpy as np

from tracepolicy.batch_keys import INSTRUCTION, STATE, TRACE, TRACE_DEPTH, TRACE_VALID, image_key


class ObsHistory:
    """The last n_obs observations of one env; the first one is repeated until enough exist."""

    def __init__(self, n_obs_steps: int, cameras: Sequence[str]):
        self.n = n_obs_steps
        self.cameras = tuple(cameras)
        self.frames: deque = deque(maxlen=n_obs_steps)

    def reset(self, obs: dict) -> None:
        self.frames.clear()
        self.push(obs)

    def push(self, obs: dict) -> None:
        missing = [c for c in self.cameras if c not in obs.get("images", {})]
        if missing:
            raise KeyError(
                f"observation lacks cameras {missing}; it has {sorted(obs.get('images', {}))}"
            )
        self.frames.append(
            {"images": {c: obs["images"][c] for c in self.cameras}, "state": obs["state"]}
        )

    def stacked(self) -> tuple[dict[str, np.ndarray], np.ndarray]:
        frames = list(self.frames)
        frames = [frames[0]] * (self.n - len(frames)) + frames
        images = {c: np.stack([f["images"][c] for f in frames]) for c in self.cameras}
        state = np.stack([np.asarray(f["state"], np.float32) for f in frames])
        return images, state


def build_obs_batch(
    histories: Sequence[ObsHistory],
    instructions: Sequence[str],
    traces: np.ndarray,
    trace_valid: np.ndarray,
    trace_depth: np.ndarray | None = None,
) -> dict:
    per_env = [h.stacked() for h in histories]
    batch = {image_key(c): np.stack([p[0][c] for p in per_env]) for c in histories[0].cameras}
    batch[STATE] = np.stack([p[1] for p in per_env])
    batch[TRACE] = np.asarray(traces, np.float32)
    batch[TRACE_VALID] = np.asarray(trace_valid, bool)
    if trace_depth is not None:
        batch[TRACE_DEPTH] = np.asarray(trace_depth, np.float32)
    batch[INSTRUCTION] = list(instructions)
    return batch


def trace_arrays(trace: Any, n_points: int = 8) -> tuple[np.ndarray, bool]:
    """A planner Trace / (n_points, 2) array / None -> ((n_points, 2) float32, valid)."""
    if trace is None:
        return np.zeros((n_points, 2), np.float32), False
    valid = bool(getattr(trace, "valid", True))
    points = np.asarray(getattr(trace, "points", trace), dtype=np.float32)
    if points.shape != (n_points, 2):
        raise ValueError(
            f"trace: expected normalised ({n_points}, 2) points, got shape {points.shape}"
        )
    if not np.isfinite(points).all():
        valid = False
    return np.nan_to_num(points), valid
