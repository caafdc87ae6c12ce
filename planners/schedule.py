"""When a planner is asked, which trace a policy sees in between, and what a failed query does.

The rule is the one the training labels follow (``tracepolicy.data.sidecar.query_step``,
docs/ARCHITECTURE.md, "Episode timing"): query at t = 0; with re-query every K steps the trace at
step t comes from the query at q(t) = (t // K) * K; with a single query q(t) = 0.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from tracepolicy.data.sidecar import query_step

from .base import FAILURE_KINDS, Trace

FAILURE_POLICIES = ("keep_last", "none")


class TraceSchedule:
    """`requery_every=None` queries once per episode; an int K re-queries every K policy steps."""

    def __init__(self, requery_every: int | None = None):
        if requery_every is not None and (
            isinstance(requery_every, bool)
            or not isinstance(requery_every, int)
            or requery_every < 1
        ):
            raise ValueError(f"requery_every must be None or an int >= 1, got {requery_every!r}")
        self.requery_every = requery_every

    def query_step(self, t: int) -> int:
        if t < 0:
            raise ValueError(f"policy step must be >= 0, got {t}")
        return query_step(t, self.requery_every)

    def is_query_step(self, t: int) -> bool:
        return self.query_step(t) == t

    def query_steps(self, num_steps: int) -> list[int]:
        """The steps at which an episode of `num_steps` policy steps queries the planner."""
        return [t for t in range(num_steps) if self.is_query_step(t)]

    def __repr__(self) -> str:
        return f"TraceSchedule(requery_every={self.requery_every})"


@dataclass
class PlannerStats:
    """Counters that evaluation results include. Add two with `+` to aggregate episodes."""

    queries: int = 0
    cache_hits: int = 0
    failures: dict[str, int] = field(default_factory=lambda: dict.fromkeys(FAILURE_KINDS, 0))
    repaired: int = 0
    latency_sum_s: float = 0.0  # planner time actually spent (cache hits excluded)
    steps_without_trace: int = (
        0  # steps at which the policy had no trace (policy `none`, or no valid one yet)
    )
    late_queries: int = 0  # queries made after their scheduled step q(t) (should stay 0)

    def record(self, trace: Trace) -> None:
        self.queries += 1
        if trace.meta.get("cache_hit"):
            self.cache_hits += 1
        else:
            self.latency_sum_s += float(trace.latency_s)
        if trace.failure is not None:
            self.failures[trace.failure] = self.failures.get(trace.failure, 0) + 1
        elif not trace.valid:  # invalid without a reason: count it as an error
            self.failures["error"] += 1
        if trace.repaired:
            self.repaired += 1

    @property
    def num_failures(self) -> int:
        return sum(self.failures.values())

    @property
    def mean_latency_s(self) -> float:
        fresh = self.queries - self.cache_hits
        return self.latency_sum_s / fresh if fresh else 0.0

    def __add__(self, other: PlannerStats) -> PlannerStats:
        kinds = set(self.failures) | set(other.failures)
        return PlannerStats(
            queries=self.queries + other.queries,
            cache_hits=self.cache_hits + other.cache_hits,
            failures={k: self.failures.get(k, 0) + other.failures.get(k, 0) for k in kinds},
            repaired=self.repaired + other.repaired,
            latency_sum_s=self.latency_sum_s + other.latency_sum_s,
            steps_without_trace=self.steps_without_trace + other.steps_without_trace,
            late_queries=self.late_queries + other.late_queries,
        )

    def to_dict(self) -> dict[str, Any]:
        return {
            "queries": self.queries,
            "cache_hits": self.cache_hits,
            "failures": dict(self.failures),
            "num_failures": self.num_failures,
            "repaired": self.repaired,
            "latency_sum_s": self.latency_sum_s,
            "mean_latency_s": self.mean_latency_s,
            "steps_without_trace": self.steps_without_trace,
            "late_queries": self.late_queries,
        }


class EpisodeTraceTracker:
    """Per-episode state: asks when to query, holds the trace between queries, applies the failure policy.

    Loop shape (one env):
        tracker.reset()
        for t in range(T):
            if tracker.needs_query(t):
                tracker.update(t, planner.safe_plan(image, instruction, ctx))
            trace = tracker.current()       # Trace or None (-> trace_valid = False)
    With parallel envs, gather the requests of every env whose tracker `needs_query(t)`, call
    `planner.plan_batch`, then `update` each tracker.

    failure policy: `keep_last` keeps the last valid trace of the episode when a query fails;
    `none` gives the policy no trace until the next successful query.
    """

    def __init__(
        self,
        schedule: TraceSchedule,
        on_failure: str = "keep_last",
        stats: PlannerStats | None = None,
    ):
        if on_failure not in FAILURE_POLICIES:
            raise ValueError(f"on_failure must be one of {FAILURE_POLICIES}, got {on_failure!r}")
        self.schedule = schedule
        self.on_failure = on_failure
        self.stats = stats if stats is not None else PlannerStats()
        self.reset()

    def reset(self) -> None:
        self._current: Trace | None = None
        self._last_valid: Trace | None = None
        self._last_query_step: int | None = None
        self.query_log: list[int] = []  # steps at which queries were made this episode

    def needs_query(self, t: int) -> bool:
        return self.schedule.query_step(t) != self._last_query_step

    def update(self, t: int, trace: Trace) -> Trace | None:
        """Record the answer of the query made for step t; returns the trace the policy now holds."""
        q = self.schedule.query_step(t)
        if q != t:
            # A harness that only sees frames at chunk boundaries queries late: the trace then
            # describes the scene at t, not at q(t) as the labels do. Allowed, but counted.
            self.stats.late_queries += 1
        self._last_query_step = q
        self.query_log.append(t)
        self.stats.record(trace)
        if trace.valid:
            self._current = self._last_valid = trace
        elif self.on_failure == "keep_last":
            self._current = self._last_valid
        else:
            self._current = None
        return self._current

    def current(self) -> Trace | None:
        return self._current

    def step(self, t: int, query: Callable[[], Trace]) -> Trace | None:
        """Query if the schedule says so (`query` returns the planner's Trace), then return the held trace."""
        if self.needs_query(t):
            self.update(t, query())
        if self._current is None:
            self.stats.steps_without_trace += 1
        return self._current
