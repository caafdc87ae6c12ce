"""`PolicyRunner`: a policy's rollout side, one env step at a time (lerobot's `select_action`).

The network (`TracePolicy`) predicts whole action chunks from a batch and keeps no episode state; the
runner keeps the observation history and the queue of predicted actions of one episode, so the same
weights serve training, batched evaluation (the harness keeps its own histories) and step-wise control.

    runner = PolicyRunner(policy)
    runner.reset()                                  # at every episode start
    action = runner.select_action(obs, trace)       # (7,); a new chunk every n_action_steps calls
"""

from __future__ import annotations

from collections import deque
from collections.abc import Mapping
from typing import Any

import numpy as np
import torch

from tracepolicy.observations import ObsHistory, build_obs_batch, trace_arrays


class PolicyRunner:
    def __init__(self, policy):
        self.policy = policy
        self.reset()

    def reset(self) -> None:
        """Forget the observation history and the queued actions."""
        cfg = self.policy.cfg
        self.history = ObsHistory(cfg.n_obs_steps, cfg.cameras)
        self.actions: deque[np.ndarray] = deque()

    def select_action(
        self, obs: Mapping[str, Any], trace: Any = None, generator: torch.Generator | None = None
    ) -> np.ndarray:
        """One env step: obs = env observation ({"images": {cam: (H,W,3)}, "state", "instruction"}),
        trace = a planner `Trace`, an (8, 2) normalised array, or None (no trace). -> (action_dim,)"""
        if self.history.frames:
            self.history.push(obs)
        else:
            self.history.reset(obs)  # the first observation fills the history
        if not self.actions:
            points, valid = trace_arrays(trace, self.policy.cfg.trace_points)
            batch = build_obs_batch(
                [self.history], [obs.get("instruction", "")], points[None], np.array([valid])
            )
            batch = {
                k: torch.from_numpy(np.ascontiguousarray(v)) if isinstance(v, np.ndarray) else v
                for k, v in batch.items()
            }
            chunk = self.policy.predict_action_chunk(batch, generator=generator)[0]
            self.actions.extend(chunk.cpu().numpy())
        return self.actions.popleft()
