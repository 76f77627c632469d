"""OpenAI-compatible chat-completions client (cloud APIs, vLLM, llama.cpp server, Ollama).

One small async client so every backend looks the same to the scorer: bounded concurrency,
deterministic retries for the failures worth retrying, errors with a short `reason` label,
and an API key that never leaves the HTTP headers.
"""

from __future__ import annotations

import asyncio
import email.utils
import json
import logging
import threading
import time
from dataclasses import dataclass, field
from datetime import datetime, timezone
from typing import Any

import httpx
import prometheus_client

log = logging.getLogger(__name__)

ERROR_REASONS = ("timeout", "connect", "http_429", "http_5xx", "http_4xx", "bad_response")
RETRYABLE_REASONS = ("timeout", "connect", "http_429", "http_5xx")
EXCERPT_CHARS = 200
_REDACTED = "***"


@dataclass(frozen=True)
class ChatRequest:
    messages: list[dict[str, str]]
    n: int = 1
    max_tokens: int = 128
    temperature: float = 0.8
    seed: int | None = None
    top_logprobs: int = 0

    def __post_init__(self) -> None:
        if self.n < 1:
            raise ValueError(f"n must be >= 1, got {self.n}")
        if self.max_tokens < 1:
            raise ValueError(f"max_tokens must be >= 1, got {self.max_tokens}")
        if self.top_logprobs < 0:
            raise ValueError(f"top_logprobs must be >= 0, got {self.top_logprobs}")


@dataclass(frozen=True)
class ChatReply:
    texts: list[str]
    prompt_tokens: int
    completion_tokens: int
    first_token_logprobs: list[list[dict[str, Any]]]
    latency_s: float
    attempts: int

    @property
    def total_tokens(self) -> int:
        return self.prompt_tokens + self.completion_tokens


class LlmError(Exception):
    """A chat request that produced no usable reply; `reason` is one of ERROR_REASONS."""

    def __init__(self, reason: str, message: str, *, status: int | None = None, attempts: int = 0) -> None:
        if reason not in ERROR_REASONS:
            raise ValueError(f"unknown LlmError reason {reason!r}")
        super().__init__(f"{reason}: {message}")
        self.reason = reason
        self.status = status
        self.attempts = attempts


@dataclass
class _Failure:
    """One failed attempt, kept until we know whether it is retried or becomes the LlmError."""

    reason: str
    message: str
    status: int | None = None
    retry_after_s: float | None = None


@dataclass
class _Stats:
    requests: int = 0
    attempts: int = 0
    ok: int = 0
    cancelled: int = 0
    prompt_tokens: int = 0
    completion_tokens: int = 0
    retries: dict[str, int] = field(default_factory=dict)
    failures: dict[str, int] = field(default_factory=dict)


def parse_retry_after(value: str | None, now: datetime | None = None) -> float | None:
    """Seconds to wait from a Retry-After header (delta-seconds or HTTP-date); None if unusable."""
    if value is None:
        return None
    value = value.strip()
    if not value:
        return None
    try:
        seconds = float(value)
    except ValueError:
        try:
            when = email.utils.parsedate_to_datetime(value)
        except (TypeError, ValueError, IndexError):
            return None
        if when.tzinfo is None:
            when = when.replace(tzinfo=timezone.utc)
        seconds = (when - (now or datetime.now(timezone.utc))).total_seconds()
    if seconds != seconds:  # NaN
        return None
    return max(0.0, seconds)


def _excerpt(text: str) -> str:
    text = " ".join(text.split())
    return text if len(text) <= EXCERPT_CHARS else text[: EXCERPT_CHARS - 3] + "..."


def _first_token_candidates(choice: dict[str, Any]) -> list[dict[str, Any]]:
    logprobs = choice.get("logprobs")
    if not isinstance(logprobs, dict):
        return []
    content = logprobs.get("content")
    if not isinstance(content, list) or not content or not isinstance(content[0], dict):
        return []
    top = content[0].get("top_logprobs")
    if not isinstance(top, list):
        return []
    candidates = []
    for entry in top:
        if isinstance(entry, dict) and isinstance(entry.get("token"), str) \
                and isinstance(entry.get("logprob"), (int, float)):
            candidates.append({"token": entry["token"], "logprob": float(entry["logprob"])})
    return candidates


