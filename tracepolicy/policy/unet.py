"""Conditional 1-D UNet over action sequences with FiLM conditioning (Diffusion Policy style).

The conditioning vector is `[step_embedding, global_cond]`, and every residual block maps
`Mish(cond)` linearly to its FiLM scale/bias. Because Mish acts elementwise, that map splits exactly
into a part from the diffusion step and a part from the observation; all blocks' maps are stored
as two wide linear layers, so one sampling run computes the observation part once
(`global_film`) and each denoising step adds only the step part (one small matmul).
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import Tensor, nn


class SinusoidalStepEmbedding(nn.Module):
    def __init__(self, dim: int):
        super().__init__()
        half = dim // 2
        freqs = torch.exp(torch.arange(half) * -(math.log(10000.0) / (half - 1)))
        self.register_buffer("freqs", freqs, persistent=False)

    def forward(self, t: Tensor) -> Tensor:
        angles = t.float()[:, None] * self.freqs[None]
        return torch.cat([angles.sin(), angles.cos()], dim=-1)


class Conv1d(nn.Conv1d):
    """nn.Conv1d that runs small no-grad batches as one im2col matmul.

    At batch < 16 PyTorch's CPU dispatch falls back to its slow reference convolution; sampling
    runs batch 1, so this is the path that sets the action-chunk latency. Same weights, same result.
    """

    def forward(self, x: Tensor) -> Tensor:
        if (
            torch.is_grad_enabled()
            or x.shape[0] >= 16
            or x.device.type != "cpu"
            or self.stride != (1,)
        ):
            return super().forward(x)
        (k,), (pad,) = self.kernel_size, self.padding
        b, _, t = x.shape
        cols = F.pad(x, (pad, pad)).unfold(2, k, 1).transpose(1, 2).reshape(b * t, -1)
        weight = self.weight.reshape(self.out_channels, -1).t()
        out = cols @ weight if self.bias is None else torch.addmm(self.bias, cols, weight)
        return out.reshape(b, t, -1).transpose(1, 2)


class ConvTranspose1d(nn.ConvTranspose1d):
    """nn.ConvTranspose1d with the same small-batch matmul path (x^T W, then col2im by F.fold)."""

    def forward(self, x: Tensor, output_size: list[int] | None = None) -> Tensor:
        if torch.is_grad_enabled() or x.shape[0] >= 16 or x.device.type != "cpu" or output_size:
            return super().forward(x, output_size)
        (k,), (stride,), (pad,) = self.kernel_size, self.stride, self.padding
        b, c, t = x.shape
        cols = (x.transpose(1, 2) @ self.weight.reshape(c, -1)).transpose(1, 2)  # (B, O*K, T)
        t_out = (t - 1) * stride - 2 * pad + k + self.output_padding[0]
        out = F.fold(cols, (1, t_out), (1, k), stride=(1, stride), padding=(0, pad))
        out = out.reshape(b, self.out_channels, t_out)
        return out if self.bias is None else out + self.bias[:, None]


class ConvGroupNormMish(nn.Sequential):
    def __init__(self, c_in: int, c_out: int, kernel_size: int, n_groups: int):
        super().__init__(
            Conv1d(c_in, c_out, kernel_size, padding=kernel_size // 2),
            nn.GroupNorm(n_groups, c_out),
            nn.Mish(),
        )


class FiLMResBlock(nn.Module):
    """conv -> FiLM(scale, bias) -> conv, plus a (1x1-projected) residual."""

    def __init__(self, c_in: int, c_out: int, kernel_size: int, n_groups: int, film_scale: bool):
        super().__init__()
        self.c_out = c_out
        self.film_scale = film_scale
        self.film_width = 2 * c_out if film_scale else c_out
        self.conv1 = ConvGroupNormMish(c_in, c_out, kernel_size, n_groups)
        self.conv2 = ConvGroupNormMish(c_out, c_out, kernel_size, n_groups)
        self.residual = Conv1d(c_in, c_out, 1) if c_in != c_out else nn.Identity()

    def forward(self, x: Tensor, film: Tensor) -> Tensor:
        out = self.conv1(x)
        film = film.unsqueeze(-1)
        if self.film_scale:  # noqa: SIM108
            out = film[:, : self.c_out] * out + film[:, self.c_out :]
        else:
            out = out + film
        return self.conv2(out) + self.residual(x)


class ConditionalUnet1d(nn.Module):
    def __init__(
        self,
        action_dim: int,
        global_cond_dim: int,
        down_dims: list[int],
        kernel_size: int = 5,
        n_groups: int = 8,
        step_embed_dim: int = 128,
        film_scale: bool = True,
        late_cond_dim: int = 0,
        local_cond_dim: int = 0,
    ):
        """late_cond_dim > 0: a second condition vector that drives only the last blocks' FiLM
        (late fusion). local_cond_dim > 0: a per-step condition (B, T, local_cond_dim), encoded by
        two conv stacks and added to the first down block's and the last up block's feature maps."""
        super().__init__()
        self.step_encoder = nn.Sequential(
            SinusoidalStepEmbedding(step_embed_dim),
            nn.Linear(step_embed_dim, step_embed_dim * 4),
            nn.Mish(),
            nn.Linear(step_embed_dim * 4, step_embed_dim),
        )

        def block(c_in: int, c_out: int) -> FiLMResBlock:
            return FiLMResBlock(c_in, c_out, kernel_size, n_groups, film_scale)

        in_out = list(zip([action_dim, *down_dims[:-1]], down_dims, strict=True))
        self.down = nn.ModuleList()
        for i, (c_in, c_out) in enumerate(in_out):
            last = i == len(in_out) - 1
            resample = nn.Identity() if last else nn.Conv1d(c_out, c_out, 3, 2, 1)
            self.down.append(nn.ModuleList([block(c_in, c_out), block(c_out, c_out), resample]))
        self.mid = nn.ModuleList([block(down_dims[-1], down_dims[-1]) for _ in range(2)])
        self.up = nn.ModuleList()
        for c_out, c_in in reversed(in_out[1:]):
            resample = ConvTranspose1d(c_out, c_out, 4, 2, 1)
            self.up.append(nn.ModuleList([block(2 * c_in, c_out), block(c_out, c_out), resample]))
        self.final = nn.Sequential(
            ConvGroupNormMish(down_dims[0], down_dims[0], kernel_size, n_groups),
            Conv1d(down_dims[0], action_dim, 1),
        )

        self.blocks = [m for m in self.modules() if isinstance(m, FiLMResBlock)]
        self.film_widths = [b.film_width for b in self.blocks]
        # The FiLM maps of all blocks, split into their step part and their observation part.
        self.film_from_step = nn.Linear(step_embed_dim, sum(self.film_widths))
        self.film_from_obs = nn.Linear(global_cond_dim, sum(self.film_widths), bias=False)
        # Late fusion reads the last two FiLM blocks (the last up stage, or the mid blocks when the
        # UNet has a single level): their slice of the FiLM vector gets a direct linear term.
        self.late_width = sum(self.film_widths[-2:])
        self.film_from_late = (
            nn.Linear(late_cond_dim, self.late_width, bias=False) if late_cond_dim else None
        )
        self.local_encoders = (
            nn.ModuleList(
                nn.Sequential(
                    ConvGroupNormMish(local_cond_dim, down_dims[0], kernel_size, n_groups),
                    Conv1d(down_dims[0], down_dims[0], 1),
                )
                for _ in range(2)
            )
            if local_cond_dim
            else None
        )

    def global_film(self, global_cond: Tensor, late_cond: Tensor | None = None) -> Tensor:
        """The observation part of every block's FiLM vector, (B, sum(film_widths))."""
        film = self.film_from_obs(F.mish(global_cond))
        if self.film_from_late is not None:
            if late_cond is None:
                raise ValueError("this UNet was built with late fusion: pass late_cond")
            late = self.film_from_late(late_cond)
            film = torch.cat([film[:, : -self.late_width], film[:, -self.late_width :] + late], 1)
        return film

    def local_features(self, local_cond: Tensor) -> Tensor:
        """(B, T, local_cond_dim) -> the two (B, down_dims[0], T) maps added inside the UNet,
        stacked as (B, 2, down_dims[0], T); computed once per sampling run."""
        if self.local_encoders is None:
            raise ValueError("this UNet was built without a local condition")
        x = local_cond.transpose(1, 2)
        return torch.stack([enc(x) for enc in self.local_encoders], dim=1)

    def forward(
        self,
        sample: Tensor,
        timestep: Tensor,
        global_cond: Tensor | None = None,
        global_film: Tensor | None = None,
        late_cond: Tensor | None = None,
        local: Tensor | None = None,
    ) -> Tensor:
        """sample (B, T, action_dim), timestep (B,) -> prediction (B, T, action_dim).

        Pass `global_cond` (B, global_cond_dim) (and `late_cond` with late fusion) or their
        precomputed `global_film`; with a local condition, `local` from `local_features`.
        """
        if global_film is None:
            global_film = self.global_film(global_cond, late_cond)
        film = global_film + self.film_from_step(F.mish(self.step_encoder(timestep)))
        films = iter(film.split(self.film_widths, dim=1))
        if (local is None) != (self.local_encoders is None):
            raise ValueError("pass `local` exactly when the UNet has a local condition")

        x = sample.transpose(1, 2)
        skips = []
        for i, (res1, res2, downsample) in enumerate(self.down):
            x = res1(x, next(films))
            if i == 0 and local is not None:
                x = x + local[:, 0]
            x = res2(x, next(films))
            skips.append(x)
            x = downsample(x)
        for res in self.mid:
            x = res(x, next(films))
        for res1, res2, upsample in self.up:
            x = torch.cat([x, skips.pop()], dim=1)
            x = upsample(res2(res1(x, next(films)), next(films)))
        if local is not None:  # the last up stage has upsampled back to the full horizon
            x = x + local[:, 1]
        return self.final(x).transpose(1, 2)
