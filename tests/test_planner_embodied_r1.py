"""Embodied-R1 planner: parsing real-format answers, frame mapping, and the HTTP client end to end."""

import json
import time

import numpy as np
import pytest
from tracepolicy.planners import EpisodeTraceTracker, PlanContext, PlanRequest, TraceSchedule
from tracepolicy.planners.embodied_r1 import (
    VTG_PROMPT,
    EmbodiedR1Planner,
    normalized_to_vlm_pixels,
    resize_for_vlm,
    vlm_pixels_to_normalized,
    vlm_size_hw,
)
from tracepolicy.planners.embodied_r1_backends import ChatCompletionsClient, PlannerBackendError
from tracepolicy.planners.embodied_r1_parse import parse_points
from tracepolicy.planners.testing_server import ANSWERS, ChatCompletionsTestServer, Scenario

from tracepolicy.traces import resample_arc_length

BOWL = np.array(
    [
        [196, 287],
        [214, 262],
        [238, 244],
        [265, 236],
        [292, 239],
        [318, 250],
        [338, 268],
        [352, 290],
    ],
    float,
)


# ---------------------------------------------------------------- parsing


def test_parse_real_format_answer():
    p = parse_points(ANSWERS["bowl_on_plate"])
    assert p.stage == "json" and p.has_answer_tag and p.has_point_tag
    np.testing.assert_array_equal(
        p.points, BOWL
    )  # not the (196, 287)-style numbers of the reasoning


def test_parse_floats_negatives_and_fallback_stages():
    p = parse_points(ANSWERS["negatives"])
    assert p.points.shape == (8, 2) and p.points[4, 1] == -4.5 and p.points[0, 0] == 120.5
    p = parse_points(ANSWERS["no_point_tag"])
    assert p.stage == "json" and not p.has_point_tag and p.points.shape == (8, 2)
    p = parse_points(ANSWERS["no_tags"])
    assert p.stage == "regex" and p.points.shape == (8, 2) and tuple(p.points[-1]) == (310, 230)
    # Without an answer tag, coordinates in the reasoning are not taken for the answer.
    p = parse_points(ANSWERS["think_then_list"])
    assert p.points.shape == (8, 2) and tuple(p.points[0]) == (400, 200)
    p = parse_points("<answer><point>[[1e2, 2.5e1], [-.5, +3]]</point></answer>")
    np.testing.assert_array_equal(p.points, [[100, 25], [-0.5, 3]])
    p = parse_points("<answer><point>[[10, 20], [30, 40],]</point></answer>")  # broken JSON
    assert p.stage == "regex" and p.points.shape == (2, 2)


@pytest.mark.parametrize(
    "text", ["", None, ANSWERS["junk"], ANSWERS["truncated"], "<answer></answer>"]
)
def test_parse_junk_finds_nothing(text):
    p = parse_points(text)
    assert p.points is None and p.stage == "none" and p.error


def test_prompt_is_the_vtg_prompt_word_for_word():
    planner = EmbodiedR1Planner(base_url="http://127.0.0.1:9/v1")
    prompt = planner.prompt("put the bowl on the plate")
    assert prompt.startswith(
        "You are currently a robot performing robotic manipulation tasks. The task instruction is: "
        "put the bowl on the plate. Use 2D points to mark the manipulated object-centric waypoints"
    )
    assert prompt.endswith("<answer><point>[[x1, y1], [x2, y2], ..., [x8, y8]]</point></answer>.")
    assert "the number of points must be 8" in prompt
    assert prompt == VTG_PROMPT.format(instruction="put the bowl on the plate")
    assert planner.prompt("put the bowl on the plate.") == prompt  # no doubled full stop


def test_odd_counts_are_repaired_and_flagged_single_point_is_unparseable():
    planner = EmbodiedR1Planner(base_url="http://127.0.0.1:9/v1")
    for key, n in (("five_points", 5), ("twelve_points", 12)):
        trace = planner.trace_from_answer(ANSWERS[key])
        assert trace.valid and trace.repaired and trace.meta["num_points"] == n
        assert trace.points.shape == (8, 2)
        pts = np.asarray(trace.meta["points_vlm_px"]) / 504
        np.testing.assert_allclose(trace.points, resample_arc_length(pts, 8), atol=1e-6)
        np.testing.assert_allclose(trace.points[[0, -1]], pts[[0, -1]], atol=1e-6)  # ends kept
    exact = planner.trace_from_answer(ANSWERS["bowl_on_plate"])
    assert exact.valid and not exact.repaired
    single = planner.trace_from_answer(ANSWERS["single_point"])
    assert single.failure == "unparseable" and not single.valid
    junk = planner.trace_from_answer(ANSWERS["junk"])
    assert junk.failure == "unparseable" and junk.raw == ANSWERS["junk"]


