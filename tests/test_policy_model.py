"""TracePolicy model behaviour at tiny sizes on the CPU: trace conditioning, crop alignment, overfitting."""

from __future__ import annotations

import pytest
import torch
from omegaconf import OmegaConf

from tracepolicy.policy import PolicyConfig, TracePolicy

INSTRUCTIONS = ["put the bowl on the plate", "open the top drawer"]
STATS = {
    "action": {"min": [-1.0] * 7, "max": [1.0] * 7},
    "state": {"min": [-2.0] * 8, "max": [2.0] * 8},
}


def tiny_config(**overrides) -> PolicyConfig:
    base = dict(
        image_size=24,
        down_dims=[16, 32],
        n_groups=4,
        diffusion_step_embed_dim=16,
        encoder_widths=[8, 16],
        spatial_softmax_keypoints=8,
        encoder_feature_dim=16,
        condition_dim=16,
        instructions=INSTRUCTIONS,
    )
    return PolicyConfig(**{**base, **overrides})


def make_batch(cfg: PolicyConfig, b: int, seed: int = 0, size: int | None = None) -> dict:
    gen = torch.Generator().manual_seed(seed)
    size = size or cfg.image_size
    batch = {
        f"images.{cam}": torch.randint(
            0, 256, (b, cfg.n_obs_steps, size, size, 3), generator=gen
        ).to(torch.uint8)
        for cam in cfg.cameras
    }
    batch["state"] = torch.rand(b, cfg.n_obs_steps, cfg.state_dim, generator=gen) * 2 - 1
    batch["action"] = torch.rand(b, cfg.horizon, cfg.action_dim, generator=gen) * 1.6 - 0.8
    batch["action_is_pad"] = torch.zeros(b, cfg.horizon, dtype=torch.bool)
    batch["trace"] = torch.rand(b, cfg.trace_points, 2, generator=gen)
    batch["trace_valid"] = torch.ones(b, dtype=torch.bool)
    batch["instruction"] = [INSTRUCTIONS[i % 2] for i in range(b)]
    return batch


def predict(policy: TracePolicy, batch: dict, seed: int = 7) -> torch.Tensor:
    return policy.predict_action_chunk(batch, generator=torch.Generator().manual_seed(seed))


def other_trace(batch: dict) -> dict:
    changed = dict(batch)
    changed["trace"] = torch.flip(batch["trace"], dims=[1]) * 0.5 + 0.2
    return changed


@pytest.mark.parametrize("mode", ["tokens", "raster", "overlay"])
def test_changing_the_trace_changes_the_action(mode):
    torch.manual_seed(0)
    policy = TracePolicy(tiny_config(trace_mode=mode), STATS).eval()
    batch = make_batch(policy.cfg, 2)
    base = predict(policy, batch)
    assert torch.equal(base, predict(policy, batch)), (
        "sampling with a seeded generator is deterministic"
    )
    changed = predict(policy, other_trace(batch))
    assert (changed - base).abs().max() > 1e-4
    missing = dict(batch, trace_valid=torch.zeros(2, dtype=torch.bool))
    assert (predict(policy, missing) - base).abs().max() > 1e-4
    # A missing trace is a missing trace, whatever its (stale or NaN) points say.
    nan_points = dict(missing, trace=torch.full_like(batch["trace"], float("nan")))
    assert torch.equal(predict(policy, missing), predict(policy, nan_points))


def test_trace_none_ignores_the_trace_bitwise():
    torch.manual_seed(0)
    policy = TracePolicy(tiny_config(trace_mode="none"), STATS).eval()
    batch = make_batch(policy.cfg, 2)
    base = predict(policy, batch)
    assert torch.equal(base, predict(policy, other_trace(batch)))
    assert torch.equal(
        base, predict(policy, dict(batch, trace_valid=torch.zeros(2, dtype=torch.bool)))
    )


def test_instruction_conditions_the_action_and_unknown_ones_are_named():
    torch.manual_seed(0)
    policy = TracePolicy(tiny_config(), STATS).eval()
    batch = make_batch(policy.cfg, 2)
    swapped = dict(batch, instruction=list(reversed(batch["instruction"])))
    assert (predict(policy, swapped) - predict(policy, batch)).abs().max() > 1e-4
    with pytest.raises(KeyError, match="pick up the wine"):
        predict(policy, dict(batch, instruction=["pick up the wine", INSTRUCTIONS[0]]))


