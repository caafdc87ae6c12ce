"""The trace-corrupting planner wrapper: seeded noise of the asked size, point dropout, errors."""

import numpy as np
import pytest
from tracepolicy.planners import PlanContext, Planner, PlanRequest, Trace

from tracepolicy.eval.robustness import (
    CorruptedPlanner,
    drop_points,
    plot_sweep,
    sweep_levels,
    sweep_markdown,
)

IMAGE = np.zeros((128, 128, 3), np.uint8)


class DiagonalPlanner(Planner):
    name = "diagonal"

    def plan(self, image, instruction, context=None):
        t = np.linspace(0.2, 0.8, 8, dtype=np.float32)
        return Trace(np.stack([t, t], 1), latency_s=0.0)


class FailingPlanner(Planner):
    name = "failing"

    def plan(self, image, instruction, context=None):
        return Trace.failed("timeout")


def _ctx(k, step=0):
    return PlanContext(suite="libero_goal", task_id=8, init_state_id=k, step=step)


def test_noise_has_the_requested_size_in_pixels_and_is_seeded():
    clean = DiagonalPlanner().plan(IMAGE, "x").points
    wrapped = CorruptedPlanner(DiagonalPlanner(), noise_px=8.0, seed=3)
    traces = [wrapped.plan(IMAGE, "x", _ctx(k)) for k in range(200)]
    offsets_px = np.concatenate([(t.points - clean) * 128 for t in traces])
    assert offsets_px.std() == pytest.approx(8.0, rel=0.05)  # per-axis sigma in 128-px pixels
    errors = [t.meta["trace_error_px"] for t in traces]
    assert np.mean(errors) == pytest.approx(8.0 * np.sqrt(np.pi / 2), rel=0.05)  # Rayleigh mean
    # Same query -> same corruption (whatever the order); another seed or step -> another one.
    again = wrapped.plan(IMAGE, "x", _ctx(5))
    np.testing.assert_array_equal(again.points, traces[5].points)
    assert not np.allclose(wrapped.plan(IMAGE, "x", _ctx(5, step=15)).points, traces[5].points)
    other = CorruptedPlanner(DiagonalPlanner(), noise_px=8.0, seed=4).plan(IMAGE, "x", _ctx(5))
    assert not np.allclose(other.points, traces[5].points)
    batch = wrapped.plan_batch([PlanRequest(IMAGE, "x", _ctx(k)) for k in (5, 6)])
    np.testing.assert_array_equal(batch[0].points, traces[5].points)


def test_zero_corruption_is_the_identity_and_failures_pass_through():
    clean = DiagonalPlanner().plan(IMAGE, "x")
    same = CorruptedPlanner(DiagonalPlanner()).plan(IMAGE, "x", _ctx(0))
    np.testing.assert_array_equal(same.points, clean.points)
    assert same.meta["trace_error_px"] == 0.0
    failed = CorruptedPlanner(FailingPlanner(), noise_px=4).plan(IMAGE, "x", _ctx(0))
    assert not failed.valid and failed.failure == "timeout"


def test_noise_is_in_reference_frame_pixels_whatever_the_image_size():
    small = np.zeros((32, 32, 3), np.uint8)
    wrapped = CorruptedPlanner(DiagonalPlanner(), noise_px=8.0, seed=3)
    a, b = wrapped.plan(small, "x", _ctx(2)), wrapped.plan(IMAGE, "x", _ctx(2))
    np.testing.assert_array_equal(a.points, b.points)
    assert a.meta["trace_error_px"] == b.meta["trace_error_px"]


def test_trace_dropout_removes_whole_traces_at_the_asked_rate():
    wrapped = CorruptedPlanner(DiagonalPlanner(), trace_dropout=0.3, seed=1)
    traces = [wrapped.plan(IMAGE, "x", _ctx(k)) for k in range(400)]
    dropped = [t for t in traces if not t.valid]
    assert len(dropped) / 400 == pytest.approx(0.3, abs=0.06)
    assert all(t.failure == "error" and t.meta["trace_dropout"] for t in dropped)
    kept = [t for t in traces if t.valid]
    assert all(t.meta["trace_error_px"] == 0.0 for t in kept)


def test_point_dropout_keeps_the_endpoints_and_interpolates():
    pts = np.array([[0, 0], [1, 5], [2, 0], [3, 5], [4, 0], [5, 5], [6, 0], [7, 0]], np.float32)
    keep = np.array([1, 0, 1, 0, 0, 1, 0, 1], bool)
    out = drop_points(pts, keep)
    np.testing.assert_array_equal(out[keep], pts[keep])
    np.testing.assert_allclose(out[1], [1, 0])  # halfway between points 0 and 2
    np.testing.assert_allclose(out[3], [3, 5 / 3])
    wrapped = CorruptedPlanner(DiagonalPlanner(), point_dropout=0.5, seed=0)
    t = wrapped.plan(IMAGE, "x", _ctx(1))
    clean = DiagonalPlanner().plan(IMAGE, "x").points
    np.testing.assert_array_equal(t.points[[0, -1]], clean[[0, -1]])
    # On a straight evenly spaced line, interpolation restores the points exactly.
    assert t.meta["trace_error_px"] == pytest.approx(0.0, abs=1e-4)


def test_bad_levels_are_rejected():
    with pytest.raises(ValueError, match="noise_px"):
        CorruptedPlanner(DiagonalPlanner(), noise_px=-1)
    with pytest.raises(ValueError, match="point_dropout"):
        CorruptedPlanner(DiagonalPlanner(), point_dropout=1.0)
    with pytest.raises(ValueError, match="trace_dropout"):
        CorruptedPlanner(DiagonalPlanner(), trace_dropout=-0.1)
    zero = {"noise_px": 0.0, "point_dropout": 0.0, "trace_dropout": 0.0}
    assert sweep_levels([0, 4], [0.5], [0.25]) == [
        zero,
        {**zero, "noise_px": 4.0},
        {**zero, "point_dropout": 0.5},
        {**zero, "trace_dropout": 0.25},
    ]


def test_sweep_plot_and_table(tmp_path):
    levels = [
        (0, 0, 0, 0.0, 0.8),
        (8, 0, 0, 10.0, 0.5),
        (0, 0.5, 0, 3.0, 0.7),
        (0, 0, 0.5, None, 0.4),
    ]
    rows = [
        {
            "suite": "libero_goal",
            "noise_px": n,
            "point_dropout": d,
            "trace_dropout": td,
            "mean_trace_error_px": e,
            "success_rate": s,
            "ci95": [max(0, s - 0.2), min(1, s + 0.2)],
            "episodes": 10,
            "planner_failures": 0,
        }
        for n, d, td, e, s in levels
    ]
    plot_sweep({"rows": rows}, tmp_path / "s.png")
    assert (tmp_path / "s.png").stat().st_size > 5000
    md = sweep_markdown({"rows": rows})
    assert "| libero_goal | 8 | 0 | 0 | 10.0 | 50.0 | [30.0, 70.0] | 10 |" in md
    assert "| libero_goal | 0 | 0 | 0.5 | - | 40.0 | [20.0, 60.0] | 10 |" in md


def test_a_corrupted_privileged_planner_still_gets_the_env():
    class PrivilegedPlanner(DiagonalPlanner):
        name = "privileged"
        needs_env = True

    assert CorruptedPlanner(PrivilegedPlanner(), noise_px=4).needs_env
    assert not CorruptedPlanner(DiagonalPlanner(), noise_px=4).needs_env