# ---------------------------------------------------------------- coordinate frames


def test_vlm_size_must_be_multiple_of_28():
    assert vlm_size_hw(504) == (504, 504) and vlm_size_hw([448, 560]) == (448, 560)
    for bad in (500, [504, 500], 0):
        with pytest.raises(ValueError, match="multiples of 28"):
            vlm_size_hw(bad)


@pytest.mark.parametrize("policy_hw", [(128, 128), (256, 256), (96, 160)])
def test_vlm_frame_round_trip_through_the_real_resize(policy_hw):
    """A marker drawn in the policy image is found at the mapped place in the VLM image, and back."""
    h, w = policy_hw
    img = np.zeros((h, w, 3), np.uint8)
    x0, y0 = int(w * 0.3), int(h * 0.6)
    img[y0 : y0 + 4, x0 : x0 + 6] = 255  # covers continuous [x0, x0+6) x [y0, y0+4)
    centre_norm = np.array([(x0 + 3) / w, (y0 + 2) / h])
    vlm = resize_for_vlm(img, (504, 504))
    assert vlm.shape == (504, 504, 3)
    ys, xs = np.nonzero(vlm[..., 0].astype(float) > 127)
    found_px = np.array([xs.mean() + 0.5, ys.mean() + 0.5])  # pixel centres, continuous coords
    expected_px = normalized_to_vlm_pixels(centre_norm[None], (504, 504))[0]
    np.testing.assert_allclose(found_px, expected_px, atol=0.6)
    back = vlm_pixels_to_normalized(found_px[None], (504, 504))[0] * [w, h]
    np.testing.assert_allclose(back, [x0 + 3, y0 + 2], atol=0.25)  # policy pixels


@pytest.mark.parametrize("policy_size", [128, 256])
def test_answer_maps_to_the_same_scene_points_at_any_policy_resolution(policy_size):
    planner = EmbodiedR1Planner(base_url="http://127.0.0.1:9/v1")
    trace = planner.trace_from_answer(ANSWERS["bowl_on_plate"])
    np.testing.assert_allclose(
        trace.pixels(policy_size, policy_size), BOWL * policy_size / 504, atol=1e-3
    )


# ---------------------------------------------------------------- HTTP end to end


@pytest.fixture
def server():
    with ChatCompletionsTestServer() as srv:
        # First match wins: the special cases go before the plain "bowl" answer.
        srv.route("slow", Scenario(text=ANSWERS["bowl_on_plate"], delay_s=1.5))
        srv.route("junk", Scenario(text=ANSWERS["junk"]))
        srv.route("cream cheese", Scenario(text=ANSWERS["five_points"]))
        srv.route("broken", Scenario(status=500))
        srv.route("flaky", Scenario(text=ANSWERS["open_drawer"], fail_first=1))
        srv.route("bad request", Scenario(status=400))
        srv.route("bowl", Scenario(text=ANSWERS["bowl_on_plate"]))
        yield srv


def _planner(server, **kw):
    kw = {"timeout_s": 0.5, "max_retries": 1, "retry_backoff_s": 0.01, **kw}
    return EmbodiedR1Planner(base_url=server.base_url, **kw)


FRAME = (np.random.default_rng(0).random((128, 128, 3)) * 255).astype(np.uint8)


def test_http_request_is_what_vllm_needs(server):
    planner = _planner(server)
    trace = planner.plan(FRAME, "put the bowl on the plate")
    assert trace.valid and not trace.repaired and trace.latency_s > 0
    np.testing.assert_allclose(trace.points * 504, BOWL, atol=1e-3)
    assert "<think>" in trace.raw and trace.meta["finish_reason"] == "stop"
    (req,) = server.requests
    assert req["image_size"] == (504, 504)
    assert req["mm_processor_kwargs"] == {"min_pixels": 504 * 504, "max_pixels": 504 * 504}
    assert (
        req["temperature"] == 0.0
        and req["repetition_penalty"] == 1.05
        and req["max_tokens"] == 2048
    )
    assert req["prompt"] == planner.prompt("put the bowl on the plate")


