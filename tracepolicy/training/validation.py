"""A held-out loss during training: whole demos kept out of the sampler, scored every `eval_every`
steps with the same diffusion noise, so overfitting shows in metrics.jsonl without a rollout."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import torch

from tracepolicy.errors import ConfigError

VAL_SEED = 0x5EED  # mixed with the run's seed: the split and the noise are a function of `seed`


def split_demos(
    episode_of_frame: np.ndarray, num_episodes: int, val_fraction: float, seed: int
) -> tuple[np.ndarray, np.ndarray]:
    """(training sample indices, held-out sample indices); `val_fraction` of the demos (at least
    one, whole demos) are held out, chosen by `seed`. With 0 every sample trains, in order."""
    n = len(episode_of_frame)
    if val_fraction <= 0:
        return np.arange(n, dtype=np.int64), np.empty(0, dtype=np.int64)
    n_val = max(1, round(val_fraction * num_episodes))
    if n_val >= num_episodes:
        raise ConfigError(
            f"train config val_fraction={val_fraction}: holds out {n_val} of {num_episodes} demos, "
            "expected at least one demo left to train on"
        )
    held = np.random.default_rng([seed, VAL_SEED]).choice(num_episodes, n_val, replace=False)
    is_val = np.isin(episode_of_frame, held)
    return np.flatnonzero(~is_val), np.flatnonzero(is_val)


def spread(indices: np.ndarray, count: int) -> np.ndarray:
    """At most `count` of `indices`, evenly spaced (the same ones at every evaluation)."""
    if len(indices) <= count:
        return indices
    return indices[np.linspace(0, len(indices) - 1, count).round().astype(np.int64)]


def held_out_loss(
    policy, dataset, indices: Sequence[int], batch_size: int, seed: int, ema=None
) -> float:
    """Mean denoising loss of the samples `indices` (no augmentation, eval-mode crops), with the
    diffusion noise of `seed`; the EMA weights when given (the ones checkpoints save).

    The global RNG is restored afterwards, so evaluating never changes the training run.
    """
    params = list(policy.parameters())
    if ema is not None:
        ema.store(params)
        ema.copy_to(params)
    was_training = policy.training
    policy.eval()
    devices = [policy.device] if policy.device.type == "cuda" else []
    total = 0.0
    try:
        with torch.random.fork_rng(devices=devices), torch.no_grad():
            torch.manual_seed(seed)
            for i in range(0, len(indices), batch_size):
                idx = list(indices[i : i + batch_size])
                total += float(policy.compute_loss(dataset.get_batch(idx))) * len(idx)
    finally:
        policy.train(was_training)
        if ema is not None:
            ema.restore(params)
    return total / max(len(indices), 1)
