"""Backends that turn (resized image, prompt) into a VLM's text answer.

- `ChatCompletionsClient`: any OpenAI-compatible `/v1/chat/completions` server (what
  `vllm serve IffYuan/Embodied-R1-3B-v1` exposes). Image as a base64 PNG data URL, greedy
  decoding, `repetition_penalty`, and the processor's `min_pixels = max_pixels` pinned per request
  (vLLM's `mm_processor_kwargs`) so the model sees exactly the image we sent.
- `TransformersBackend`: the model in-process with `transformers` (an optional extra, imported
  only when this backend is built).
"""

from __future__ import annotations

import base64
import io
import os
import threading
import time
from dataclasses import dataclass, field
from typing import Any

import httpx
import numpy as np
from PIL import Image


class PlannerTimeout(Exception):
    """The backend did not answer in time."""


class PlannerBackendError(Exception):
    """The backend answered with an error (HTTP status, malformed response, connection refused)."""


@dataclass
class Completion:
    text: str
    finish_reason: str | None = None
    attempts: int = 1
    usage: dict[str, Any] = field(default_factory=dict)


def png_data_url(image: np.ndarray) -> str:
    buf = io.BytesIO()
    Image.fromarray(np.ascontiguousarray(image)).save(buf, format="PNG")
    return "data:image/png;base64," + base64.b64encode(buf.getvalue()).decode("ascii")


class ChatCompletionsClient:
    """A thread-safe chat-completions client with timeout, retries and a concurrency limit.

    Retried: connection errors, HTTP 429 and 5xx (with exponential backoff). Not retried: other
    4xx (the request is wrong) and, unless `retry_on_timeout`, timeouts (a slow model stays slow).
    """

    def __init__(
        self,
        base_url: str = "http://127.0.0.1:8000/v1",
        model: str = "IffYuan/Embodied-R1-3B-v1",
        api_key: str | None = None,
        timeout_s: float = 120.0,
        connect_timeout_s: float = 5.0,
        max_retries: int = 2,
        retry_backoff_s: float = 0.5,
        retry_on_timeout: bool = False,
        max_concurrency: int = 8,
        max_tokens: int = 2048,
        temperature: float = 0.0,
        repetition_penalty: float = 1.05,
        pixels: int | None = None,
        extra_body: dict[str, Any] | None = None,
    ):
        if max_concurrency < 1:
            raise ValueError(f"max_concurrency must be >= 1, got {max_concurrency}")
        if max_retries < 0:
            raise ValueError(f"max_retries must be >= 0, got {max_retries}")
        self.url = base_url.rstrip("/") + "/chat/completions"
        self.model = model
        self.max_retries = max_retries
        self.retry_backoff_s = retry_backoff_s
        self.retry_on_timeout = retry_on_timeout
        self.max_tokens = max_tokens
        self.temperature = temperature
        self.repetition_penalty = repetition_penalty
        self.pixels = pixels
        self.extra_body = dict(extra_body or {})
        self.timeout_s = timeout_s
        self.max_concurrency = max_concurrency
        key = api_key if api_key is not None else os.environ.get("TRACEPOLICY_VLM_API_KEY")
        headers = {"Authorization": f"Bearer {key}"} if key else {}
        self._slots = threading.BoundedSemaphore(max_concurrency)
        self._http = httpx.Client(
            headers=headers,
            timeout=httpx.Timeout(timeout_s, connect=connect_timeout_s),
            limits=httpx.Limits(
                max_connections=max_concurrency, max_keepalive_connections=max_concurrency
            ),
        )

    def settings(self) -> dict[str, Any]:
        # What changes the answer (the cache key); not the URL, timeouts or concurrency.
        return {
            "model": self.model,
            "max_tokens": self.max_tokens,
            "temperature": self.temperature,
            "repetition_penalty": self.repetition_penalty,
            "pixels": self.pixels,
            "extra_body": self.extra_body,
        }

    def served_models(self) -> list[str]:
        """Model ids the server lists at `/v1/models` (a quick check that it is up and serving ours)."""
        url = self.url.removesuffix("/chat/completions") + "/models"
        try:
            resp = self._http.get(url)
            resp.raise_for_status()
            return [m["id"] for m in resp.json()["data"]]
        except (httpx.HTTPError, ValueError, KeyError, TypeError) as exc:
            raise PlannerBackendError(
                f"{url}: cannot list models ({type(exc).__name__}: {exc})"
            ) from exc

    def request_body(self, image: np.ndarray, prompt: str) -> dict[str, Any]:
        body: dict[str, Any] = {
            "model": self.model,
            "messages": [
                {
                    "role": "user",
                    "content": [
                        {"type": "image_url", "image_url": {"url": png_data_url(image)}},
                        {"type": "text", "text": prompt},
                    ],
                }
            ],
            "temperature": self.temperature,
            "max_tokens": self.max_tokens,
            "repetition_penalty": self.repetition_penalty,
        }
        if self.pixels is not None:
            body["mm_processor_kwargs"] = {"min_pixels": self.pixels, "max_pixels": self.pixels}
        body.update(self.extra_body)
        return body

    def generate(self, image: np.ndarray, prompt: str) -> Completion:
        body = self.request_body(image, prompt)
        last_error = "no attempt made"
        for attempt in range(1, self.max_retries + 2):
            if attempt > 1:
                time.sleep(self.retry_backoff_s * 2 ** (attempt - 2))
            try:
                with self._slots:
                    resp = self._http.post(self.url, json=body)
            except httpx.TimeoutException as exc:
                last_error = f"timeout after {self.timeout_s} s ({type(exc).__name__})"
                if self.retry_on_timeout and attempt <= self.max_retries:
                    continue
                raise PlannerTimeout(f"{self.url}: {last_error}") from exc
            except httpx.TransportError as exc:
                last_error = f"{type(exc).__name__}: {exc}"
                continue
            if resp.status_code == 429 or resp.status_code >= 500:
                last_error = f"HTTP {resp.status_code}: {resp.text[:200]}"
                continue
            if resp.status_code != 200:
                raise PlannerBackendError(f"{self.url}: HTTP {resp.status_code}: {resp.text[:300]}")
            return self._completion(resp, attempt)
        raise PlannerBackendError(
            f"{self.url}: gave up after {self.max_retries + 1} attempts: {last_error}"
        )

    def _completion(self, resp: httpx.Response, attempt: int) -> Completion:
        try:
            data = resp.json()
            choice = data["choices"][0]
            text = choice["message"]["content"]
        except (ValueError, KeyError, IndexError, TypeError) as exc:
            raise PlannerBackendError(
                f"{self.url}: response is not a chat completion (expected choices[0].message.content): "
                f"{resp.text[:200]!r}"
            ) from exc
        if not isinstance(text, str):
            text = "" if text is None else str(text)
        return Completion(text, choice.get("finish_reason"), attempt, dict(data.get("usage") or {}))

    def close(self) -> None:
        self._http.close()