def test_language_dropout_acts_in_training_only():
    torch.manual_seed(0)
    policy = TracePolicy(tiny_config(trace_mode="tokens", language_dropout=0.5), STATS)
    batch = make_batch(policy.cfg, 64)
    dim = policy.language.dim
    # Training: about half the rows carry the learned no-instruction vector instead of the instruction.
    with torch.no_grad():
        policy.no_instruction.fill_(3.0)  # distinct from any instruction embedding
    policy.train()
    language = policy.global_condition(batch)[:, -dim:]
    dropped = (language == 3.0).all(dim=1)
    assert 16 < int(dropped.sum()) < 48
    expected = policy.language(batch["instruction"], policy.device)
    assert torch.equal(language[~dropped], expected[~dropped])
    # Evaluation always sees the instruction, and the vector is trained through the loss.
    policy.eval()
    assert torch.equal(policy.global_condition(batch)[:, -dim:], expected)
    asked = torch.arange(64) % 2 == 0  # the trace alone, on request
    language = policy.global_condition(dict(batch, drop_instruction=asked))[:, -dim:]
    assert (language[asked] == 3.0).all() and torch.equal(language[~asked], expected[~asked])
    policy.train()
    policy.compute_loss(batch).backward()
    assert policy.no_instruction.grad.abs().sum() > 0
    # Without dropout the checkpoint keys are those of earlier versions.
    assert "no_instruction" not in TracePolicy(tiny_config(), STATS).state_dict()
    with pytest.raises(ValueError, match="language_dropout=1.0"):
        tiny_config(language_dropout=1.0)
    with pytest.raises(ValueError, match="language_dropout=0.5"):
        tiny_config(language="none", language_dropout=0.5)


