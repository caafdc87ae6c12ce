"""Trace planners: one interface (`Planner.plan -> Trace`), the re-query schedule, a disk cache,
and the planners `oracle`, `learned`, `embodied_r1` (built by name with `make_planner`)."""

from .base import FAILURE_KINDS, N_POINTS, PlanContext, Planner, PlanRequest, Trace
from .cache import CachedPlanner, TraceCache
from .registry import available_planners, make_planner, planner_config
from .schedule import EpisodeTraceTracker, PlannerStats, TraceSchedule

__all__ = [
    "FAILURE_KINDS",
    "N_POINTS",
    "CachedPlanner",
    "EpisodeTraceTracker",
    "PlanContext",
    "PlanRequest",
    "Planner",
    "PlannerStats",
    "Trace",
    "TraceCache",
    "TraceSchedule",
    "available_planners",
    "make_planner",
    "planner_config",
]
