"""Per-camera image encoder: a ResNet-18-style trunk with GroupNorm, then spatial-softmax keypoints.

Written from scratch (no pretrained weights are reachable) with configurable widths, so the CPU preset
can use a narrow trunk; `widths=[64, 128, 256, 512]` is torchvision's ResNet-18 layout with every
BatchNorm replaced by GroupNorm(channels // 16), as in Diffusion Policy.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import Tensor, nn


def group_norm(channels: int, group_size: int) -> nn.GroupNorm:
    return nn.GroupNorm(max(1, channels // group_size), channels)


class BasicBlock(nn.Module):
    def __init__(self, c_in: int, c_out: int, stride: int, group_size: int):
        super().__init__()
        self.conv1 = nn.Conv2d(c_in, c_out, 3, stride, 1, bias=False)
        self.norm1 = group_norm(c_out, group_size)
        self.conv2 = nn.Conv2d(c_out, c_out, 3, 1, 1, bias=False)
        self.norm2 = group_norm(c_out, group_size)
        self.shortcut = nn.Identity()
        if stride != 1 or c_in != c_out:
            self.shortcut = nn.Sequential(
                nn.Conv2d(c_in, c_out, 1, stride, bias=False), group_norm(c_out, group_size)
            )

    def forward(self, x: Tensor) -> Tensor:
        # In-place adds/ReLUs on GroupNorm outputs are safe (GroupNorm's backward keeps its input).
        out = F.relu_(self.norm1(self.conv1(x)))
        out = self.norm2(self.conv2(out))
        return F.relu_(out.add_(self.shortcut(x)))


class SpatialSoftmax(nn.Module):
    """1x1 conv to K keypoint maps; each map's softmax-weighted mean (x, y) in [-1, 1]."""

    def __init__(self, channels: int, keypoints: int):
        super().__init__()
        self.keypoints = nn.Conv2d(channels, keypoints, 1)

    def forward(self, x: Tensor) -> Tensor:
        maps = self.keypoints(x)
        n, k, h, w = maps.shape
        ys = torch.linspace(-1.0, 1.0, h, device=x.device, dtype=maps.dtype)
        xs = torch.linspace(-1.0, 1.0, w, device=x.device, dtype=maps.dtype)
        grid = torch.stack(torch.meshgrid(xs, ys, indexing="xy"), dim=-1).reshape(h * w, 2)
        attention = maps.reshape(n, k, h * w).softmax(dim=-1)
        return (attention @ grid).reshape(n, 2 * k)


class ImageEncoder(nn.Module):
    """(N, C, H, W) float images -> (N, feature_dim) features."""

    def __init__(
        self,
        in_channels: int,
        widths: list[int],
        blocks_per_stage: int = 2,
        group_size: int = 16,
        keypoints: int = 32,
        feature_dim: int = 64,
    ):
        super().__init__()
        stem = widths[0]
        layers: list[nn.Module] = [
            nn.Conv2d(in_channels, stem, 7, 2, 3, bias=False),
            group_norm(stem, group_size),
            nn.ReLU(inplace=True),
            nn.MaxPool2d(3, 2, 1),
        ]
        c_in = stem
        for stage, width in enumerate(widths):
            for i in range(blocks_per_stage):
                stride = 2 if stage > 0 and i == 0 else 1
                layers.append(BasicBlock(c_in, width, stride, group_size))
                c_in = width
        self.trunk = nn.Sequential(*layers)
        self.pool = SpatialSoftmax(c_in, keypoints)
        self.out = nn.Linear(2 * keypoints, feature_dim)

    def forward(self, images: Tensor) -> Tensor:
        return F.relu(self.out(self.pool(self.trunk(images))))