def _usage_count(usage: Any, key: str) -> int:
    if not isinstance(usage, dict):
        return 0
    value = usage.get(key)
    return int(value) if isinstance(value, (int, float)) and not isinstance(value, bool) else 0


def redact_url(url: str) -> str:
    """The URL as it may be shown: credentials in its user part and every query value hidden
    (`https://u:p@host/v1?key=k` -> `https://***@host/v1?key=***`)."""
    parts = httpx.URL(url)
    query = "&".join(f"{name}={_REDACTED}" for name, _ in parts.params.multi_items())
    shown = parts.copy_with(username=None, password=None, query=query.encode() if query else None)
    text = str(shown)
    if parts.userinfo:
        text = text.replace("://", f"://{_REDACTED}@", 1)
    return text


class OpenAIChatClient:
    """POSTs to {base_url}/chat/completions; safe to construct in one thread and use in another's loop. Its
    `base_url` and error messages show the URL redacted (`redact_url`); only requests use it as given."""

    def __init__(self, base_url: str, model: str, api_key: str | None = None, *, timeout_s: float = 30.0,
                 max_retries: int = 3, backoff_s: float = 0.5, max_backoff_s: float = 8.0,
                 max_retry_after_s: float = 30.0, concurrency: int = 4,
                 registry: prometheus_client.CollectorRegistry | None = None) -> None:
        if concurrency < 1:
            raise ValueError(f"concurrency must be >= 1, got {concurrency}")
        if max_retries < 0:
            raise ValueError(f"max_retries must be >= 0, got {max_retries}")
        given = httpx.URL(base_url.rstrip("/"))
        self._url = str(given.copy_with(path=given.path.rstrip("/") + "/chat/completions"))
        self.base_url = redact_url(str(given))
        self.url = redact_url(self._url)  # for messages
        self.model = model
        self.timeout_s = timeout_s
        self.max_retries = max_retries
        self.backoff_s = backoff_s
        self.max_backoff_s = max_backoff_s
        self.max_retry_after_s = max_retry_after_s
        self.concurrency = concurrency
        self._api_key = api_key or None
        # what a server may echo back in an error body: hidden from every message
        self._secrets = [v for v in (api_key, given.password, *(v for _, v in given.params.multi_items())) if v]
        self._sleep = asyncio.sleep  # tests replace it to observe backoff delays without waiting
        self._http: httpx.AsyncClient | None = None
        self._semaphore: asyncio.Semaphore | None = None
        self._loop: asyncio.AbstractEventLoop | None = None
        self._stats = _Stats()
        self._stats_lock = threading.Lock()
        self._metrics = _Metrics(registry) if registry is not None else None

    def __repr__(self) -> str:
        auth = "set" if self._api_key else "none"
        return (f"OpenAIChatClient(base_url={self.base_url!r}, model={self.model!r}, "
                f"concurrency={self.concurrency}, api_key={auth})")

    # ------------------------------------------------------------------ public

    async def chat(self, request: ChatRequest) -> ChatReply:
        started = time.monotonic()
        body = self._body(request)
        attempts = 0
        self._count(requests=1)
        try:
            while True:
                attempts += 1
                self._count(attempts=1)
                outcome = await self._attempt(body, attempts)
                if isinstance(outcome, ChatReply):
                    reply = ChatReply(outcome.texts, outcome.prompt_tokens, outcome.completion_tokens,
                                      outcome.first_token_logprobs, time.monotonic() - started, attempts)
                    self._record_ok(reply)
                    return reply
                if attempts > self.max_retries:
                    message = f"{outcome.message}; gave up after {attempts} attempts"
                    raise LlmError(outcome.reason, self._redact(message), status=outcome.status, attempts=attempts)
                delay = self._retry_delay(outcome, attempts - 1)
                self._record_retry(outcome.reason)
                log.warning("llm request failed, retrying",
                            extra={"reason": outcome.reason, "attempt": attempts, "retry_in_s": round(delay, 3)})
                await self._sleep(delay)
        except asyncio.CancelledError:
            self._record_outcome("cancelled")
            raise
        except LlmError as exc:
            exc.attempts = exc.attempts or attempts
            self._record_outcome(exc.reason)
            raise
        finally:
            if self._metrics is not None:
                self._metrics.seconds.observe(time.monotonic() - started)

    async def aclose(self) -> None:
        http, self._http = self._http, None
        if http is not None:
            await http.aclose()

    def stats(self) -> dict[str, Any]:
        with self._stats_lock:
            s = self._stats
            return {"requests": s.requests, "attempts": s.attempts, "ok": s.ok, "cancelled": s.cancelled,
                    "retries": dict(s.retries), "failures": dict(s.failures),
                    "prompt_tokens": s.prompt_tokens, "completion_tokens": s.completion_tokens}

    # ------------------------------------------------------------------ internals

    def _body(self, request: ChatRequest) -> dict[str, Any]:
        body: dict[str, Any] = {"model": self.model, "messages": request.messages,
                                "max_tokens": request.max_tokens, "temperature": request.temperature}
        if request.n > 1:
            body["n"] = request.n
        if request.seed is not None:
            body["seed"] = request.seed
        if request.top_logprobs > 0:
            body["logprobs"] = True
            body["top_logprobs"] = request.top_logprobs
        return body

    def _bind_loop(self) -> tuple[httpx.AsyncClient, asyncio.Semaphore]:
        """asyncio primitives and httpx connections belong to one loop: (re)create them in the current one."""
        loop = asyncio.get_running_loop()
        if self._loop is not loop or self._http is None or self._semaphore is None:
            if self._loop is not loop:
                self._semaphore = None
                self._http = None  # a client from a finished loop cannot be closed from this one
            self._loop = loop
            if self._semaphore is None:
                self._semaphore = asyncio.Semaphore(self.concurrency)
            if self._http is None:
                headers = {"Accept": "application/json"}
                if self._api_key:
                    headers["Authorization"] = f"Bearer {self._api_key}"
                # The semaphore is the one cap: a pool cap as well would turn queueing into PoolTimeout errors.
                limits = httpx.Limits(max_connections=None, max_keepalive_connections=self.concurrency)
                self._http = httpx.AsyncClient(headers=headers, timeout=httpx.Timeout(self.timeout_s),
                                               limits=limits)
        return self._http, self._semaphore

    async def _attempt(self, body: dict[str, Any], attempt: int) -> ChatReply | _Failure:
        """One HTTP exchange; only this holds a concurrency slot, never the backoff sleep."""
        http, semaphore = self._bind_loop()
        async with semaphore:
            try:
                response = await http.post(self._url, json=body)
            except httpx.TimeoutException as exc:
                return _Failure("timeout", f"no answer from {self.url} within {self.timeout_s:g} s "
                                           f"({type(exc).__name__}, attempt {attempt})")
            except httpx.TransportError as exc:
                return _Failure("connect", f"transport error talking to {self.url}: {type(exc).__name__}: "
                                           f"{_excerpt(str(exc))} (attempt {attempt})")
        status = response.status_code
        if status == 429:
            return _Failure("http_429", f"HTTP 429 from {self.url}: {_excerpt(response.text)}", status,
                            parse_retry_after(response.headers.get("Retry-After")))
        if status >= 500:
            return _Failure("http_5xx", f"HTTP {status} from {self.url}: {_excerpt(response.text)}", status)
        if 400 <= status < 500:
            raise LlmError("http_4xx", self._redact(f"HTTP {status} from {self.url}: {_excerpt(response.text)}"),
                           status=status, attempts=attempt)
        if not 200 <= status < 300:
            raise LlmError("bad_response", self._redact(f"unexpected HTTP {status} from {self.url}"),
                           status=status, attempts=attempt)
        return self._parse(response, attempt)

    def _parse(self, response: httpx.Response, attempt: int) -> ChatReply:
        def bad(why: str) -> LlmError:
            return LlmError("bad_response", self._redact(f"{why} from {self.url}: {_excerpt(response.text)}"),
                            status=response.status_code, attempts=attempt)

        try:
            payload = response.json()
        except (json.JSONDecodeError, UnicodeDecodeError):
            raise bad("body is not JSON") from None
        choices = payload.get("choices") if isinstance(payload, dict) else None
        if not isinstance(choices, list) or not choices:
            raise bad("no choices")
        if not all(isinstance(c, dict) and isinstance(c.get("message"), dict) for c in choices):
            raise bad("a choice lacks a message")
        if all(isinstance(c.get("index"), int) for c in choices):
            choices = sorted(choices, key=lambda c: c["index"])
        texts = []
        for choice in choices:
            content = choice["message"].get("content")
            if content is not None and not isinstance(content, str):
                raise bad("message content is not text")
            texts.append(content or "")
        usage = payload.get("usage")
        return ChatReply(texts=texts, prompt_tokens=_usage_count(usage, "prompt_tokens"),
                         completion_tokens=_usage_count(usage, "completion_tokens"),
                         first_token_logprobs=[_first_token_candidates(c) for c in choices],
                         latency_s=0.0, attempts=attempt)

    def _retry_delay(self, failure: _Failure, retry_index: int) -> float:
        if failure.reason == "http_429" and failure.retry_after_s is not None:
            return min(self.max_retry_after_s, failure.retry_after_s)
        return min(self.max_backoff_s, self.backoff_s * 2 ** retry_index)

    def _redact(self, text: str) -> str:
        """Servers sometimes echo the request in error bodies; no key or token may travel on in errors."""
        for secret in self._secrets:
            text = text.replace(secret, _REDACTED)
        return text

    def _count(self, *, requests: int = 0, attempts: int = 0) -> None:
        with self._stats_lock:
            self._stats.requests += requests
            self._stats.attempts += attempts

    def _record_ok(self, reply: ChatReply) -> None:
        with self._stats_lock:
            self._stats.ok += 1
            self._stats.prompt_tokens += reply.prompt_tokens
            self._stats.completion_tokens += reply.completion_tokens
        if self._metrics is not None:
            self._metrics.requests.labels("ok").inc()
            self._metrics.tokens.labels("prompt").inc(reply.prompt_tokens)
            self._metrics.tokens.labels("completion").inc(reply.completion_tokens)

    def _record_retry(self, reason: str) -> None:
        with self._stats_lock:
            self._stats.retries[reason] = self._stats.retries.get(reason, 0) + 1
        if self._metrics is not None:
            self._metrics.retries.labels(reason).inc()

    def _record_outcome(self, outcome: str) -> None:
        with self._stats_lock:
            if outcome == "cancelled":
                self._stats.cancelled += 1
            else:
                self._stats.failures[outcome] = self._stats.failures.get(outcome, 0) + 1
        if self._metrics is not None:
            self._metrics.requests.labels(outcome).inc()


class _Metrics:
    """Registered once per registry: one client per registry, as a service has."""

    def __init__(self, registry: prometheus_client.CollectorRegistry) -> None:
        self.requests = prometheus_client.Counter(
            "lfg_llm_requests", "Chat calls by outcome (ok, an LlmError reason, or cancelled)", ["outcome"],
            registry=registry)
        self.retries = prometheus_client.Counter(
            "lfg_llm_retries", "Retried HTTP attempts by reason", ["reason"], registry=registry)
        self.tokens = prometheus_client.Counter(
            "lfg_llm_tokens", "Tokens reported by the backend", ["kind"], registry=registry)
        self.seconds = prometheus_client.Histogram(
            "lfg_llm_request_seconds", "Wall time of one chat call including retries",
            buckets=(0.05, 0.1, 0.25, 0.5, 1, 2, 5, 10, 20, 60, 120), registry=registry)
