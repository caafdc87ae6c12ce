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

from tracepolicy import batch_keys as keys
from tracepolicy.policy import PolicyConfig, PolicyRunner, TracePolicy

RESNET18_WIDTHS = [64, 128, 256, 512]
CAMERAS = ["agentview", "robot0_eye_in_hand"]
STATS = {
    "action": {"min": [-1.0] * 7, "max": [1.0] * 7},
    "state": {"min": [-1.0] * 8, "max": [1.0] * 8},
}
DEFAULT_BATCH = {"smoke": 8, "cpu": 64, "paper": 8}


def matched_config(preset: str) -> PolicyConfig:
    """The preset's image size and UNet at lerobot's encoder (full ResNet-18 widths), no language.

    ResNet-18's five halvings need >= 64 px for a 2x2 keypoint map, so smoke is matched at 64 px.
    """
    return PolicyConfig.preset(
        preset,
        image_size=max(64, PolicyConfig.preset(preset).image_size),
        cameras=CAMERAS,
        encoder_widths=RESNET18_WIDTHS,
        encoder_blocks_per_stage=2,
        encoder_group_size=16,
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
            **{
                f"observation.images.{c}": PolicyFeature(FeatureType.VISUAL, image) for c in CAMERAS
            },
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
        keys.image_key(c): torch.randint(
            0, 256, (b, cfg.n_obs_steps, size, size, 3), generator=gen
        ).to(torch.uint8)
        for c in cfg.cameras
    }
    batch[keys.STATE] = torch.rand(b, cfg.n_obs_steps, cfg.state_dim, generator=gen) * 2 - 1
    batch[keys.ACTION] = torch.rand(b, cfg.horizon, cfg.action_dim, generator=gen) * 2 - 1
    batch[keys.ACTION_IS_PAD] = torch.zeros(b, cfg.horizon, dtype=torch.bool)
    batch[keys.TRACE] = torch.rand(b, cfg.trace_points, 2, generator=gen)
    batch[keys.TRACE_VALID] = torch.ones(b, dtype=torch.bool)
    batch[keys.INSTRUCTION] = [cfg.instructions[0] if cfg.instructions else ""] * b
    return batch


def lerobot_batch(ours: dict) -> dict:
    """The same data in lerobot's keys: float images (B, S, 3, H, W) in [0, 1] (already normalised)."""
    batch = {
        f"observation.images.{c}": ours[keys.image_key(c)].permute(0, 1, 4, 2, 3).float() / 255.0
        for c in CAMERAS
    }
    batch["observation.state"] = ours[keys.STATE]
    batch["action"] = ours[keys.ACTION]
    batch["action_is_pad"] = ours[keys.ACTION_IS_PAD]
    return batch


class Runner:
    """One model's training step, chunk prediction and env-step call on fixed inputs."""

    def __init__(self, model, loss_fn, train_batch, chunk_fn, select_fn, reset_fn):
        self.model, self.loss_fn, self.train_batch = model, loss_fn, train_batch
        self.chunk_fn, self.select_fn, self.reset_fn = chunk_fn, select_fn, reset_fn
        self.optimiser = torch.optim.AdamW(model.parameters(), lr=1e-4)
        self.params = sum(p.numel() for p in model.parameters())
        self.times: dict[str, list[float]] = {"train": [], "chunk": [], "select": []}

    def train_step(self) -> float:
        self.model.train()
        start = time.perf_counter()
        self.optimiser.zero_grad(set_to_none=True)
        self.loss_fn(self.train_batch).backward()
        self.optimiser.step()
        return time.perf_counter() - start

    def timed(self, kind: str, fn) -> None:
        start = time.perf_counter()
        fn()
        self.times[kind].append(time.perf_counter() - start)

    def summary(self, batch: int) -> dict:
        train_s = float(np.median(self.times["train"]))
        chunk = self.times["chunk"]
        return {
            "params": self.params,
            "train_s": train_s,
            "sps": batch / train_s,
            "chunk": (float(np.percentile(chunk, 50)), float(np.percentile(chunk, 95))),
            "select": (
                float(np.mean(self.times["select"])),
                float(np.percentile(self.times["select"], 95)),
            ),
        }


