"""Min/max normalisation of actions and state to [-1, 1], kept as buffers (saved with the weights)."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np
import torch
from torch import Tensor, nn

STAT_KEYS = ("action", "state")
MIN_RANGE = 1e-6  # a constant dimension maps to -1 and back to its value


class MinMaxNormalizer(nn.Module):
    """`stats = {"action": {"min": (7,), "max": (7,)}, "state": {"min": (8,), "max": (8,)}}`."""

    def __init__(self, dims: Mapping[str, int], stats: Mapping[str, Any] | None = None):
        super().__init__()
        self.dims = dict(dims)
        for key, dim in self.dims.items():
            # NaN until stats are given (directly or through load_state_dict).
            self.register_buffer(f"{key}_min", torch.full((dim,), float("nan")))
            self.register_buffer(f"{key}_max", torch.full((dim,), float("nan")))
        if stats is not None:
            self.set_stats(stats)

    def set_stats(self, stats: Mapping[str, Any]) -> None:
        for key, dim in self.dims.items():
            if key not in stats:
                raise KeyError(
                    f"normalisation stats: missing key {key!r}; expected {list(self.dims)}"
                )
            for bound in ("min", "max"):
                if bound not in stats[key]:
                    raise KeyError(f"normalisation stats[{key!r}]: missing {bound!r}")
                value = torch.as_tensor(np.asarray(stats[key][bound], dtype=np.float32))
                if value.shape != (dim,) or not torch.isfinite(value).all():
                    raise ValueError(
                        f"normalisation stats[{key!r}][{bound!r}]: expected {dim} finite values, "
                        f"got shape {tuple(value.shape)}: {value.tolist()}"
                    )
                getattr(self, f"{key}_{bound}").copy_(value)
            if (getattr(self, f"{key}_max") < getattr(self, f"{key}_min")).any():
                raise ValueError(f"normalisation stats[{key!r}]: max < min somewhere")

    def stats(self) -> dict[str, dict[str, list[float]]]:
        return {
            key: {b: getattr(self, f"{key}_{b}").tolist() for b in ("min", "max")}
            for key in self.dims
        }

    def _bounds(self, key: str) -> tuple[Tensor, Tensor]:
        lo, hi = getattr(self, f"{key}_min"), getattr(self, f"{key}_max")
        if torch.isnan(lo).any():
            raise RuntimeError(
                f"normalisation stats for {key!r} were never set: pass stats to TracePolicy(cfg, stats) "
                "or load a checkpoint's state dict"
            )
        return lo, (hi - lo).clamp_min(MIN_RANGE)

    def normalize(self, key: str, x: Tensor) -> Tensor:
        lo, span = self._bounds(key)
        return (x - lo) / span * 2.0 - 1.0

    def unnormalize(self, key: str, x: Tensor) -> Tensor:
        lo, span = self._bounds(key)
        return (x + 1.0) * 0.5 * span + lo