# Settings of the HTTP client that the one planner config (configs/planner/embodied_r1.yaml) passes to
# either backend: they mean nothing in-process and are ignored here.
HTTP_ONLY_SETTINGS = frozenset(
    {
        "base_url",
        "api_key",
        "connect_timeout_s",
        "max_retries",
        "retry_backoff_s",
        "retry_on_timeout",
        "max_concurrency",
    }
)


class TransformersBackend:
    """Embodied-R1 (a Qwen2.5-VL) in-process. Needs the optional extra: `pip install -e '.[vlm]'`.

    `model` is a hub id or a local folder (weights, processor, chat template). `timeout_s` bounds one
    generation (transformers' `max_time`); an answer that took longer is a `PlannerTimeout`, as with HTTP.
    """

    def __init__(
        self,
        model: str = "IffYuan/Embodied-R1-3B-v1",
        device_map: str = "auto",
        dtype: str = "bfloat16",
        max_tokens: int = 2048,
        repetition_penalty: float = 1.05,
        pixels: int = 504 * 504,
        timeout_s: float | None = None,
        **http_settings: Any,
    ):
        unknown = sorted(set(http_settings) - HTTP_ONLY_SETTINGS)
        if unknown:
            raise TypeError(f"TransformersBackend got unexpected settings {unknown}")
        try:
            import torch
            from transformers import AutoProcessor, Qwen2_5_VLForConditionalGeneration
        except ImportError as exc:
            raise ImportError(
                "the 'transformers' backend of the Embodied-R1 planner needs the optional extra: "
                "pip install -e '.[vlm]' (transformers>=5.4,<5.6 and accelerate), "
                "or use backend=http with a vLLM server"
            ) from exc
        self.model_name = model
        self.max_tokens = max_tokens
        self.repetition_penalty = repetition_penalty
        self.pixels = pixels
        self.timeout_s = timeout_s
        self._lock = threading.Lock()  # one generate at a time on one model
        self.processor = AutoProcessor.from_pretrained(model, min_pixels=pixels, max_pixels=pixels)
        self.model = Qwen2_5_VLForConditionalGeneration.from_pretrained(
            model, dtype=getattr(torch, dtype), device_map=device_map
        )
        self.model.eval()

    def settings(self) -> dict[str, Any]:
        return {
            "model": self.model_name,
            "max_tokens": self.max_tokens,
            "temperature": 0.0,
            "repetition_penalty": self.repetition_penalty,
            "pixels": self.pixels,
        }

    def generate(self, image: np.ndarray, prompt: str) -> Completion:
        import torch

        messages = [
            {"role": "user", "content": [{"type": "image"}, {"type": "text", "text": prompt}]}
        ]
        text = self.processor.apply_chat_template(
            messages, tokenize=False, add_generation_prompt=True
        )
        inputs = self.processor(text=[text], images=[Image.fromarray(image)], return_tensors="pt")
        # The processor must keep our size (a multiple of 28), else the answer's frame is unknown.
        grid = inputs["image_grid_thw"][0].tolist()
        patch = self.processor.image_processor.patch_size
        if [grid[1] * patch, grid[2] * patch] != list(image.shape[:2]):
            raise PlannerBackendError(
                f"processor resized the {image.shape[1]}x{image.shape[0]} image to "
                f"{grid[2] * patch}x{grid[1] * patch}; the pinned pixels={self.pixels} did not hold"
            )
        inputs = inputs.to(self.model.device)
        with self._lock, torch.inference_mode():
            start = time.perf_counter()
            out = self.model.generate(
                **inputs,
                do_sample=False,
                repetition_penalty=self.repetition_penalty,
                max_new_tokens=self.max_tokens,
                max_time=self.timeout_s,
            )
            elapsed = time.perf_counter() - start
        new_tokens = out[:, inputs["input_ids"].shape[1] :]
        if self.timeout_s is not None and elapsed > self.timeout_s:
            raise PlannerTimeout(
                f"{self.model_name}: generation took {elapsed:.2f} s, over timeout_s={self.timeout_s} "
                f"(stopped after {new_tokens.shape[1]} new tokens)"
            )
        answer = self.processor.batch_decode(new_tokens, skip_special_tokens=True)[0]
        finish = "length" if new_tokens.shape[1] >= self.max_tokens else "stop"
        return Completion(answer, finish, 1, {"completion_tokens": int(new_tokens.shape[1])})

    def close(self) -> None:
        pass
