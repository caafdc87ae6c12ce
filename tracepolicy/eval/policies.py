"""What the harness needs from a policy, and a scripted policy that replays fixed actions.

A policy is anything with `predict_action_chunk(obs_batch) -> (B, n, 7)` (and `reset()` if it keeps
state between chunks), plus the metadata the harness needs to feed it (`policy_meta`). The harness builds the observation batch in
the dataset's batch layout (ARCHITECTURE.md): `images.{camera} (B, n_obs, H, W, 3) uint8`,
`state (B, n_obs, 8)`, `trace (B, 8, 2)`, `trace_valid (B,)`, `instruction` (list of str), and
`trace_depth (B,)` for a policy that lifts its trace to 3-D (`trace_depth` in its meta).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from tracepolicy.batch_keys import INSTRUCTION


@dataclass(frozen=True)
class PolicyMeta:
    cameras: tuple[str, ...]
    resolution: int  # the env renders at this size; the policy resizes if it differs
    n_obs_steps: int
    n_action_steps: int
    trace_mode: str = "none"  # "none" -> the policy ignores traces and no planner is queried
    # True: each trace comes with the agentview depth rendered at its first point (trace_frame=gripper3d)
    trace_depth: bool = False

    @property
    def uses_trace(self) -> bool:
        return self.trace_mode != "none"


def policy_meta(policy) -> PolicyMeta:
    """Metadata of a policy: its own `.meta`, else read from its PolicyConfig (`.cfg`/`.config`)."""
    meta = getattr(policy, "meta", None)
    if isinstance(meta, PolicyMeta):
        return meta
    cfg = getattr(policy, "cfg", None) or getattr(policy, "config", None)
    if cfg is None:
        raise TypeError(
            f"{type(policy).__name__}: a policy needs a PolicyMeta `.meta` or a PolicyConfig `.cfg`"
        )
    # A checkpoint may record the resolution of its training frames (rendered, then resized).
    resolution = getattr(policy, "render_resolution", None) or cfg.image_size
    return PolicyMeta(
        cameras=tuple(cfg.cameras),
        resolution=int(resolution),
        n_obs_steps=int(cfg.n_obs_steps),
        n_action_steps=int(cfg.n_action_steps),
        trace_mode=str(cfg.trace_mode),
        trace_depth=bool(getattr(cfg, "uses_trace_depth", False)),
    )


def predict_chunk(policy, batch: dict) -> np.ndarray:
    """Run the policy on a numpy batch; torch policies get tensors, the answer comes back numpy."""
    try:
        import torch
    except ImportError:  # pragma: no cover - torch is a hard dependency of the project
        torch = None
    if torch is not None and isinstance(policy, torch.nn.Module):
        tensors = {
            k: (torch.from_numpy(np.ascontiguousarray(v)) if isinstance(v, np.ndarray) else v)
            for k, v in batch.items()
        }
        with torch.inference_mode():
            out = policy.predict_action_chunk(tensors)
        out = out.detach().cpu().numpy()
    else:
        out = np.asarray(policy.predict_action_chunk(batch))
    if out.ndim != 3 or out.shape[0] != len(batch[INSTRUCTION]) or out.shape[2] != 7:
        raise ValueError(
            f"{type(policy).__name__}.predict_action_chunk returned shape {out.shape}; "
            f"expected (B={len(batch['instruction'])}, n_action_steps, 7)"
        )
    return out.astype(np.float32)


class ScriptedPolicy:
    """A policy that replays a fixed action sequence (an open-loop baseline, and the test policy).

    Every env of a batch gets the same sequence from its own step counter; past the end it holds
    the last action. It records the batches it was given so tests can check what the harness fed it.
    """

    def __init__(
        self,
        actions: np.ndarray,
        cameras: Sequence[str] = ("agentview",),
        resolution: int = 64,
        n_obs_steps: int = 2,
        n_action_steps: int = 8,
        trace_mode: str = "none",
        record: bool = False,
        trace_depth: bool = False,
    ):
        self.actions = np.asarray(actions, np.float32).reshape(-1, 7)
        if len(self.actions) == 0:
            raise ValueError("ScriptedPolicy needs at least one action")
        self.meta = PolicyMeta(
            tuple(cameras), int(resolution), n_obs_steps, n_action_steps, trace_mode, trace_depth
        )
        self.record = record
        self.seen: list[dict] = []
        self._steps: np.ndarray | None = None

    def reset(self) -> None:
        self._steps = None

    def predict_action_chunk(self, obs_batch: dict) -> np.ndarray:
        b = len(obs_batch[INSTRUCTION])
        if self._steps is None or len(self._steps) != b:
            self._steps = np.zeros(b, int)
        if self.record:
            self.seen.append(
                {k: (v.copy() if isinstance(v, np.ndarray) else v) for k, v in obs_batch.items()}
            )
        n = self.meta.n_action_steps
        idx = np.minimum(self._steps[:, None] + np.arange(n)[None], len(self.actions) - 1)
        self._steps += n
        return self.actions[idx]
