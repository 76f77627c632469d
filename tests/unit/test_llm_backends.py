"""OpenAIChatClient (services/llm/backends.py) against the real scripted HTTP server (lab/scripted_llm.py): what
it sends and returns, how it retries and fails, what it counts, and that it never shows the API key.

Concurrent use and the scripted server itself are tested in test_llm_backends_concurrency.py."""

from __future__ import annotations

import asyncio
import logging
import math
import socket
from collections.abc import Iterator
from datetime import datetime, timedelta, timezone
from email.utils import format_datetime

import prometheus_client
import pytest

from lab.scripted_llm import Script, ScriptedLLMServer
from services.llm.backends import ChatRequest, LlmError, OpenAIChatClient, parse_retry_after
from tests.unit.scripted_chat import MESSAGES, chat_once, make_client

PROMPT_WORDS = 4 + 5
API_KEY = "sk-test-SECRET-5f3a9c"


@pytest.fixture
def server() -> Iterator[ScriptedLLMServer]:
    with ScriptedLLMServer() as running:
        yield running


def chat_error(client: OpenAIChatClient, request: ChatRequest | None = None) -> LlmError:
    with pytest.raises(LlmError) as caught:
        chat_once(client, request)
    return caught.value


def record_sleeps(client: OpenAIChatClient) -> list[float]:
    """Replace the backoff sleep so the delays the client chose can be asserted without timing anything."""
    delays: list[float] = []

    async def fake_sleep(seconds: float) -> None:
        delays.append(seconds)
        await asyncio.sleep(0)

    client._sleep = fake_sleep
    return delays


def free_closed_port() -> int:
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        return probe.getsockname()[1]


# ------------------------------------------------------------------------------------------ success


def test_reply_parses_texts_usage_and_first_token_logprobs(server: ScriptedLLMServer) -> None:
    server.script = Script(reply="Reasoning: beds are in bedrooms.\nAnswer: 2", yes_logprob=-0.2)
    client = make_client(server.base_url)
    reply = chat_once(client, ChatRequest(MESSAGES, n=3, max_tokens=40, temperature=0.5, seed=11, top_logprobs=2))

    assert reply.texts == ["Reasoning: beds are in bedrooms.\nAnswer: 2"] * 3
    assert reply.prompt_tokens == PROMPT_WORDS
    assert reply.completion_tokens == 3 * 7
    assert reply.total_tokens == PROMPT_WORDS + 21
    assert reply.attempts == 1
    assert reply.latency_s > 0
    assert len(reply.first_token_logprobs) == 3
    yes, no = reply.first_token_logprobs[0]
    assert yes == {"token": "Yes", "logprob": -0.2}
    assert no["token"] == "No" and no["logprob"] == pytest.approx(math.log(1 - math.exp(-0.2)))

    sent = server.requests[0]
    assert sent == {"model": "scripted-model", "messages": MESSAGES, "max_tokens": 40, "temperature": 0.5,
                    "n": 3, "seed": 11, "logprobs": True, "top_logprobs": 2}
    assert client.stats() == {"requests": 1, "attempts": 1, "ok": 1, "cancelled": 0, "retries": {},
                              "failures": {}, "prompt_tokens": PROMPT_WORDS, "completion_tokens": 21}


def test_defaults_leave_optional_fields_out_of_the_body(server: ScriptedLLMServer) -> None:
    reply = chat_once(make_client(server.base_url + "/"))
    assert set(server.requests[0]) == {"model", "messages", "max_tokens", "temperature"}
    assert reply.first_token_logprobs == [[]]
    assert reply.texts == ["Reasoning: scripted reply.\nAnswer: 1"]


def test_reply_callable_sees_the_messages(server: ScriptedLLMServer) -> None:
    server.script = Script(reply=lambda messages: f"Answer: {len(messages)}")
    assert chat_once(make_client(server.base_url)).texts == ["Answer: 2"]


def test_null_content_becomes_empty_text(server: ScriptedLLMServer) -> None:
    server.script = Script(raw_body=b'{"choices": [{"index": 1, "message": {"content": "second"}},'
                                    b' {"index": 0, "message": {"content": null}}]}')
    reply = chat_once(make_client(server.base_url))
    assert reply.texts == ["", "second"]  # ordered by index
    assert (reply.prompt_tokens, reply.completion_tokens) == (0, 0)


