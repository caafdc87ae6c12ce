"""Training throughput and action-chunk latency of TracePolicy against lerobot's DiffusionPolicy.

Both models are built at the same architecture (ResNet-18 widths with GroupNorm per camera,
spatial-softmax keypoints, the preset's image size and UNet dims, horizons 2/16/8, DDIM-10) and timed
in the same process. Our own preset dims (e.g. the narrow `cpu` encoder) are timed as an extra row.

    python benchmarks/bench_policy.py                       # smoke + cpu, paper at a small batch
    python benchmarks/bench_policy.py --presets cpu --steps 5 --threads 2
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import torch

from tracepolicy.policy import PRESET_POLICY_DIMS, PolicyConfig, TracePolicy

RESNET18_WIDTHS = [64, 128, 256, 512]
CAMERAS = ["agentview", "robot0_eye_in_hand"]
STATS = {
    "action": {"min": [-1.0] * 7, "max": [1.0] * 7},
    "state": {"min": [-1.0] * 8, "max": [1.0] * 8},
}
DEFAULT_BATCH = {"smoke": 8, "cpu": 64, "paper": 8}


def matched_config(preset: str) -> PolicyConfig:
    """The preset's image size and UNet at lerobot's encoder (full ResNet-18 widths), no language."""
    return PolicyConfig.preset(
        preset,
        cameras=CAMERAS,
        encoder_widths=RESNET18_WIDTHS,
        spatial_softmax_keypoints=32,
        encoder_feature_dim=64,
        language="none",
        trace_mode="none",
    )


def lerobot_policy(cfg: PolicyConfig):
    from lerobot.configs.types import FeatureType, PolicyFeature
    from lerobot.policies.diffusion.configuration_diffusion import DiffusionConfig
    from lerobot.policies.diffusion.modeling_diffusion import DiffusionPolicy

    image = (3, cfg.image_size, cfg.image_size)
    config = DiffusionConfig(
        device="cpu",
        n_obs_steps=cfg.n_obs_steps,
        horizon=cfg.horizon,
        n_action_steps=cfg.n_action_steps,
        drop_n_last_frames=cfg.horizon - cfg.n_action_steps - cfg.n_obs_steps + 1,
        input_features={
            "observation.state": PolicyFeature(FeatureType.STATE, (cfg.state_dim,)),
            **{f"observation.images.{c}": PolicyFeature(FeatureType.VISUAL, image) for c in CAMERAS},
        },
        output_features={"action": PolicyFeature(FeatureType.ACTION, (cfg.action_dim,))},
        vision_backbone="resnet18",
        pretrained_backbone_weights=None,
        use_group_norm=True,
        resize_shape=None,
        crop_ratio=1.0,
        crop_shape=(cfg.crop_size, cfg.crop_size),
        crop_is_random=True,
        spatial_softmax_num_keypoints=cfg.spatial_softmax_keypoints,
        use_separate_rgb_encoder_per_camera=True,
        down_dims=tuple(cfg.down_dims),
        kernel_size=cfg.kernel_size,
        n_groups=cfg.n_groups,
        diffusion_step_embed_dim=cfg.diffusion_step_embed_dim,
        use_film_scale_modulation=cfg.film_scale,
        gradient_checkpointing=False,
        noise_scheduler_type="DDIM",  # add_noise is DDPM's; sampling is DDIM
        num_train_timesteps=cfg.num_train_timesteps,
        num_inference_steps=cfg.num_inference_steps,
        beta_schedule=cfg.beta_schedule,
        beta_start=cfg.beta_start,
        beta_end=cfg.beta_end,
        prediction_type=cfg.prediction_type,
        clip_sample=cfg.clip_sample,
        clip_sample_range=cfg.clip_sample_range,
        do_mask_loss_for_padding=False,
        compile_model=False,
    )
    return DiffusionPolicy(config)


def our_batch(cfg: PolicyConfig, b: int, gen: torch.Generator) -> dict:
    size = cfg.image_size
    batch = {
        f"images.{c}": torch.randint(0, 256, (b, cfg.n_obs_steps, size, size, 3), generator=gen).to(
            torch.uint8
        )
        for c in cfg.cameras
    }
    batch["state"] = torch.rand(b, cfg.n_obs_steps, cfg.state_dim, generator=gen) * 2 - 1
    batch["action"] = torch.rand(b, cfg.horizon, cfg.action_dim, generator=gen) * 2 - 1
    batch["action_is_pad"] = torch.zeros(b, cfg.horizon, dtype=torch.bool)
    batch["trace"] = torch.rand(b, cfg.trace_points, 2, generator=gen)
    batch["trace_valid"] = torch.ones(b, dtype=torch.bool)
    batch["instruction"] = [cfg.instructions[0] if cfg.instructions else ""] * b
    return batch


def lerobot_batch(ours: dict) -> dict:
    """The same data in lerobot's keys: float images (B, S, 3, H, W) in [0, 1] (already normalised)."""
    batch = {
        f"observation.images.{c}": ours[f"images.{c}"].permute(0, 1, 4, 2, 3).float() / 255.0
        for c in CAMERAS
    }
    batch["observation.state"] = ours["state"]
    batch["action"] = ours["action"]
    batch["action_is_pad"] = ours["action_is_pad"]
    return batch


