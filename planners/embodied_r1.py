"""Embodied-R1 (IffYuan/Embodied-R1-3B-v1) as a trace planner, and the generic VLM-pointer planner it is.

Coordinate frames: we resize the upright policy image ourselves to a fixed size that is a
multiple of 28 (default 504x504) and pin the processor's `min_pixels = max_pixels` to that area,
so the model's answer is in absolute pixels of exactly that image. The resize stretches the whole
image, so a continuous pixel point p in the VLM frame maps to the normalised policy point
p / (W_vlm, H_vlm), whatever the policy resolution.

To plug in another VLM, subclass `ChatVlmPlanner` and override `prompt` (and `to_normalized` if
its answers use another frame, e.g. Embodied-R1.5's 0-1000 grid), plus one yaml in configs/planner/.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from collections.abc import Sequence
from typing import Any

import numpy as np
from PIL import Image

from tracepolicy.traces import resample_arc_length

from .base import N_POINTS, PlanContext, Planner, Trace, check_image
from .embodied_r1_backends import (
    ChatCompletionsClient,
    PlannerBackendError,
    PlannerTimeout,
    TransformersBackend,
)
from .embodied_r1_parse import ParsedPoints, parse_points

# The visual trace generation (VTG) prompt of the paper's appendix and the public inference example.
VTG_PROMPT = (
    "You are currently a robot performing robotic manipulation tasks. The task instruction is: "
    "{instruction}. Use 2D points to mark the manipulated object-centric waypoints to guide the "
    "robot to successfully complete the task. You must provide the points in the order of the "
    "trajectory, and the number of points must be 8. You FIRST think about the reasoning process "
    "as an internal monologue and then provide the final answer. The reasoning process and answer "
    "are enclosed within <think> </think> and <answer> </answer> tags. The answer consists only of "
    "several coordinate points, with the overall format being: <think> reasoning process here "
    "</think><answer><point>[[x1, y1], [x2, y2], ..., [x8, y8]]</point></answer>."
)

PATCH_MULTIPLE = 28  # Qwen2.5-VL: 14-pixel patches merged 2x2


def vlm_size_hw(size: int | Sequence[int]) -> tuple[int, int]:
    """(H, W) of the VLM frame; each side must be a positive multiple of 28."""
    h, w = (size, size) if isinstance(size, int) else tuple(int(s) for s in size)
    for side in (h, w):
        if side <= 0 or side % PATCH_MULTIPLE:
            raise ValueError(
                f"vlm_size sides must be positive multiples of {PATCH_MULTIPLE} (Qwen2.5-VL patches), got {size!r}"
            )
    return h, w


def resize_for_vlm(image: np.ndarray, size_hw: tuple[int, int]) -> np.ndarray:
    """Stretch an (H, W, 3) uint8 image to the VLM frame (bicubic; PIL keeps pixel-centre alignment)."""
    h, w = size_hw
    if image.shape[:2] == (h, w):
        return np.ascontiguousarray(image)
    return np.asarray(Image.fromarray(np.ascontiguousarray(image)).resize((w, h), Image.BICUBIC))


def vlm_pixels_to_normalized(points_px: np.ndarray, size_hw: tuple[int, int]) -> np.ndarray:
    """Continuous pixel points of the VLM frame -> normalised points (valid in any policy frame)."""
    h, w = size_hw
    return (np.asarray(points_px, np.float64) / np.array([w, h], np.float64)).astype(np.float32)


def normalized_to_vlm_pixels(points_norm: np.ndarray, size_hw: tuple[int, int]) -> np.ndarray:
    h, w = size_hw
    return (np.asarray(points_norm, np.float64) * np.array([w, h], np.float64)).astype(np.float32)


def make_backend(backend: str, pixels: int, **kwargs: Any):
    if backend == "http":
        return ChatCompletionsClient(pixels=pixels, **kwargs)
    if backend == "transformers":
        return TransformersBackend(pixels=pixels, **kwargs)
    raise ValueError(f"unknown VLM backend {backend!r}; expected 'http' or 'transformers'")


class ChatVlmPlanner(Planner):
    """A VLM that answers (image, prompt) with a list of points: resize -> ask -> parse -> map -> repair.

    `backend` is "http" (OpenAI-compatible chat completions) or "transformers", or any object with
    `generate(image, prompt) -> Completion` and `settings()`. Remaining keyword arguments go to the
    backend (base_url, model, timeout_s, max_retries, max_concurrency, max_tokens, ...).
    """

    name = "vlm"

    def __init__(
        self,
        backend: Any = "http",
        vlm_size: int | Sequence[int] = 504,
        resample_always: bool = False,
        **backend_kwargs: Any,
    ):
        self.vlm_hw = vlm_size_hw(vlm_size)
        self.resample_always = resample_always
        pixels = self.vlm_hw[0] * self.vlm_hw[1]
        if isinstance(backend, str):
            self.backend_kind = backend
            self.backend = make_backend(backend, pixels, **backend_kwargs)
        else:
            self.backend_kind = type(backend).__name__
            self.backend = backend
        # Threads in plan_batch: the HTTP client's own limit, one for an in-process model.
        self.max_concurrency = int(getattr(self.backend, "max_concurrency", 1))

    # -- what a subclass changes
    def prompt(self, instruction: str) -> str:
        raise NotImplementedError

    def parse(self, text: str) -> ParsedPoints:
        return parse_points(text)

    def to_normalized(self, points_vlm: np.ndarray) -> np.ndarray:
        return vlm_pixels_to_normalized(points_vlm, self.vlm_hw)

    # -- shared machinery
    def settings(self) -> dict[str, Any]:
        return {
            "prompt": self.prompt("{instruction}"),
            "vlm_size": list(self.vlm_hw),
            "resample_always": self.resample_always,
            "backend": self.backend_kind,
            **self.backend.settings(),
        }

    def plan(
        self, image: np.ndarray, instruction: str, context: PlanContext | None = None
    ) -> Trace:
        image = check_image(image)
        vlm_image = resize_for_vlm(image, self.vlm_hw)
        prompt = self.prompt(instruction)
        meta: dict[str, Any] = {"vlm_size": list(self.vlm_hw), "policy_size": list(image.shape[:2])}
        start = time.perf_counter()
        try:
            completion = self.backend.generate(vlm_image, prompt)
        except PlannerTimeout as exc:
            return Trace.failed(
                "timeout", latency_s=time.perf_counter() - start, error=str(exc), **meta
            )
        except (PlannerBackendError, OSError) as exc:
            return Trace.failed(
                "error", latency_s=time.perf_counter() - start, error=str(exc), **meta
            )
        latency = time.perf_counter() - start
        meta.update(finish_reason=completion.finish_reason, attempts=completion.attempts)
        return self.trace_from_answer(completion.text, latency, meta)

    def trace_from_answer(
        self, text: str, latency_s: float = 0.0, meta: dict | None = None
    ) -> Trace:
        """Parse an answer into a Trace in the policy frame (normalised); 8 points, repaired if needed."""
        meta = dict(meta or {})
        parsed = self.parse(text)
        meta.update(parse_stage=parsed.stage, has_answer_tag=parsed.has_answer_tag)
        if parsed.points is None:
            return Trace.failed(
                "unparseable", raw=text, latency_s=latency_s, error=parsed.error, **meta
            )
        n = len(parsed.points)
        meta["num_points"] = n
        if n < 2:
            return Trace.failed(
                "unparseable",
                raw=text,
                latency_s=latency_s,
                error=f"{n} point(s) is not a path",
                **meta,
            )
        meta["points_vlm_px"] = parsed.points.tolist()
        norm = self.to_normalized(parsed.points)
        repaired = n != N_POINTS
        if repaired or self.resample_always:
            norm = resample_arc_length(norm, N_POINTS)
        meta["outside_image"] = int(np.sum(np.any((norm < 0) | (norm > 1), axis=1)))
        return Trace(norm, valid=True, repaired=repaired, latency_s=latency_s, raw=text, meta=meta)

    def close(self) -> None:
        self.backend.close()


class EmbodiedR1Planner(ChatVlmPlanner):
    """Embodied-R1's visual-trace answer: absolute pixels of the (pinned) image it saw."""

    name = "embodied_r1"

    def prompt(self, instruction: str) -> str:
        # The template supplies the sentence's full stop.
        return VTG_PROMPT.format(instruction=instruction.strip().rstrip("."))