def our_runner(cfg: PolicyConfig, b: int) -> Runner:
    gen = torch.Generator().manual_seed(0)
    policy = TracePolicy(cfg, STATS)
    one = our_batch(cfg, 1, gen)
    obs = {
        "images": {c: one[keys.image_key(c)][0, 0].numpy() for c in cfg.cameras},
        "state": one[keys.STATE][0, 0].numpy(),
        "instruction": one[keys.INSTRUCTION][0],
    }
    trace = one[keys.TRACE][0].numpy()
    rollout = PolicyRunner(policy)
    return Runner(
        policy,
        policy.compute_loss,
        our_batch(cfg, b, gen),
        lambda: policy.predict_action_chunk(one),
        lambda: rollout.select_action(obs, trace),
        rollout.reset,
    )


def lerobot_runner(cfg: PolicyConfig, b: int) -> Runner:
    gen = torch.Generator().manual_seed(0)
    policy = lerobot_policy(cfg)
    train_batch = lerobot_batch(our_batch(cfg, b, gen))
    one = lerobot_batch(our_batch(cfg, 1, gen))
    one.pop("action"), one.pop("action_is_pad")
    step_obs = {k: v[:, 0] for k, v in one.items()}

    def chunk():
        policy.reset()  # empty queues: predict from the batch itself
        return policy.predict_action_chunk(one)

    return Runner(
        policy,
        lambda x: policy.forward(x)[0],
        train_batch,
        chunk,
        lambda: policy.select_action(dict(step_obs)),
        policy.reset,
    )


def bench(runners: list[Runner], steps: int, repeats: int, n_action_steps: int) -> None:
    """Interleave the models call by call, so load from other processes hits them alike."""
    for r in runners:  # warm-up
        r.train_step()
        r.model.eval()
        r.chunk_fn()
        r.reset_fn()
    for _ in range(steps):
        for r in runners:
            r.times["train"].append(r.train_step())
    for r in runners:
        r.model.eval()
    for _ in range(repeats):
        for r in runners:
            r.timed("chunk", r.chunk_fn)
    for _ in range(repeats * n_action_steps):
        for r in runners:
            r.timed("select", r.select_fn)


def row(name: str, r: dict, base: dict | None) -> str:
    ratio = ""
    if base is not None:
        ratio = (
            f"  train x{r['sps'] / base['sps']:.2f}, chunk x{base['chunk'][0] / r['chunk'][0]:.2f} "
            f"faster vs lerobot"
        )
    return (
        f"{name:<40} {r['params'] / 1e6:7.2f}M {r['train_s']:8.3f} {r['sps']:8.1f} "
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

    print(
        f"torch {torch.__version__}, {args.threads} threads; times are medians of interleaved calls"
    )
    header = (
        f"{'model':<40} {'params':>8} {'s/step':>8} {'samp/s':>8} "
        f"{'chunk50':>8} {'chunk95':>8} {'sel/st':>7} {'sel95':>8}   (ms)"
    )
    for preset in args.presets:
        b = args.batch or DEFAULT_BATCH[preset]
        cfg = matched_config(preset)
        print(
            f"\n== preset {preset}: {cfg.image_size}px x2 cams, crop {cfg.crop_size}, "
            f"UNet {cfg.down_dims}, batch {b}, DDIM-{cfg.num_inference_steps}"
        )
        print(header)
        names = ["tracepolicy (matched)"]
        runners = [our_runner(cfg, b)]
        if not args.no_lerobot:
            names.insert(0, "lerobot DiffusionPolicy (matched)")
            runners.insert(0, lerobot_runner(cfg, b))
        own = PolicyConfig.preset(preset, instructions=["task"], trace_mode="tokens")
        if own.encoder_widths != RESNET18_WIDTHS:
            names.append(f"tracepolicy {preset} preset, enc {own.encoder_widths}")
            runners.append(our_runner(own, b))
        bench(runners, args.steps, args.repeats, cfg.n_action_steps)
        results = [r.summary(b) for r in runners]
        base = results[0] if not args.no_lerobot else None
        if base is not None and base["params"] != results[1]["params"]:
            raise RuntimeError(
                f"matched models differ: {base['params']} vs {results[1]['params']} params"
            )
        for name, result in zip(names, results, strict=True):
            print(row(name, result, None if result is base else base), flush=True)


if __name__ == "__main__":
    main()
