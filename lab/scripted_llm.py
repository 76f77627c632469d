"""A real, scriptable OpenAI-compatible chat server on loopback, for tests and benchmarks.

It exists so the LLM client (and anything built on it) can be exercised over genuine HTTP,
including failures a real backend produces: slow answers, 5xx bursts, 429 with Retry-After,
garbage bodies. Nothing here talks to a model.
"""

from __future__ import annotations

import inspect
import json
import math
import sys
import threading
import urllib.parse
from dataclasses import dataclass
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from typing import Any, Callable

DEFAULT_REPLY = "Reasoning: scripted reply.\nAnswer: 1"
MODEL_ID = "scripted"
_CONNECTION_GONE = (BrokenPipeError, ConnectionResetError, ConnectionAbortedError)


@dataclass
class Script:
    """How the server answers chat requests; read once per request, so it may be swapped live."""

    delay_s: float = 0.0
    fail_first: int = 0
    fail_status: int = 500
    always_status: int | None = None
    retry_after_s: float | None = None
    reply: str | Callable[..., str] = DEFAULT_REPLY  # text, or f(messages) or f(messages, sample_seed)
    raw_body: bytes | None = None
    yes_logprob: float = -0.1
    max_choices: int | None = None  # a server that returns fewer choices than `n` asks (None: as many)


def _word_count(text: str) -> int:
    return len(text.split())


def _no_logprob(yes_logprob: float) -> float:
    """log(1 - exp(yes)), kept finite so the JSON stays valid when yes is ~0."""
    return math.log(max(1e-12, 1.0 - math.exp(min(yes_logprob, 0.0))))


def _first_token_logprobs(yes_logprob: float, top_k: int) -> dict[str, Any]:
    candidates = sorted(
        [{"token": "Yes", "logprob": yes_logprob}, {"token": "No", "logprob": _no_logprob(yes_logprob)}],
        key=lambda c: c["logprob"],
        reverse=True,
    )
    first = dict(candidates[0])
    first["top_logprobs"] = candidates[: max(0, top_k)]
    return {"content": [first]}


def _takes_seed(reply: Callable[..., str]) -> bool:
    return len(inspect.signature(reply).parameters) >= 2


def build_chat_completion(body: dict[str, Any], script: Script) -> dict[str, Any]:
    """The JSON a real backend would return for this request under this script."""
    messages = body.get("messages") or []
    n = max(1, int(body.get("n") or 1))
    if script.max_choices is not None:
        n = min(n, script.max_choices)
    seed = int(body.get("seed") or 0)
    # a reply may depend on the sample's own seed, as a real model's does: choice i of a request with seed s is
    # sample s + i, as sampling n choices runs on from one seed
    if not callable(script.reply):
        replies = [script.reply] * n
    elif _takes_seed(script.reply):
        replies = [script.reply(messages, seed + i) for i in range(n)]
    else:  # once a choice: a script may answer differently each time
        replies = [script.reply(messages) for _ in range(n)]
    wants_logprobs = bool(body.get("logprobs"))
    top_k = int(body.get("top_logprobs") or 0)
    choices = []
    for index, reply in enumerate(replies):
        choice: dict[str, Any] = {
            "index": index,
            "message": {"role": "assistant", "content": reply},
            "finish_reason": "stop",
        }
        if wants_logprobs:
            choice["logprobs"] = _first_token_logprobs(script.yes_logprob, top_k)
        choices.append(choice)
    prompt_tokens = sum(_word_count(str(m.get("content", ""))) for m in messages if isinstance(m, dict))
    completion_tokens = sum(_word_count(reply) for reply in replies)
    return {
        "id": "chatcmpl-scripted",
        "object": "chat.completion",
        "model": body.get("model", MODEL_ID),
        "choices": choices,
        "usage": {
            "prompt_tokens": prompt_tokens,
            "completion_tokens": completion_tokens,
            "total_tokens": prompt_tokens + completion_tokens,
        },
    }