def test_http_failures_fall_back_and_are_counted(server):
    planner = _planner(server)
    start = time.perf_counter()
    slow = planner.plan(FRAME, "slow: put the bowl on the plate")
    assert slow.failure == "timeout" and 0.4 < time.perf_counter() - start < 1.4
    broken = planner.plan(FRAME, "broken server")
    assert (
        broken.failure == "error"
        and "500" in broken.meta["error"]
        and "2 attempts" in broken.meta["error"]
    )
    assert planner.plan(FRAME, "bad request").failure == "error"
    flaky = planner.plan(FRAME, "flaky: open the drawer")  # 500 once, then answers: retried
    assert flaky.valid and flaky.meta["attempts"] == 2
    assert planner.plan(FRAME, "junk please").failure == "unparseable"
    repaired = planner.plan(FRAME, "put the cream cheese in the basket")
    assert repaired.valid and repaired.repaired

    # In an episode: re-query every 15 steps, the instruction chosen per query step.
    instructions = {
        0: "put the bowl on the plate",
        15: "slow: bowl",
        30: "broken",
        45: "junk",
        60: "cream cheese",
    }
    tracker = EpisodeTraceTracker(TraceSchedule(15), on_failure="keep_last")
    held = {}
    for t in range(75):
        trace = tracker.step(
            t, lambda t=t: planner.safe_plan(FRAME, instructions[t], PlanContext(step=t))
        )
        held[t] = trace
    assert tracker.query_log == [0, 15, 30, 45, 60]
    assert held[16] is held[0] and held[59] is held[0]  # failures keep the last valid trace
    assert held[60].repaired and held[74] is held[60]
    s = tracker.stats.to_dict()
    assert (
        s["failures"] == {"timeout": 1, "error": 1, "unparseable": 1, "invalid": 0}
        and s["repaired"] == 1
    )
    assert s["queries"] == 5


def test_connection_refused_is_an_error_not_a_crash():
    planner = EmbodiedR1Planner(
        base_url="http://127.0.0.1:9/v1", timeout_s=0.5, max_retries=1, retry_backoff_s=0.01
    )
    trace = planner.plan(FRAME, "put the bowl on the plate")
    assert trace.failure == "error" and "ConnectError" in trace.meta["error"]


def test_batch_runs_concurrently_within_the_limit(server):
    server.routes.insert(0, ("wait", Scenario(text=ANSWERS["bowl_on_plate"], delay_s=1.0)))
    reqs = [PlanRequest(FRAME, f"wait {i}", PlanContext(step=0)) for i in range(4)]
    planner = _planner(server, timeout_s=5.0, max_concurrency=4)
    start = time.perf_counter()
    out = planner.plan_batch(reqs)
    elapsed = time.perf_counter() - start
    assert all(t.valid for t in out) and elapsed < 2.5  # ~1 s in parallel, not 4 s in series
    serial = _planner(server, timeout_s=5.0, max_concurrency=1)
    start = time.perf_counter()
    serial.plan_batch(reqs[:2])
    assert time.perf_counter() - start >= 2.0


def test_command_line_asks_the_server_and_draws(server, tmp_path, capsys):
    from PIL import Image
    from tracepolicy.planners.embodied_r1 import main

    Image.fromarray(FRAME).save(tmp_path / "frame.png")
    assert ChatCompletionsClient(base_url=server.base_url).served_models() == [
        "IffYuan/Embodied-R1-3B-v1"
    ]
    args = [
        "--image",
        str(tmp_path / "frame.png"),
        "--base-url",
        server.base_url,
        "--draw",
        str(tmp_path / "d.png"),
    ]
    assert main([*args, "--instruction", "put the bowl on the plate"]) == 0
    out = json.loads(capsys.readouterr().out)
    np.testing.assert_allclose(out["points_px"], BOWL * 128 / 504, atol=0.06)
    assert np.asarray(Image.open(tmp_path / "d.png")).shape == (128, 128, 3)
    assert main([*args, "--instruction", "junk"]) == 1  # unparseable answer: non-zero exit


def test_server_rejects_an_unpinned_request(server):
    client = ChatCompletionsClient(base_url=server.base_url, pixels=None, max_retries=0)
    with pytest.raises(PlannerBackendError, match="min_pixels"):
        client.generate(resize_for_vlm(FRAME, (504, 504)), "put the bowl on the plate")
    with pytest.raises(PlannerBackendError, match="504x504"):
        ChatCompletionsClient(base_url=server.base_url, pixels=504 * 504, max_retries=0).generate(
            FRAME, "put the bowl on the plate"
        )


def test_answers_that_parse_but_lie_far_outside_the_image_are_invalid():
    planner = EmbodiedR1Planner(base_url="http://127.0.0.1:9/v1")
    huge = "<answer><point>[" + ", ".join(["[1e300, 200]"] * 8) + "]</point></answer>"
    far = "<answer><point>[" + ", ".join(["[5040, 200]"] * 8) + "]</point></answer>"
    for text in (huge, far):
        trace = planner.trace_from_answer(text)
        assert not trace.valid and trace.failure == "invalid" and trace.raw == text
