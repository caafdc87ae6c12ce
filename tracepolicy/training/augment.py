"""Trace augmentation: make training traces look like a planner's imperfect ones.

A planner's trace is off by a few pixels, may come back with fewer usable points, or not at all. The
three corruptions here are drawn per sample from a numpy ``Generator`` so a batch is reproducible from
its seed (exact resume needs no extra state).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from tracepolicy.traces import resample_arc_length


@dataclass
class TraceAugmentation:
    noise_px: float = 0.0  # std of gaussian point noise, in pixels of the policy frame
    point_dropout: float = (
        0.0  # probability that each interior point is dropped (then re-resampled)
    )
    missing_prob: float = 0.0  # probability that the whole trace is missing (trace_valid = False)

    def __post_init__(self) -> None:
        if self.noise_px < 0:
            raise ValueError(f"TraceAugmentation.noise_px={self.noise_px!r}: expected >= 0 pixels")
        for key in ("point_dropout", "missing_prob"):
            value = getattr(self, key)
            if not 0.0 <= value <= 1.0:
                raise ValueError(
                    f"TraceAugmentation.{key}={value!r}: expected a probability in [0, 1]"
                )

    @property
    def active(self) -> bool:
        return self.noise_px > 0 or self.point_dropout > 0 or self.missing_prob > 0

    def __call__(
        self, traces: np.ndarray, valid: np.ndarray, image_size: int, rng: np.random.Generator
    ) -> tuple[np.ndarray, np.ndarray]:
        """Corrupt a batch of normalised traces ``(B, n, 2)``; returns new arrays (inputs untouched)."""
        traces = np.array(traces, dtype=np.float32, copy=True)
        valid = np.array(valid, dtype=bool, copy=True)
        batch, n_points = traces.shape[:2]
        if self.point_dropout > 0:
            for b in range(batch):
                keep = rng.random(n_points) >= self.point_dropout
                keep[0] = keep[-1] = True  # the start and the goal are what a planner gets right
                if not keep.all():
                    traces[b] = resample_arc_length(traces[b][keep], n_points)
        if self.noise_px > 0:
            traces += rng.normal(0.0, self.noise_px / image_size, traces.shape).astype(np.float32)
        if self.missing_prob > 0:
            missing = rng.random(batch) < self.missing_prob
            valid &= ~missing
        traces[~valid] = 0.0  # a missing trace carries no information
        return traces, valid