# ------------------------------------------------------------------------------------------ retries


def test_server_errors_then_success_is_retried(server: ScriptedLLMServer) -> None:
    server.script = Script(fail_first=2, fail_status=503)
    client = make_client(server.base_url)
    delays = record_sleeps(client)
    reply = chat_once(client)
    assert reply.attempts == 3
    assert server.request_count == 3
    assert delays == [0.0, 0.0]
    stats = client.stats()
    assert stats["retries"] == {"http_5xx": 2} and stats["failures"] == {} and stats["ok"] == 1


def test_persistent_5xx_gives_up_after_max_retries(server: ScriptedLLMServer) -> None:
    server.script = Script(always_status=500)
    client = make_client(server.base_url, max_retries=2)
    error = chat_error(client)
    assert error.reason == "http_5xx" and error.status == 500 and error.attempts == 3
    assert server.request_count == 3
    assert client.stats()["failures"] == {"http_5xx": 1}
    assert client.stats()["retries"] == {"http_5xx": 2}


def test_backoff_doubles_and_is_capped(server: ScriptedLLMServer) -> None:
    server.script = Script(always_status=502)
    client = make_client(server.base_url, max_retries=4, backoff_s=0.5, max_backoff_s=2.0)
    delays = record_sleeps(client)
    assert chat_error(client).reason == "http_5xx"
    assert delays == [0.5, 1.0, 2.0, 2.0]


def test_429_honours_retry_after(server: ScriptedLLMServer) -> None:
    server.script = Script(fail_first=2, fail_status=429, retry_after_s=0.04)
    client = make_client(server.base_url, backoff_s=5.0)
    delays = record_sleeps(client)
    reply = chat_once(client)
    assert reply.attempts == 3
    assert server.request_count == 3
    assert delays == [pytest.approx(0.04), pytest.approx(0.04)]  # the header, not the 5 s backoff
    assert client.stats()["retries"] == {"http_429": 2}


def test_429_retry_after_is_capped_and_missing_header_uses_backoff(server: ScriptedLLMServer) -> None:
    server.script = Script(always_status=429, retry_after_s=120)
    client = make_client(server.base_url, max_retries=2, max_retry_after_s=3.0)
    delays = record_sleeps(client)
    error = chat_error(client)
    assert error.reason == "http_429" and server.request_count == 3
    assert delays == [3.0, 3.0]

    server.script = Script(always_status=429)
    client = make_client(server.base_url, max_retries=2, backoff_s=0.25)
    delays = record_sleeps(client)
    assert chat_error(client).reason == "http_429"
    assert delays == [0.25, 0.5]


def test_parse_retry_after_accepts_seconds_and_http_dates() -> None:
    now = datetime(2026, 3, 1, 12, 0, 0, tzinfo=timezone.utc)
    assert parse_retry_after("7", now) == 7.0
    assert parse_retry_after(format_datetime(now + timedelta(seconds=10), usegmt=True), now) == 10.0
    assert parse_retry_after(format_datetime(now - timedelta(seconds=10), usegmt=True), now) == 0.0
    assert parse_retry_after("soon", now) is None
    assert parse_retry_after(None, now) is None


def test_4xx_is_not_retried_and_carries_status_and_excerpt(server: ScriptedLLMServer) -> None:
    server.script = Script(always_status=400)
    client = make_client(server.base_url)
    error = chat_error(client)
    assert error.reason == "http_4xx" and error.status == 400 and error.attempts == 1
    assert "400" in str(error) and "scripted status 400" in str(error)
    assert server.request_count == 1
    assert client.stats()["retries"] == {} and client.stats()["failures"] == {"http_4xx": 1}


def test_credentials_in_the_url_are_used_but_never_shown(server: ScriptedLLMServer) -> None:
    """Some gateways take their token in the URL (`https://user:token@host/v1?key=...`): the requests carry it,
    the client's base_url (/state) and its error messages do not."""
    server.script = Script(always_status=400)
    url = server.base_url.replace("http://", "http://svc:pw-SECRET@") + "?key=q-SECRET"
    client = make_client(url)
    assert "SECRET" not in client.base_url and client.base_url.startswith("http://***@127.0.0.1:")
    assert "SECRET" not in repr(client)
    error = chat_error(client)
    assert error.status == 400 and "SECRET" not in str(error), str(error)
    assert server.request_count == 1  # the request went out, with the URL as given


