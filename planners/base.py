"""The planner interface: (upright image, instruction, context) -> an 8-point trace.

Every planner (oracle, learned, Embodied-R1, any other VLM) returns a `Trace` whose points are
normalised upright xy in the agentview frame, so the policy frame of any resolution is
`pixel = points * (W, H)`. Expected failures (timeouts, server errors, unparseable answers) are
returned as an invalid `Trace` with `failure` set, never raised, so a rollout never crashes.
"""

from __future__ import annotations

import abc
import time
from collections.abc import Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from typing import Any

import numpy as np

N_POINTS = 8
# The failure kinds the schedule counts; a planner reports one of them in `Trace.failure`.
# `invalid`: an answer that parsed but whose points are not finite or lie far outside the image.
FAILURE_KINDS = ("timeout", "error", "unparseable", "invalid")
# A valid trace's normalised points lie within this margin of the image, [-m, 1 + m] on each axis:
# traces may leave the frame a little (objects near the border), never by half an image or more.
TRACE_MARGIN = 0.5


def implausible_points(points: np.ndarray) -> str | None:
    """Why normalised points cannot be a trace of this image (None: they can)."""
    pts = np.asarray(points, dtype=np.float64)
    if not np.isfinite(pts).all():
        return "non-finite points"
    lo, hi = float(pts.min()), float(pts.max())
    if lo < -TRACE_MARGIN or hi > 1 + TRACE_MARGIN:
        return (
            f"points span [{lo:.3g}, {hi:.3g}] in normalised image coordinates; a trace must lie "
            f"within [{-TRACE_MARGIN}, {1 + TRACE_MARGIN}]"
        )
    return None


@dataclass
class Trace:
    """A planned trace. `points` is float32 (8, 2), normalised upright xy (x = column, y = row)."""

    points: np.ndarray
    valid: bool = True
    repaired: bool = False  # the planner's answer had a point count other than 8 and was resampled
    latency_s: float = 0.0
    raw: str | None = None  # the planner's raw output (e.g. the VLM's text)
    meta: dict[str, Any] = field(default_factory=dict)
    failure: str | None = None  # None, or one of FAILURE_KINDS

    def __post_init__(self):
        raw_pts = np.asarray(self.points, dtype=np.float64)  # before float32 turns 1e300 into inf
        if raw_pts.shape != (N_POINTS, 2):
            raise ValueError(f"Trace.points must have shape ({N_POINTS}, 2), got {raw_pts.shape}")
        with np.errstate(over="ignore", invalid="ignore"):  # checked just below
            self.points = raw_pts.astype(np.float32)
        if self.valid and self.failure is None:
            # Every planner's answer passes here, so no implausible trace is ever used or cached.
            why = implausible_points(raw_pts)
            if why is not None:
                self.failure = "invalid"
                self.meta = {**self.meta, "error": why}
        if self.failure is not None and self.failure not in FAILURE_KINDS:
            raise ValueError(
                f"Trace.failure must be one of {FAILURE_KINDS} or None, got {self.failure!r}"
            )
        if self.failure is not None:
            self.valid = False

    @classmethod
    def failed(cls, kind: str, *, raw: str | None = None, latency_s: float = 0.0, **meta) -> Trace:
        """An invalid trace recording why the planner failed (points are zeros, never to be used)."""
        return cls(
            points=np.zeros((N_POINTS, 2), np.float32),
            valid=False,
            latency_s=latency_s,
            raw=raw,
            meta=meta,
            failure=kind,
        )

    def pixels(self, width: int, height: int) -> np.ndarray:
        """The points in continuous pixel coordinates of a (height, width) image."""
        return self.points * np.array([width, height], np.float32)

    def to_dict(self) -> dict[str, Any]:
        return {
            "points": self.points.tolist(),
            "valid": self.valid,
            "repaired": self.repaired,
            "latency_s": self.latency_s,
            "raw": self.raw,
            "meta": self.meta,
            "failure": self.failure,
        }

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> Trace:
        return cls(
            points=np.asarray(d["points"], np.float32),
            valid=bool(d["valid"]),
            repaired=bool(d.get("repaired", False)),
            latency_s=float(d.get("latency_s", 0.0)),
            raw=d.get("raw"),
            meta=dict(d.get("meta") or {}),
            failure=d.get("failure"),
        )


@dataclass
class PlanContext:
    """Where a query comes from. `env` (and `sim_state`) are only for privileged planners (the oracle)."""

    env: Any = None
    suite: str | None = None
    task_id: int | None = None
    init_state_id: int | None = None
    step: int = 0
    # The flattened MuJoCo state at the query, for privileged planners whose env lives in another process.
    sim_state: np.ndarray | None = None


@dataclass
class PlanRequest:
    """One query in a batch (e.g. one per parallel environment)."""

    image: np.ndarray
    instruction: str
    context: PlanContext | None = None


def check_image(image: np.ndarray) -> np.ndarray:
    """Planner inputs are (H, W, 3) uint8 upright images; anything else is a caller bug."""
    img = np.asarray(image)
    if img.ndim != 3 or img.shape[2] != 3 or img.dtype != np.uint8:
        raise ValueError(
            f"planner image must be an (H, W, 3) uint8 upright array, got shape {img.shape} dtype {img.dtype}"
        )
    return img


class Planner(abc.ABC):
    """Base class. Subclasses set `name` and implement `plan`; `settings()` feeds the cache key."""

    name: str = "planner"
    # Privileged planners (the oracle) read the simulator through `PlanContext.env`; the eval
    # harness then hands them one env at a time and restores its state afterwards.
    needs_env: bool = False
    # Upper bound on concurrent queries in `plan_batch` (a remote server's capacity, say).
    max_concurrency: int = 1

    @abc.abstractmethod
    def plan(
        self, image: np.ndarray, instruction: str, context: PlanContext | None = None
    ) -> Trace:
        """Plan a trace for one upright (H, W, 3) uint8 image."""

    def plan_batch(self, requests: Sequence[PlanRequest]) -> list[Trace]:
        """Plan many queries; by default concurrently in threads (right for I/O-bound planners).

        One failing query never sinks the batch: its exception becomes an `error` trace.
        """
        requests = list(requests)
        if len(requests) <= 1 or self.max_concurrency <= 1:
            return [self.safe_plan(r.image, r.instruction, r.context) for r in requests]
        workers = min(self.max_concurrency, len(requests))
        with ThreadPoolExecutor(
            max_workers=workers, thread_name_prefix=f"plan-{self.name}"
        ) as pool:
            return list(
                pool.map(lambda r: self.safe_plan(r.image, r.instruction, r.context), requests)
            )

    def settings(self) -> dict[str, Any]:
        """Everything that changes the planner's answers (for the cache key). JSON-serialisable."""
        return {}

    def identity(self) -> dict[str, Any]:
        return {"name": self.name, "settings": self.settings()}

    def safe_plan(
        self, image: np.ndarray, instruction: str, context: PlanContext | None = None
    ) -> Trace:
        """`plan`, with any unexpected exception turned into a counted `error` trace."""
        start = time.perf_counter()
        try:
            return self.plan(image, instruction, context)
        except Exception as exc:  # a rollout must survive a broken planner
            return Trace.failed(
                "error", latency_s=time.perf_counter() - start, error=f"{type(exc).__name__}: {exc}"
            )

    def close(self) -> None:  # noqa: B027 - an optional hook, not abstract
        """Release connections or models (optional)."""
