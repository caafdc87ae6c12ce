"""A real HTTP server speaking the OpenAI chat-completions protocol, for tests and dry runs.

It validates requests the way a vLLM server would need them (a model name, one user turn with a
base64 image data URL and text, the pinned processor pixels) and answers with Embodied-R1-style
text chosen by a keyword of the prompt: realistic answers with `<think>` reasoning, malformed ones
(other point counts, missing tags, junk, truncated), a slow one (client timeout) or an HTTP error.

    with ChatCompletionsTestServer() as server:
        server.route("bowl", Scenario(text=ANSWERS["bowl_on_plate"]))
        planner = EmbodiedR1Planner(base_url=server.base_url)
"""

from __future__ import annotations

import argparse
import base64
import io
import json
import threading
import time
from dataclasses import dataclass
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from typing import Any

from PIL import Image

# Answers in the style Embodied-R1-3B emits, in pixels of a 504x504 frame.
ANSWERS: dict[str, str] = {
    "bowl_on_plate": (
        "<think>The task is to put the bowl on the plate. The black bowl sits on the left half of the "
        "table, roughly at (196, 287), and the plate is on the right near (352, 301). The bowl has to "
        "be lifted a little, carried to the right over the table and lowered onto the centre of the "
        "plate, so the waypoints rise slightly and then come down on the plate.</think>"
        "<answer><point>[[196, 287], [214, 262], [238, 244], [265, 236], [292, 239], [318, 250], "
        "[338, 268], [352, 290]]</point></answer>"
    ),
    "open_drawer": (
        "<think>The drawer handle of the cabinet is at about (287, 210). Opening the drawer means "
        "pulling the handle straight towards the robot, which in the image moves it down and slightly "
        "to the left.</think><answer><point>[[287.5, 210.0], [285.1, 219.4], [282.6, 228.9], "
        "[280.2, 238.3], [277.8, 247.7], [275.3, 257.2], [272.9, 266.6], [270.4, 276.0]]</point></answer>"
    ),
    # Floats and a negative coordinate (the path leaves the image at the top edge).
    "negatives": (
        "<think>The bottle must be lifted high, above the top border of the view.</think>"
        "<answer><point>[[120.5, 60.25], [118.0, 40.0], [116.2, 22.7], [114.9, 8.1], [113.0, -4.5], "
        "[111.6, -12.0], [110.2, -18.8], [109.0, -24.0]]</point></answer>"
    ),
    "five_points": (
        "<think>Move the cream cheese box into the basket.</think><answer><point>[[100, 400], "
        "[150, 350], [200, 320], [250, 310], [300, 305]]</point></answer>"
    ),
    "twelve_points": (
        "<think>Push the plate to the front of the stove.</think><answer><point>"
        + json.dumps([[50 + 20 * i, 250 + 5 * i] for i in range(12)])
        + "</point></answer>"
    ),
    "no_point_tag": (
        "<think>Put the wine bottle on top of the cabinet.</think><answer>[[300, 350], [305, 320], "
        "[310, 290], [312, 260], [313, 230], [312, 200], [310, 170], [309, 150]]</answer>"
    ),
    "no_tags": (
        "The object-centric waypoints are (240, 300), (250, 290), (260, 280), (270, 270), "
        "(280, 260), (290, 250), (300, 240), (310, 230)."
    ),
    "think_then_list": (
        "<think>The bowl at [10, 10] is the wrong one; take the one near the stove.</think> "
        "[[400, 200], [390, 210], [380, 220], [370, 230], [360, 240], [350, 250], [340, 260], [330, 270]]"
    ),
    "single_point": "<think>Press the stove knob.</think><answer><point>[[250, 330]]</point></answer>",
    "junk": "I'm sorry, I can't determine the waypoints for this image.",
    "truncated": (
        "<think>The task is to put the cream cheese in the bowl. First I locate the cream cheese box, "
        "it is at [[210, 300]] near the front edge, then the bowl is"
    ),
}