@pytest.mark.parametrize("body", [b"<html>upstream exploded</html>", b'{"choices": []}',
                                  b'{"choices": [{"text": "completion-style"}]}', b'["not", "an", "object"]',
                                  b'{"choices": [{"message": {"content": 42}}]}'])
def test_malformed_200_is_bad_response_without_retry(server: ScriptedLLMServer, body: bytes) -> None:
    server.script = Script(raw_body=body)
    error = chat_error(make_client(server.base_url))
    assert error.reason == "bad_response"
    assert server.request_count == 1


def test_long_error_bodies_are_cut_to_an_excerpt(server: ScriptedLLMServer) -> None:
    server.script = Script(raw_body=b"x" * 5000)
    error = chat_error(make_client(server.base_url))
    assert error.reason == "bad_response"
    assert "x" * 200 not in str(error) and "x" * 150 in str(error)


def test_slow_server_times_out_after_retries(server: ScriptedLLMServer) -> None:
    server.script = Script(delay_s=3.0)
    client = make_client(server.base_url, timeout_s=0.2, max_retries=1)
    error = chat_error(client)
    assert error.reason == "timeout" and error.attempts == 2
    assert client.stats()["retries"] == {"timeout": 1}
    assert client.stats()["failures"] == {"timeout": 1}


def test_refused_connection_is_connect_error() -> None:
    client = make_client(f"http://127.0.0.1:{free_closed_port()}/v1", max_retries=2)
    error = chat_error(client)
    assert error.reason == "connect" and error.attempts == 3
    assert client.stats()["retries"] == {"connect": 2}


# ------------------------------------------------------------------------------------------ metrics, secrets


def test_prometheus_metrics(server: ScriptedLLMServer) -> None:
    server.script = Script(fail_first=1)
    registry = prometheus_client.CollectorRegistry()
    client = make_client(server.base_url, registry=registry)
    chat_once(client)
    server.script = Script(always_status=404)
    chat_error(client)

    def sample(name: str, labels: dict[str, str] | None = None) -> float | None:
        return registry.get_sample_value(name, labels or {})

    assert sample("lfg_llm_requests_total", {"outcome": "ok"}) == 1
    assert sample("lfg_llm_requests_total", {"outcome": "http_4xx"}) == 1
    assert sample("lfg_llm_retries_total", {"reason": "http_5xx"}) == 1
    assert sample("lfg_llm_tokens_total", {"kind": "prompt"}) == PROMPT_WORDS
    assert sample("lfg_llm_tokens_total", {"kind": "completion"}) == 5
    assert sample("lfg_llm_request_seconds_count") == 2


def test_api_key_is_sent_but_never_shown(server: ScriptedLLMServer, caplog: pytest.LogCaptureFixture) -> None:
    caplog.set_level(logging.DEBUG)
    client = make_client(server.base_url, api_key=API_KEY, max_retries=1)
    chat_once(client)
    assert server.request_headers[0]["authorization"] == f"Bearer {API_KEY}"

    server.script = Script(always_status=400)
    errors = [chat_error(client)]
    server.script = Script(raw_body=f"proxy says: bad key {API_KEY}".encode())  # a body echoing the key
    errors.append(chat_error(client))
    server.script = Script(always_status=503)
    errors.append(chat_error(client))
    errors.append(chat_error(make_client(f"http://127.0.0.1:{free_closed_port()}/v1", api_key=API_KEY)))

    assert [e.reason for e in errors] == ["http_4xx", "bad_response", "http_5xx", "connect"]
    assert "proxy says: bad key ***" in str(errors[1])
    for shown in [repr(client), str(client), *map(str, errors), *map(repr, errors), caplog.text]:
        assert API_KEY not in shown
    assert "scripted" in repr(client) and server.base_url in repr(client)


def test_no_authorization_header_without_key(server: ScriptedLLMServer) -> None:
    chat_once(make_client(server.base_url))
    assert "authorization" not in server.request_headers[0]


def test_chat_request_rejects_nonsense() -> None:
    with pytest.raises(ValueError):
        ChatRequest(MESSAGES, n=0)
    with pytest.raises(ValueError):
        ChatRequest(MESSAGES, top_logprobs=-1)
