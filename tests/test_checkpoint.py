"""Checkpoints: save -> load gives the same EMA weights and the same actions; atomic layout; errors."""

import json

import pytest
import torch
from diffusers.training_utils import EMAModel

from tracepolicy.policy import PolicyConfig, TracePolicy
from tracepolicy.training.checkpoint import (
    load_checkpoint,
    load_policy,
    load_training_state,
    resolve_checkpoint,
    save_checkpoint,
)

STATS = {
    "action": {"min": [-1.0] * 7, "max": [1.0] * 7},
    "state": {"min": [-0.5] * 8, "max": [1.5] * 8},
}
INSTRUCTIONS = ["put the bowl on the plate", "open the middle drawer of the cabinet"]


def _policy(trace_mode="tokens"):
    torch.manual_seed(0)
    cfg = PolicyConfig.preset("smoke", trace_mode=trace_mode, instructions=INSTRUCTIONS)
    return TracePolicy(cfg, STATS)


def _obs(cfg, seed=0):
    g = torch.Generator().manual_seed(seed)
    b = 2
    obs = {
        f"images.{c}": torch.randint(
            0, 255, (b, cfg.n_obs_steps, 48, 48, 3), generator=g, dtype=torch.uint8
        )
        for c in cfg.cameras
    }
    obs["state"] = torch.rand(b, cfg.n_obs_steps, 8, generator=g)
    obs["trace"] = torch.rand(b, 8, 2, generator=g)
    obs["trace_valid"] = torch.tensor([True, False])
    obs["instruction"] = INSTRUCTIONS
    return obs


def _trained_with_ema():
    policy = _policy()
    ema = EMAModel(policy.parameters(), decay=0.9, use_ema_warmup=True, power=0.75)
    opt = torch.optim.AdamW(policy.parameters(), lr=1e-2)
    for _ in range(3):  # make the EMA weights differ from the raw weights
        for p in policy.parameters():
            p.grad = torch.randn_like(p)
        opt.step()
        ema.step(policy.parameters())
    return policy, ema, opt


def test_save_load_gives_ema_parameters_and_identical_actions(tmp_path):
    policy, ema, opt = _trained_with_ema()
    meta = {"train": {"seed": 0}, "env": {"suite": "libero_goal", "episode_limit": 300}}
    path = save_checkpoint(
        tmp_path,
        7,
        policy,
        meta,
        STATS,
        ema=ema,
        training_state={"optimizer": opt.state_dict(), "step": 7},
    )
    assert path == tmp_path / "checkpoints" / "000007"
    reference = _policy()
    reference.load_state_dict(policy.state_dict())
    ema.copy_to(reference.parameters())
    loaded = load_policy(tmp_path)  # a run folder resolves to checkpoints/last
    assert not loaded.training
    ours, theirs = dict(loaded.named_parameters()), dict(reference.named_parameters())
    assert ours.keys() == theirs.keys()
    for name, value in theirs.items():
        assert torch.equal(ours[name], value), name
    raw = dict(policy.named_parameters())
    assert any(not torch.equal(ours[n], raw[n]) for n in ours)  # EMA weights, not the raw ones
    reference.eval()
    obs = _obs(loaded.cfg)
    a = loaded.predict_action_chunk(obs, generator=torch.Generator().manual_seed(1))
    b = reference.predict_action_chunk(obs, generator=torch.Generator().manual_seed(1))
    assert torch.equal(a, b) and a.shape == (2, loaded.cfg.n_action_steps, 7)
    # The normaliser travels inside the weights and in stats.json.
    assert loaded.normalizer.stats()["state"]["max"] == STATS["state"]["max"]


def test_checkpoint_describes_itself_and_keeps_training_state(tmp_path):
    policy, ema, opt = _trained_with_ema()
    meta = {
        "train": {"lr": 1e-4},
        "env": {"suite": "libero_goal", "tasks": [0], "episode_limit": 300},
    }
    save_checkpoint(
        tmp_path,
        2,
        policy,
        meta,
        STATS,
        ema=ema,
        training_state={"optimizer": opt.state_dict(), "step": 2},
    )
    ckpt = load_checkpoint(tmp_path / "checkpoints" / "last")
    assert ckpt.config["step"] == 2 and ckpt.config["image_convention"] == "upright"
    assert ckpt.config["cameras"] == ["agentview", "robot0_eye_in_hand"]
    assert (
        ckpt.config["env"]["episode_limit"] == 300
        and ckpt.config["policy"]["trace_mode"] == "tokens"
    )
    assert json.loads((ckpt.path / "stats.json").read_text()) == STATS
    raw, state = load_training_state(ckpt.path)
    for name, value in policy.state_dict().items():
        assert torch.equal(raw[name], value), name  # training_state keeps the raw (non-EMA) weights
    assert state["step"] == 2 and "state" in state["optimizer"]


def test_last_pointer_resave_and_pruning(tmp_path):
    policy = _policy()
    for step in (2, 4, 6):
        save_checkpoint(tmp_path, step, policy, {}, STATS, keep=2)
    folders = sorted(p.name for p in (tmp_path / "checkpoints").iterdir())
    assert folders == ["000004", "000006", "last"]
    assert (tmp_path / "checkpoints" / "last").readlink().name == "000006"
    save_checkpoint(tmp_path, 6, policy, {}, STATS)  # the same step again replaces it in place
    assert resolve_checkpoint(tmp_path).name == "000006"
    assert not [p for p in (tmp_path / "checkpoints").iterdir() if p.name.startswith(".")]


def test_missing_or_foreign_checkpoint_is_a_clear_error(tmp_path):
    with pytest.raises(FileNotFoundError, match="no checkpoint at"):
        load_policy(tmp_path)
    save_checkpoint(tmp_path, 1, _policy(), {}, STATS)
    cfg = tmp_path / "checkpoints" / "000001" / "config.json"
    data = json.loads(cfg.read_text())
    cfg.write_text(json.dumps({**data, "format": "something-else"}))
    with pytest.raises(ValueError, match="'format' is 'something-else'"):
        load_policy(tmp_path)


def test_every_file_and_folder_is_fsynced_before_it_becomes_visible(tmp_path, disk_events):
    import os

    events = disk_events
    final = save_checkpoint(tmp_path, 2, _policy(), {}, STATS, training_state={"step": 2})
    rename = next(i for i, e in enumerate(events) if e[0] == "replace" and e[2] == str(final))
    tmp = events[rename][1]
    synced_before = {e[1] for e in events[:rename] if e[0] == "fsync"}
    for rel in ("model.safetensors", "config.json", "stats.json", "training_state/state.pt", ""):
        assert os.path.join(tmp, rel).rstrip("/") in synced_before, rel
    root = str((tmp_path / "checkpoints").resolve())
    assert ("fsync", root) in events[rename:]  # the rename itself reaches the disk


def test_stale_temporaries_of_killed_saves_are_removed(tmp_path):
    from tracepolicy.training.checkpoint import remove_stale_temporaries

    save_checkpoint(tmp_path, 2, _policy(), {}, STATS)
    root = tmp_path / "checkpoints"
    (root / ".000004.k3j2").mkdir()
    (root / ".000002.old").mkdir()
    (root / ".last.123").symlink_to("000002")
    removed = remove_stale_temporaries(tmp_path)
    assert len(removed) == 3 and sorted(p.name for p in root.iterdir()) == ["000002", "last"]