@dataclass
class Scenario:
    """How the server answers a matching request."""

    text: str | None = None  # the assistant's content (None with an error status)
    status: int = 200
    delay_s: float = 0.0  # sleep before answering (beyond the client's timeout -> a timeout)
    finish_reason: str = "stop"
    fail_first: int = 0  # answer HTTP 500 to the first N matching requests, then normally


class _Handler(BaseHTTPRequestHandler):
    server: _Server

    def log_message(self, *args):  # keep test output clean
        pass

    def _send(self, status: int, payload: dict[str, Any]) -> None:
        body = json.dumps(payload).encode()
        try:
            self.send_response(status)
            self.send_header("Content-Type", "application/json")
            self.send_header("Content-Length", str(len(body)))
            self.end_headers()
            self.wfile.write(body)
        except (BrokenPipeError, ConnectionResetError):
            pass  # the client gave up (timeout): nothing to deliver

    def _error(self, status: int, message: str) -> None:
        self._send(
            status,
            {"object": "error", "message": message, "type": "BadRequestError", "code": status},
        )

    def do_GET(self):
        if self.path.rstrip("/") == "/v1/models":
            self._send(
                200,
                {"object": "list", "data": [{"id": self.server.owner.model, "object": "model"}]},
            )
        else:
            self._error(404, f"no route {self.path}")

    def do_POST(self):
        if self.path.rstrip("/") != "/v1/chat/completions":
            return self._error(404, f"no route {self.path}")
        try:
            body = json.loads(self.rfile.read(int(self.headers.get("Content-Length", 0))))
        except (ValueError, json.JSONDecodeError):
            return self._error(400, "request body is not JSON")
        owner = self.server.owner
        try:
            summary = owner.validate(body)
        except ValueError as exc:
            return self._error(400, str(exc))
        scenario, calls = owner.pick(summary["prompt"])
        owner.record(summary)
        if scenario.delay_s:
            time.sleep(scenario.delay_s)
        if calls <= scenario.fail_first:
            return self._error(500, "simulated engine failure")
        if scenario.status != 200:
            return self._error(scenario.status, "simulated server error")
        self._send(
            200,
            {
                "id": f"chatcmpl-test-{calls}",
                "object": "chat.completion",
                "created": int(time.time()),
                "model": body["model"],
                "choices": [
                    {
                        "index": 0,
                        "message": {"role": "assistant", "content": scenario.text},
                        "finish_reason": scenario.finish_reason,
                    }
                ],
                "usage": {
                    "prompt_tokens": 400,
                    "completion_tokens": len((scenario.text or "").split()),
                },
            },
        )


class _Server(ThreadingHTTPServer):
    daemon_threads = True  # a sleeping (slow-answer) handler must not block shutdown
    owner: ChatCompletionsTestServer


