"""A disk cache of planner answers, so repeated evaluations never re-ask a slow planner.

Key: planner identity (name + settings), suite, task, init state, step and a hash of the image
bytes. One JSON file per key under `{cache}/planner_traces/{planner name}/`, written atomically.
Only valid traces are stored by default: a timeout or a server error is transient and is retried.
"""

from __future__ import annotations

import hashlib
import json
import os
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from tracepolicy.io import atomic_write
from tracepolicy.paths import cache_dir

from .base import PlanContext, Planner, PlanRequest, Trace, check_image


def image_hash(image: np.ndarray) -> str:
    img = np.ascontiguousarray(image)
    h = hashlib.sha256()
    h.update(f"{img.shape}|{img.dtype}".encode())
    h.update(img.tobytes())
    return h.hexdigest()


def _safe_name(name: str) -> str:
    return "".join(c if c.isalnum() or c in "-_." else "_" for c in name) or "planner"


class TraceCache:
    def __init__(self, root: str | os.PathLike | None = None):
        self.root = Path(root) if root is not None else cache_dir() / "planner_traces"

    @staticmethod
    def key(
        identity: dict[str, Any], image: np.ndarray, instruction: str, context: PlanContext | None
    ) -> str:
        ctx = context or PlanContext()
        fields = {
            "identity": identity,
            "suite": ctx.suite,
            "task_id": ctx.task_id,
            "init_state_id": ctx.init_state_id,
            "step": ctx.step,
            "instruction": instruction,
            "image": image_hash(image),
        }
        blob = json.dumps(fields, sort_keys=True, default=str).encode()
        return hashlib.sha256(blob).hexdigest()

    def path(self, planner_name: str, key: str) -> Path:
        return self.root / _safe_name(planner_name) / key[:2] / f"{key}.json"

    def get(self, planner_name: str, key: str) -> Trace | None:
        p = self.path(planner_name, key)
        try:
            with open(p) as f:
                record = json.load(f)
        except FileNotFoundError:
            return None
        except (OSError, json.JSONDecodeError):
            return None  # a damaged entry is a miss; it is overwritten by the next answer
        try:
            return Trace.from_dict(record["trace"])
        except (KeyError, ValueError, TypeError):
            return None

    def put(self, planner_name: str, key: str, trace: Trace, identity: dict[str, Any]) -> Path:
        record = {"identity": identity, "created": time.time(), "trace": trace.to_dict()}
        # Not fsynced: an entry lost in a crash is only a cache miss.
        return atomic_write(
            self.path(planner_name, key), json.dumps(record, default=str), durable=False
        )


class CachedPlanner(Planner):
    """Wraps a planner: a cache hit returns the stored trace (meta `cache_hit`) without asking it."""

    def __init__(
        self,
        planner: Planner,
        cache: TraceCache | str | os.PathLike | None = None,
        cache_failures: bool = False,
    ):
        self.planner = planner
        self.cache = cache if isinstance(cache, TraceCache) else TraceCache(cache)
        self.cache_failures = cache_failures
        self.name = planner.name
        self.max_concurrency = planner.max_concurrency
        self.needs_env = planner.needs_env
        self.hits = 0
        self.misses = 0

    def settings(self) -> dict[str, Any]:
        return self.planner.settings()

    def identity(self) -> dict[str, Any]:
        return self.planner.identity()

    def _lookup(self, req: PlanRequest) -> tuple[str, Trace | None]:
        check_image(req.image)
        key = TraceCache.key(self.identity(), req.image, req.instruction, req.context)
        hit = self.cache.get(self.name, key)
        if hit is not None and not hit.valid and not self.cache_failures:
            hit = None  # an entry stored before it would be rejected: ask again
        if hit is not None:
            self.hits += 1
            hit.meta = {**hit.meta, "cache_hit": True}
        return key, hit

    def _store(self, key: str, trace: Trace) -> None:
        if trace.valid or self.cache_failures:
            self.cache.put(self.name, key, trace, self.identity())

    def plan(
        self, image: np.ndarray, instruction: str, context: PlanContext | None = None
    ) -> Trace:
        key, hit = self._lookup(PlanRequest(image, instruction, context))
        if hit is not None:
            return hit
        self.misses += 1
        trace = self.planner.safe_plan(image, instruction, context)
        self._store(key, trace)
        return trace

    def plan_batch(self, requests: Sequence[PlanRequest]) -> list[Trace]:
        requests = list(requests)
        out: list[Trace | None] = [None] * len(requests)
        missing: list[tuple[int, str]] = []
        for i, req in enumerate(requests):
            key, hit = self._lookup(req)
            if hit is not None:
                out[i] = hit
            else:
                missing.append((i, key))
        if missing:
            self.misses += len(missing)
            answers = self.planner.plan_batch([requests[i] for i, _ in missing])
            for (i, key), trace in zip(missing, answers, strict=True):
                self._store(key, trace)
                out[i] = trace
        return out  # type: ignore[return-value]

    def close(self) -> None:
        self.planner.close()
