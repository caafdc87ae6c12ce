"""Re-query schedule timing, held traces and the failure policy with its counters."""

import numpy as np
import pytest
from tracepolicy.planners import EpisodeTraceTracker, PlanContext, Planner, Trace, TraceSchedule


class ScriptedPlanner(Planner):
    """Answers from a script keyed by the step it is asked at (from the context); logs every call."""

    name = "scripted"

    def __init__(self, failures=None):
        self.failures = failures or {}  # step -> failure kind
        self.calls = []

    def plan(self, image, instruction, context=None):
        step = context.step
        self.calls.append(step)
        if step in self.failures:
            return Trace.failed(self.failures[step], latency_s=0.5)
        pts = np.full((8, 2), step / 1000.0, np.float32)
        return Trace(pts, latency_s=0.25, repaired=(step == 30))


IMAGE = np.zeros((16, 16, 3), np.uint8)


def run_episode(planner, tracker, num_steps):
    tracker.reset()
    seen = []
    for t in range(num_steps):
        trace = tracker.step(t, lambda t=t: planner.safe_plan(IMAGE, "task", PlanContext(step=t)))
        seen.append(None if trace is None else int(round(trace.points[0, 0] * 1000)))
    return seen


def test_query_step_rule_matches_labels():
    once, every15 = TraceSchedule(None), TraceSchedule(15)
    assert [once.query_step(t) for t in (0, 1, 14, 15, 299)] == [0, 0, 0, 0, 0]
    assert [every15.query_step(t) for t in (0, 1, 14, 15, 16, 29, 30, 44, 45)] == [
        0,
        0,
        0,
        15,
        15,
        15,
        30,
        30,
        45,
    ]
    assert every15.query_steps(50) == [0, 15, 30, 45]
    assert once.query_steps(50) == [0]
    for bad in (0, -3, 2.5, True):
        with pytest.raises(ValueError, match="requery_every"):
            TraceSchedule(bad)


def test_queries_happen_exactly_at_planned_steps_and_trace_is_held():
    planner = ScriptedPlanner()
    tracker = EpisodeTraceTracker(TraceSchedule(15))
    seen = run_episode(planner, tracker, 50)
    assert planner.calls == [0, 15, 30, 45]
    assert tracker.query_log == [0, 15, 30, 45]
    # The trace at step t is the one planned at q(t): held between queries.
    assert seen == [(t // 15) * 15 for t in range(50)]
    s = tracker.stats
    assert s.queries == 4 and s.num_failures == 0 and s.repaired == 1
    assert s.latency_sum_s == pytest.approx(1.0)
    assert s.late_queries == 0

    # A new episode starts over with a query at t = 0; a single-query schedule asks once.
    planner2 = ScriptedPlanner()
    seen = run_episode(planner2, EpisodeTraceTracker(TraceSchedule(None)), 40)
    assert planner2.calls == [0] and seen == [0] * 40


def test_keep_last_holds_last_valid_trace_and_counts_failures():
    planner = ScriptedPlanner(failures={15: "timeout", 30: "unparseable"})
    tracker = EpisodeTraceTracker(TraceSchedule(15), on_failure="keep_last")
    seen = run_episode(planner, tracker, 60)
    assert seen[:45] == [0] * 45  # the t=0 trace is kept through the two failed queries
    assert seen[45:] == [45] * 15
    assert tracker.stats.failures == {"timeout": 1, "error": 0, "unparseable": 1, "invalid": 0}
    assert tracker.stats.steps_without_trace == 0


def test_none_policy_gives_no_trace_until_next_success_and_first_failure_has_no_trace():
    planner = ScriptedPlanner(failures={0: "error", 30: "timeout"})
    tracker = EpisodeTraceTracker(TraceSchedule(15), on_failure="none")
    seen = run_episode(planner, tracker, 60)
    assert seen == [None] * 15 + [15] * 15 + [None] * 15 + [45] * 15
    assert tracker.stats.steps_without_trace == 30
    assert tracker.stats.failures["error"] == 1 and tracker.stats.failures["timeout"] == 1


def test_planner_exception_becomes_counted_error():
    class Broken(Planner):
        name = "broken"

        def plan(self, image, instruction, context=None):
            raise RuntimeError("model crashed")

    tracker = EpisodeTraceTracker(TraceSchedule(10))
    planner = Broken()
    for t in range(20):
        assert tracker.step(t, lambda: planner.safe_plan(IMAGE, "x")) is None
    assert tracker.stats.failures["error"] == 2
    assert "model crashed" in Broken().safe_plan(IMAGE, "x").meta["error"]


def test_stats_aggregate_and_serialise():
    a, b = EpisodeTraceTracker(TraceSchedule(15)), EpisodeTraceTracker(TraceSchedule(15))
    run_episode(ScriptedPlanner({15: "timeout"}), a, 30)
    run_episode(ScriptedPlanner({0: "error"}), b, 30)
    total = (a.stats + b.stats).to_dict()
    assert total["queries"] == 4 and total["num_failures"] == 2
    assert total["failures"]["timeout"] == 1 and total["failures"]["error"] == 1
    assert total["latency_sum_s"] == pytest.approx(0.25 + 0.5 + 0.5 + 0.25)


def test_bad_failure_policy_is_rejected():
    with pytest.raises(ValueError, match="on_failure"):
        EpisodeTraceTracker(TraceSchedule(15), on_failure="retry")