class ChatCompletionsTestServer:
    """Runs on 127.0.0.1 at an ephemeral port in a daemon thread; use as a context manager."""

    def __init__(
        self,
        model: str = "IffYuan/Embodied-R1-3B-v1",
        default: Scenario | None = None,
        expected_image_size: tuple[int, int] | None = (504, 504),
        port: int = 0,  # 0 = an ephemeral port
    ):
        self.model = model
        self.port = port
        self.default = default or Scenario(text=ANSWERS["bowl_on_plate"])
        self.expected_image_size = expected_image_size  # (W, H) the requests must carry
        self.routes: list[tuple[str, Scenario]] = []
        self.requests: list[dict[str, Any]] = []
        self._calls: dict[int, int] = {}
        self._lock = threading.Lock()
        self._httpd: _Server | None = None
        self._thread: threading.Thread | None = None

    def route(self, keyword: str, scenario: Scenario) -> None:
        """Requests whose prompt contains `keyword` get `scenario` (first match wins)."""
        self.routes.append((keyword, scenario))

    def pick(self, prompt: str) -> tuple[Scenario, int]:
        scenario = next((s for k, s in self.routes if k in prompt), self.default)
        with self._lock:
            self._calls[id(scenario)] = self._calls.get(id(scenario), 0) + 1
            return scenario, self._calls[id(scenario)]

    def record(self, summary: dict[str, Any]) -> None:
        with self._lock:
            self.requests.append(summary)

    def validate(self, body: dict[str, Any]) -> dict[str, Any]:
        """What a real server needs; returns a summary of the request (raises ValueError -> HTTP 400)."""
        if body.get("model") != self.model:
            raise ValueError(f"model {body.get('model')!r} does not exist (serving {self.model!r})")
        messages = body.get("messages")
        if not isinstance(messages, list) or not messages:
            raise ValueError("messages must be a non-empty list")
        content = messages[-1].get("content")
        if messages[-1].get("role") != "user" or not isinstance(content, list):
            raise ValueError("the last message must be a user turn with a list of content parts")
        texts = [p.get("text", "") for p in content if p.get("type") == "text"]
        urls = [
            p.get("image_url", {}).get("url", "") for p in content if p.get("type") == "image_url"
        ]
        if len(urls) != 1 or not urls[0].startswith("data:image/"):
            raise ValueError("expected exactly one image_url part holding a base64 data URL")
        try:
            img = Image.open(io.BytesIO(base64.b64decode(urls[0].split(",", 1)[1])))
            img.load()
        except Exception as exc:
            raise ValueError(f"image data URL does not decode: {exc}") from exc
        mm = body.get("mm_processor_kwargs") or {}
        if self.expected_image_size is not None:
            w, h = self.expected_image_size
            if img.size != (w, h):
                raise ValueError(
                    f"image is {img.size[0]}x{img.size[1]}, this server expects {w}x{h}"
                )
            if mm.get("min_pixels") != w * h or mm.get("max_pixels") != w * h:
                raise ValueError(
                    f"mm_processor_kwargs must pin min_pixels = max_pixels = {w * h}, got {mm}"
                )
        return {
            "model": body["model"],
            "prompt": "\n".join(texts),
            "image_size": img.size,
            "image_mode": img.mode,
            "temperature": body.get("temperature"),
            "repetition_penalty": body.get("repetition_penalty"),
            "max_tokens": body.get("max_tokens"),
            "mm_processor_kwargs": mm,
        }

    @property
    def base_url(self) -> str:
        if self._httpd is None:
            raise RuntimeError("server is not running")
        host, port = self._httpd.server_address[:2]
        return f"http://{host}:{port}/v1"

    def start(self) -> ChatCompletionsTestServer:
        self._httpd = _Server(("127.0.0.1", self.port), _Handler)
        self._httpd.owner = self
        self._thread = threading.Thread(
            target=self._httpd.serve_forever, name="chat-test-server", daemon=True
        )
        self._thread.start()
        return self

    def stop(self) -> None:
        if self._httpd is not None:
            self._httpd.shutdown()
            self._httpd.server_close()
            self._httpd = None

    def __enter__(self) -> ChatCompletionsTestServer:
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()


def main(argv: list[str] | None = None) -> int:
    """Serve recorded-style Embodied-R1 answers in the foreground (a dry run without a GPU)."""
    ap = argparse.ArgumentParser(
        prog="python -m tracepolicy.planners.testing_server", description=main.__doc__
    )
    ap.add_argument("--port", type=int, default=8000)
    ap.add_argument("--answer", default="bowl_on_plate", choices=sorted(ANSWERS))
    ap.add_argument("--delay-s", type=float, default=0.0, help="seconds before each answer")
    args = ap.parse_args(argv)
    server = ChatCompletionsTestServer(
        default=Scenario(text=ANSWERS[args.answer], delay_s=args.delay_s), port=args.port
    ).start()
    print(f"serving {server.model} (test answers) at {server.base_url}; Ctrl-C stops", flush=True)
    try:
        server._thread.join()
    except KeyboardInterrupt:
        pass
    finally:
        server.stop()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
