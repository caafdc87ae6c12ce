"""Parsing a VLM's point answer: `<answer>` -> `<point>` -> JSON -> a number-pair regex.

Embodied-R1 answers `<think>...</think><answer><point>[[x, y], ...]</point></answer>` with
absolute pixel coordinates of the image it saw. Real answers also come without tags, with
another point count, with floats or negatives, or as junk; this module says what it found.
"""

from __future__ import annotations

import json
import re
from dataclasses import dataclass

import numpy as np

_NUM = r"[-+]?(?:\d+\.\d*|\.\d+|\d+)(?:[eE][-+]?\d+)?"
# A pair "[x, y]" or "(x, y)"; also a bare "x, y" only inside an explicit <point> block.
_PAIR_BRACKETED = re.compile(rf"[\[\(]\s*({_NUM})\s*,\s*({_NUM})\s*[\]\)]")
_PAIR_BARE = re.compile(rf"({_NUM})\s*,\s*({_NUM})")


def _tag_body(text: str, tag: str) -> str | None:
    """The text inside the last <tag>...</tag> (or after an unclosed <tag>), None without the tag."""
    matches = re.findall(rf"<{tag}>(.*?)</{tag}>", text, flags=re.S | re.I)
    if matches:
        return matches[-1]
    m = re.search(rf"<{tag}>(.*)$", text, flags=re.S | re.I)  # truncated by max_tokens
    return m.group(1) if m else None


@dataclass
class ParsedPoints:
    """`points` (N, 2) float64 in the VLM's pixel frame, or None; `stage` says which step found them."""

    points: np.ndarray | None
    stage: str  # "json", "regex" or "none"
    has_answer_tag: bool
    has_point_tag: bool
    error: str | None = None


def _from_json(body: str) -> np.ndarray | None:
    try:
        value = json.loads(body.strip())
    except (json.JSONDecodeError, ValueError):
        return None
    # Accept [[x, y], ...], a single [x, y], or [{"point_2d": [x, y]}, ...]-style objects.
    if (
        isinstance(value, list)
        and len(value) == 2
        and all(isinstance(v, int | float) for v in value)
    ):
        value = [value]
    if isinstance(value, dict):
        value = [value]
    if not isinstance(value, list):
        return None
    pairs = []
    for item in value:
        if isinstance(item, dict):
            item = next((v for v in item.values() if isinstance(v, list)), None)
        if (
            not isinstance(item, list | tuple)
            or len(item) != 2
            or not all(isinstance(v, int | float) and not isinstance(v, bool) for v in item)
        ):
            return None
        pairs.append([float(item[0]), float(item[1])])
    return np.asarray(pairs, dtype=np.float64).reshape(-1, 2)


def _from_regex(body: str, allow_bare: bool) -> np.ndarray | None:
    pairs = _PAIR_BRACKETED.findall(body)
    if not pairs and allow_bare:
        pairs = _PAIR_BARE.findall(body)
    if not pairs:
        return None
    return np.asarray([[float(x), float(y)] for x, y in pairs], dtype=np.float64)


def parse_points(text: str | None) -> ParsedPoints:
    """Find the ordered point list in a VLM answer. Never raises.

    Numbers in the reasoning are ignored: without an <answer> tag, only the text after </think>
    is searched (all of it when there is no <think> block at all).
    """
    if not text or not text.strip():
        return ParsedPoints(None, "none", False, False, "empty answer")
    answer = _tag_body(text, "answer")
    has_answer = answer is not None
    if answer is None:
        # No answer tag: drop the reasoning, which quotes coordinates of its own.
        if re.search(r"</think>", text, flags=re.I):
            answer = re.split(r"</think>", text, flags=re.I)[-1]
        elif re.search(r"<think>", text, flags=re.I):
            answer = ""  # reasoning never closed: truncated, nothing to trust
        else:
            answer = text
    point = _tag_body(answer, "point")
    has_point = point is not None
    body = point if point is not None else answer
    pts = _from_json(body)
    stage = "json"
    if pts is None:
        pts, stage = _from_regex(body, allow_bare=has_point), "regex"
    if pts is None or len(pts) == 0:
        return ParsedPoints(None, "none", has_answer, has_point, "no coordinate pairs found")
    if not np.all(np.isfinite(pts)):
        return ParsedPoints(None, "none", has_answer, has_point, "non-finite coordinates")
    return ParsedPoints(pts, stage, has_answer, has_point)
