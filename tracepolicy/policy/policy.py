"""`TracePolicy`: a Diffusion Policy over (images, state, instruction, 8-point trace).

Batch keys (ARCHITECTURE.md): `images.{camera}` uint8 (B, n_obs, H, W, 3), `state` (B, n_obs, 8),
`action` (B, horizon, 7), `action_is_pad` (B, horizon), `trace` (B, 8, 2) normalised, `trace_valid` (B,),
`instruction` (list of str). Values arrive in env units; the policy normalises them itself.
"""

from __future__ import annotations

import warnings
from collections.abc import Mapping
from typing import Any

import torch
import torch.nn.functional as F
from diffusers import DDIMScheduler, DDPMScheduler
from torch import Tensor, nn

from tracepolicy.batch_keys import (
    ACTION,
    ACTION_IS_PAD,
    DROP_INSTRUCTION,
    INSTRUCTION,
    STATE,
    TRACE,
    TRACE_DEPTH,
    TRACE_VALID,
    image_key,
)
from tracepolicy.images import resize_images
from tracepolicy.policy.config import PolicyConfig
from tracepolicy.policy.encoder import ImageEncoder
from tracepolicy.policy.language import InstructionEncoder
from tracepolicy.policy.normalizer import MinMaxNormalizer
from tracepolicy.policy.trace_conditioning import (
    TraceTokenEncoder,
    draw_trace_blobs,
    draw_trace_maps,
    gripper_image_xy,
    lift_trace,
    lifted_point_features,
    lifted_trace_numbers,
    normalised_to_crop_pixels,
    overlay_rgb,
    point_features,
    raster_channels,
    trace_numbers,
)
from tracepolicy.policy.unet import ConditionalUnet1d


