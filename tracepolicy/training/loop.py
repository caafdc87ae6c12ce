"""The training loop: data -> TracePolicy -> AdamW + cosine warmup + clipping + EMA -> checkpoints.

Multi-GPU runs under ``torchrun`` (torch DDP): every rank draws its slice of the same global batch
(``BatchIndexSampler``), gradients are averaged by DDP, rank 0 writes checkpoints and logs.
"""

from __future__ import annotations

import json
import os
import time
import uuid
from pathlib import Path
from typing import Any

import torch
import torch.distributed as dist
from diffusers.optimization import get_scheduler
from diffusers.training_utils import EMAModel
from omegaconf import DictConfig, OmegaConf
from torch import nn
from tqdm.auto import tqdm

from tracepolicy.errors import BadFileError, ConfigError, OutputExistsError
from tracepolicy.io import atomic_write
from tracepolicy.policy import PolicyConfig, TracePolicy
from tracepolicy.policy.config import GRIPPER_FRAMES
from tracepolicy.stack import software_stack
from tracepolicy.training.checkpoint import (
    load_training_state,
    read_checkpoint_config,
    remove_stale_temporaries,
    resolve_checkpoint,
    rng_state,
    save_checkpoint,
    set_rng_state,
    step_folders,
)
from tracepolicy.training.config import check_config, episode_limit, policy_config, requery_every
from tracepolicy.training.dataset import BatchIndexSampler, normalisation_stats
from tracepolicy.training.sources import (
    build_dataset,
    env_metadata,
    suite_instructions,
    suite_scene_projections,
)
from tracepolicy.training.validation import VAL_SEED, held_out_loss, split_demos, spread


class NonFiniteLossError(FloatingPointError):
    """Raised when the loss or the gradient norm stops being finite."""


class LossModule(nn.Module):
    """DDP syncs gradients through ``forward``: route ``compute_loss`` through it."""

    def __init__(self, policy: nn.Module):
        super().__init__()
        self.policy = policy

    def forward(self, batch: dict) -> torch.Tensor:
        return self.policy.compute_loss(batch)


# -- distributed -----------------------------------------------------------------------------------
def init_distributed() -> tuple[int, int, int]:
    """(rank, world size, local rank); initialises the process group under torchrun."""
    world = int(os.environ.get("WORLD_SIZE", "1"))
    if world > 1 and not dist.is_initialized():
        dist.init_process_group(backend="nccl" if torch.cuda.is_available() else "gloo")
    if dist.is_initialized():
        return dist.get_rank(), dist.get_world_size(), int(os.environ.get("LOCAL_RANK", "0"))
    return 0, 1, 0


def pick_device(name: str, local_rank: int) -> torch.device:
    if name == "auto":
        return (
            torch.device(f"cuda:{local_rank}") if torch.cuda.is_available() else torch.device("cpu")
        )
    if name == "cuda" and dist.is_initialized():
        return torch.device(f"cuda:{local_rank}")
    return torch.device(name)


def barrier() -> None:
    if dist.is_initialized():
        dist.barrier()


# -- one optimisation step -------------------------------------------------------------------------
def train_step(
    model: nn.Module,
    batch: dict,
    optimizer: torch.optim.Optimizer,
    lr_scheduler,
    grad_clip_norm: float,
    step: int,
) -> tuple[float, float]:
    """Forward, backward, clip, step. Returns (loss, grad norm); raises on a non-finite value."""
    optimizer.zero_grad(set_to_none=True)
    loss = model(batch)
    loss.backward()
    # The norm is computed after DDP's all-reduce, so every rank sees the same value and stops together.
    grad_norm = torch.nn.utils.clip_grad_norm_(model.parameters(), grad_clip_norm)
    if not (torch.isfinite(loss) and torch.isfinite(grad_norm)):
        raise NonFiniteLossError(
            f"non-finite training loss at step {step}: loss={loss.item()}, grad norm={grad_norm.item()}, "
            f"lr={lr_scheduler.get_last_lr()[0]:.3g}. Check the data (normalisation stats, NaN actions or "
            "states) or lower optim.lr; resume=true restarts from the last good checkpoint"
        )
    optimizer.step()
    lr_scheduler.step()
    return loss.item(), grad_norm.item()