def main(argv: list[str] | None = None) -> int:
    """Ask a running server once: `python -m tracepolicy.planners.embodied_r1 --image f.png --instruction ...`."""
    ap = argparse.ArgumentParser(
        prog="python -m tracepolicy.planners.embodied_r1", description=main.__doc__
    )
    ap.add_argument(
        "--image", required=True, help="an upright RGB image (PNG/JPEG), e.g. an agentview frame"
    )
    ap.add_argument("--instruction", required=True)
    ap.add_argument("--base-url", default="http://127.0.0.1:8000/v1")
    ap.add_argument("--model", default="IffYuan/Embodied-R1-3B-v1")
    ap.add_argument("--vlm-size", type=int, default=504)
    ap.add_argument("--max-tokens", type=int, default=2048)
    ap.add_argument("--timeout-s", type=float, default=300.0)
    ap.add_argument("--draw", default=None, help="write the image with the trace drawn on it here")
    args = ap.parse_args(argv)
    image = np.asarray(Image.open(args.image).convert("RGB"))
    planner = EmbodiedR1Planner(
        base_url=args.base_url,
        model=args.model,
        vlm_size=args.vlm_size,
        max_tokens=args.max_tokens,
        timeout_s=args.timeout_s,
    )
    try:
        served = planner.backend.served_models()
    except PlannerBackendError as exc:
        print(
            f"error: {exc} (is the server running at --base-url {args.base_url}?)", file=sys.stderr
        )
        return 2
    if args.model not in served:
        print(f"warning: {args.base_url} serves {served}, not {args.model!r}")
    trace = planner.plan(image, args.instruction)
    h, w = image.shape[:2]
    print(
        json.dumps(
            {
                "valid": trace.valid,
                "failure": trace.failure,
                "repaired": trace.repaired,
                "latency_s": round(trace.latency_s, 3),
                "points_normalized": trace.points.astype(float).round(4).tolist(),
                "points_px": trace.pixels(w, h).astype(float).round(1).tolist(),
                "meta": {k: v for k, v in trace.meta.items() if k != "points_vlm_px"},
                "raw": trace.raw,
            },
            indent=2,
        )
    )
    if args.draw and trace.valid:
        from tracepolicy.traces import draw_trace

        Image.fromarray(draw_trace(image, trace.points)).save(args.draw)
    return 0 if trace.valid else 1


if __name__ == "__main__":
    raise SystemExit(main())
