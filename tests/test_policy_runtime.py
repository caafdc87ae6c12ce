"""The rollout wrapper (PolicyRunner: the select_action queue, reset) and the weights + stats round trip."""

from __future__ import annotations

import numpy as np
import torch
from safetensors.torch import load_file, save_file
from test_policy_model import INSTRUCTIONS, STATS, make_batch, tiny_config

from tracepolicy.policy import PolicyRunner, TracePolicy


def env_obs(cfg, step: int) -> dict:
    rng = np.random.default_rng(step)
    return {
        "images": {
            c: rng.integers(0, 256, (cfg.image_size, cfg.image_size, 3), np.uint8)
            for c in cfg.cameras
        },
        "state": rng.uniform(-1, 1, cfg.state_dim).astype(np.float32),
        "instruction": INSTRUCTIONS[1],
    }


def test_select_action_runs_one_inference_per_chunk_and_pops_it_in_order():
    torch.manual_seed(0)
    policy = TracePolicy(tiny_config(trace_mode="tokens"), STATS).eval()
    cfg = policy.cfg
    trace = np.linspace(0.1, 0.9, 16, dtype=np.float32).reshape(8, 2)
    gen = torch.Generator().manual_seed(5)
    runner = PolicyRunner(policy)
    runner.reset()
    actions, counts = [], []
    for t in range(2 * cfg.n_action_steps + 1):
        actions.append(runner.select_action(env_obs(cfg, t), trace, generator=gen))
        counts.append(policy.inference_count)
    # Inference at t = 0, n_action_steps, 2 * n_action_steps and never in between.
    assert counts == [1] * 8 + [2] * 8 + [3]
    assert all(a.shape == (cfg.action_dim,) and a.dtype == np.float32 for a in actions)

    # The first chunk is the prediction from the first observation repeated n_obs_steps times.
    first = env_obs(cfg, 0)
    batch = {
        f"images.{c}": torch.from_numpy(np.stack([first["images"][c]] * cfg.n_obs_steps)[None])
        for c in cfg.cameras
    }
    batch["state"] = torch.from_numpy(np.stack([first["state"]] * cfg.n_obs_steps)[None])
    batch["trace"] = torch.from_numpy(trace[None])
    batch["trace_valid"] = torch.tensor([True])
    batch["instruction"] = [first["instruction"]]
    chunk = policy.predict_action_chunk(batch, generator=torch.Generator().manual_seed(5))[0]
    np.testing.assert_array_equal(np.stack(actions[:8]), chunk.numpy())

    # The second chunk sees the last n_obs_steps observations (steps 7 and 8).
    batch = {
        f"images.{c}": torch.from_numpy(
            np.stack([env_obs(cfg, t)["images"][c] for t in (7, 8)])[None]
        )
        for c in cfg.cameras
    }
    batch["state"] = torch.from_numpy(np.stack([env_obs(cfg, t)["state"] for t in (7, 8)])[None])
    batch.update(trace=torch.from_numpy(trace[None]), trace_valid=torch.tensor([True]))
    batch["instruction"] = [INSTRUCTIONS[1]]
    gen = torch.Generator().manual_seed(5)
    policy.predict_action_chunk(batch, generator=gen)  # replay the generator's first draw
    chunk2 = policy.predict_action_chunk(batch, generator=gen)[0]
    np.testing.assert_array_equal(np.stack(actions[8:16]), chunk2.numpy())

    # reset() drops the queued actions: the next call predicts again.
    runner.reset()
    runner.select_action(env_obs(cfg, 0), None)
    assert policy.inference_count == 7  # 3 + 3 direct predictions above + 1


def test_weights_and_stats_round_trip_through_safetensors(tmp_path):
    torch.manual_seed(0)
    cfg = tiny_config(trace_mode="raster")
    policy = TracePolicy(cfg, STATS).eval()
    path = tmp_path / "model.safetensors"
    save_file(policy.state_dict(), str(path))
    loaded = TracePolicy(type(cfg).from_dict(cfg.to_dict()))  # no stats: they come with the weights
    loaded.load_state_dict(load_file(str(path)))
    loaded.eval()
    assert loaded.normalizer.stats() == policy.normalizer.stats()
    batch = make_batch(cfg, 2)
    a = policy.predict_action_chunk(batch, generator=torch.Generator().manual_seed(1))
    b = loaded.predict_action_chunk(batch, generator=torch.Generator().manual_seed(1))
    assert torch.equal(a, b)
    # Actions come back in env units: the stats' range, not [-1, 1].
    wide = dict(STATS, action={"min": [-10.0] * 7, "max": [10.0] * 7})
    loaded.normalizer.set_stats(wide)
    c = loaded.predict_action_chunk(batch, generator=torch.Generator().manual_seed(1))
    torch.testing.assert_close(c, a * 10.0, rtol=1e-5, atol=1e-5)


def test_traced_sampling_matches_eager_sampling_and_follows_weight_updates():
    torch.manual_seed(0)
    policy = TracePolicy(tiny_config(trace_mode="overlay"), STATS).eval()
    batch = make_batch(policy.cfg, 1)

    def chunk(traced: bool) -> torch.Tensor:
        policy.trace_for_inference = traced
        return policy.predict_action_chunk(batch, generator=torch.Generator().manual_seed(3))

    torch.testing.assert_close(chunk(True), chunk(False), rtol=0, atol=1e-5)
    with torch.no_grad():
        for p in policy.unet.parameters():
            p.mul_(1.1)
    torch.testing.assert_close(chunk(True), chunk(False), rtol=0, atol=1e-5)