# -- logging ---------------------------------------------------------------------------------------
class MetricsLogger:
    """metrics.jsonl in the run folder always; wandb in online/offline mode ($WANDB_MODE wins)."""

    def __init__(self, cfg: DictConfig, run_dir: Path, enabled: bool):
        self.enabled = enabled
        self.path = run_dir / "metrics.jsonl"
        self.mode = os.environ.get("WANDB_MODE", cfg.wandb.mode)
        self.run = None
        if enabled and self.mode != "disabled":
            import wandb

            id_file = run_dir / "wandb_id.txt"  # the same wandb run continues after resume
            run_id = id_file.read_text().strip() if id_file.is_file() else uuid.uuid4().hex[:8]
            id_file.write_text(run_id)
            self.run = wandb.init(
                mode=self.mode,
                project=cfg.wandb.project,
                entity=cfg.wandb.entity,
                name=cfg.wandb.name,
                id=run_id,
                resume="allow",
                dir=str(run_dir),
                config=OmegaConf.to_container(cfg, resolve=True),
            )

    def truncate(self, step: int) -> None:
        """Drop the lines after `step` (a run resumed there logs those steps again)."""
        if not (self.enabled and self.path.is_file()):
            return
        keep = []
        for line in self.path.read_text().splitlines():
            try:
                if json.loads(line)["step"] <= step:
                    keep.append(line + "\n")
            except (json.JSONDecodeError, KeyError, TypeError):
                pass  # the torn last line of a killed run
        atomic_write(self.path, "".join(keep))

    def log(self, step: int, metrics: dict[str, float]) -> None:
        if not self.enabled:
            return
        with self.path.open("a") as f:
            f.write(json.dumps({"step": step, **metrics}) + "\n")
        if self.run is not None:
            self.run.log(metrics, step=step)

    def close(self) -> None:
        if self.run is not None:
            self.run.finish()


def _write_resolved_config(cfg: DictConfig, run_dir: Path) -> None:
    atomic_write(run_dir / "config.yaml", OmegaConf.to_yaml(cfg, resolve=True))


def _check_resume_compatible(ckpt: Path, now: PolicyConfig) -> None:
    saved = read_checkpoint_config(ckpt)["policy"]
    now_d = now.to_dict()
    diff = sorted(k for k in now_d if saved.get(k) != now_d[k])
    if diff:
        raise ConfigError(
            f"resume=true: {ckpt} was trained with a different policy config (keys {diff}); "
            "use a new output_dir or the original overrides"
        )


def _resume_point(cfg: DictConfig, run_dir: Path, rank: int) -> Path | None:
    """The checkpoint a run continues from (None: a fresh start), refusing what would lose one.

    Checked before any data is built or any file is written: a refused run changes nothing.
    """
    ckpt = resolve_checkpoint_or_none(run_dir)
    folders = step_folders(run_dir / "checkpoints")
    if not cfg.resume:
        if ckpt is not None or folders:
            raise OutputExistsError(
                f"{run_dir} already holds checkpoints: pass resume=true to continue, or choose "
                "another output_dir"
            )
        return None
    if ckpt is None:
        if folders:  # never start over a run whose checkpoints are all damaged
            raise BadFileError(
                f"resume=true: no complete checkpoint among {[f.name for f in folders]} in "
                f"{run_dir / 'checkpoints'}; repair or remove them"
            )
        if rank == 0:
            print(f"resume=true: no checkpoint in {run_dir}; starting from step 0")
        return None
    newer = [f.name for f in folders if int(f.name) > int(ckpt.name)]
    if newer:  # incomplete folders past the resume point: saving would overwrite them
        raise BadFileError(
            f"resume=true: {run_dir / 'checkpoints'} has step folders {newer} newer than the newest "
            f"complete checkpoint {ckpt.name}, but incomplete; remove them to resume from {ckpt.name}"
        )
    # Compare the policy config now with the saved vocabulary and scene projections: both come from
    # the data and the scenes (filled in later), not from the overrides this check is about.
    saved = read_checkpoint_config(ckpt)["policy"]
    now = policy_config(
        cfg, saved.get("instructions") or [], saved.get("scene_projections") or None
    )
    _check_resume_compatible(ckpt, now)
    return ckpt


