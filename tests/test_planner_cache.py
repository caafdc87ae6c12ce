"""The disk cache: a hit skips the planner; keys separate everything that changes the answer."""

import json

import numpy as np
from tracepolicy.planners import CachedPlanner, PlanContext, Planner, PlanRequest, Trace, TraceCache


class CountingPlanner(Planner):
    name = "counting"
    max_concurrency = 4

    def __init__(self, offset=0.0, fail=False):
        self.offset, self.fail, self.calls = offset, fail, 0

    def settings(self):
        return {"offset": self.offset}

    def plan(self, image, instruction, context=None):
        self.calls += 1
        if self.fail:
            return Trace.failed("timeout", latency_s=1.0)
        v = float(image.mean()) / 255 + self.offset
        return Trace(np.full((8, 2), v, np.float32), latency_s=0.3, raw=f"answer {v}")


def _img(value):
    return np.full((32, 32, 3), value, np.uint8)


def test_cache_hit_skips_the_planner(tmp_path):
    inner = CountingPlanner()
    planner = CachedPlanner(inner, tmp_path)
    ctx = PlanContext(suite="libero_goal", task_id=3, init_state_id=7, step=15)
    first = planner.plan(_img(100), "open the drawer", ctx)
    assert inner.calls == 1 and not first.meta.get("cache_hit")
    again = CachedPlanner(CountingPlanner(), tmp_path)  # a new process: same directory
    second = again.plan(_img(100), "open the drawer", ctx)
    assert again.planner.calls == 0 and second.meta["cache_hit"]
    np.testing.assert_array_equal(first.points, second.points)
    assert second.raw == first.raw and second.latency_s == first.latency_s
    files = list(tmp_path.rglob("*.json"))
    assert len(files) == 1 and not list(tmp_path.rglob("*.tmp"))
    assert json.loads(files[0].read_text())["identity"] == inner.identity()


def test_key_changes_with_image_context_instruction_and_settings(tmp_path):
    inner = CountingPlanner()
    planner = CachedPlanner(inner, tmp_path)
    base = PlanContext(suite="libero_goal", task_id=3, init_state_id=7, step=0)
    planner.plan(_img(10), "a", base)
    variants = [
        (_img(11), "a", base),
        (_img(10), "b", base),
        (_img(10), "a", PlanContext(suite="libero_10", task_id=3, init_state_id=7, step=0)),
        (_img(10), "a", PlanContext(suite="libero_goal", task_id=4, init_state_id=7, step=0)),
        (_img(10), "a", PlanContext(suite="libero_goal", task_id=3, init_state_id=8, step=0)),
        (_img(10), "a", PlanContext(suite="libero_goal", task_id=3, init_state_id=7, step=15)),
    ]
    for img, instr, ctx in variants:
        planner.plan(img, instr, ctx)
    assert inner.calls == 1 + len(variants)
    other = CachedPlanner(CountingPlanner(offset=0.1), tmp_path)  # other settings: other key
    other.plan(_img(10), "a", base)
    assert other.planner.calls == 1


def test_failures_are_not_cached_by_default(tmp_path):
    failing = CachedPlanner(CountingPlanner(fail=True), tmp_path)
    assert failing.plan(_img(5), "x").failure == "timeout"
    assert failing.plan(_img(5), "x").failure == "timeout"
    assert failing.planner.calls == 2  # transient failure: asked again
    assert not list(tmp_path.rglob("*.json"))


def test_batch_asks_only_the_misses(tmp_path):
    inner = CountingPlanner()
    planner = CachedPlanner(inner, tmp_path)
    reqs = [PlanRequest(_img(v), "x", PlanContext(step=0)) for v in (1, 2, 3, 4)]
    planner.plan_batch(reqs[:2])
    assert inner.calls == 2
    out = planner.plan_batch(reqs)
    assert inner.calls == 4
    assert [bool(t.meta.get("cache_hit")) for t in out] == [True, True, False, False]
    assert [round(float(t.points[0, 0]) * 255) for t in out] == [1, 2, 3, 4]  # order kept


def test_damaged_entry_is_a_miss(tmp_path):
    inner = CountingPlanner()
    planner = CachedPlanner(inner, tmp_path)
    planner.plan(_img(9), "x")
    (entry,) = tmp_path.rglob("*.json")
    entry.write_text("{not json")
    assert planner.plan(_img(9), "x").valid and inner.calls == 2
    assert TraceCache(tmp_path).get("counting", entry.stem) is not None  # rewritten


class FarAwayPlanner(Planner):
    """Answers that parse but cannot be a trace of the image, until `fixed`."""

    name = "far_away"

    def __init__(self, value):
        self.value, self.calls = value, 0

    def plan(self, image, instruction, context=None):
        self.calls += 1
        return Trace(np.full((8, 2), self.value, np.float64), latency_s=0.1)


def test_implausible_answers_are_counted_failures_and_never_cached(tmp_path):
    from tracepolicy.planners import EpisodeTraceTracker, TraceSchedule
    from tracepolicy.planners.base import TRACE_MARGIN

    ctx = PlanContext(suite="libero_goal", task_id=3, init_state_id=7, step=0)
    for value in (1e300, float("nan"), 10.0, -1.0):  # inf in float32, NaN, 10x and -1x the image
        inner = FarAwayPlanner(value)
        planner = CachedPlanner(inner, tmp_path / str(value))
        trace = planner.plan(_img(10), "open the drawer", ctx)
        assert not trace.valid and trace.failure == "invalid", value
        assert "error" in trace.meta
        tracker = EpisodeTraceTracker(TraceSchedule(None))
        tracker.update(0, trace)
        assert tracker.current() is None and tracker.stats.failures["invalid"] == 1
        inner.value = 0.5  # the server is fixed: the rerun asks it again instead of a stored answer
        assert planner.plan(_img(10), "open the drawer", ctx).valid and inner.calls == 2
    # Inside the stated margin is a valid trace (points slightly off the frame are real).
    assert Trace(np.full((8, 2), 1 + TRACE_MARGIN * 0.9, np.float32)).valid


def test_a_bad_entry_cached_before_the_check_is_asked_again(tmp_path):
    ctx = PlanContext(suite="libero_goal", task_id=3, init_state_id=7, step=0)
    inner = CountingPlanner()
    planner = CachedPlanner(inner, tmp_path)
    planner.plan(_img(10), "x", ctx)
    (entry,) = list(tmp_path.rglob("*.json"))
    record = json.loads(entry.read_text())
    record["trace"]["points"] = [[12.0, 12.0]] * 8  # what an older version accepted and stored
    entry.write_text(json.dumps(record))
    again = planner.plan(_img(10), "x", ctx)
    assert again.valid and not again.meta.get("cache_hit") and inner.calls == 2