class ScriptedLLMServer:
    """ThreadingHTTPServer on 127.0.0.1 with an ephemeral port; one daemon thread per connection."""

    def __init__(self, script: Script | None = None) -> None:
        self.script: Script = script or Script()
        self.requests: list[dict[str, Any]] = []
        self.request_headers: list[dict[str, str]] = []
        self.max_in_flight = 0
        self._in_flight = 0
        self._lock = threading.Lock()
        self._stopping = threading.Event()
        self._httpd: ThreadingHTTPServer | None = None
        self._thread: threading.Thread | None = None

    @property
    def base_url(self) -> str:
        if self._httpd is None:
            raise RuntimeError("ScriptedLLMServer is not started")
        host, port = self._httpd.server_address[:2]
        return f"http://{host}:{port}/v1"

    @property
    def request_count(self) -> int:
        with self._lock:
            return len(self.requests)

    @property
    def in_flight(self) -> int:
        with self._lock:
            return self._in_flight

    def start(self) -> "ScriptedLLMServer":
        if self._httpd is not None:
            return self
        self._stopping.clear()
        httpd = _QuietThreadingHTTPServer(("127.0.0.1", 0), self)
        httpd.daemon_threads = True
        self._httpd = httpd
        self._thread = threading.Thread(target=httpd.serve_forever, kwargs={"poll_interval": 0.05},
                                        name="scripted-llm", daemon=True)
        self._thread.start()
        return self

    def stop(self) -> None:
        """Returns promptly: sleeping handlers wake on the stop event and drop their request."""
        httpd, self._httpd = self._httpd, None
        if httpd is None:
            return
        self._stopping.set()
        httpd.shutdown()
        httpd.server_close()
        if self._thread is not None:
            self._thread.join(timeout=5.0)
            self._thread = None

    def __enter__(self) -> "ScriptedLLMServer":
        return self.start()

    def __exit__(self, *exc_info: object) -> None:
        self.stop()

    # Called from handler threads.
    def _admit(self, body: dict[str, Any], headers: dict[str, str]) -> int:
        with self._lock:
            index = len(self.requests)
            self.requests.append(body)
            self.request_headers.append(headers)
            self._in_flight += 1
            self.max_in_flight = max(self.max_in_flight, self._in_flight)
            return index

    def _release(self) -> None:
        with self._lock:
            self._in_flight -= 1


class _QuietThreadingHTTPServer(ThreadingHTTPServer):
    """The HTTP server of one ScriptedLLMServer; its handlers reach the owner through ``self.server``."""

    def __init__(self, address: tuple[str, int], owner: ScriptedLLMServer) -> None:
        self.owner = owner
        super().__init__(address, _ChatHandler)

    def handle_error(self, request: Any, client_address: Any) -> None:
        """Clients that hang up (timeouts, cancelled tasks) are normal here, not tracebacks."""
        if isinstance(sys.exc_info()[1], _CONNECTION_GONE + (TimeoutError,)):
            return
        super().handle_error(request, client_address)


class _ChatHandler(BaseHTTPRequestHandler):
    protocol_version = "HTTP/1.1"
    timeout = 10.0  # idle keep-alive connections must not pin threads forever
    server: _QuietThreadingHTTPServer

    def log_message(self, format: str, *args: Any) -> None:
        pass

    def do_GET(self) -> None:
        if self.path.rstrip("/") in ("/health", "/v1/health"):
            self._send_json(200, {"status": "ok"})
        elif self.path.rstrip("/") == "/v1/models":
            self._send_json(200, {"object": "list", "data": [{"id": MODEL_ID, "object": "model"}]})
        else:
            self._send_json(404, _error_body(404, f"no route for GET {self.path}"))

    def do_POST(self) -> None:
        length = int(self.headers.get("Content-Length") or 0)
        raw = self.rfile.read(length) if length else b""
        if urllib.parse.urlsplit(self.path).path.rstrip("/") != "/v1/chat/completions":  # a query may carry a key
            self._send_json(404, _error_body(404, f"no route for POST {self.path}"))
            return
        try:
            body = json.loads(raw)
            if not isinstance(body, dict):
                raise ValueError("body is not a JSON object")
        except ValueError as exc:
            self._send_json(400, _error_body(400, f"invalid JSON body: {exc}"))
            return
        owner = self.server.owner
        script = owner.script
        index = owner._admit(body, {k.lower(): v for k, v in self.headers.items()})
        try:
            if script.delay_s > 0 and owner._stopping.wait(script.delay_s):
                self.close_connection = True
                return
            status, payload, extra_headers = _scripted_response(body, script, index)
        finally:
            owner._release()
        self._send(status, payload, extra_headers)

    def _send_json(self, status: int, payload: dict[str, Any]) -> None:
        self._send(status, json.dumps(payload).encode(), {})

    def _send(self, status: int, payload: bytes, extra_headers: dict[str, str]) -> None:
        try:
            self.send_response(status)
            self.send_header("Content-Type", "application/json")
            self.send_header("Content-Length", str(len(payload)))
            for name, value in extra_headers.items():
                self.send_header(name, value)
            self.end_headers()
            self.wfile.write(payload)
        except _CONNECTION_GONE:
            self.close_connection = True


def _error_body(status: int, message: str) -> dict[str, Any]:
    return {"error": {"code": status, "message": message, "type": "scripted_error"}}


def _scripted_response(body: dict[str, Any], script: Script, index: int) -> tuple[int, bytes, dict[str, str]]:
    status = script.always_status
    if status is None and index < script.fail_first:
        status = script.fail_status
    if status is not None and status != 200:
        headers: dict[str, str] = {}
        if status == 429 and script.retry_after_s is not None:
            headers["Retry-After"] = format(script.retry_after_s, "g")
        return status, json.dumps(_error_body(status, f"scripted status {status}")).encode(), headers
    if script.raw_body is not None:
        return 200, script.raw_body, {}
    return 200, json.dumps(build_chat_completion(body, script)).encode(), {}