@pytest.mark.parametrize("random_crop", [True, False])
def test_raster_stays_aligned_with_the_cropped_image(random_crop):
    cfg = tiny_config(trace_mode="raster", image_size=32, crop_ratio=0.75, trace_raster_channels=2)
    policy = TracePolicy(cfg, STATS)
    n = 24
    col, row = 19, 11
    images = torch.zeros(n, cfg.n_obs_steps, 32, 32, 3, dtype=torch.uint8)
    images[:, :, row, col] = 255  # one white pixel at a known place
    # Every trace point at that pixel's centre, in normalised coordinates.
    trace = torch.tensor([(col + 0.5) / 32, (row + 0.5) / 32]).expand(n, cfg.trace_points, 2)
    batch = {
        "images.agentview": images,
        "trace": trace,
        "trace_valid": torch.ones(n, dtype=torch.bool),
    }
    torch.manual_seed(1)
    x = policy._camera_input("agentview", batch, random_crop=random_crop)
    crop = cfg.crop_size
    assert x.shape == (n * cfg.n_obs_steps, 3 + 2, crop, crop)
    white = x[:, 0].flatten(1).argmax(1)
    lit = x[:, 3].flatten(1).argmax(1)
    assert torch.equal(white, lit), "the raster must light the same pixel as the image"
    assert torch.allclose(x[:, 3].flatten(1).amax(1), torch.ones(len(x)))
    offsets = {(int(i) // crop, int(i) % crop) for i in white}
    if random_crop:
        assert len(offsets) > 3, "random crops should move the image (and the raster with it)"
    else:
        margin = (32 - crop) // 2
        assert offsets == {(row - margin, col - margin)}


def test_raster_of_a_missing_trace_is_empty():
    cfg = tiny_config(trace_mode="raster")
    policy = TracePolicy(cfg, STATS)
    batch = make_batch(cfg, 3)
    batch["trace_valid"] = torch.tensor([True, False, True])
    x = policy._camera_input("agentview", batch, random_crop=False)
    raster = x[:, 3].reshape(3, cfg.n_obs_steps, -1)
    assert raster[1].abs().max() == 0
    assert raster[0].max() > 0.5 and raster[2].max() > 0.5


def test_images_of_another_size_are_resized():
    torch.manual_seed(0)
    policy = TracePolicy(tiny_config(trace_mode="overlay"), STATS).eval()
    chunk = predict(policy, make_batch(policy.cfg, 2, size=40))
    assert chunk.shape == (2, policy.cfg.n_action_steps, 7)
    assert torch.isfinite(chunk).all()


def overfit(prediction_type: str, steps: int) -> tuple[TracePolicy, dict, list[float], float]:
    """Train a tiny policy on 4 fixed samples; -> policy, batch, losses, action error before training."""
    torch.manual_seed(0)
    cfg = tiny_config(
        trace_mode="tokens",
        crop_ratio=1.0,
        down_dims=[64, 128],
        n_groups=8,
        diffusion_step_embed_dim=32,
        prediction_type=prediction_type,
    )
    policy = TracePolicy(cfg, STATS)
    b = 4
    batch = make_batch(cfg, b, seed=3)
    # Smooth per-sample action ramps, like demonstrations (not white noise).
    gen = torch.Generator().manual_seed(0)
    ramp = torch.linspace(-1, 1, cfg.horizon)[None, :, None]
    offset, slope = torch.rand(2, b, 1, 7, generator=gen) * 2 - 1
    batch["action"] = 0.7 * offset + 0.2 * ramp * slope
    error_before = chunk_error(policy, batch)
    optimiser = torch.optim.AdamW(policy.parameters(), lr=1e-3, weight_decay=0.0)
    losses = []
    for _ in range(steps):
        loss = policy.compute_loss(batch)
        optimiser.zero_grad()
        loss.backward()
        optimiser.step()
        losses.append(loss.item())
    return policy, batch, losses, error_before


def chunk_targets(policy: TracePolicy, batch: dict) -> torch.Tensor:
    start = policy.cfg.n_obs_steps - 1
    return batch["action"][:, start : start + policy.cfg.n_action_steps]


def chunk_error(policy: TracePolicy, batch: dict) -> float:
    policy.eval()
    error = (predict(policy, batch) - chunk_targets(policy, batch)).square().mean().item()
    policy.train()
    return error


def test_tiny_batch_is_overfitted():
    # x0-prediction memorises within ~100 steps, which exercises the whole path (encoders,
    # conditioning, normalisation, DDIM sampling, unnormalisation) in seconds.
    policy, batch, losses, error_before = overfit("sample", steps=100)
    assert sum(losses[-10:]) < 0.05 * sum(losses[:10]), (
        f"loss did not fall: {losses[:3]} -> {losses[-3:]}"
    )
    error = chunk_error(policy, batch)
    assert error < 0.05 * error_before, (
        f"actions did not approach the targets: {error_before} -> {error}"
    )
    target = chunk_targets(policy, batch)
    # What always predicting the mean target scores: the policy must tell the samples apart.
    baseline = (target - target.mean(dim=0, keepdim=True)).square().mean().item()
    assert error < 0.05 * baseline, (
        f"not better than the mean action: {error:.4f} vs {baseline:.4f}"
    )


@pytest.mark.slow
def test_epsilon_prediction_overfits_a_tiny_batch():
    # epsilon (the default, as in Diffusion Policy) needs more steps than x0-prediction before DDIM
    # samples land on the targets; 600 steps get ~2.5x below the mean-action baseline here.
    policy, batch, losses, error_before = overfit("epsilon", steps=600)
    first, last = sum(losses[:20]) / 20, sum(losses[-20:]) / 20
    assert last < 0.25 * first, f"loss did not fall enough: {first:.3f} -> {last:.3f}"
    error = chunk_error(policy, batch)
    assert error < 0.15 * error_before, (
        f"actions did not approach the targets: {error_before} -> {error}"
    )
    target = chunk_targets(policy, batch)
    baseline = (target - target.mean(dim=0, keepdim=True)).square().mean().item()
    assert error < 0.6 * baseline, f"not better than the mean action: {error:.4f} vs {baseline:.4f}"


def test_config_validates_and_works_as_a_structured_config():
    node = OmegaConf.structured(PolicyConfig)
    node.instructions = INSTRUCTIONS
    node.trace_mode = "raster"
    cfg = OmegaConf.to_object(node)
    assert isinstance(cfg, PolicyConfig) and cfg.camera_channels("agentview") == 4
    assert PolicyConfig.from_dict(cfg.to_dict()) == cfg
    with pytest.raises(ValueError, match="trace_mode='arrows'"):
        tiny_config(trace_mode="arrows")
    with pytest.raises(ValueError, match="n_action_steps"):
        tiny_config(n_action_steps=20)
    with pytest.raises(ValueError, match="instructions"):
        PolicyConfig(language="learned", instructions=[])
    with pytest.raises(ValueError, match="too small for spatial-softmax"):
        tiny_config(encoder_widths=[8, 8, 16, 16])
    with pytest.raises(ValueError, match="unknown keys"):
        PolicyConfig.from_dict({"trace_mod": "none"})


def test_bad_batches_get_errors_naming_the_key():
    policy = TracePolicy(tiny_config(trace_mode="tokens"), STATS).eval()
    batch = make_batch(policy.cfg, 2)
    with pytest.raises(KeyError, match="images.robot0_eye_in_hand"):
        predict(policy, {k: v for k, v in batch.items() if k != "images.robot0_eye_in_hand"})
    with pytest.raises(ValueError, match=r"batch\['trace'\]"):
        predict(policy, dict(batch, trace=torch.zeros(2, 5, 2)))
    with pytest.raises(ValueError, match=r"images.agentview"):
        predict(policy, dict(batch, **{"images.agentview": batch["images.agentview"][:, :1]}))
    with pytest.raises(RuntimeError, match="stats"):
        predict(TracePolicy(tiny_config()).eval(), batch)