class TracePolicy(nn.Module):
    def __init__(
        self,
        cfg: PolicyConfig,
        stats: Mapping[str, Any] | None = None,
        encode_instructions: bool = True,  # False: a checkpoint's weights will supply them
    ):
        super().__init__()
        self.cfg = cfg
        self.normalizer = MinMaxNormalizer(
            {"action": cfg.action_dim, "state": cfg.state_dim}, stats
        )
        self.encoders = nn.ModuleDict(
            {
                cam: ImageEncoder(
                    cfg.camera_channels(cam),
                    cfg.encoder_widths,
                    cfg.encoder_blocks_per_stage,
                    cfg.encoder_group_size,
                    cfg.spatial_softmax_keypoints,
                    cfg.encoder_feature_dim,
                )
                for cam in cfg.cameras
            }
        )
        # each point's image position, plus (gripper frames) its offset at every observation step
        point_inputs = 2 + (cfg.point_dim * cfg.n_obs_steps if cfg.uses_gripper_frame else 0)
        self.trace_tokens = (
            TraceTokenEncoder(cfg.trace_points, cfg.condition_dim, point_inputs)
            if cfg.trace_mode == "tokens"
            else None
        )
        # The scenes' trace-camera projections, looked up by instruction (gripper frames only).
        self._projection_rows = {k: i for i, k in enumerate(cfg.scene_projections)}
        projections = torch.tensor(list(cfg.scene_projections.values()), dtype=torch.float32)
        self.register_buffer(
            "scene_projection_table", projections.reshape(-1, 3, 4), persistent=False
        )
        self.language = InstructionEncoder(
            cfg.language,
            cfg.instructions,
            cfg.condition_dim,
            cfg.sentence_model,
            encode=encode_instructions,
        )
        # Created only when used, so checkpoints trained without dropout keep their exact keys.
        self.no_instruction = (
            nn.Parameter(torch.zeros(self.language.dim)) if cfg.language_dropout > 0 else None
        )
        per_step = cfg.state_dim + len(cfg.cameras) * cfg.encoder_feature_dim
        global_cond_dim = cfg.n_obs_steps * per_step + self.language.dim
        if self.trace_tokens is not None:
            global_cond_dim += cfg.condition_dim
        self.unet = ConditionalUnet1d(
            cfg.action_dim,
            global_cond_dim,
            cfg.down_dims,
            cfg.kernel_size,
            cfg.n_groups,
            cfg.diffusion_step_embed_dim,
            cfg.film_scale,
            late_cond_dim=cfg.trace_number_dim if cfg.trace_late_fusion else 0,
            # + one channel with the step's position in the horizon
            local_cond_dim=cfg.trace_number_dim + 1 if cfg.trace_local_cond else 0,
        )
        # Auxiliary trace prediction from what the policy sees without the trace.
        self.trace_head = (
            nn.Sequential(
                nn.Linear(cfg.n_obs_steps * per_step + self.language.dim, 256),
                nn.Mish(),
                nn.Linear(256, cfg.trace_points * 2),
            )
            if cfg.trace_aux_weight > 0
            else None
        )
        scheduler_kwargs = dict(
            num_train_timesteps=cfg.num_train_timesteps,
            beta_start=cfg.beta_start,
            beta_end=cfg.beta_end,
            beta_schedule=cfg.beta_schedule,
            clip_sample=cfg.clip_sample,
            clip_sample_range=cfg.clip_sample_range,
            prediction_type=cfg.prediction_type,
        )
        self.train_scheduler = DDPMScheduler(**scheduler_kwargs)
        self.sample_scheduler = DDIMScheduler(**scheduler_kwargs)
        self.inference_count = 0  # chunks predicted since construction (tests, logging)
        # Sampling runs the UNet num_inference_steps times at batch 1, where per-op Python overhead
        # dominates: a TorchScript trace of the same modules (sharing their parameters, so later
        # weight updates are seen) cuts it. Set False to sample eagerly.
        self.trace_for_inference = True
        self._traced: dict[tuple, Any] = {}

    # ----- observation encoding -----
    @property
    def device(self) -> torch.device:
        return next(self.parameters()).device

    def _camera_input(
        self,
        cam: str,
        batch: Mapping[str, Any],
        random_crop: bool,
        trace: tuple[Tensor, Tensor] | None = None,
    ) -> Tensor:
        """uint8 (B, S, H, W, 3) -> resized, cropped, trace-drawn float (B*S, C, crop, crop)."""
        cfg = self.cfg
        key = image_key(cam)
        images = _tensor(batch, key, self.device)
        if images.ndim != 5 or images.shape[1] != cfg.n_obs_steps or images.shape[-1] != 3:
            raise ValueError(
                f"batch[{key!r}]: expected uint8 (B, {cfg.n_obs_steps}, H, W, 3), got {tuple(images.shape)}"
            )
        b, s, h, w, _ = images.shape
        x = images.reshape(b * s, h, w, 3)
        size, crop = cfg.image_size, cfg.crop_size
        if (h, w) != (size, size):
            x = resize_images(x.permute(0, 3, 1, 2).float(), size).permute(0, 2, 3, 1)
        if random_crop:
            offsets = torch.randint(0, size - crop + 1, (b * s, 2), device=x.device)
        else:
            offsets = torch.full((b * s, 2), (size - crop) // 2, device=x.device)
        # Gather every image's crop window in one indexing op (offsets differ per image).
        span = torch.arange(crop, device=x.device)
        rows = (offsets[:, 0:1] + span)[:, :, None]
        cols = (offsets[:, 1:2] + span)[:, None, :]
        x = x[torch.arange(b * s, device=x.device)[:, None, None], rows, cols]
        x = x.permute(0, 3, 1, 2).float() / 255.0

        if cam == cfg.trace_camera and cfg.trace_mode in ("raster", "overlay"):
            points, valid = trace if trace is not None else self._trace(batch, b)
            points = points.repeat_interleave(s, 0)
            pixels = normalised_to_crop_pixels(points, size, offsets.flip(1))
            draw = draw_trace_blobs if cfg.trace_raster_style == "blobs" else draw_trace_maps
            coverage, fraction = draw(
                pixels, valid.repeat_interleave(s, 0), crop, crop, cfg.trace_raster_width
            )
            if cfg.trace_mode == "overlay":
                x = overlay_rgb(x, coverage, fraction, cfg.trace_overlay_alpha)
                x = x * 2.0 - 1.0
            else:
                raster = raster_channels(coverage, fraction, cfg.trace_raster_channels)
                x = torch.cat([x * 2.0 - 1.0, raster], dim=1)
        else:
            x = x * 2.0 - 1.0
        # Plain NCHW: channels_last measured no faster here and its weights cannot go to safetensors.
        return x.contiguous()

    def _trace(self, batch: Mapping[str, Any], b: int) -> tuple[Tensor, Tensor]:
        points = _tensor(batch, TRACE, self.device).float()
        if points.shape != (b, self.cfg.trace_points, 2):
            raise ValueError(
                f"batch['trace']: expected normalised (B, {self.cfg.trace_points}, 2), got {tuple(points.shape)}"
            )
        valid = batch.get(TRACE_VALID)
        valid = torch.ones(b, dtype=torch.bool) if valid is None else torch.as_tensor(valid)
        valid = valid.to(self.device).bool().reshape(b)
        # A missing trace may carry NaNs: draw / embed nothing from it.
        points = torch.where(valid[:, None, None], points, torch.zeros_like(points))
        return torch.nan_to_num(points), valid

    def _scene_projections(self, batch: Mapping[str, Any]) -> Tensor:
        """The trace camera's normalised projection in each sample's scene, (B, 3, 4)."""
        rows = []
        for instruction in batch[INSTRUCTION]:
            if instruction not in self._projection_rows:
                raise KeyError(
                    f"trace_frame={self.cfg.trace_frame!r}: no scene projection for instruction "
                    f"{instruction!r}; the policy knows {sorted(self._projection_rows)}"
                )
            rows.append(self._projection_rows[instruction])
        return self.scene_projection_table[torch.tensor(rows, device=self.device)]

    def _trace_depth(self, batch: Mapping[str, Any], valid: Tensor) -> tuple[Tensor, Tensor]:
        """The first-point depths (B,) and the validity flags: a trace without a usable depth (NaN,
        <= 0) cannot be lifted and counts as no trace; its depth is set to 1 so nothing is NaN."""
        if TRACE_DEPTH not in batch:
            raise KeyError(
                "batch['trace_depth']: missing; trace_frame='gripper3d' lifts the trace with the "
                "agentview depth at its first point, (B,) metres"
            )
        depth = _tensor(batch, TRACE_DEPTH, self.device).float().reshape(-1)
        if depth.shape[0] != valid.shape[0]:
            raise ValueError(
                f"batch['trace_depth']: expected ({valid.shape[0]},), got {tuple(depth.shape)}"
            )
        usable = torch.isfinite(depth) & (depth > 0)
        return torch.where(usable, depth, torch.ones_like(depth)), valid & usable

    def conditions(
        self,
        batch: Mapping[str, Any],
        random_crop: bool = False,
        drop_trace: Tensor | None = None,
        reuse: dict | None = None,
    ) -> dict[str, Tensor | None]:
        """Everything the UNet is conditioned on: `global` (B, D), `late` (B, L) or None, `local`
        (B, horizon, L + 1) or None, and `observation` (images, state and instruction; the trace
        enters it only when drawn on an image). `drop_trace` (B bools) replaces those samples'
        traces by "no trace". `reuse`: conditions of the same batch whose observation part is
        taken as is when the trace is not drawn on the images (guidance needs both)."""
        cfg = self.cfg
        state = _tensor(batch, STATE, self.device).float()
        if state.ndim != 3 or state.shape[1:] != (cfg.n_obs_steps, cfg.state_dim):
            raise ValueError(
                f"batch['state']: expected (B, {cfg.n_obs_steps}, {cfg.state_dim}), got {tuple(state.shape)}"
            )
        b = state.shape[0]
        trace = None
        if cfg.trace_mode != "none":
            points, valid = self._trace(batch, b)
            if drop_trace is not None:
                valid = valid & ~drop_trace
            trace = (points, valid)
        if reuse is not None and cfg.trace_mode not in ("raster", "overlay"):
            observation = list(reuse["observation_parts"])
        else:
            per_step = [self.normalizer.normalize("state", state)]
            for cam, encoder in self.encoders.items():
                images = self._camera_input(cam, batch, random_crop, trace)
                features = self._inference_module(f"encoder.{cam}", encoder, images)(images)
                per_step.append(features.reshape(b, cfg.n_obs_steps, -1))
            observation = [torch.cat(per_step, dim=-1).flatten(1)]
            if self.language.mode != "none":
                observation.append(self._language(batch, b))
        parts = list(observation)
        late = local = None
        if trace is not None:
            points, valid = trace
            if cfg.uses_trace_depth:
                depth, valid = self._trace_depth(batch, valid)
                lifted = lift_trace(points, depth, self._scene_projections(batch))
                features = lifted_point_features(points, lifted, state[..., :3])
                numbers = lifted_trace_numbers(lifted, valid, state[..., :3])
            else:
                gripper = None
                if cfg.uses_gripper_frame:
                    gripper = gripper_image_xy(state[..., :3], self._scene_projections(batch))
                features = point_features(points, gripper)
                numbers = trace_numbers(points, valid, gripper)
            if self.trace_tokens is not None:
                parts.insert(1, self.trace_tokens(features, valid))
            if cfg.trace_late_fusion:
                late = numbers
            if cfg.trace_local_cond:
                phase = torch.linspace(0.0, 1.0, cfg.horizon, device=numbers.device)
                local = torch.cat(
                    [numbers[:, None].expand(-1, cfg.horizon, -1), phase.expand(b, -1)[..., None]],
                    dim=-1,
                )
        return {
            "global": torch.cat(parts, dim=-1),
            "late": late,
            "local": local,
            "observation": torch.cat(observation, dim=-1),
            "observation_parts": observation,
        }

    def global_condition(self, batch: Mapping[str, Any], random_crop: bool = False) -> Tensor:
        return self.conditions(batch, random_crop)["global"]

    def _language(self, batch: Mapping[str, Any], b: int) -> Tensor:
        cfg = self.cfg
        if INSTRUCTION not in batch:
            raise KeyError("batch['instruction']: missing (a list of B instruction strings)")
        language = self.language(list(batch[INSTRUCTION]), self.device)
        if self.no_instruction is not None:
            # batch[DROP_INSTRUCTION] (B bools) asks for the trace alone (diagnostics).
            dropped = batch.get(DROP_INSTRUCTION)
            if dropped is not None:
                dropped = torch.as_tensor(dropped, device=language.device).bool().reshape(b)
            elif self.training:
                dropped = torch.rand(b, device=language.device) < cfg.language_dropout
            if dropped is not None:
                language = torch.where(dropped[:, None], self.no_instruction, language)
        return language

    # ----- training -----
    def compute_loss(self, batch: Mapping[str, Any]) -> Tensor:
        cfg = self.cfg
        b = _batch_size(batch)
        drop_trace = None
        if self.training and cfg.trace_dropout > 0:
            drop_trace = torch.rand(b, device=self.device) < cfg.trace_dropout
        cond = self.conditions(
            batch, random_crop=self.training and cfg.crop_ratio < 1.0, drop_trace=drop_trace
        )
        action = _tensor(batch, ACTION, self.device).float()
        if action.shape[1:] != (cfg.horizon, cfg.action_dim):
            raise ValueError(
                f"batch['action']: expected (B, {cfg.horizon}, {cfg.action_dim}), got {tuple(action.shape)}"
            )
        target_action = self.normalizer.normalize("action", action)
        noise = torch.randn_like(target_action)
        steps = torch.randint(0, cfg.num_train_timesteps, (action.shape[0],), device=action.device)
        noisy = self.train_scheduler.add_noise(target_action, noise, steps)
        local = self.unet.local_features(cond["local"]) if cond["local"] is not None else None
        prediction = self.unet(
            noisy, steps, global_cond=cond["global"], late_cond=cond["late"], local=local
        )
        target = noise if cfg.prediction_type == "epsilon" else target_action
        loss = F.mse_loss(prediction, target, reduction="none")
        if cfg.mask_loss_for_padding and ACTION_IS_PAD in batch:
            keep = ~_tensor(batch, ACTION_IS_PAD, self.device).bool()
            loss = (loss * keep[..., None]).sum() / (keep.sum() * cfg.action_dim).clamp_min(1)
        else:
            loss = loss.mean()
        if self.trace_head is not None:
            loss = loss + cfg.trace_aux_weight * self.trace_prediction_loss(batch, cond)
        return loss

    def trace_prediction_loss(self, batch: Mapping[str, Any], cond: dict) -> Tensor:
        """MSE of the auxiliary head's 8 points (normalised xy) against the samples' valid traces."""
        points, valid = self._trace(batch, _batch_size(batch))
        predicted = self.trace_head(cond["observation"]).reshape(points.shape)
        error = (predicted - points).square().mean(dim=(1, 2))
        weight = valid.to(error.dtype)
        return (error * weight).sum() / weight.sum().clamp_min(1.0)

    # ----- inference -----
    @torch.inference_mode()
    def predict_action_chunk(
        self, obs_batch: Mapping[str, Any], generator: torch.Generator | None = None
    ) -> Tensor:
        """-> (B, n_action_steps, action_dim) in env units (DDIM, centre crop)."""
        cfg = self.cfg
        b = _batch_size(obs_batch)
        guided = cfg.trace_guidance != 1.0
        cond = self.conditions(obs_batch, random_crop=False)
        global_film = self.unet.global_film(cond["global"], cond["late"])
        local = self.unet.local_features(cond["local"]) if cond["local"] is not None else None
        if guided:  # the same observation without its trace, in the second half of the batch
            no_trace = torch.ones(b, dtype=torch.bool, device=self.device)
            uncond = self.conditions(obs_batch, random_crop=False, drop_trace=no_trace, reuse=cond)
            global_film = torch.cat(
                [global_film, self.unet.global_film(uncond["global"], uncond["late"])]
            )
            if local is not None:
                local = torch.cat([local, self.unet.local_features(uncond["local"])])
        if local is None:  # the traced denoiser takes a tensor: an empty one stands for "none"
            local = torch.zeros(global_film.shape[0], 0, device=self.device)
        sample = torch.randn(
            (b, cfg.horizon, cfg.action_dim), generator=generator, device=self.device
        )
        scheduler = self.sample_scheduler
        scheduler.set_timesteps(cfg.num_inference_steps, device=self.device)
        n = global_film.shape[0]
        denoiser = _Denoiser(self.unet, self.unet.local_encoders is not None)
        example = (
            sample.repeat(n // b, 1, 1),
            scheduler.timesteps[0].expand(n),
            global_film,
            local,
        )
        denoise = self._inference_module("unet", denoiser, *example)
        for t in scheduler.timesteps:
            prediction = denoise(sample.repeat(n // b, 1, 1), t.expand(n), global_film, local)
            if guided:
                with_trace, without = prediction[:b], prediction[b:]
                prediction = without + cfg.trace_guidance * (with_trace - without)
            sample = scheduler.step(prediction, t, sample, generator=generator).prev_sample
        self.inference_count += 1
        start = cfg.n_obs_steps - 1
        chunk = sample[:, start : start + cfg.n_action_steps]
        return self.normalizer.unnormalize("action", chunk)

    def _inference_module(self, name: str, module: nn.Module, *example: Tensor):
        """`module`, or under inference_mode its cached trace for these input shapes."""
        if not (self.trace_for_inference and torch.is_inference_mode_enabled()):
            return module
        key = (name, *((x.shape, x.dtype, x.device) for x in example))
        if key not in self._traced:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")  # TracerWarnings about shape-dependent branches
                self._traced[key] = torch.jit.trace(module, example, check_trace=False)
        return self._traced[key]

    def _apply(self, fn, recurse=True):
        self._traced = {}  # .to() / .float() may replace parameters: traces would hold the old ones
        return super()._apply(fn, recurse)

    def __getstate__(self) -> dict[str, Any]:
        state = dict(self.__dict__)
        state["_traced"] = {}  # deepcopy / pickle: traces belong to the original's parameters
        return state


class _Denoiser(nn.Module):
    """The UNet's sampling call with positional arguments (what torch.jit.trace takes)."""

    def __init__(self, unet: ConditionalUnet1d, has_local: bool):
        super().__init__()
        self.unet = unet
        self.has_local = has_local

    def forward(self, sample: Tensor, steps: Tensor, global_film: Tensor, local: Tensor) -> Tensor:
        return self.unet(
            sample, steps, global_film=global_film, local=local if self.has_local else None
        )


def _batch_size(batch: Mapping[str, Any]) -> int:
    """B, from the state (every batch has one; the instruction list may be absent)."""
    if STATE not in batch:
        raise KeyError(f"batch[{STATE!r}]: missing (batch keys: {sorted(batch)})")
    return int(len(batch[STATE]))


def _tensor(batch: Mapping[str, Any], key: str, device: torch.device) -> Tensor:
    if key not in batch:
        raise KeyError(f"batch[{key!r}]: missing (batch keys: {sorted(batch)})")
    return torch.as_tensor(batch[key], device=device)