# -- the loop --------------------------------------------------------------------------------------
def train(cfg: DictConfig, run_dir: str | os.PathLike) -> Path:
    """Train as configured, writing into ``run_dir``; returns the last checkpoint folder."""
    check_config(cfg)
    rank, world, local_rank = init_distributed()
    device = pick_device(cfg.device, local_rank)
    if cfg.num_threads:
        torch.set_num_threads(int(cfg.num_threads))
    run_dir = Path(run_dir)
    ckpt = _resume_point(cfg, run_dir, rank)  # every rank checks: none waits alone
    dataset = build_dataset(cfg, rank=rank)
    if rank == 0:
        run_dir.mkdir(parents=True, exist_ok=True)
        remove_stale_temporaries(run_dir)
        _write_resolved_config(cfg, run_dir)
    # The vocabulary covers every configured task, also one left without demos (allow_short), so the policy
    # can still be evaluated on the whole suite.
    vocabulary = list(dict.fromkeys([*suite_instructions(cfg), *dataset.instructions]))
    projections = None
    if cfg.trace.mode != "none" and cfg.policy.get("trace_frame", "image") in GRIPPER_FRAMES:
        projections = suite_scene_projections(cfg, cfg.policy.trace_camera)
    pcfg = policy_config(cfg, vocabulary, projections)
    train_idx, val_idx = split_demos(
        dataset.episode_of_frame, dataset.num_episodes, cfg.val_fraction, cfg.seed
    )
    if len(val_idx):  # the normaliser sees the training demos only
        stats = normalisation_stats(
            action=dataset.action[train_idx], state=dataset.state[train_idx]
        )
        val_idx = spread(val_idx, cfg.val_samples)
    else:
        stats = dataset.stats()
    torch.manual_seed(cfg.seed)  # identical initial weights on every rank
    policy = TracePolicy(pcfg, stats).to(device)
    optimizer = torch.optim.AdamW(
        policy.parameters(),
        lr=cfg.optim.lr,
        betas=tuple(cfg.optim.betas),
        eps=cfg.optim.eps,
        weight_decay=cfg.optim.weight_decay,
    )
    lr_scheduler = get_scheduler(
        cfg.optim.scheduler,
        optimizer,
        num_warmup_steps=cfg.optim.warmup_steps,
        num_training_steps=cfg.steps,
    )
    ema = None
    if cfg.ema.enabled:
        ema = EMAModel(
            policy.parameters(),
            decay=cfg.ema.decay,
            use_ema_warmup=cfg.ema.use_warmup,
            power=cfg.ema.power,
            update_after_step=cfg.ema.update_after_step,
        )

    start_step = 0
    if ckpt is not None:
        _check_resume_compatible(ckpt, policy.cfg)
        weights, state = load_training_state(ckpt)
        policy.load_state_dict(weights)
        optimizer.load_state_dict(state["optimizer"])
        lr_scheduler.load_state_dict(state["lr_scheduler"])
        if ema is not None:
            ema.load_state_dict(state["ema"])
            ema.to(device)
        set_rng_state(state["rng"])
        start_step = int(state["step"])
        if rank == 0:
            print(f"resumed from {ckpt} at step {start_step}")

    model: nn.Module = LossModule(policy)
    if world > 1:
        model = nn.parallel.DistributedDataParallel(
            model, device_ids=[device.index] if device.type == "cuda" else None
        )
    model.train()
    sampler = BatchIndexSampler(len(train_idx), cfg.batch_size, cfg.seed, rank, world)
    metadata = {
        "train": OmegaConf.to_container(cfg, resolve=True),
        "env": env_metadata(cfg, dataset),
        "instructions": vocabulary,
        "stack": software_stack(),  # of the run that wrote the checkpoint (a resume may differ)
    }
    logger = MetricsLogger(cfg, run_dir, enabled=rank == 0)
    logger.truncate(start_step)

    def checkpoint(step: int) -> Path:
        return save_checkpoint(
            run_dir,
            step,
            policy,
            metadata,
            stats,
            ema=ema,
            training_state={
                "optimizer": optimizer.state_dict(),
                "lr_scheduler": lr_scheduler.state_dict(),
                "ema": ema.state_dict() if ema is not None else None,
                "rng": rng_state(),
                "step": step,
                "world_size": world,
            },
            keep=cfg.keep_checkpoints,
        )

    last = None
    bar = tqdm(
        total=cfg.steps,
        initial=start_step,
        desc="train",
        unit="step",
        disable=not (cfg.progress and rank == 0),
    )
    t0, samples = time.perf_counter(), 0
    try:
        end = cfg.steps if cfg.stop_after is None else min(cfg.steps, int(cfg.stop_after))
        for step in range(start_step, end):
            global_idx = train_idx[sampler.global_indices(step)]
            traces = dataset.traces_for(global_idx, sampler.augmentation_rng(step))
            local = sampler.local_slice
            batch = dataset.get_batch(
                global_idx[local], traces=(traces[0][local], traces[1][local])
            )
            loss, grad_norm = train_step(
                model, batch, optimizer, lr_scheduler, cfg.optim.grad_clip_norm, step
            )
            if ema is not None:
                ema.step(policy.parameters())
            samples += len(global_idx)
            done = step + 1
            bar.update(1)
            metrics = {}
            if done % cfg.log_every == 0 or done == cfg.steps:
                elapsed = time.perf_counter() - t0
                metrics = {
                    "loss": loss,
                    "grad_norm": grad_norm,
                    "lr": lr_scheduler.get_last_lr()[0],
                    "samples_per_s": samples / max(elapsed, 1e-9),
                }
                bar.set_postfix(loss=f"{loss:.4f}")
                t0, samples = time.perf_counter(), 0
            if len(val_idx) and rank == 0 and (done % cfg.eval_every == 0 or done == end):
                seed = cfg.seed * 1_000_003 + VAL_SEED  # the same noise at every evaluation
                metrics["val_loss"] = held_out_loss(
                    policy, dataset, val_idx, cfg.batch_size, seed, ema=ema
                )
            if metrics:
                logger.log(done, metrics)
            if done % cfg.save_every == 0 or done == end:
                if rank == 0:
                    last = checkpoint(done)
                barrier()
    finally:
        bar.close()
        logger.close()
    if rank == 0 and last is None:  # nothing left to train (resumed at the end)
        last = resolve_checkpoint(run_dir)
    return last if last is not None else run_dir / "checkpoints" / "last"


def resolve_checkpoint_or_none(run_dir: Path) -> Path | None:
    try:
        return resolve_checkpoint(run_dir)
    except FileNotFoundError:
        return None


def describe(cfg: DictConfig) -> dict[str, Any]:
    """Short summary of what a config trains (for the command line)."""
    return {
        "suite": cfg.suite.name,
        "trace": cfg.trace.mode,
        "preset": cfg.preset_name,
        "requery_every": requery_every(cfg),
        "episode_limit": episode_limit(cfg),
        "steps": cfg.steps,
        "batch_size": cfg.batch_size,
    }