def time_training(model, loss_fn, batch, steps: int) -> float:
    """Seconds per optimiser step (after one warm-up step)."""
    model.train()
    optimiser = torch.optim.AdamW(model.parameters(), lr=1e-4)
    times = []
    for i in range(steps + 1):
        start = time.perf_counter()
        optimiser.zero_grad(set_to_none=True)
        loss = loss_fn(batch)
        loss.backward()
        optimiser.step()
        if i > 0:
            times.append(time.perf_counter() - start)
    return float(np.median(times))


def time_calls(fn, repeats: int) -> tuple[float, float]:
    fn()  # warm-up
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        times.append(time.perf_counter() - start)
    return float(np.percentile(times, 50)), float(np.percentile(times, 95))


def bench_ours(cfg: PolicyConfig, b: int, steps: int, repeats: int) -> dict:
    gen = torch.Generator().manual_seed(0)
    policy = TracePolicy(cfg, STATS)
    train_s = time_training(policy, policy.compute_loss, our_batch(cfg, b, gen), steps)
    policy.eval()
    one = our_batch(cfg, 1, gen)
    chunk = time_calls(lambda: policy.predict_action_chunk(one), repeats)

    obs = {
        "images": {c: one[f"images.{c}"][0, 0].numpy() for c in cfg.cameras},
        "state": one["state"][0, 0].numpy(),
        "instruction": one["instruction"][0],
    }
    trace = one["trace"][0].numpy()
    policy.reset()
    select = time_calls(lambda: policy.select_action(obs, trace), repeats * cfg.n_action_steps)
    n_params = sum(p.numel() for p in policy.parameters())
    return {"train_s": train_s, "sps": b / train_s, "chunk": chunk, "select": select, "params": n_params}


def bench_lerobot(cfg: PolicyConfig, b: int, steps: int, repeats: int) -> dict:
    gen = torch.Generator().manual_seed(0)
    policy = lerobot_policy(cfg)
    batch = lerobot_batch(our_batch(cfg, b, gen))
    train_s = time_training(policy, lambda x: policy.forward(x)[0], batch, steps)
    policy.eval()
    one = lerobot_batch(our_batch(cfg, 1, gen))
    one.pop("action"), one.pop("action_is_pad")

    def chunk_call():
        policy.reset()  # empty queues: predict from the batch itself
        return policy.predict_action_chunk(one)

    chunk = time_calls(chunk_call, repeats)
    step_obs = {k: v[:, 0] for k, v in one.items()}
    policy.reset()
    select = time_calls(lambda: policy.select_action(dict(step_obs)), repeats * cfg.n_action_steps)
    n_params = sum(p.numel() for p in policy.parameters())
    return {"train_s": train_s, "sps": b / train_s, "chunk": chunk, "select": select, "params": n_params}


def row(name: str, r: dict, base: dict | None) -> str:
    ratio = ""
    if base is not None:
        ratio = f"  x{r['sps'] / base['sps']:.2f} sps   x{base['chunk'][0] / r['chunk'][0]:.2f} faster chunk"
    return (
        f"{name:<34} {r['params'] / 1e6:7.2f}M {r['train_s']:8.3f} {r['sps']:8.1f} "
        f"{r['chunk'][0] * 1e3:8.1f} {r['chunk'][1] * 1e3:8.1f} "
        f"{r['select'][0] * 1e3:7.2f} {r['select'][1] * 1e3:8.1f}{ratio}"
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--presets", nargs="+", default=["smoke", "cpu", "paper"])
    parser.add_argument("--batch", type=int, default=None, help="override the per-preset batch")
    parser.add_argument("--steps", type=int, default=3, help="timed training steps")
    parser.add_argument("--repeats", type=int, default=10, help="timed chunk predictions")
    parser.add_argument("--threads", type=int, default=torch.get_num_threads())
    parser.add_argument("--no-lerobot", action="store_true")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    torch.manual_seed(0)

    print(f"torch {torch.__version__}, {args.threads} threads")
    header = (
        f"{'model':<34} {'params':>8} {'s/step':>8} {'samp/s':>8} "
        f"{'chunk50':>8} {'chunk95':>8} {'sel50':>7} {'sel95':>8}   (ms; select = per env step)"
    )
    for preset in args.presets:
        b = args.batch or DEFAULT_BATCH[preset]
        cfg = matched_config(preset)
        print(f"\n== preset {preset}: {cfg.image_size}px x2 cams, crop {cfg.crop_size}, "
              f"UNet {cfg.down_dims}, batch {b}, DDIM-{cfg.num_inference_steps}")
        print(header)
        base = None
        if not args.no_lerobot:
            base = bench_lerobot(cfg, b, args.steps, args.repeats)
            print(row("lerobot DiffusionPolicy (matched)", base, None), flush=True)
        print(row("tracepolicy (matched)", bench_ours(cfg, b, args.steps, args.repeats), base), flush=True)
        dims = PRESET_POLICY_DIMS[preset]
        if dims["encoder_widths"] != RESNET18_WIDTHS:
            own = PolicyConfig.preset(preset, instructions=["task"], trace_mode="tokens")
            label = f"tracepolicy {preset} preset (enc {dims['encoder_widths']})"
            print(row(label, bench_ours(own, b, args.steps, args.repeats), None), flush=True)


if __name__ == "__main__":
    main()
